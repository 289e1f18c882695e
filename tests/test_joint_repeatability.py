"""The unit's turn-on bias repeatability (issue 20): a parameter of the unit's model (the calibration file,
overridable in the configuration) and the prior that ties the drives' turn-on biases in the joint
calibration; checked against the closed-form least squares of drives that see only the biases."""

import dataclasses

import numpy as np
import pytest

from bins500_graph.base.errors import Bins500Error
from bins500_graph.calibration.compose import refine_calibration
from bins500_graph.calibration.file import (calibration_from_dict, calibration_to_dict, load_calibration,
                                            load_demo_factory, save_calibration)
from bins500_graph.calibration.joint import DriveContribution, bias_repeatability, combine_drives
from bins500_graph.calibration.posterior import BIAS_NAMES
from bins500_graph.config import load_config
from bins500_graph.config.smoother import SmootherSettings

GYRO_REP = {"x": 0.03, "y": 0.04, "z": 0.05}
ACCEL_REP = {"x": 0.02, "y": 0.02, "z": 0.03}


def factory_with(gyro=None, accel=None):
    d = calibration_to_dict(load_demo_factory())
    if gyro is not None:
        d["gyro"]["bias_repeatability_dph"] = dict(gyro)
    if accel is not None:
        d["accel"]["bias_repeatability_mg"] = dict(accel)
    return calibration_from_dict(d)


def settings(**co):
    return SmootherSettings.from_config(load_config(None, {"smoother": {"calibration_output": co}}))


def test_repeatability_is_read_from_the_file_unless_configured():
    cal = factory_with(GYRO_REP, ACCEL_REP)
    rep, source = bias_repeatability(settings(), cal)
    np.testing.assert_allclose(rep, [0.03, 0.04, 0.05, 0.02, 0.02, 0.03])
    assert source == "gyro: calibration file; accel: calibration file"
    rep, source = bias_repeatability(settings(gyro_bias_repeatability_dph=0.1), cal)
    np.testing.assert_allclose(rep, [0.1, 0.1, 0.1, 0.02, 0.02, 0.03])
    assert source.startswith("gyro: configuration")
    rep, source = bias_repeatability(settings(), load_demo_factory())  # the demo unit's file gives none
    assert np.all(rep == 0.0) and "none given" in source


def test_repeatability_block_round_trips_and_is_validated(tmp_path):
    cal = factory_with(GYRO_REP, ACCEL_REP)
    save_calibration(cal, tmp_path / "unit.yaml")
    back = load_calibration(tmp_path / "unit.yaml")
    assert back.bias_repeatability == cal.bias_repeatability
    assert back.bias_repeatability["gyro_bias_y_dph"] == 0.04 and back.bias_repeatability["accel_bias_z_mg"] == 0.03
    # a refined file keeps the unit's repeatability
    refined = refine_calibration(back, {"gyro_bias_x_dph": 0.01}, {"gyro_bias_x_dph": 0.005})
    assert refined.bias_repeatability == cal.bias_repeatability
    d = calibration_to_dict(load_demo_factory())
    d["gyro"]["bias_repeatability_dph"] = {"x": 0.03, "y": -0.01, "z": 0.05}
    with pytest.raises(Bins500Error, match="bias_repeatability_dph"):
        calibration_from_dict(d, "unit.yaml")
    d["gyro"]["bias_repeatability_dph"] = {"x": 0.03, "y": 0.01}
    with pytest.raises(Bins500Error, match="missing components"):
        calibration_from_dict(d, "unit.yaml")
    d = calibration_to_dict(load_demo_factory())
    d["gyro"]["bias_repeatability"] = {"x": 0.03, "y": 0.01, "z": 0.0}
    with pytest.raises(Bins500Error, match="unknown key"):
        calibration_from_dict(d, "unit.yaml")


# three drives at temperatures 20 degC apart that see only their biases (sd 0.003 deg/h, 0.002 mg) and a
# scale weakly; the unit's bias plus a thermal coefficient plus each drive's turn-on bias
DT = np.array([-20.0, 0.0, 20.0])
MEAS_SD = np.r_[[0.003] * 3, [0.002] * 3]
TRUE_BIAS = np.r_[0.05, -0.03, 0.02, 0.04, -0.02, 0.01]
TRUE_TEMP = np.r_[0.002, -0.002, 0.001, 0.001, 0.0015, -0.001]
TURN_ON = np.array([[0.03, -0.02, 0.01, 0.02, 0.01, -0.02], [-0.01, 0.03, -0.02, -0.01, 0.02, 0.01],
                    [-0.02, -0.01, 0.01, -0.01, -0.03, 0.01]])
NAMES = BIAS_NAMES + ("gyro_scale_z_ppm",)


def _drives():
    out = []
    for d in range(3):
        info = np.diag(np.r_[1.0 / MEAS_SD ** 2, 1.0 / 100.0 ** 2])
        x = np.r_[TRUE_BIAS + TRUE_TEMP * DT[d] + TURN_ON[d], 0.0]
        out.append(DriveContribution(label=f"d{d}", names=NAMES, information=info, vector=info @ x,
                                     temp_delta_c=float(DT[d]), duration_s=1200.0))
    return out


