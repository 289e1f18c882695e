"""Compiled IMU preintegration between keyframes, with bias and calibration Jacobians.

Between two keyframes ``i`` and ``j`` the calibrated increments ``dtheta_k`` [rad], ``dv_k`` [m/s]
(body frame ``b``, relative to inertial space) are accumulated into the body-frame deltas

    dR_ij = prod_k Exp(dtheta_k^c)                      (rotation of b_j relative to b_i)
    dV_ij = sum_k dR_ik dv_k^c                          [m/s]
    dP_ij = sum_k (dV_ik dt_k + 1/2 dR_ik dv_k^c dt_k)  [m]

of the *corrected* increments (``docs/smoother.md`` eq. P1)::

    dtheta^c = dtheta - b_g dt - sum_m c_m A_m dtheta        (gyro bias and calibration corrections)
    dv^c     = dv     - b_a dt - sum_m c_m A_m dv            (accelerometer)
    dv^c    += 1/2 dtheta^c x dv^c                           (rotation compensation, optional)

where ``A_m`` is the elementary matrix of calibration parameter ``m`` (a scale factor: ``e_i e_i^T``;
a misalignment ``M_ij``: ``e_i e_j^T``) of its triad.  The preintegration is evaluated at the
linearisation point ``x0 = 0`` of the error vector ``x = [b_a (3), b_g (3), c (n_c)]`` (GTSAM's bias
order [acc; gyro] first) and carries the first-order Jacobians ``d(dR, dP, dV)/dx`` (rotation as a
right perturbation, eqs. P3-P5) and the covariance of the deltas from sensor white noise (eq. P6),
both in GTSAM's tangent order ``[rotation, position, velocity]``.

Earth rotation and gravitation do not enter here; the IMU factor adds them (rotating-frame transition,
``docs/smoother.md`` section 2).

References
----------
Forster, C., Carlone, L., Dellaert, F., Scaramuzza, D. (2017). On-manifold preintegration for
real-time visual-inertial odometry. IEEE Trans. Robotics 33(1), 1-21 (eqs. 33-46, appendix B).
Savage, P. G. (1998). Strapdown inertial navigation integration algorithm design, part 1.
J. Guidance, Control, and Dynamics 21(1), 19-28 (the rotation-compensation term).
Dellaert, F. et al. GTSAM, ``doc/ImuFactor.pdf`` (tangent-space preintegration).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

# rows of the 9-vector of deltas (GTSAM NavState tangent order)
ROT = slice(0, 3)
POS = slice(3, 6)
VEL = slice(6, 9)
# columns of the error vector x: GTSAM bias [acc; gyro], then the calibration parameters
BIAS_ACC = slice(0, 3)
BIAS_GYRO = slice(3, 6)
N_BIAS = 6
TRIAD_GYRO, TRIAD_ACCEL = 0, 1


@njit(cache=True)
def skew3(a):
    """Cross-product matrix of a 3-vector."""
    out = np.zeros((3, 3))
    out[0, 1] = -a[2]
    out[0, 2] = a[1]
    out[1, 0] = a[2]
    out[1, 2] = -a[0]
    out[2, 0] = -a[1]
    out[2, 1] = a[0]
    return out


@njit(cache=True)
def so3_exp(phi):
    """Rotation matrix of a rotation vector [rad] (Rodrigues; series near zero)."""
    theta2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    K = skew3(phi)
    if theta2 < 1e-16:
        a = 1.0 - theta2 / 6.0
        b = 0.5 - theta2 / 24.0
    else:
        theta = np.sqrt(theta2)
        a = np.sin(theta) / theta
        b = (1.0 - np.cos(theta)) / theta2
    return np.eye(3) + a * K + b * (K @ K)


@njit(cache=True)
def so3_log(R):
    """Rotation vector [rad] of a rotation matrix (angle below pi)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    c = min(1.0, max(-1.0, 0.5 * (tr - 1.0)))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    # atan2 of (sin, cos): accurate at every angle, unlike arccos near 0
    theta = np.arctan2(0.5 * np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]), c)
    if theta < 1e-6:
        # theta / (2 sin theta) -> 1/2 + theta^2/12
        return (0.5 + theta * theta / 12.0) * w
    if np.pi - theta < 1e-6:
        # near pi: the axis from the symmetric part
        B = 0.5 * (R + R.T) - c * np.eye(3)
        k = 0
        for m in range(3):
            if B[m, m] > B[k, k]:
                k = m
        axis = B[:, k] / np.sqrt(max(B[k, k], 1e-300))
        if axis @ w < 0.0:
            axis = -axis
        return theta * axis / np.linalg.norm(axis)
    return theta / (2.0 * np.sin(theta)) * w


