"""Alignment: coarse (analytic levelling + gyrocompassing) against exact stationary increments and its
theoretical sigma; fine alignment (Kalman, observations (1)-(3)) and in-motion alignment on simulated
drives against simulator truth."""

from __future__ import annotations

import numpy as np
import pytest

from bins500_graph.base import earth
from bins500_graph.calibration.file import calibration_from_dict, flat_parameters
from bins500_graph.filter import alignment as al
from bins500_graph.base.transform import rpy_to_R, wrap_angle
from bins500_graph.base.units import DEG_RTH_TO_RAD_RTS, DEG_TO_RAD, DPH_TO_RPS, MG_TO_MPS2

LAT = 55.98 * DEG_TO_RAD
H = 200.0
ATOL_ANGLE_RAD = 1e-9  # exact increments: only rounding


def _static_increments(rpy, n, dt, bias_g=np.zeros(3), bias_a=np.zeros(3), arw=0.0, vrw=0.0, seed=0):
    """Exact stationary increments of a body at attitude rpy on the rotating Earth (+ bias, white noise)."""
    rng = np.random.default_rng(seed)
    R_nb = rpy_to_R(*rpy)
    omega_b = R_nb.T @ np.array(earth.earth_rate_n(LAT))
    g_n, g_d = earth.gravity_normal(LAT, H)
    f_b = R_nb.T @ -np.array([g_n, 0.0, g_d])
    dts = np.full(n, dt)
    dth = (omega_b + bias_g) * dt + rng.normal(0.0, arw * np.sqrt(dt), (n, 3))
    dv = (f_b + bias_a) * dt + rng.normal(0.0, vrw * np.sqrt(dt), (n, 3))
    return dth, dv, dts


@pytest.mark.parametrize("rpy_deg", [(0.0, 0.0, 0.0), (2.0, -3.0, 179.9), (-5.0, 4.0, -90.0), (1.0, 1.0, 45.0)])
def test_coarse_alignment_exact_without_errors(rpy_deg):
    rpy = np.radians(rpy_deg)
    dth, dv, dt = _static_increments(rpy, 1000, 0.01)
    ca = al.coarse_alignment(dth, dv, dt, LAT, H, gyro_bias_sd=0.0, accel_bias_sd=0.0, gyro_arw=0.0,
                             accel_vrw=0.0)
    assert abs(ca.roll - rpy[0]) < ATOL_ANGLE_RAD
    assert abs(ca.pitch - rpy[1]) < ATOL_ANGLE_RAD
    assert abs(wrap_angle(ca.heading - rpy[2])) < 1e-7


def test_coarse_heading_error_matches_east_drift_theory():
    """A pure east gyro drift eps_E gives heading error -eps_E / (Omega cos L) (small-angle theory)."""
    rpy = np.radians([0.0, 0.0, 30.0])
    eps_east = 0.2 * DPH_TO_RPS
    R_nb = rpy_to_R(*rpy)
    bias_b = R_nb.T @ np.array([0.0, eps_east, 0.0])
    dth, dv, dt = _static_increments(rpy, 2000, 0.05, bias_g=bias_b)
    ca = al.coarse_alignment(dth, dv, dt, LAT, H, gyro_bias_sd=eps_east, accel_bias_sd=0.0, gyro_arw=0.0,
                             accel_vrw=0.0)
    expected = -eps_east / (earth.OMEGA_IE * np.cos(LAT))
    err = wrap_angle(ca.heading - rpy[2])
    assert err == pytest.approx(expected, rel=0.02)
    assert ca.sd_heading == pytest.approx(abs(expected), rel=1e-6)


def test_coarse_heading_within_three_theoretical_sigma_over_seeds():
    """Random residual drifts and noise drawn from the stated sigmas: errors / sigma behave as N(0, 1)."""
    rng = np.random.default_rng(7)
    bg_sd, ba_sd = 0.2 * DPH_TO_RPS, 0.1 * MG_TO_MPS2
    arw = 0.004 * DEG_RTH_TO_RAD_RTS
    vrw = 0.01 / 60.0
    z = []
    for seed in range(30):
        rpy = np.array([rng.normal(0, 0.02), rng.normal(0, 0.02), rng.uniform(-np.pi, np.pi)])
        dth, dv, dt = _static_increments(rpy, 1000, 0.1, bias_g=rng.normal(0, bg_sd, 3),
                                         bias_a=rng.normal(0, ba_sd, 3), arw=arw, vrw=vrw, seed=seed)
        ca = al.coarse_alignment(dth, dv, dt, LAT, H, gyro_bias_sd=bg_sd, accel_bias_sd=ba_sd, gyro_arw=arw,
                                 accel_vrw=vrw)
        z.append(wrap_angle(ca.heading - rpy[2]) / ca.sd_heading)
        assert abs(ca.roll - rpy[0]) < 4 * ca.sd_roll
    z = np.asarray(z)
    assert np.max(np.abs(z)) < 3.5
    assert 0.5 < np.sqrt(np.mean(z ** 2)) < 1.5


