"""The BINS-500 17-parameter error model in the wander-azimuth frame: layout, F, Q_c, the tangent-space
projection and the maps to and from the NED (phi) coordinates.

Error state (computed minus true for navigation errors; true minus compensated for the sensor
blocks, exactly as the phi model of :mod:`bins500_graph.filter.state`)::

    dv  (3)   velocity error in the wander axes w (xi, eta, zeta up) [m/s]
    dq0 (4)   q0_computed - q0_true,  q0 = q_ib (body relative to inertial space)
    dq1 (4)   q1_computed - q1_true,  q1 = q_ew (wander trihedron relative to ECEF)
    dh  (1)   height error [m]          (not in the paper's 17: see docs/bins500-17-state.md)
    bg  (3), ba (3)                     gyro drift [rad/s], accelerometer bias [m/s^2], body axes
    sg, sa, mg, ma                      the augmentation of the phi model's state sets

The paper's 17 parameters are ``dv, dq0, dq1, bg, ba``; the height error is added so that the
vertical channel is damped inside the same filter (the paper's position observations (2), (4) list
latitude and longitude only; the vertical channel of its system is damped outside the filter).

With the small rotations ``eps0 = 2 Xi(q0)^T dq0`` (body axes, ``R_ib,c = R_ib (I + [eps0 x])``)
and ``eps1 = 2 Xi(q1)^T dq1`` (w axes), ``Xi(q) = [q x (0, .)]`` (4x3), the continuous model is::

    d(dq0)/dt = 1/2 dq0 * (0, omega_ib_b) + 1/2 Xi(q0) d_omega_ib_b
    d(dq1)/dt = 1/2 dq1 * (0, rho_w)      + 1/2 Xi(q1) (J M dv[:2], 0)
    d(dv)/dt  = [f_w x] eps1 - [f_w x] R_wb eps0 + R_wb d_f_b - [(2 omega_ie_w + rho_w) x] dv
                + [v_w x] (J M dv[:2], 0) + 2 Omega [v_w x][z_e_w x] eps1 + (2 g / R) dh e_zeta
    d(dh)/dt  = dv_zeta

(derivation in ``docs/bins500-17-state.md``).  The unit-norm constraints make ``dq0 . q0 = 0`` and
``dq1 . q1 = 0``: the covariance is kept on that tangent space by projection after every
propagation step and update (:func:`project_tangent`), and the quaternions are renormalised after
each correction.

The sensor columns of ``F`` are :func:`bins500_graph.filter.sensors.fill_sensor_columns` with
``G_att = 1/2 Xi(q0)``, ``G_vel = R_wb``; the observations are in :mod:`.measurements`.

References
----------
Chernodarov et al., the BINS-500 paper, section 2 (the 17-parameter vector, observations (1)-(5)).
Savage, P. G. (2000). Strapdown Analytics, sections 12.2 (error parameters of direction-cosine and
quaternion attitude), 4.4 (wander azimuth).
Trawny, N., Roumeliotis, S. I. (2005). Indirect Kalman filter for 3D attitude estimation. Univ. of
Minnesota TR 2005-002 (quaternion error, normalisation and covariance).
Groves, P. D. (2013), sections 3.2.3 (discretisation), 14.2.
Simon, D. (2010). Kalman filtering with state constraints: a survey of linear and nonlinear
algorithms. IET Control Theory & Applications 4(8), 1303-1318 (projection of the covariance).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from bins500_graph.base import earth
from bins500_graph.filter.kernels import store_symmetric
from bins500_graph.filter.sensors import MD_Q_ARW, fill_Qc_velocity_and_sensors, fill_sensor_columns
from bins500_graph.filter.state import NAV_ERROR_SIZE, StateLayout, layout
from bins500_graph.strapdown import wander as W

# fixed offsets of the navigation part (17-state model)
V17, Q0, Q1, H17, NAV17 = 0, 3, 7, 11, 12


# --------------------------------------------------------------------------------------------------
# layout

def layout17(state_set: str, aiding: tuple[str, ...] = ()) -> StateLayout:
    """The 17-state (+ height) layout with the sensor augmentation of the phi state set ``state_set``.

    Blocks ``vel`` (3), ``q0`` (4), ``q1`` (4), ``h`` (1), then ``bg ba [sg sa] [mg] [ma] [mount] [odo]`` in the
    same order as :func:`bins500_graph.filter.state.layout`.
    """
    phi = layout(state_set, aiding)
    shift = NAV17 - NAV_ERROR_SIZE
    blocks = {"vel": slice(V17, V17 + 3), "q0": slice(Q0, Q0 + 4), "q1": slice(Q1, Q1 + 4), "h": slice(H17, H17 + 1)}
    for name, sl in phi.blocks.items():
        if name not in ("pos", "vel", "att"):
            blocks[name] = slice(sl.start + shift, sl.stop + shift)
    labels = (["vel_xi", "vel_eta", "vel_zeta"] + [f"q0_{c}" for c in "wxyz"] + [f"q1_{c}" for c in "wxyz"]
              + ["h"] + list(phi.labels[NAV_ERROR_SIZE:]))
    return StateLayout(name=state_set, size=phi.size + shift, blocks=blocks, mg_pairs=phi.mg_pairs,
                       ma_pairs=phi.ma_pairs, mg_names=phi.mg_names, ma_names=phi.ma_names, labels=tuple(labels),
                       aiding=phi.aiding)


# --------------------------------------------------------------------------------------------------
# compiled helpers

@njit(cache=True)
def xi_of(q):
    """``Xi(q)`` (4, 3): ``q * (0, e) = Xi(q) e`` (left product with a pure quaternion)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    X = np.empty((4, 3))
    X[0, 0], X[0, 1], X[0, 2] = -x, -y, -z
    X[1, 0], X[1, 1], X[1, 2] = w, -z, y
    X[2, 0], X[2, 1], X[2, 2] = z, w, -x
    X[3, 0], X[3, 1], X[3, 2] = -y, x, w
    return X