def _solve(rep_gyro, rep_accel):
    cal = factory_with({a: rep_gyro for a in "xyz"}, {a: rep_accel for a in "xyz"})
    # no in-run wander: the turn-on sigma is the repeatability alone (the closed form below)
    st = settings(gyro_bias_instability_dph=0.0, accel_bias_instability_mg=0.0)
    sol = combine_drives(_drives(), cal, st, bias_prior_sd=np.r_[[0.2] * 3, [0.2] * 3],
                         calibration_prior_sd=np.array([100.0]))
    return cal, sol


def _closed_form(i, rep, cal, bias_prior):
    """Posterior of (bias, thermal coefficient) of bias ``i``: r_d = b + b_T dT_d + (e_d + noise), the
    turn-on bias marginalised (variance rep^2 + meas^2), Gaussian priors: 2x2 normal equations."""
    temp_name = BIAS_NAMES[i].replace("_dph", "_dph_per_c").replace("_mg", "_mg_per_c").replace("_bias_", "_bias_temp_")
    prior_t = cal.sd[temp_name]
    A = np.c_[np.ones(3), DT]
    r = TRUE_BIAS[i] + TRUE_TEMP[i] * DT + TURN_ON[:, i]
    w = 1.0 / (rep ** 2 + MEAS_SD[i] ** 2)
    H = w * A.T @ A + np.diag([1.0 / bias_prior ** 2, 1.0 / prior_t ** 2])
    cov = np.linalg.inv(H)
    return cov @ (w * A.T @ r), cov, temp_name, prior_t


@pytest.mark.parametrize("rep_gyro, rep_accel", [(0.001, 0.001), (0.03, 0.02), (1.0, 0.5)])
def test_joint_posterior_is_the_closed_form_with_the_repeatability(rep_gyro, rep_accel):
    cal, sol = _solve(rep_gyro, rep_accel)
    for i in range(6):
        rep = rep_gyro if i < 3 else rep_accel
        mean, cov, temp_name, _ = _closed_form(i, rep, cal, 0.2)
        j, k = sol.names.index(BIAS_NAMES[i]), sol.names.index(temp_name)
        np.testing.assert_allclose(sol.estimate[[j, k]], mean, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(sol.covariance[np.ix_([j, k], [j, k])], cov, rtol=1e-6, atol=1e-15)


def test_small_repeatability_ties_the_drives_large_frees_them():
    """Tied (0.001 deg/h, 0.001 mg: below the 0.01-0.03 turn-on spread of the drives): the drives must
    share one bias, the turn-on estimates stay near 0 and the thermal coefficients are determined (their
    sd a fraction of the prior, a biased estimate since the spread is real).  Free (1 deg/h, 0.5 mg):
    the turn-on biases take the drives' differences and the thermal coefficients stay at their prior."""
    cal, tied = _solve(0.001, 0.001)
    _, free = _solve(1.0, 0.5)
    _, honest = _solve(0.03, 0.02)
    assert np.max(np.abs(tied.turn_on)) < 0.005
    temp_idx = [tied.names.index(n) for n in tied.names if "_bias_temp_" in n]
    prior = tied.prior_sd[temp_idx]
    ratio_tied = np.sqrt(np.diag(tied.covariance))[temp_idx] / prior
    ratio_free = np.sqrt(np.diag(free.covariance))[temp_idx] / prior
    ratio_honest = np.sqrt(np.diag(honest.covariance))[temp_idx] / prior
    assert np.all(ratio_tied < 0.1), ratio_tied
    assert np.all(ratio_free > 0.95), ratio_free  # closed form: 0.990 (gyro), 0.986 (accel)
    assert np.all((ratio_honest > ratio_tied) & (ratio_honest < ratio_free))
    # free: the turn-on biases carry the drives' differences (the thermal coefficients near 0)
    r = TRUE_BIAS + TRUE_TEMP * DT[:, None] + TURN_ON
    np.testing.assert_allclose(free.turn_on - free.turn_on[0], r - r[0], atol=0.002)
    # the tied solve makes the repeatability's spread into thermal error: its estimate misses the truth
    # by more sigmas than the honest one (the prior tying the biases is a model of the unit, not a knob)
    est_t = np.array([tied.estimate[k] for k in temp_idx])
    est_h = np.array([honest.estimate[k] for k in temp_idx])
    z_tied = np.abs(est_t - TRUE_TEMP) / np.sqrt(np.diag(tied.covariance))[temp_idx]
    z_honest = np.abs(est_h - TRUE_TEMP) / np.sqrt(np.diag(honest.covariance))[temp_idx]
    assert np.max(z_tied) > 3.0 and np.max(z_honest) < 3.0, (z_tied, z_honest)
    assert dataclasses.is_dataclass(tied) and tied.repeatability_source.startswith("gyro: calibration file")
