"""The observations of the 17-state model, one rows function per measurement kind
(:mod:`bins500_graph.filter.protocol`; ``model`` is the :class:`~.model.Wander17Model`); each
innovation computed minus measured.

(1) ``z = sum_k R_ib dtheta_k - [0, 0, Omega T]``  (the gyro integral in inertial axes against the
    Earth's rotation; ``H = [-[(0, 0, Omega T) x] R_ib 2 Xi(q0)^T, R_ib T]``);
(2)/(4) horizontal position against the alignment point / GNSS, written without the pole's
    singularity as ``M^-1 [R_ew^T (U_c - U_ref)]_xi,eta`` [m] (``U`` the ellipsoid normal in ECEF;
    the same information as the paper's ``[phi lambda]`` difference), plus the height;
(3) ``z = vel_w`` (zero velocity);
(5) ``z = C3 vel_w - [V_E V_N V_U]_GNSS``, ``C3 = R_gw`` (lever arm included).

The GNSS time-offset sensitivity (``Rows.clock_u``) is written in the frame of each ``z``:
position (4) in wander axes ``xi, eta`` plus height up [m], so ``u = vel_w`` [m/s]; velocity (5)
in ENU [m/s], so ``u`` is the GNSS acceleration in ENU [m/s^2].

References
----------
Chernodarov et al., the BINS-500 paper, section 2, observations (1)-(5).
Savage, P. G. (2000). Strapdown Analytics, section 4.4 (wander azimuth: position from the ellipsoid
normal, the wander angle).
Groves, P. D. (2013), section 14.2 (lever arm, eqs. 14.119-14.124).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from bins500_graph.base import earth
from bins500_graph.base.earth import OMEGA_IE
from bins500_graph.base.transform import cross3
from bins500_graph.filter.kernels import ACC_DTH, ACC_T, mounted_R_vb
from bins500_graph.filter.model_base import ModelBase
from bins500_graph.filter.protocol import (EarthRate, GnssPosition, GnssVelocity, KnownPosition, NonHolonomic,
                                           OdometerSpeed, Rows, ZeroAngularRate, ZeroVelocity)
from bins500_graph.filter.wander17.error_model import H17, skew3, xi_of
from bins500_graph.strapdown import wander as W


def rotation_jacobians(nav: np.ndarray, vec_w: np.ndarray):
    """``d(R_wb v_b) / (dq0, dq1)`` (3, 4) each, for ``vec_w = R_wb v_b``: ``[u x] eps1 - [u x] R_wb eps0``."""
    _, R_wb, _, _ = W.geometry(nav)
    S = skew3(np.asarray(vec_w, float))
    return (-S @ R_wb) @ (2.0 * xi_of(nav[W.WQ0]).T), S @ (2.0 * xi_of(nav[W.WQ1]).T)


def dalpha_dq1(nav: np.ndarray) -> np.ndarray:
    """d(wander angle) / d(dq1) (4,) (the derivative of ``C3``; singular at the pole)."""
    R_ew = W.q_to_R(nav[W.WQ1])
    z_e = R_ew[2, :]
    Sz = skew3(z_e.copy())
    da = (z_e[1] * Sz[0, :] - z_e[0] * Sz[1, :]) / (z_e[0] ** 2 + z_e[1] ** 2)
    return da @ (2.0 * xi_of(nav[W.WQ1]).T)


def normal_ecef(lat: float, lon: float) -> np.ndarray:
    """Ellipsoid normal (3,) in ECEF."""
    return np.array([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)])


# --------------------------------------------------------------------------------------------------
# observations (1)-(5): z (m,), H (m, n), R (m, m)

def obs_earth_rate(nav, s_i, T, n, lay, arw, noise_scale=1.0):
    """Observation (1): ``z = sum R_ib dtheta - [0, 0, Omega T]`` (inertial axes)."""
    z = np.asarray(s_i, float) - np.array([0.0, 0.0, earth.OMEGA_IE * T])
    R_ib = W.q_to_R(nav[W.WQ0])
    H = np.zeros((3, n))
    # the expected (exact) Earth rotation in the cross product, not the measured s_i: near the pole
    # the heading column is Omega T cos(lat) and a per-mille tilt of s_i would corrupt it by tens of %
    s_exp = np.array([0.0, 0.0, earth.OMEGA_IE * T])
    H[:, lay["q0"]] = (-skew3(s_exp) @ R_ib) @ (2.0 * xi_of(nav[W.WQ0]).T)
    H[:, lay["bg"]] = R_ib * T
    return z, H, np.eye(3) * (noise_scale * arw) ** 2 * T


def obs_zero_velocity(nav, n, lay, sd):
    """Observation (3): ``z = vel_w``."""
    H = np.zeros((3, n))
    H[:, lay["vel"]] = np.eye(3)
    return nav[W.WVEL].copy(), H, np.eye(3) * sd ** 2


def obs_position(nav, lat, lon, h, n, lay, lever_b=None, extrap_s=0.0, sd_neu=None):
    """Observations (2), (4): horizontal position [m, wander axes] and height of the IMU (or antenna).

    ``z = [M^-1 (R_ew^T (U_c - U_ref))_xi,eta + (lever + vel extrap)_xi,eta ; h_c + ... - h_ref]``.
    ``sd_neu`` (3,): north, east, down sigmas [m] of the reference (rotated into ``w``).
    """
    R_ew, R_wb, M, _ = W.geometry(nav)
    U_c = R_ew[:, 2]
    d = R_ew.T @ (U_c - normal_ecef(lat, lon))
    Minv = np.linalg.inv(M)
    horiz = Minv @ d[:2]
    lever_w = R_wb @ np.asarray(lever_b, float) if lever_b is not None else np.zeros(3)
    add = lever_w + nav[W.WVEL] * extrap_s
    z = np.array([horiz[0] + add[0], horiz[1] + add[1], nav[W.WH] - h + add[2]])
    H = np.zeros((3, n))
    # d(horiz) / d(eps1): M^-1 (eps1_y, -eps1_x)
    He1 = np.zeros((2, 3))
    He1[:, 0] = -Minv[:, 1]
    He1[:, 1] = Minv[:, 0]
    H[:2, lay["q1"]] = He1 @ (2.0 * xi_of(nav[W.WQ1]).T)
    H[2, H17] = 1.0
    if lever_b is not None:
        J0, J1 = rotation_jacobians(nav, lever_w)
        H[:, lay["q0"]] += J0
        H[:, lay["q1"]] += J1
    if sd_neu is None:
        R = np.eye(3)
    else:
        R_gw = W.R_gw_of(nav)
        S_g = np.diag([sd_neu[1] ** 2, sd_neu[0] ** 2])
        A = R_gw[:2, :2]
        R = np.zeros((3, 3))
        R[:2, :2] = A.T @ S_g @ A
        R[2, 2] = sd_neu[2] ** 2
    return z, H, R


def obs_gnss_velocity(nav, vel_ned, sd_ned, omega_ib_b, n, lay, lever_b):
    """Observation (5): ``z = C3 (vel_w + R_wb (omega_eb_b x lever)) - [V_E V_N V_U]``."""
    R_ew, R_wb, M, _ = W.geometry(nav)
    R_gw = W.R_gw_of(nav)
    w_ie_w = earth.OMEGA_IE * R_ew[2, :]
    omega_eb_b = np.asarray(omega_ib_b, float) - R_wb.T @ w_ie_w
    lever_b = np.asarray(lever_b, float)
    u_w = R_wb @ cross3(omega_eb_b, lever_b)
    v_enu = np.array([vel_ned[1], vel_ned[0], -vel_ned[2]])
    vw = nav[W.WVEL] + u_w
    z = R_gw @ vw - v_enu
    H = np.zeros((3, n))
    H[:, lay["vel"]] = R_gw
    g = R_gw @ vw
    H[:, lay["q1"]] = np.outer([-g[1], g[0], 0.0], dalpha_dq1(nav))
    J0, J1 = rotation_jacobians(nav, u_w)
    H[:, lay["q0"]] += R_gw @ J0
    H[:, lay["q1"]] += R_gw @ J1
    H[:, lay["bg"]] = -R_gw @ R_wb @ skew3(lever_b)
    sd = np.array([sd_ned[1], sd_ned[0], sd_ned[2]])
    return z, H, np.diag(sd ** 2)


# --------------------------------------------------------------------------------------------------
# the measurement kinds of the protocol

def rows_gnss_pos(model: ModelBase, obs: GnssPosition) -> Rows:
    """Observation (4): the antenna position (lever arm), extrapolated to the fix time."""
    z, H, R = obs_position(model.nav, obs.lat, obs.lon, obs.h, model.n, model.layout, obs.lever_b,
                           obs.t_s - model.t[model.k - 1], obs.sd_n)
    return Rows(z, H, R, clock_u=model.nav[W.WVEL].copy())


def rows_gnss_vel(model: ModelBase, obs: GnssVelocity) -> Rows:
    """Observation (5): the antenna velocity (lever arm x angular rate), ENU."""
    z, H, R = obs_gnss_velocity(model.nav, obs.vel_n, obs.sd_n, model.omega_ib_b(), model.n, model.layout,
                                obs.lever_b)
    return Rows(z, H, R, clock_u=obs.acc_n[[1, 0, 2]] * np.array([1.0, 1.0, -1.0]))  # NED -> ENU


def rows_zupt(model: ModelBase, obs: ZeroVelocity) -> Rows:
    """Observation (3): zero velocity."""
    return Rows(*obs_zero_velocity(model.nav, model.n, model.layout, obs.sd_mps))


def rows_align_pos(model: ModelBase, obs: KnownPosition) -> Rows:
    """Observation (2): the IMU at the known alignment point."""
    z, H, R = obs_position(model.nav, obs.lat, obs.lon, obs.h, model.n, model.layout)
    return Rows(z, H, R * obs.sd_m ** 2)


def rows_earth_rate(model: ModelBase, obs: EarthRate) -> Rows:
    """Observation (1): the gyro integral in inertial axes against the Earth's rotation."""
    acc = model.acc
    return Rows(*obs_earth_rate(model.nav, acc[ACC_DTH:ACC_DTH + 3], acc[ACC_T], model.n, model.layout, obs.arw,
                                obs.noise_scale))


