"""Smoother factors: numerical Jacobians of every custom factor, comparisons with gtsam built-ins."""

import numpy as np
import pytest

import gtsam  # a core dependency: a broken install fails here, never skips

from bins500_graph.base.earth import OMEGA_IE  # noqa: E402
from bins500_graph.smoother.factors.bias_factor import bias_process, make_bias_factor  # noqa: E402
from bins500_graph.smoother.factors.gnss_position_factor import make_gnss_position_factor  # noqa: E402
from bins500_graph.smoother.factors.gnss_velocity_factor import make_gnss_velocity_factor  # noqa: E402
from bins500_graph.smoother.factors.imu_factor import (ImuFactorData, gravity_integrals,  # noqa: E402
                                                       make_imu_factor)
from bins500_graph.smoother.preintegration import preintegrate, so3_exp  # noqa: E402

ATOL_PREDICTION = 5e-9  # our residual at gtsam's prediction (first-order bias correction in both)
RTOL_JACOBIAN = 2e-6  # analytic vs central-difference Jacobian, relative to the column scale
P0_E = np.array([2.85e6, 2.2e6, 5.26e6])  # an ECEF point near Moscow [m]


def numerical_jacobians(factor, values, steps=None):
    """Central differences of the whitened error w.r.t. each key (retract on that key only)."""
    keys = list(factor.keys())
    zero = values.zeroVectors()
    out = []
    for key in keys:
        dim = zero.at(key).size
        h = np.full(dim, 1e-6)
        if _is_pose(values, key):
            # ECEF positions are ~6e6 m: tiny steps would drown in their rounding (1e-9 m)
            h[:3] = 1e-4
            h[3:] = 1e-3
        if steps is not None and key in steps:
            h = np.broadcast_to(steps[key], (dim,))
        J = np.zeros((factor.dim(), dim))
        for i in range(dim):
            cols = []
            for sign in (1.0, -1.0):
                d = np.zeros(dim)
                d[i] = sign * h[i]
                vv = _single(key, d, values)
                cols.append(factor.whitenedError(values.retract(vv)))
            J[:, i] = (cols[0] - cols[1]) / (2 * h[i])
        out.append(J)
    return out


def _is_pose(values, key):
    try:
        values.atPose3(key)
        return True
    except RuntimeError:
        return False


def _single(key, d, values):
    vv = values.zeroVectors()
    vv.update(_vv_one(key, d))
    return vv


def _vv_one(key, d):
    vv = gtsam.VectorValues()
    vv.insert(key, d)
    return vv


def analytic_jacobians(factor, values):
    """Whitened Jacobian blocks from ``factor.linearize`` in key order."""
    lin = factor.linearize(values)
    A, _ = lin.jacobian()
    out, col = [], 0
    zero = values.zeroVectors()
    for key in factor.keys():
        dim = zero.at(key).size
        out.append(A[:, col:col + dim])
        col += dim
    return out


def check_jacobians(factor, values, steps=None):
    num = numerical_jacobians(factor, values, steps)
    ana = analytic_jacobians(factor, values)
    for key, Jn, Ja in zip(factor.keys(), num, ana):
        assert Jn.shape == Ja.shape
        scale = max(np.abs(Ja).max(), 1e-300)
        assert np.abs(Jn - Ja).max() <= RTOL_JACOBIAN * scale, (key, np.abs(Jn - Ja).max() / scale)


def _motion(rng, n=200, rate_hz=200.0):
    dt = np.full(n, 1.0 / rate_hz)
    axis = np.array([0.2, -0.3, 0.9])
    axis /= np.linalg.norm(axis)
    w = axis[None, :] * (0.3 + 0.1 * rng.standard_normal((n, 1)))
    a = np.array([0.5, 0.2, -9.8]) + 0.3 * rng.standard_normal((n, 3))
    return dt, w, a


