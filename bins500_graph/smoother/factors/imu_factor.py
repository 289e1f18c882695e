"""Earth-rotating IMU factor on (pose_i, vel_i, pose_j, vel_j, bias_i[, calibration]).

The navigation frame is ECEF (``e``).  Over a keyframe interval of length ``T`` the factor works in
the inertial frame ``I`` that coincides with ``e`` at ``t_i``; there the motion obeys Newton's law
with the gravitational field, and the frame transition back to ``e`` is the exact rotation
``Omega = Exp(omega_ie T)`` (``docs/smoother.md`` eqs. F1-F3)::

    r_R = Log( dR~^T R_i^T Omega R_j )
    r_p = R_i^T ( Omega p_j - p_i - (v_i + w x p_i) T - G_p ) - dP~
    r_v = R_i^T ( Omega (v_j + w x p_j) - (v_i + w x p_i) - G_v ) - dV~

with ``w = omega_ie_e``, ``G_v = int_0^T Exp(w t) g_e dt``, ``G_p`` its double integral, ``g_e`` the
gravitational (not normal-gravity) vector at the interval's mid-point, held fixed, and the
preintegrated deltas corrected to first order for the bias and calibration (``dR~ = dR Exp(J_R x)``,
``dP~ = dP + J_P x``, ``dV~ = dV + J_V x``).  The error has GTSAM's order [rot, pos, vel]; pose
perturbations are GTSAM's (``R Exp(phi)``, ``p + R dp``).

References
----------
Forster, C. et al. (2017). On-manifold preintegration for real-time visual-inertial odometry.
IEEE Trans. Robotics 33(1), 1-21 (residuals eq. 45, Jacobians appendix C).
Groves, P. D. (2013), section 5.3 (the ECEF navigation equations).
"""

from __future__ import annotations

import numpy as np
from numba import njit

import gtsam

from bins500_graph.base.earth import OMEGA_IE
from bins500_graph.smoother.preintegration import skew3, so3_exp, so3_jr, so3_jr_inv, so3_log

OMEGA_IE_E = np.array([0.0, 0.0, OMEGA_IE])


def gravity_integrals(g_e: np.ndarray, T: float, omega_ie: float = OMEGA_IE):
    """``(G_v, G_p)``: single and double time integrals of ``Exp(w t) g_e`` over ``[0, T]``.

    Closed form for a rotation about the ECEF z axis, evaluated by its power series (``w T`` is
    below 1e-3, so six terms reach machine precision).

    Parameters
    ----------
    g_e : (3,) ndarray  [m/s^2] gravitational vector in ECEF at ``t_i``
    T : float  [s]
    """
    g_e = np.asarray(g_e, float)
    z0 = complex(g_e[0], g_e[1])
    s_v = 0j
    s_p = 0j
    term = 1.0 + 0j
    fact_v, fact_p = 1.0, 2.0
    x = 1j * omega_ie * T
    for n in range(8):
        s_v += term / fact_v
        s_p += term / fact_p
        term *= x
        fact_v *= n + 2
        fact_p *= n + 3
    g_v = z0 * s_v * T
    g_p = z0 * s_p * T * T
    return (np.array([g_v.real, g_v.imag, g_e[2] * T]),
            np.array([g_p.real, g_p.imag, 0.5 * g_e[2] * T * T]))


@njit(cache=True)
def imu_residual(R_i, p_i, v_i, R_j, p_j, v_j, x, dR, dP, dV, J_R, J_P, J_V, T, G_v, G_p, w, jac=True):
    """Residual (9,) and Jacobians w.r.t. pose_i (9,6), vel_i (9,3), pose_j, vel_j, x (9, n_x).

    ``J_R, J_P, J_V`` (3, n_x) are the rows of the preintegration Jacobian (contiguous).  With
    ``jac=False`` only the residual is computed (the Jacobians are returned as zeros).
    """
    n_x = x.shape[0]
    Om = so3_exp(w * T)
    W = skew3(w)
    # first-order corrected deltas
    xi = J_R @ x
    dR_c = dR @ so3_exp(xi)
    dP_c = dP + J_P @ x
    dV_c = dV + J_V @ x
    # rotation
    E = dR_c.T @ R_i.T @ Om @ R_j
    r_R = so3_log(E)
    Jri = so3_jr_inv(r_R)
    # velocity and position in the frozen inertial frame
    vI_i = v_i + np.cross(w, p_i)
    vI_j = Om @ (v_j + np.cross(w, p_j))
    q = Om @ p_j - p_i - vI_i * T - G_p
    u = vI_j - vI_i - G_v
    RiT = R_i.T
    q_b = RiT @ q
    u_b = RiT @ u
    err = np.empty(9)
    err[0:3] = r_R
    err[3:6] = q_b - dP_c
    err[6:9] = u_b - dV_c
    H_pi = np.zeros((9, 6))
    H_vi = np.zeros((9, 3))
    H_pj = np.zeros((9, 6))
    H_vj = np.zeros((9, 3))
    H_x = np.zeros((9, n_x))
    if not jac:
        return err, H_pi, H_vi, H_pj, H_vj, H_x
    # d r_R
    H_pi[0:3, 0:3] = -Jri @ E.T @ dR_c.T
    H_pj[0:3, 0:3] = Jri
    H_x[0:3, :] = -Jri @ E.T @ so3_jr(xi) @ J_R
    # d r_p
    H_pi[3:6, 0:3] = skew3(q_b)
    H_pi[3:6, 3:6] = -RiT @ (np.eye(3) + T * W) @ R_i
    H_vi[3:6, :] = -T * RiT
    H_pj[3:6, 3:6] = RiT @ Om @ R_j
    H_x[3:6, :] = -J_P
    # d r_v
    H_pi[6:9, 0:3] = skew3(u_b)
    H_pi[6:9, 3:6] = -RiT @ W @ R_i
    H_vi[6:9, :] = -RiT
    H_pj[6:9, 3:6] = RiT @ Om @ W @ R_j
    H_vj[6:9, :] = RiT @ Om
    H_x[6:9, :] = -J_V
    return err, H_pi, H_vi, H_pj, H_vj, H_x