@njit(cache=True)
def so3_jr(phi):
    """Right Jacobian of SO(3) at ``phi``: Exp(phi + d) ~ Exp(phi) Exp(Jr(phi) d)."""
    theta2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    K = skew3(phi)
    if theta2 < 1e-12:
        a = 0.5 - theta2 / 24.0
        b = 1.0 / 6.0 - theta2 / 120.0
    else:
        theta = np.sqrt(theta2)
        a = (1.0 - np.cos(theta)) / theta2
        b = (theta - np.sin(theta)) / (theta2 * theta)
    return np.eye(3) - a * K + b * (K @ K)


@njit(cache=True)
def so3_jr_inv(phi):
    """Inverse right Jacobian of SO(3) at ``phi``."""
    theta2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    K = skew3(phi)
    if theta2 < 1e-12:
        b = 1.0 / 12.0 + theta2 / 720.0
    else:
        theta = np.sqrt(theta2)
        b = 1.0 / theta2 - (1.0 + np.cos(theta)) / (2.0 * theta * np.sin(theta))
    return np.eye(3) + 0.5 * K + b * (K @ K)


@njit(cache=True)
def _mm(A, B, out):
    """out = A @ B for 3x3 (no allocation)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True)
def _mmt(A, B, out):
    """out = A @ B.T for 3x3."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[j, 0] + A[i, 1] * B[j, 1] + A[i, 2] * B[j, 2]


@njit(cache=True)
def _exp_jr(th, E, Jr):
    """Rodrigues ``E = Exp(th)`` and the right Jacobian ``Jr(th)`` in place."""
    t2 = th[0] * th[0] + th[1] * th[1] + th[2] * th[2]
    if t2 < 1e-12:
        a = 1.0 - t2 / 6.0
        b = 0.5 - t2 / 24.0
        c = 1.0 / 6.0 - t2 / 120.0
    else:
        t = np.sqrt(t2)
        a = np.sin(t) / t
        b = (1.0 - np.cos(t)) / t2
        c = (t - np.sin(t)) / (t2 * t)
    x, y, z = th[0], th[1], th[2]
    # K = [th]x, K2 = K @ K = th th^T - t2 I
    k2 = np.empty((3, 3))
    k2[0, 0], k2[0, 1], k2[0, 2] = x * x - t2, x * y, x * z
    k2[1, 0], k2[1, 1], k2[1, 2] = y * x, y * y - t2, y * z
    k2[2, 0], k2[2, 1], k2[2, 2] = z * x, z * y, z * z - t2
    for i in range(3):
        for j in range(3):
            E[i, j] = b * k2[i, j]
            Jr[i, j] = c * k2[i, j]
        E[i, i] += 1.0
        Jr[i, i] += 1.0
    E[0, 1] -= a * z
    E[0, 2] += a * y
    E[1, 0] += a * z
    E[1, 2] -= a * x
    E[2, 0] -= a * y
    E[2, 1] += a * x
    # Jr = I - b K + c K^2
    Jr[0, 1] += b * z
    Jr[0, 2] -= b * y
    Jr[1, 0] -= b * z
    Jr[1, 2] += b * x
    Jr[2, 0] += b * y
    Jr[2, 1] -= b * x