def _imu_setup(omega_ie, n_cal=0, rng=None):
    rng = rng or np.random.default_rng(7)
    dt, w, a = _motion(rng)
    cal = dict(cal_triad=np.array([0, 0, 1, 1][:n_cal]), cal_row=np.array([2, 0, 0, 1][:n_cal]),
               cal_col=np.array([2, 2, 0, 2][:n_cal]))
    pre = preintegrate(dt, w * dt[:, None], a * dt[:, None], np.array([0, len(dt)]), compensate_rotation=False,
                       gyro_arw_rad_rts=1e-3, accel_vrw_mps_rts=1e-2, **cal)
    g_e = np.array([1.0, -2.0, -9.7])
    params = gtsam.PreintegrationParams(g_e)
    params.setGyroscopeCovariance(np.eye(3) * 1e-6)
    params.setAccelerometerCovariance(np.eye(3) * 1e-4)
    params.setIntegrationCovariance(np.eye(3) * 1e-12)
    if omega_ie:
        params.setOmegaCoriolis(np.array([0.0, 0.0, omega_ie]))
    pim = gtsam.PreintegratedImuMeasurements(params, gtsam.imuBias.ConstantBias())
    for k in range(len(dt)):
        pim.integrateMeasurement(a[k], w[k], dt[k])
    data = ImuFactorData(pre.delta_R[0], pre.delta_p[0], pre.delta_v[0], pre.jacobian[0], pre.dt[0], g_e,
                         n_cal, omega_ie=omega_ie)
    keys = [1, 2, 3, 4, 5] + ([6] if n_cal else [])
    factor = make_imu_factor(keys, data, pre.covariance[0] + np.eye(9) * 1e-14)
    return pim, factor


@pytest.mark.parametrize("omega_ie", [0.0, OMEGA_IE])
def test_imu_factor_zero_at_gtsam_prediction(omega_ie):
    """gtsam 4.3's exact rotating-frame transition (omegaCoriolis) and ours agree."""
    pim, factor = _imu_setup(omega_ie)
    pose_i = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1, 0.2, 0.3), P0_E)
    vel_i = np.array([10.0, 5.0, 1.0])
    bias = gtsam.imuBias.ConstantBias(np.array([0.01, 0.02, -0.01]), np.array([1e-4, -2e-4, 3e-4]))
    state_j = pim.predict(gtsam.NavState(pose_i, vel_i), bias)
    v = gtsam.Values()
    v.insert(1, pose_i)
    v.insert(2, vel_i)
    v.insert(3, state_j.pose())
    v.insert(4, state_j.velocity())
    v.insert(5, bias)
    assert np.abs(factor.unwhitenedError(v)).max() < ATOL_PREDICTION


def test_imu_factor_matches_gtsam_imu_factor_near_solution():
    """Earth rate off: our error maps onto gtsam.ImuFactor's (frame j vs frame i, opposite sign)."""
    pim, factor = _imu_setup(0.0)
    gt = gtsam.ImuFactor(1, 2, 3, 4, 5, pim)
    pose_i = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1, 0.2, 0.3), P0_E)
    vel_i = np.array([10.0, 5.0, 1.0])
    bias = gtsam.imuBias.ConstantBias()
    state_j = pim.predict(gtsam.NavState(pose_i, vel_i), bias)
    rng = np.random.default_rng(3)
    pose_j = state_j.pose().retract(1e-5 * rng.standard_normal(6))
    vel_j = state_j.velocity() + 1e-5 * rng.standard_normal(3)
    v = gtsam.Values()
    for k, x in ((1, pose_i), (2, vel_i), (3, pose_j), (4, vel_j), (5, bias)):
        v.insert(k, x)
    e_ours = factor.unwhitenedError(v)
    e_gt = gt.unwhitenedError(v)
    R_ji = pose_j.rotation().matrix().T @ pose_i.rotation().matrix()
    T = np.eye(9)
    T[3:6, 3:6] = R_ji
    T[6:9, 6:9] = R_ji
    assert np.allclose(e_gt, -T @ e_ours, atol=1e-9)
    # and the whitened errors (chi-square) agree to first order
    assert factor.error(v) == pytest.approx(gt.error(v), rel=2e-2)


@pytest.mark.parametrize("n_cal", [0, 4])
def test_imu_factor_jacobians(n_cal):
    _, factor = _imu_setup(OMEGA_IE, n_cal)
    rng = np.random.default_rng(11)
    v = gtsam.Values()
    v.insert(1, gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1, 0.2, 0.3), P0_E))
    v.insert(2, np.array([10.0, 5.0, 1.0]))
    v.insert(3, gtsam.Pose3(gtsam.Rot3.RzRyRx(0.15, 0.18, 0.62), P0_E + np.array([9.0, 6.0, -2.0])))
    v.insert(4, np.array([9.0, 6.5, 0.5]))
    v.insert(5, gtsam.imuBias.ConstantBias(1e-3 * rng.standard_normal(3), 1e-5 * rng.standard_normal(3)))
    if n_cal:
        v.insert(6, 1e-4 * rng.standard_normal(n_cal))
    check_jacobians(factor, v)


