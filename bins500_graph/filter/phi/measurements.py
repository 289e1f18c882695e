"""Measurement rows of the phi model, one function per kind (:mod:`bins500_graph.filter.protocol`);
``model`` is the :class:`~.model.PhiModel`.

Innovations are computed minus measured; position innovations in NED metres, velocities NED [m/s].
GNSS epochs fall between IMU samples: the position is extrapolated by ``vel_n (t_gnss - t_sample)``.

References
----------
Groves, P. D. (2013), sections 14.2-14.4 (INS/GNSS integration, lever arm eqs. 14.119-14.124).
Chernodarov et al., the BINS-500 paper, observations (1)-(5).
"""

from __future__ import annotations

import numpy as np

from numba import njit

from bins500_graph.base import earth
from bins500_graph.base.earth import OMEGA_IE
from bins500_graph.base.transform import cross3, skew
from bins500_graph.filter.alignment import earth_rate_observation
from bins500_graph.filter.kernels import ACC_DTH, ACC_T, mounted_R_vb, skew_into
from bins500_graph.filter.model_base import ModelBase
from bins500_graph.filter.protocol import (EarthRate, GnssPosition, GnssVelocity, KnownPosition, NonHolonomic,
                                           OdometerSpeed, Rows, ZeroAngularRate, ZeroVelocity)
from bins500_graph.filter.phi.error_model import radii_nb
from bins500_graph.strapdown.kernels import quat_to_R_nb
from bins500_graph.strapdown.ned import NAV_H, NAV_LAT, NAV_VEL


@njit(cache=True)
def gnss_pos_kernel(nav, R_nb, lever_b, lat, lon, h, extrap, sd, n, i_pos, i_att):
    """Compiled :func:`rows_gnss_pos`: ``(z (3,), H (3, n), R (3, 3))``, the numpy reference's operations in
    its order (``pos_diff_ned``, the lever arm by BLAS ``gemv``), so the same bits."""
    lever_n = np.dot(R_nb, lever_b)
    lat_c, h_c = nav[NAV_LAT], nav[NAV_H]
    r_m, r_n = radii_nb(lat_c)
    d_lon = (nav[1] - lon + np.pi) % (2 * np.pi) - np.pi
    diff = np.array([(lat_c - lat) * (r_m + h_c), d_lon * (r_n + h_c) * np.cos(lat_c), -(h_c - h)])
    z = np.empty(3)
    H = np.zeros((3, n))
    R = np.zeros((3, 3))
    S = np.zeros((3, 3))
    skew_into(S, lever_n)
    for r in range(3):
        z[r] = (diff[r] + lever_n[r]) + nav[3 + r] * extrap
        H[r, i_pos + r] = 1.0
        for c in range(3):
            H[r, i_att + c] = S[r, c]
        R[r, r] = sd[r] * sd[r]
    return z, H, R


@njit(cache=True)
def gnss_vel_kernel(nav, R_nb, omega_ib_b, lever_b, vel_obs, tan_lat, sd, n, i_vel, i_att, i_bg):
    """Compiled :func:`rows_gnss_vel`: ``(z (3,), H (3, n), R (3, 3))``, the numpy reference's operations in
    its order (``earth_rate_n + transport_rate_n``; ``tan`` from numpy, whose ``tan`` differs from the C
    library's in the last bit; the products by BLAS ``gemv``/``gemm`` in the same layouts), so the same bits."""
    lat, h, vn, ve = nav[NAV_LAT], nav[NAV_H], nav[3], nav[4]
    r_m, r_n = radii_nb(lat)
    w_in = np.array([OMEGA_IE * np.cos(lat) + ve / (r_n + h), 0.0 * lat + -vn / (r_m + h),
                     -OMEGA_IE * np.sin(lat) + -ve * tan_lat / (r_n + h)])
    omega_nb_b = omega_ib_b - np.dot(R_nb.T, w_in)
    arm = np.array([omega_nb_b[1] * lever_b[2] - omega_nb_b[2] * lever_b[1],
                    omega_nb_b[2] * lever_b[0] - omega_nb_b[0] * lever_b[2],
                    omega_nb_b[0] * lever_b[1] - omega_nb_b[1] * lever_b[0]])
    u_n = np.dot(R_nb, arm)
    S = np.zeros((3, 3))
    skew_into(S, lever_b)
    B = np.dot(-R_nb, S)
    skew_into(S, u_n)
    z = np.empty(3)
    H = np.zeros((3, n))
    R = np.zeros((3, 3))
    for r in range(3):
        z[r] = (nav[3 + r] + u_n[r]) - vel_obs[r]
        H[r, i_vel + r] = 1.0
        for c in range(3):
            H[r, i_att + c] = S[r, c]
            H[r, i_bg + c] = B[r, c]
        R[r, r] = sd[r] * sd[r]
    return z, H, R