# --------------------------------------------------------------------------------------------------
# land vehicle: the reference point's velocity in vehicle axes (docs/land-vehicle-aiding.md)

@njit(cache=True)
def vehicle_velocity_kernel(nav, R_vb, lever_b, omega_ib_b, n, i_vel, i_q0, i_q1, i_bg, i_mount):
    """Compiled :func:`vehicle_velocity_rows`: ``(v_v (3,), H (3, n))``; ``i_*`` the blocks' first index."""
    R_ew, R_wb, _, _ = W.geometry(nav)
    z_e = R_ew[2, :].copy()
    omega_eb_b = omega_ib_b - R_wb.T @ (OMEGA_IE * z_e)
    R_vw = R_vb @ R_wb.T
    v_w = nav[W.WVEL].copy()
    v_v = R_vw @ v_w + R_vb @ np.cross(omega_eb_b, lever_b)
    # the rotation Jacobians of R_wb v_b at v_w: [v_w x] eps1 - [v_w x] R_wb eps0, eps = 2 Xi(q)^T dq
    Sv = skew3(v_w)
    J0 = (-Sv @ R_wb) @ (2.0 * xi_of(nav[W.WQ0]).T)
    J1 = Sv @ (2.0 * xi_of(nav[W.WQ1]).T)
    A0 = -R_vw @ J0
    A1 = -R_vw @ J1
    B = -R_vb @ skew3(lever_b)
    H = np.zeros((3, n))
    for r in range(3):
        for c in range(3):
            H[r, i_vel + c] = R_vw[r, c]
            H[r, i_bg + c] = B[r, c]
        for c in range(4):
            H[r, i_q0 + c] = A0[r, c]
            H[r, i_q1 + c] = A1[r, c]
    if i_mount >= 0:
        S = skew3(v_v)
        for r in range(3):
            H[r, i_mount] = S[r, 1]
            H[r, i_mount + 1] = S[r, 2]
    return v_v, H, omega_eb_b