@njit(cache=True)
def right_pure(w_vec):
    """``Omega_R(w)`` (4, 4): ``p * (0, w) = Omega_R(w) p``."""
    a, b, c = w_vec[0], w_vec[1], w_vec[2]
    O = np.zeros((4, 4))
    O[0, 1], O[0, 2], O[0, 3] = -a, -b, -c
    O[1, 0], O[1, 2], O[1, 3] = a, c, -b
    O[2, 0], O[2, 1], O[2, 3] = b, -c, a
    O[3, 0], O[3, 1], O[3, 2] = c, b, -a
    return O


@njit(cache=True)
def skew3(v):
    S = np.zeros((3, 3))
    S[0, 1], S[0, 2] = -v[2], v[1]
    S[1, 0], S[1, 2] = v[2], -v[0]
    S[2, 0], S[2, 1] = -v[1], v[0]
    return S


@njit(cache=True)
def _jm(M):
    """``[J M 0; 0 0 0]`` (3, 3): d(rho_w) / d(vel_w)."""
    JM = np.zeros((3, 3))
    JM[0, 0], JM[0, 1] = -M[1, 0], -M[1, 1]
    JM[1, 0], JM[1, 1] = M[0, 0], M[0, 1]
    return JM


@njit(cache=True)
def fill_F17(F, nav, omega_ib_b, f_b, index, mg_pairs, ma_pairs, drift):
    """Continuous-time system matrix ``F`` (n, n) of the 17-state model, in place (module docstring)."""
    F[:, :] = 0.0
    R_ew, R_wb, M, R_ie = W.geometry(nav)
    q0 = nav[W.WQ0]
    q1 = nav[W.WQ1]
    v = nav[W.WVEL]
    z_e = R_ew[2, :].copy()
    JM = _jm(M)
    rho = JM @ v
    w_ie = earth.OMEGA_IE * z_e
    X0, X1 = xi_of(q0), xi_of(q1)
    E0, E1 = 2.0 * X0.T, 2.0 * X1.T
    f_w = R_wb @ f_b
    Sf, Sv = skew3(f_w), skew3(v)
    # velocity rows
    A_e0 = -Sf @ R_wb
    A_e1 = Sf + 2.0 * earth.OMEGA_IE * (Sv @ skew3(z_e))
    F[V17:V17 + 3, Q0:Q0 + 4] = A_e0 @ E0
    F[V17:V17 + 3, Q1:Q1 + 4] = A_e1 @ E1
    F[V17:V17 + 3, V17:V17 + 3] = -skew3(2.0 * w_ie + rho) + Sv @ JM
    # d(-g_down)/dh = 2 g / R (the vertical-channel instability); 1 / R = sqrt(det M)
    F[V17 + 2, H17] = 2.0 * 9.80665 * np.sqrt(M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0])
    # attitude quaternion q0
    F[Q0:Q0 + 4, Q0:Q0 + 4] = 0.5 * right_pure(omega_ib_b)
    # position quaternion q1
    F[Q1:Q1 + 4, Q1:Q1 + 4] = 0.5 * right_pure(rho)
    F[Q1:Q1 + 4, V17:V17 + 3] = 0.5 * (X1 @ JM)
    # height
    F[H17, V17 + 2] = 1.0
    # sensor errors in body axes: d(dq0)/dt = 1/2 Xi(q0) d_omega_ib_b, d(dv)/dt = R_wb d_f_b
    fill_sensor_columns(F, Q0, 0.5 * X0, V17, R_wb, omega_ib_b, f_b, index, mg_pairs, ma_pairs, drift)