def rows_gnss_pos(model: ModelBase, obs: GnssPosition) -> Rows:
    """Position of the antenna (lever arm ``R_nb lever_b``), extrapolated to the fix time (compiled:
    :func:`gnss_pos_kernel`; :func:`rows_gnss_pos_reference` in numpy)."""
    lay = model.layout
    z, H, R = gnss_pos_kernel(model.nav, model.R_nb, np.asarray(obs.lever_b, float), float(obs.lat),
                              float(obs.lon), float(obs.h), float(obs.t_s - model.t[model.k - 1]),
                              np.asarray(obs.sd_n, float), model.n, lay.start("pos"), lay.start("att"))
    # the time-offset sensitivity of a position innovation: the velocity
    return Rows(z, H, R, clock_u=model.nav[NAV_VEL].copy())


def rows_gnss_vel(model: ModelBase, obs: GnssVelocity) -> Rows:
    """Velocity of the antenna (lever arm x angular rate relative to the navigation frame) (compiled:
    :func:`gnss_vel_kernel`; :func:`rows_gnss_vel_reference` in numpy)."""
    lay, nav = model.layout, model.nav
    z, H, R = gnss_vel_kernel(nav, model.R_nb, model.omega_ib_b(), np.asarray(obs.lever_b, float),
                              np.array(obs.vel_n, float), float(np.tan(nav[NAV_LAT])),
                              np.asarray(obs.sd_n, float), model.n, lay.start("vel"), lay.start("att"),
                              lay.start("bg"))
    return Rows(z, H, R, clock_u=obs.acc_n)


def rows_gnss_pos_reference(model: ModelBase, obs: GnssPosition) -> Rows:
    """:func:`rows_gnss_pos` in numpy (the kernel's reference)."""
    lay = model.layout
    lever_n = model.R_nb @ obs.lever_b
    extrap = obs.t_s - model.t[model.k - 1]
    z = model.pos_diff_ned(obs.lat, obs.lon, obs.h) + lever_n + model.nav[NAV_VEL] * extrap
    H = np.zeros((3, model.n))
    H[:, lay["pos"]] = np.eye(3)
    H[:, lay["att"]] = skew(lever_n)
    return Rows(z, H, np.diag(obs.sd_n ** 2), clock_u=model.nav[NAV_VEL].copy())


def rows_gnss_vel_reference(model: ModelBase, obs: GnssVelocity) -> Rows:
    """:func:`rows_gnss_vel` in numpy (the kernel's reference)."""
    lay, nav = model.layout, model.nav
    R_nb = model.R_nb
    lat, h = nav[NAV_LAT], nav[NAV_H]
    w_ie = np.array(earth.earth_rate_n(lat), float)
    w_en = np.array(earth.transport_rate_n(lat, h, nav[NAV_VEL][0], nav[NAV_VEL][1]), float)
    omega_nb_b = model.omega_ib_b() - R_nb.T @ (w_ie + w_en)
    u_n = R_nb @ cross3(omega_nb_b, obs.lever_b)
    z = nav[NAV_VEL] + u_n - obs.vel_n
    H = np.zeros((3, model.n))
    H[:, lay["vel"]] = np.eye(3)
    H[:, lay["att"]] = skew(u_n)
    H[:, lay["bg"]] = -R_nb @ skew(obs.lever_b)
    return Rows(z, H, np.diag(obs.sd_n ** 2), clock_u=obs.acc_n)


def rows_zupt(model: ModelBase, obs: ZeroVelocity) -> Rows:
    """Zero velocity, the paper's observation (3)."""
    H = np.zeros((3, model.n))
    H[:, model.layout["vel"]] = np.eye(3)
    return Rows(model.nav[NAV_VEL].copy(), H, np.eye(3) * obs.sd_mps ** 2)


def rows_align_pos(model: ModelBase, obs: KnownPosition) -> Rows:
    """The IMU at the known alignment point, observation (2)."""
    H = np.zeros((3, model.n))
    H[:, model.layout["pos"]] = np.eye(3)
    return Rows(model.pos_diff_ned(obs.lat, obs.lon, obs.h), H, np.eye(3) * obs.sd_m ** 2)


def rows_earth_rate(model: ModelBase, obs: EarthRate) -> Rows:
    """Observation (1) in the local-level frame (:func:`bins500_graph.filter.alignment.earth_rate_observation`)."""
    acc, lay = model.acc, model.layout
    z, H, R = earth_rate_observation(acc[ACC_DTH:ACC_DTH + 3], acc[ACC_T], model.nav[NAV_LAT], model.R_nb, model.n,
                                     lay["att"], lay["bg"], obs.arw, obs.noise_scale)
    return Rows(z, H, R)


# --------------------------------------------------------------------------------------------------
# land vehicle: the reference point's velocity in vehicle axes (docs/land-vehicle-aiding.md)