@njit(cache=True, nogil=True)  # nogil: calibrate runs it in a thread beside the forward filter
def _preintegrate_kernel(dt, dtheta, dv, bounds, cal_triad, cal_row, cal_col,
                         gyro_var_rate, accel_var_rate, compensate):
    n_int = bounds.shape[0] - 1
    n_c = cal_triad.shape[0]
    n_x = N_BIAS + n_c
    out_R = np.zeros((n_int, 3, 3))
    out_P = np.zeros((n_int, 3))
    out_V = np.zeros((n_int, 3))
    out_J = np.zeros((n_int, 9, n_x))
    out_C = np.zeros((n_int, 9, 9))
    out_T = np.zeros(n_int)
    # work arrays (no allocation inside the sample loop)
    G_th = np.zeros((3, n_x))
    G_v = np.zeros((3, n_x))
    G_c = np.zeros((3, n_x))
    X1 = np.zeros((3, n_x))
    X2 = np.zeros((3, n_x))
    JRn = np.zeros((3, n_x))
    R = np.zeros((3, 3))
    Rn = np.zeros((3, 3))
    E = np.zeros((3, 3))
    Jr = np.zeros((3, 3))
    Kv = np.zeros((3, 3))
    ux = np.zeros((3, 3))
    M = np.zeros((3, 3))
    N1 = np.zeros((3, 3))
    T1 = np.zeros((3, 3))
    T2 = np.zeros((3, 3))
    KvB = np.zeros((3, 3))
    KvC = np.zeros((3, 3))
    FA = np.zeros((3, 3))
    a = np.zeros((3, 3))
    bb = np.zeros((3, 3))
    cc = np.zeros((3, 3))
    d = np.zeros((3, 3))
    e = np.zeros((3, 3))
    f = np.zeros((3, 3))
    bh = np.zeros((3, 3))
    W_pp = np.zeros((3, 3))
    W_pv = np.zeros((3, 3))
    W_vv = np.zeros((3, 3))
    th = np.zeros(3)
    u = np.zeros(3)
    Ru = np.zeros(3)
    for m in range(n_int):
        R[:, :] = 0.0
        for i in range(3):
            R[i, i] = 1.0
        P = np.zeros(3)
        V = np.zeros(3)
        JR = np.zeros((3, n_x))
        JP = np.zeros((3, n_x))
        JV = np.zeros((3, n_x))
        # covariance blocks: a rr, bb rp, cc rv, d pp, e pv, f vv
        a[:, :] = 0.0
        bb[:, :] = 0.0
        cc[:, :] = 0.0
        d[:, :] = 0.0
        e[:, :] = 0.0
        f[:, :] = 0.0
        T = 0.0
        for k in range(bounds[m], bounds[m + 1]):
            h = dt[k]
            for i in range(3):
                th[i] = dtheta[k, i]
                u[i] = dv[k, i]
            # d(increment)/dx at x0 = 0 (eq. P1): bias columns, then one column per parameter
            G_th[:, :] = 0.0
            G_v[:, :] = 0.0
            for i in range(3):
                G_v[i, i] = -h
                G_th[i, 3 + i] = -h
            for p in range(n_c):
                if cal_triad[p] == TRIAD_GYRO:
                    G_th[cal_row[p], N_BIAS + p] = -th[cal_col[p]]
                else:
                    G_v[cal_row[p], N_BIAS + p] = -u[cal_col[p]]
            if compensate:
                # rotation compensation 1/2 dtheta x dv and its first-order dependence on x
                for j in range(n_x):
                    G_c[0, j] = 0.5 * (th[1] * G_v[2, j] - th[2] * G_v[1, j] - (u[1] * G_th[2, j] - u[2] * G_th[1, j]))
                    G_c[1, j] = 0.5 * (th[2] * G_v[0, j] - th[0] * G_v[2, j] - (u[2] * G_th[0, j] - u[0] * G_th[2, j]))
                    G_c[2, j] = 0.5 * (th[0] * G_v[1, j] - th[1] * G_v[0, j] - (u[0] * G_th[1, j] - u[1] * G_th[0, j]))
                for i in range(3):
                    for j in range(n_x):
                        G_v[i, j] += G_c[i, j]
                c0 = 0.5 * (th[1] * u[2] - th[2] * u[1])
                c1 = 0.5 * (th[2] * u[0] - th[0] * u[2])
                c2 = 0.5 * (th[0] * u[1] - th[1] * u[0])
                u[0] += c0
                u[1] += c1
                u[2] += c2
            _exp_jr(th, E, Jr)
            # R u, Kv = -R [u]x
            ux[0, 0], ux[0, 1], ux[0, 2] = 0.0, -u[2], u[1]
            ux[1, 0], ux[1, 1], ux[1, 2] = u[2], 0.0, -u[0]
            ux[2, 0], ux[2, 1], ux[2, 2] = -u[1], u[0], 0.0
            _mm(R, ux, Kv)
            for i in range(3):
                Ru[i] = R[i, 0] * u[0] + R[i, 1] * u[1] + R[i, 2] * u[2]
                for j in range(3):
                    Kv[i, j] = -Kv[i, j]
            # Jacobians (eqs. P3-P5): X1 = R [u]x JR = -Kv JR, X2 = R G_v
            for i in range(3):
                for j in range(n_x):
                    X1[i, j] = -(Kv[i, 0] * JR[0, j] + Kv[i, 1] * JR[1, j] + Kv[i, 2] * JR[2, j])
                    X2[i, j] = R[i, 0] * G_v[0, j] + R[i, 1] * G_v[1, j] + R[i, 2] * G_v[2, j]
                    JRn[i, j] = (E[0, i] * JR[0, j] + E[1, i] * JR[1, j] + E[2, i] * JR[2, j]
                                 + Jr[i, 0] * G_th[0, j] + Jr[i, 1] * G_th[1, j] + Jr[i, 2] * G_th[2, j])
            for i in range(3):
                for j in range(n_x):
                    JP[i, j] += JV[i, j] * h + 0.5 * h * (X2[i, j] - X1[i, j])
                    JV[i, j] += X2[i, j] - X1[i, j]
                    JR[i, j] = JRn[i, j]
            # covariance (eq. P6) by blocks: A = [[F, 0, 0], [h/2 Kv, I, h I], [Kv, 0, I]], F = E^T
            _mmt(a, Kv, M)  # a Kv^T
            _mm(Kv, M, N1)  # Kv a Kv^T
            for i in range(3):
                for j in range(3):
                    bh[i, j] = bb[i, j] + h * cc[i, j]
            _mm(Kv, bh, KvB)
            _mm(Kv, cc, KvC)
            # rr: F a F^T
            for i in range(3):
                for j in range(3):
                    FA[i, j] = E[0, i] * a[0, j] + E[1, i] * a[1, j] + E[2, i] * a[2, j]
            _mm(FA, E, T1)
            # rp: F (h/2 M + bh);  rv: F (M + cc)
            for i in range(3):
                for j in range(3):
                    T2[i, j] = 0.0
                    for q in range(3):
                        T2[i, j] += E[q, i] * (0.5 * h * M[q, j] + bh[q, j])
            for i in range(3):
                for j in range(3):
                    s_rv = 0.0
                    for q in range(3):
                        s_rv += E[q, i] * (M[q, j] + cc[q, j])
                    FA[i, j] = s_rv
            for i in range(3):
                for j in range(3):
                    new_pp = (0.25 * h * h * N1[i, j] + 0.5 * h * (KvB[i, j] + KvB[j, i]) + d[i, j]
                              + h * (e[i, j] + e[j, i]) + h * h * f[i, j])
                    new_pv = 0.5 * h * N1[i, j] + 0.5 * h * KvC[i, j] + KvB[j, i] + e[i, j] + h * f[i, j]
                    new_vv = N1[i, j] + KvC[i, j] + KvC[j, i] + f[i, j]
                    W_pp[i, j] = new_pp
                    W_pv[i, j] = new_pv
                    W_vv[i, j] = new_vv
            qg = gyro_var_rate * h
            qa = accel_var_rate * h
            for i in range(3):
                for j in range(3):
                    a[i, j] = T1[i, j] + qg * (Jr[i, 0] * Jr[j, 0] + Jr[i, 1] * Jr[j, 1] + Jr[i, 2] * Jr[j, 2])
                    bb[i, j] = T2[i, j]
                    cc[i, j] = FA[i, j]
                    d[i, j] = W_pp[i, j]
                    e[i, j] = W_pv[i, j]
                    f[i, j] = W_vv[i, j]
                # white accelerometer noise: R R^T = I
                d[i, i] += 0.25 * h * h * qa
                e[i, i] += 0.5 * h * qa
                f[i, i] += qa
            # the deltas (position first: it uses the velocity and rotation at the sample start)
            for i in range(3):
                P[i] += V[i] * h + 0.5 * h * Ru[i]
                V[i] += Ru[i]
            _mm(R, E, Rn)
            R[:, :] = Rn
            T += h
        out_R[m] = R
        out_P[m] = P
        out_V[m] = V
        out_J[m, 0:3, :] = JR
        out_J[m, 3:6, :] = JP
        out_J[m, 6:9, :] = JV
        C = out_C[m]
        C[0:3, 0:3] = a
        C[0:3, 3:6] = bb
        C[0:3, 6:9] = cc
        C[3:6, 3:6] = d
        C[3:6, 6:9] = e
        C[6:9, 6:9] = f
        C[3:6, 0:3] = bb.T
        C[6:9, 0:3] = cc.T
        C[6:9, 3:6] = e.T
        out_C[m] = 0.5 * (C + C.T)
        out_T[m] = T
    return out_R, out_P, out_V, out_J, out_C, out_T