class ImuFactorData:
    """Everything one IMU factor needs besides its keys (kept alive by the factor's closure)."""

    __slots__ = ("dR", "dP", "dV", "J_R", "J_P", "J_V", "T", "G_v", "G_p", "n_c", "w")

    def __init__(self, dR, dP, dV, J, T, g_e, n_c, omega_ie=OMEGA_IE):
        self.dR = np.ascontiguousarray(dR, float)
        self.dP = np.ascontiguousarray(dP, float)
        self.dV = np.ascontiguousarray(dV, float)
        J = np.asarray(J, float)
        self.J_R = np.ascontiguousarray(J[0:3])
        self.J_P = np.ascontiguousarray(J[3:6])
        self.J_V = np.ascontiguousarray(J[6:9])
        self.T = float(T)
        self.G_v, self.G_p = gravity_integrals(g_e, self.T, omega_ie)
        self.n_c = int(n_c)
        self.w = np.array([0.0, 0.0, omega_ie])

    def evaluate(self, pose_i, vel_i, pose_j, vel_j, bias_vec, calib_vec, jac=True):
        """Residual and Jacobians at explicit values (arrays; see :func:`imu_residual`)."""
        x = np.ascontiguousarray(bias_vec if self.n_c == 0 else np.concatenate([bias_vec, calib_vec]))
        # C-contiguous writable arrays (gtsam returns Fortran-ordered matrices and read-only vectors): the
        # specialisation the batched linearizer compiles, not a second one
        c = np.array
        return imu_residual(c(pose_i.rotation().matrix(), order="C"), c(pose_i.translation(), order="C"),
                            c(vel_i, float, order="C"), c(pose_j.rotation().matrix(), order="C"),
                            c(pose_j.translation(), order="C"), c(vel_j, float, order="C"),
                            x, self.dR, self.dP, self.dV, self.J_R, self.J_P, self.J_V, self.T, self.G_v, self.G_p,
                            self.w, jac)


def make_imu_factor(keys, data: ImuFactorData, covariance: np.ndarray) -> gtsam.CustomFactor:
    """The IMU factor on ``keys = (pose_i, vel_i, pose_j, vel_j, bias_i[, calib])``.

    Parameters
    ----------
    data : ImuFactorData
    covariance : (9, 9) ndarray  of [rot, pos, vel] residual (preintegration noise)
    """
    keys = [int(k) for k in keys]
    has_calib = data.n_c > 0
    if has_calib != (len(keys) == 6):
        raise ValueError("IMU factor: 6 keys with calibration states, 5 without")
    noise = gtsam.noiseModel.Gaussian.Covariance(np.asarray(covariance, float))

    def error_func(this: gtsam.CustomFactor, v: gtsam.Values, H):
        pose_i = v.atPose3(keys[0])
        pose_j = v.atPose3(keys[2])
        bias = v.atConstantBias(keys[4]).vector()
        calib = v.atVector(keys[5]) if has_calib else None
        err, H_pi, H_vi, H_pj, H_vj, H_x = data.evaluate(
            pose_i, v.atVector(keys[1]), pose_j, v.atVector(keys[3]), bias, calib, H is not None)
        if H is not None:
            H[0] = H_pi
            H[1] = H_vi
            H[2] = H_pj
            H[3] = H_vj
            H[4] = np.ascontiguousarray(H_x[:, :6])
            if has_calib:
                H[5] = np.ascontiguousarray(H_x[:, 6:])
        return err

    return gtsam.CustomFactor(noise, keys, error_func)