def test_gnss_position_zero_lever_equals_gps_factor_and_jacobians():
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.5, 0.7, 1.1]))
    meas = P0_E + np.array([1.0, -2.0, 0.5])
    ours = make_gnss_position_factor(1, meas, np.zeros(3), noise)
    ref = gtsam.GPSFactor(1, meas, noise)
    v = gtsam.Values()
    v.insert(1, gtsam.Pose3(gtsam.Rot3.RzRyRx(0.3, -0.2, 2.0), P0_E))
    assert np.allclose(ours.whitenedError(v), ref.whitenedError(v), atol=1e-12)
    assert np.allclose(analytic_jacobians(ours, v)[0], analytic_jacobians(ref, v)[0], atol=1e-12)
    lever = make_gnss_position_factor(1, meas, np.array([0.5, 0.2, -1.2]), noise)
    check_jacobians(lever, v)


def test_gnss_position_lever_arm_geometry():
    """The antenna sits at p + R l: a pose that puts it on the fix has zero error."""
    R = gtsam.Rot3.RzRyRx(0.1, 0.2, -1.0)
    lever = np.array([0.5, 0.2, -1.2])
    meas = P0_E + R.matrix() @ lever
    f = make_gnss_position_factor(1, meas, lever, gtsam.noiseModel.Isotropic.Sigma(3, 1.0))
    v = gtsam.Values()
    v.insert(1, gtsam.Pose3(R, P0_E))
    assert np.abs(f.unwhitenedError(v)).max() < 1e-9


def test_gnss_velocity_factor_jacobians_and_zero_lever():
    noise = gtsam.noiseModel.Isotropic.Sigma(3, 0.05)
    omega = np.array([0.01, -0.02, 0.3])
    lever = np.array([0.5, 0.2, -1.2])
    v = gtsam.Values()
    R = gtsam.Rot3.RzRyRx(0.3, -0.2, 2.0)
    v.insert(1, gtsam.Pose3(R, P0_E))
    v.insert(2, np.array([3.0, -4.0, 0.2]))
    meas = np.array([3.0, -4.0, 0.2]) + R.matrix() @ np.cross(omega, lever)
    f = make_gnss_velocity_factor(1, 2, meas, lever, omega, noise)
    assert np.abs(f.unwhitenedError(v)).max() < 1e-12
    check_jacobians(f, v)
    f0 = make_gnss_velocity_factor(1, 2, np.zeros(3), np.zeros(3), omega, noise)
    ref = gtsam.PriorFactorVector(2, np.zeros(3), noise)
    assert np.allclose(f0.whitenedError(v), ref.whitenedError(v), atol=1e-12)


def test_bias_factor_gauss_markov_and_random_walk():
    phi, sd = bias_process(1.0, np.array([3600.0] * 3 + [np.inf] * 3), np.array([1e-3] * 3 + [0.0] * 3),
                           np.array([0.0] * 3 + [1e-7] * 3))
    assert np.allclose(phi[:3], np.exp(-1.0 / 3600.0))
    assert np.allclose(sd[:3], 1e-3 * np.sqrt(1 - np.exp(-2.0 / 3600.0)))
    assert np.allclose(phi[3:], 1.0) and np.allclose(sd[3:], 1e-7)
    f = make_bias_factor(1, 2, phi, sd)
    assert isinstance(f, gtsam.CustomFactor)
    v = gtsam.Values()
    v.insert(1, gtsam.imuBias.ConstantBias(np.array([1e-3, 2e-3, -1e-3]), np.array([1e-6, 2e-6, 3e-6])))
    v.insert(2, gtsam.imuBias.ConstantBias(np.array([1.1e-3, 2e-3, -1e-3]), np.array([1e-6, 2.5e-6, 3e-6])))
    b1, b2 = v.atConstantBias(1).vector(), v.atConstantBias(2).vector()
    assert np.allclose(f.unwhitenedError(v), b2 - phi * b1)
    check_jacobians(f, v)
    rw = make_bias_factor(1, 2, np.ones(6), np.full(6, 1e-3))
    assert isinstance(rw, gtsam.BetweenFactorConstantBias)


def test_gravity_integrals_against_quadrature():
    g_e = np.array([1.5, -2.5, -9.7])
    T = 1.0
    G_v, G_p = gravity_integrals(g_e, T)
    t = np.linspace(0.0, T, 20001)
    g_t = np.array([so3_exp(np.array([0.0, 0.0, OMEGA_IE * s])) @ g_e for s in t])
    from scipy.integrate import cumulative_trapezoid
    v_t = cumulative_trapezoid(g_t, t, axis=0, initial=0.0)
    p_t = cumulative_trapezoid(v_t, t, axis=0, initial=0.0)
    assert np.allclose(G_v, v_t[-1], atol=1e-10)
    assert np.allclose(G_p, p_t[-1], atol=1e-8)