@njit(cache=True)
def fill_Qc17(Qc, nav, index, mg_pairs, ma_pairs, drift):
    """Continuous noise PSD (n, n): VRW on ``dv``, ARW on ``dq0`` as ``q_arw / 4 (I - q0 q0^T)``."""
    Qc[:, :] = 0.0
    q0 = nav[W.WQ0]
    for r in range(4):
        for c in range(4):
            Qc[Q0 + r, Q0 + c] = 0.25 * drift[MD_Q_ARW] * ((1.0 if r == c else 0.0) - q0[r] * q0[c])
    fill_Qc_velocity_and_sensors(Qc, V17, index, mg_pairs, ma_pairs, drift)


@njit(cache=True)
def project_tangent(P, nav):
    """``P <- T P T^T``, ``T = I`` but ``I - q q^T`` on the ``dq0`` and ``dq1`` blocks (in place)."""
    n = P.shape[0]
    T = np.eye(n)
    for off, q in ((Q0, nav[W.WQ0]), (Q1, nav[W.WQ1])):
        nq = np.sum(q * q)
        for r in range(4):
            for c in range(4):
                T[off + r, off + c] -= q[r] * q[c] / nq
    store_symmetric(P, T @ P @ T.T)


@njit(cache=True)
def eps_map(nav):
    """``Je`` (9, 10): NED-equivalent errors ``[pos_n(3), vel_n(3), phi(3)]`` from ``[dv, eps0, eps1, dh]``."""
    R_ew, R_wb, M, R_ie = W.geometry(nav)
    R_gw = W.R_gw_of(nav)
    z_e = R_ew[2, :].copy()
    v = nav[W.WVEL]
    Je = np.zeros((9, 10))
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    Minv = np.empty((2, 2))
    Minv[0, 0], Minv[0, 1], Minv[1, 0], Minv[1, 1] = M[1, 1] / det, -M[0, 1] / det, -M[1, 0] / det, M[0, 0] / det
    B = np.ascontiguousarray(R_gw[:2, :2]) @ Minv
    # horizontal position: d_g = B (eps1_y, -eps1_x); NED rows (north = g1, east = g0)
    Je[0, 6], Je[0, 7] = -B[1, 1], B[1, 0]
    Je[1, 6], Je[1, 7] = -B[0, 1], B[0, 0]
    Je[2, 9] = -1.0
    # wander angle error d_alpha from eps1 (singular at the pole: the NED output is)
    cos2 = z_e[0] ** 2 + z_e[1] ** 2
    Sz = skew3(z_e)
    da = (z_e[1] * Sz[0, :] - z_e[0] * Sz[1, :]) / cos2
    vg = R_gw @ v
    e3vg = np.array([-vg[1], vg[0], 0.0])
    dv_g_dv = R_gw
    dv_g_e1 = np.outer(e3vg, da)
    ph_e0 = -(R_gw @ R_wb)
    ph_e1 = R_gw.copy()
    for c in range(3):
        ph_e1[2, c] -= da[c]
    # ENU -> NED rows
    for c in range(3):
        Je[3, c], Je[4, c], Je[5, c] = dv_g_dv[1, c], dv_g_dv[0, c], -dv_g_dv[2, c]
        Je[3, 6 + c], Je[4, 6 + c], Je[5, 6 + c] = dv_g_e1[1, c], dv_g_e1[0, c], -dv_g_e1[2, c]
        Je[6, 3 + c], Je[7, 3 + c], Je[8, 3 + c] = ph_e0[1, c], ph_e0[0, c], -ph_e0[2, c]
        Je[6, 6 + c], Je[7, 6 + c], Je[8, 6 + c] = ph_e1[1, c], ph_e1[0, c], -ph_e1[2, c]
    return Je