@dataclass(frozen=True)
class Preintegrated:
    """Preintegrated deltas of ``m`` keyframe intervals (body frame of each interval's start).

    Attributes
    ----------
    delta_R : (m, 3, 3) ndarray  rotation ``R_{b_i b_j}``
    delta_p : (m, 3) ndarray  [m]
    delta_v : (m, 3) ndarray  [m/s]
    jacobian : (m, 9, 6 + n_c) ndarray  d[rot, pos, vel]/d[b_a, b_g, c] at x0 = 0
    covariance : (m, 9, 9) ndarray  of [rot, pos, vel] from white sensor noise
    dt : (m,) ndarray  [s] interval length (sum of the sample dt)
    """

    delta_R: np.ndarray
    delta_p: np.ndarray
    delta_v: np.ndarray
    jacobian: np.ndarray
    covariance: np.ndarray
    dt: np.ndarray


def preintegrate(dt: np.ndarray, dtheta_b: np.ndarray, dv_b: np.ndarray, bounds: np.ndarray, *,
                 cal_triad: np.ndarray | None = None, cal_row: np.ndarray | None = None,
                 cal_col: np.ndarray | None = None, gyro_arw_rad_rts: float = 0.0,
                 accel_vrw_mps_rts: float = 0.0, compensate_rotation: bool = True) -> Preintegrated:
    """Preintegrate increments over consecutive keyframe intervals.

    Parameters
    ----------
    dt : (k,) ndarray  [s] sample intervals
    dtheta_b, dv_b : (k, 3) ndarray  [rad], [m/s] calibrated increments in ``b``
    bounds : (m + 1,) int ndarray
        Interval ``q`` uses samples ``bounds[q]:bounds[q + 1]`` (increments ending inside it).
    cal_triad, cal_row, cal_col : (n_c,) int ndarray, optional
        The selected calibration parameters: triad (0 gyro, 1 accel) and element ``(row, col)`` of
        its error matrix ``E`` (row == col: scale factor).
    gyro_arw_rad_rts : float  [rad/sqrt(s)] angle random walk (white rate noise density)
    accel_vrw_mps_rts : float  [m/s/sqrt(s)] velocity random walk
    compensate_rotation : bool
        Add 1/2 dtheta x dv to each velocity increment (pitfall 1 of DESIGN.md).

    Returns
    -------
    Preintegrated
    """
    dt = np.ascontiguousarray(dt, dtype=np.float64)
    dtheta_b = np.ascontiguousarray(dtheta_b, dtype=np.float64)
    dv_b = np.ascontiguousarray(dv_b, dtype=np.float64)
    bounds = np.ascontiguousarray(bounds, dtype=np.int64)
    empty = np.zeros(0, dtype=np.int64)
    cal_triad = empty if cal_triad is None else np.ascontiguousarray(cal_triad, dtype=np.int64)
    cal_row = empty if cal_row is None else np.ascontiguousarray(cal_row, dtype=np.int64)
    cal_col = empty if cal_col is None else np.ascontiguousarray(cal_col, dtype=np.int64)
    out = _preintegrate_kernel(dt, dtheta_b, dv_b, bounds, cal_triad, cal_row, cal_col,
                               float(gyro_arw_rad_rts) ** 2, float(accel_vrw_mps_rts) ** 2,
                               bool(compensate_rotation))
    return Preintegrated(*out)