def test_heading_from_course_with_mounting():
    R_vb = rpy_to_R(0.0, 0.0, np.radians(5.0))  # IMU x-axis 5 deg left of the vehicle's forward axis
    vel_n = np.array([10.0 * np.cos(np.radians(60.0)), 10.0 * np.sin(np.radians(60.0)), 0.0])
    heading = al.heading_from_course(vel_n, 0.0, 0.0, R_vb)
    # vehicle heading 60 deg; R_nb = R_nv R_vb -> IMU heading 65 deg
    assert np.degrees(heading) == pytest.approx(65.0, abs=1e-9)


def test_earth_rate_observation_is_zero_for_exact_attitude():
    R_nb = rpy_to_R(0.01, -0.02, 1.0)
    T = 1.0
    w_ie_n = np.array(earth.earth_rate_n(LAT))
    z, H_mat, R = al.earth_rate_observation(w_ie_n * T, T, LAT, R_nb, 15, slice(6, 9), slice(9, 12), 1e-6)
    assert np.allclose(z, 0.0, atol=1e-18)
    assert H_mat.shape == (3, 15) and np.allclose(H_mat[:, 9:12], R_nb * T)


# ---------------------------------------------------------------- fine alignment on a simulated standstill

@pytest.fixture(scope="module")
def static_run():
    from bins500_graph.filter.forward import run_forward
    from bins500_graph.sim.simulate import simulate

    rec = simulate("static", duration_s=660.0, align_s=600.0, imu_rate_hz=100.0, seed=11)
    res = run_forward(rec, {"filter": {"state_set": "nav15"}})
    return rec, res


def test_fine_alignment_heading_and_drifts_within_three_sigma(static_run):
    rec, res = static_run
    fine = res.info["alignment"]["fine"]
    coarse = res.info["alignment"]["coarse"]
    tr = rec.truth
    t_fine = fine["t_end_s"]
    true_heading = np.interp(t_fine, tr.index.to_numpy(), np.unwrap(tr["heading"].to_numpy()))
    err = wrap_angle(fine["heading"] - true_heading)
    assert abs(err) < 3 * fine["sd_att_d"]
    err_coarse = wrap_angle(coarse["heading"] - np.interp(coarse["t_end_s"], tr.index.to_numpy(),
                                                          np.unwrap(tr["heading"].to_numpy())))
    assert abs(err_coarse) < 3 * coarse["sd_heading"]
    # drift truth: residual relative to the calibration applied (the factory snapshot)
    truth = flat_parameters(calibration_from_dict(rec.meta.true_sensor_errors["residual"]))
    est = res.sensor_errors
    row = est.loc[est.index <= t_fine].iloc[-1]
    for ax in "xyz":
        name = f"gyro_bias_{ax}"
        e = row[name] / DPH_TO_RPS
        sd = row[f"sd_{name}"] / DPH_TO_RPS
        assert abs(e - truth[f"{name}_dph"]) < 3 * sd + 0.05, (name, e, sd, truth[f"{name}_dph"])
    # the vertical drift is observed directly by the Earth-rate observation: its sigma must shrink
    assert row["sd_gyro_bias_z"] / DPH_TO_RPS < 0.05
    modes = list(res.modes["mode"])
    assert modes[:2] == ["coarse", "fine"]


def test_in_motion_alignment_converges_from_gnss_course():
    from bins500_graph.evaluation.metrics import navigation_errors
    from bins500_graph.filter.forward import run_forward
    from bins500_graph.sim.simulate import simulate

    rec = simulate("figure8", duration_s=300.0, align_s=2.0, imu_rate_hz=100.0, seed=5)
    res = run_forward(rec, {"filter": {"state_set": "nav15"}})
    assert res.info["alignment"]["kind"] == "in_motion"
    assert res.modes["mode"].iloc[0] == "in_motion_alignment"
    err = navigation_errors(res.trajectory, rec.truth)
    late = err.index > res.t_nav_start_s + 120.0
    sd = res.trajectory.loc[err.index[late], "sd_att_d"].to_numpy()
    heading_err = err.loc[late, "heading"].to_numpy()
    assert np.all(np.abs(heading_err) < 3 * sd + 1e-4)
    # measured 2026-12-18: 0.030 deg and 0.35 m
    assert np.degrees(np.max(np.abs(heading_err))) < 0.1
    assert err.loc[late, "pos_h"].max() < 1.0