@njit(cache=True)
def ned_map(nav):
    """``J`` (9, 12): NED-equivalent errors from the navigation part ``[dv, dq0, dq1, dh]``."""
    Je = eps_map(nav)
    E0 = 2.0 * xi_of(nav[W.WQ0]).T
    E1 = 2.0 * xi_of(nav[W.WQ1]).T
    J = np.zeros((9, NAV17))
    J[:, V17:V17 + 3] = Je[:, 0:3]
    J[:, Q0:Q0 + 4] = np.ascontiguousarray(Je[:, 3:6]) @ E0
    J[:, Q1:Q1 + 4] = np.ascontiguousarray(Je[:, 6:9]) @ E1
    J[:, H17] = Je[:, 9]
    return J


@njit(cache=True)
def phi_equivalent_sd(P, nav, out_row):
    """sqrt(diag) of the NED-equivalent covariance into ``out_row`` (n - 3,): nav 9, then sensors."""
    J = ned_map(nav)
    Pn = J @ np.ascontiguousarray(P[:NAV17, :NAV17]) @ np.ascontiguousarray(J.T)
    for a in range(NAV_ERROR_SIZE):
        out_row[a] = np.sqrt(max(Pn[a, a], 0.0))
    for a in range(NAV17, P.shape[0]):
        out_row[a - NAV17 + NAV_ERROR_SIZE] = np.sqrt(max(P[a, a], 0.0))



# --------------------------------------------------------------------------------------------------
# conversions between the phi (NED) and the 17-state error coordinates

def inverse_ned_maps(nav: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(L, G)``: ``L`` (10, 9) the inverse of the NED map :func:`eps_map` with the wander angle error
    ``eps1_zeta`` set to zero (the one component the NED errors leave free), ``G`` (12, 10) from
    ``[dv, eps0, eps1, dh]`` to the quaternion errors ``[dv, dq0, dq1, dh]`` (``dq = 1/2 Xi(q) eps``)."""
    Je = eps_map(nav)
    A = np.zeros((10, 10))
    A[:9] = Je
    A[9, 8] = 1.0  # eps1_zeta = 0
    L = np.linalg.inv(A)[:, :9]
    G = np.zeros((NAV17, 10))
    G[V17:V17 + 3, 0:3] = np.eye(3)
    G[Q0:Q0 + 4, 3:6] = 0.5 * xi_of(nav[W.WQ0])
    G[Q1:Q1 + 4, 6:9] = 0.5 * xi_of(nav[W.WQ1])
    G[H17, 9] = 1.0
    return L, G


def nav_cov_from_phi(nav: np.ndarray, P9: np.ndarray) -> np.ndarray:
    """17-state navigation covariance (12, 12) with the NED-equivalent covariance ``P9`` (9, 9).

    The wander angle error (``eps1`` about ``zeta``) is the one component the NED errors leave free:
    it is set to zero (the wander angle is defined, not measured, at initialisation).
    """
    L, G = inverse_ned_maps(nav)
    P_eps = L @ P9 @ L.T
    return G @ P_eps @ G.T


def phi_cov(nav: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Covariance in the phi model's coordinates ((n - 3), (n - 3)): NED nav errors, then sensors."""
    n = P.shape[0]
    T = np.zeros((n - 3, n))
    T[:NAV_ERROR_SIZE, :NAV17] = ned_map(nav)
    T[NAV_ERROR_SIZE:, NAV17:] = np.eye(n - NAV17)
    return T @ P @ T.T
