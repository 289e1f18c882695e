"""Compiled preintegration: against gtsam's PreintegratedImuMeasurements and finite differences."""

import numpy as np
import pytest

import gtsam  # a core dependency: a broken install fails here, never skips

from bins500_graph.smoother.preintegration import (preintegrate, so3_exp, so3_jr, so3_jr_inv,  # noqa: E402
                                                   so3_log)

ATOL_DELTA = 1e-12  # deltas when gtsam's tangent integration is exact (fixed rotation axis)
ATOL_DELTA_TANGENT = 2e-6  # deltas with a wandering rotation axis: gtsam's tangent scheme is O(dt^2)
RTOL_FD = 1e-5  # Jacobian vs central finite differences


def _increments(rng, n=400, rate_hz=200.0, fixed_axis=True, rate_scale=1.0):
    dt = np.full(n, 1.0 / rate_hz)
    if fixed_axis:
        axis = np.array([0.2, -0.3, 0.9])
        axis /= np.linalg.norm(axis)
        w = axis[None, :] * (0.3 + 0.1 * rng.standard_normal((n, 1)))
    else:
        w = rate_scale * (np.array([0.1, -0.2, 0.3]) + 0.05 * rng.standard_normal((n, 3)))
    a = np.array([0.5, 0.2, -9.8]) + 0.3 * rng.standard_normal((n, 3))
    return dt, w * dt[:, None], a * dt[:, None], w, a


def _gtsam_pim(w, a, dt, gyro_var=1e-6, accel_var=1e-4):
    p = gtsam.PreintegrationParams(np.array([0.0, 0.0, -9.81]))
    p.setGyroscopeCovariance(np.eye(3) * gyro_var)
    p.setAccelerometerCovariance(np.eye(3) * accel_var)
    p.setIntegrationCovariance(np.zeros((3, 3)))
    pim = gtsam.PreintegratedImuMeasurements(p, gtsam.imuBias.ConstantBias())
    for k in range(len(dt)):
        pim.integrateMeasurement(a[k], w[k], dt[k])
    return pim


def test_so3_helpers_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        phi = rng.standard_normal(3)
        phi *= rng.choice([1e-9, 1e-4, 0.5, 3.0]) / np.linalg.norm(phi)  # angles below pi
        R = so3_exp(phi)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-14)
        assert np.allclose(so3_log(R), phi, atol=1e-12)
        assert np.allclose(R, gtsam.Rot3.Expmap(phi).matrix(), atol=1e-14)
        assert np.allclose(so3_jr(phi) @ so3_jr_inv(phi), np.eye(3), atol=1e-10)
        # Exp(phi + d) = Exp(phi) Exp(Jr d)
        d = 1e-7 * rng.standard_normal(3)
        lhs = so3_exp(phi + d)
        rhs = R @ so3_exp(so3_jr(phi) @ d)
        assert np.allclose(lhs, rhs, atol=1e-13)


def test_deltas_match_gtsam_fixed_axis():
    rng = np.random.default_rng(1)
    dt, dth, dv, w, a = _increments(rng)
    pre = preintegrate(dt, dth, dv, np.array([0, len(dt)]), compensate_rotation=False)
    pim = _gtsam_pim(w, a, dt)
    assert np.abs(pim.deltaRij().matrix() - pre.delta_R[0]).max() < ATOL_DELTA
    assert np.abs(pim.deltaPij() - pre.delta_p[0]).max() < ATOL_DELTA
    assert np.abs(pim.deltaVij() - pre.delta_v[0]).max() < ATOL_DELTA
    assert pre.dt[0] == pytest.approx(pim.deltaTij(), abs=1e-12)