@njit(cache=True)
def vehicle_velocity_kernel(nav, R_vb, lever_b, omega_ib_b, n, i_vel, i_att, i_bg, i_mount):
    """Compiled :func:`vehicle_velocity_rows`: ``(v_v (3,), H (3, n))``; ``i_*`` the blocks' first index
    (``i_mount`` -1 when absent)."""
    lat, h, vn, ve = nav[NAV_LAT], nav[NAV_H], nav[3], nav[4]
    r_m, r_n = radii_nb(lat)
    w_in = np.array([OMEGA_IE * np.cos(lat) + ve / (r_n + h), -vn / (r_m + h),
                     -OMEGA_IE * np.sin(lat) - ve * np.tan(lat) / (r_n + h)])
    R_nb = quat_to_R_nb(nav[6:10])
    omega_nb_b = omega_ib_b - R_nb.T @ w_in
    R_vn = R_vb @ R_nb.T
    vel_n = nav[3:6].copy()
    v_v = R_vn @ vel_n + R_vb @ np.cross(omega_nb_b, lever_b)
    H = np.zeros((3, n))
    S = np.zeros((3, 3))
    skew_into(S, vel_n)
    A = -R_vn @ S
    skew_into(S, lever_b)
    B = -R_vb @ S
    for r in range(3):
        for c in range(3):
            H[r, i_vel + c] = R_vn[r, c]
            H[r, i_att + c] = A[r, c]
            H[r, i_bg + c] = B[r, c]
    if i_mount >= 0:
        skew_into(S, v_v)
        for r in range(3):
            H[r, i_mount] = S[r, 1]
            H[r, i_mount + 1] = S[r, 2]
    return v_v, H, omega_nb_b


def vehicle_velocity_rows(model: ModelBase, R_vb_recorded: np.ndarray, lever_b: np.ndarray,
                          omega_ib_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Velocity of the vehicle reference point in vehicle axes ``v_v = R_vb (R_bn v_n + omega_nb_b x l_b)``
    (3,) [m/s] and its rows ``H`` (3, n) (computed minus true):

    ``vel``: ``R_vn``; ``att``: ``-R_vn [v_n x]`` (``R_bn,c = R_bn (I + [phi x])``); ``bg``: ``-R_vb [l_b x]``
    (the compensated rate carries the residual bias); ``mount``: ``[v_v x]`` columns pitch, yaw
    (``R_vb,true = Exp(mu) R_vb``); ``lever``: ``-R_vb [omega_nb_b x]`` (``l_true = l + dl``; the lever in
    force is the recorded ``lever_b`` plus ``Compensation.ref_lever``)."""
    lay = model.layout
    mount = model.comp.mount
    R_vb = mounted_R_vb(np.asarray(R_vb_recorded, float), float(mount[0]), float(mount[1]))
    v_v, H, omega = vehicle_velocity_kernel(model.nav, R_vb, model.comp.lever_b(lever_b),
                                            np.asarray(omega_ib_b, float), model.n, lay.start("vel"),
                                            lay.start("att"), lay.start("bg"), lay.start("mount"))
    if lay.has("lever"):
        H[:, lay["lever"]] = -R_vb @ skew(omega)
    return v_v, H


def rows_nhc(model: ModelBase, obs: NonHolonomic) -> Rows:
    """Lateral and vertical velocity of the vehicle reference point: ``z = v_v[1:3] - 0``."""
    v_v, H = vehicle_velocity_rows(model, obs.R_vb, obs.lever_b, obs.omega_ib_b)
    return Rows(v_v[1:3].copy(), H[1:3], np.diag(np.asarray(obs.sd_mps, float) ** 2))


def rows_odometer(model: ModelBase, obs: OdometerSpeed) -> Rows:
    """Wheel speed: ``z = (1 + k) v_v[0] - speed``; the ``odo`` state ``k`` (true minus estimated) enters as
    ``-v_v[0]``."""
    v_v, H = vehicle_velocity_rows(model, obs.R_vb, obs.lever_b, obs.omega_ib_b)
    k = model.comp.odo_scale
    row = (1.0 + k) * H[0:1]
    if model.layout.has("odo"):
        row[0, model.layout["odo"]] = -v_v[0]
    return Rows(np.array([(1.0 + k) * v_v[0] - obs.speed_mps]), row, np.array([[obs.sd_mps ** 2]]))


def rows_zaru(model: ModelBase, obs: ZeroAngularRate) -> Rows:
    """Zero angular rate: ``z = omega_ib_b - R_bn omega_ie_n``; ``bg``: ``I``, ``att``: ``R_bn [omega_ie_n x]``."""
    lay = model.layout
    R_bn = model.R_nb.T
    w_ie = np.array(earth.earth_rate_n(model.nav[NAV_LAT]), float)
    H = np.zeros((3, model.n))
    H[:, lay["bg"]] = np.eye(3)
    H[:, lay["att"]] = R_bn @ skew(w_ie)
    return Rows(np.asarray(obs.omega_ib_b, float) - R_bn @ w_ie, H, np.eye(3) * obs.sd_rps ** 2)


MEASUREMENTS = {GnssPosition.kind: rows_gnss_pos, GnssVelocity.kind: rows_gnss_vel, ZeroVelocity.kind: rows_zupt,
                KnownPosition.kind: rows_align_pos, EarthRate.kind: rows_earth_rate, NonHolonomic.kind: rows_nhc,
                OdometerSpeed.kind: rows_odometer, ZeroAngularRate.kind: rows_zaru}