def vehicle_velocity_rows(model: ModelBase, R_vb_recorded: np.ndarray, lever_b: np.ndarray,
                          omega_ib_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``v_v = R_vb (R_bw v_w + omega_eb_b x l_b)`` (3,) [m/s] and its rows ``H`` (3, n): ``vel``: ``R_vb R_bw``;
    ``q0``, ``q1``: ``-R_vb R_bw`` times the rotation Jacobians of ``R_wb v_b`` at ``v_w``
    (``R_bw,c = R_bw (I + [eps1 x] - [(R_wb eps0) x])``); ``bg``: ``-R_vb [l_b x]``; ``mount``: ``[v_v x]``
    columns pitch, yaw; ``lever``: ``-R_vb [omega_eb_b x]`` (the lever in force is the recorded ``lever_b``
    plus ``Compensation.ref_lever``)."""
    lay = model.layout
    mount = model.comp.mount
    R_vb = mounted_R_vb(np.asarray(R_vb_recorded, float), float(mount[0]), float(mount[1]))
    v_v, H, omega = vehicle_velocity_kernel(model.nav, R_vb, model.comp.lever_b(lever_b),
                                            np.asarray(omega_ib_b, float), model.n, lay.start("vel"),
                                            lay.start("q0"), lay.start("q1"), lay.start("bg"), lay.start("mount"))
    if lay.has("lever"):
        H[:, lay["lever"]] = -R_vb @ skew3(omega)
    return v_v, H


def rows_nhc(model: ModelBase, obs: NonHolonomic) -> Rows:
    """Lateral and vertical velocity of the vehicle reference point: ``z = v_v[1:3] - 0``."""
    v_v, H = vehicle_velocity_rows(model, obs.R_vb, obs.lever_b, obs.omega_ib_b)
    return Rows(v_v[1:3].copy(), H[1:3], np.diag(np.asarray(obs.sd_mps, float) ** 2))


def rows_odometer(model: ModelBase, obs: OdometerSpeed) -> Rows:
    """Wheel speed: ``z = (1 + k) v_v[0] - speed``; the ``odo`` state enters as ``-v_v[0]``."""
    v_v, H = vehicle_velocity_rows(model, obs.R_vb, obs.lever_b, obs.omega_ib_b)
    k = model.comp.odo_scale
    row = (1.0 + k) * H[0:1]
    if model.layout.has("odo"):
        row[0, model.layout["odo"]] = -v_v[0]
    return Rows(np.array([(1.0 + k) * v_v[0] - obs.speed_mps]), row, np.array([[obs.sd_mps ** 2]]))


def rows_zaru(model: ModelBase, obs: ZeroAngularRate) -> Rows:
    """Zero angular rate: ``z = omega_ib_b - R_bw omega_ie_w``; ``bg``: ``I``; ``q0``: ``-[(R_bw omega_ie_w) x]``
    through ``eps0 = 2 Xi(q0)^T dq0`` (the wander-frame errors cancel: the Earth rate in body axes depends on
    the attitude relative to the Earth only)."""
    nav, lay = model.nav, model.layout
    R_ew, R_wb, _, _ = W.geometry(nav)
    w_b = R_wb.T @ (earth.OMEGA_IE * R_ew[2, :])
    H = np.zeros((3, model.n))
    H[:, lay["bg"]] = np.eye(3)
    H[:, lay["q0"]] = -skew3(w_b) @ (2.0 * xi_of(nav[W.WQ0]).T)
    return Rows(np.asarray(obs.omega_ib_b, float) - w_b, H, np.eye(3) * obs.sd_rps ** 2)


MEASUREMENTS = {GnssPosition.kind: rows_gnss_pos, GnssVelocity.kind: rows_gnss_vel, ZeroVelocity.kind: rows_zupt,
                KnownPosition.kind: rows_align_pos, EarthRate.kind: rows_earth_rate, NonHolonomic.kind: rows_nhc,
                OdometerSpeed.kind: rows_odometer, ZeroAngularRate.kind: rows_zaru}