def test_deltas_and_covariance_match_gtsam_general_motion():
    rng = np.random.default_rng(2)
    # car-like rates (0.01 rad/s): gtsam's covariance is that of its tangent-space coordinates,
    # which differ from the right perturbation of the rotation at second order in the angle
    dt, dth, dv, w, a = _increments(rng, n=1000, rate_hz=1000.0, fixed_axis=False, rate_scale=0.03)
    gyro_var, accel_var = 1e-6, 1e-4
    pre = preintegrate(dt, dth, dv, np.array([0, len(dt)]), compensate_rotation=False,
                       gyro_arw_rad_rts=np.sqrt(gyro_var), accel_vrw_mps_rts=np.sqrt(accel_var))
    pim = _gtsam_pim(w, a, dt, gyro_var, accel_var)
    assert np.abs(pim.deltaRij().matrix() - pre.delta_R[0]).max() < ATOL_DELTA_TANGENT
    assert np.abs(pim.deltaPij() - pre.delta_p[0]).max() < ATOL_DELTA_TANGENT
    assert np.abs(pim.deltaVij() - pre.delta_v[0]).max() < ATOL_DELTA_TANGENT
    cov_g = pim.preintMeasCov()
    # same [rot, pos, vel] order and the same white-noise model: equal to 1e-3 of the largest entry
    assert np.abs(cov_g - pre.covariance[0]).max() < 1e-3 * np.abs(cov_g).max()
    sd_ratio = np.sqrt(np.diag(pre.covariance[0]) / np.diag(cov_g))
    assert np.allclose(sd_ratio, 1.0, atol=2e-3)


def test_several_intervals_equal_separate_runs():
    rng = np.random.default_rng(3)
    dt, dth, dv, *_ = _increments(rng, n=300, fixed_axis=False)
    bounds = np.array([0, 100, 101, 300])
    pre = preintegrate(dt, dth, dv, bounds)
    for q in range(3):
        lo, hi = bounds[q], bounds[q + 1]
        one = preintegrate(dt[lo:hi], dth[lo:hi], dv[lo:hi], np.array([0, hi - lo]))
        assert np.allclose(one.delta_R[0], pre.delta_R[q], atol=1e-15)
        assert np.allclose(one.delta_v[0], pre.delta_v[q], atol=1e-15)
        assert np.allclose(one.jacobian[0], pre.jacobian[q], atol=1e-15)


def _corrected(dt, dth, dv, x, cal):
    """Increments corrected by x = [b_a, b_g, c] exactly as the preintegration model states."""
    b_a, b_g, c = x[0:3], x[3:6], x[6:]
    th = dth - b_g * dt[:, None]
    u = dv - b_a * dt[:, None]
    for m, (triad, row, col) in enumerate(cal):
        if triad == 0:
            th[:, row] -= c[m] * dth[:, col]
        else:
            u[:, row] -= c[m] * dv[:, col]
    return th, u


@pytest.mark.parametrize("compensate", [False, True])
def test_bias_and_calibration_jacobians_finite_differences(compensate):
    rng = np.random.default_rng(4)
    dt, dth, dv, *_ = _increments(rng, n=200, fixed_axis=False)
    # gyro scale z, gyro misalign xz, accel scale x, accel misalign yz
    cal = [(0, 2, 2), (0, 0, 2), (1, 0, 0), (1, 1, 2)]
    tri = np.array([c[0] for c in cal])
    row = np.array([c[1] for c in cal])
    col = np.array([c[2] for c in cal])
    bounds = np.array([0, len(dt)])
    base = preintegrate(dt, dth, dv, bounds, cal_triad=tri, cal_row=row, cal_col=col,
                        compensate_rotation=compensate)
    J = base.jacobian[0]
    assert J.shape == (9, 6 + len(cal))
    steps = np.r_[[1e-4] * 3, [1e-6] * 3, [1e-5] * len(cal)]
    for p in range(J.shape[1]):
        cols = []
        for sign in (1.0, -1.0):
            x = np.zeros(J.shape[1])
            x[p] = sign * steps[p]
            th, u = _corrected(dt, dth, dv, x, cal)
            pre = preintegrate(dt, th, u, bounds, compensate_rotation=compensate)
            cols.append(np.concatenate([so3_log(base.delta_R[0].T @ pre.delta_R[0]),
                                        pre.delta_p[0] - base.delta_p[0], pre.delta_v[0] - base.delta_v[0]]))
        fd = (cols[0] - cols[1]) / (2 * steps[p])
        scale = np.abs(J[:, p]).max()
        assert np.abs(fd - J[:, p]).max() <= RTOL_FD * scale + 1e-12, p
