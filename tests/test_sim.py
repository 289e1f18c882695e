"""The simulator against independent integrations, analytic values and its own error records."""

from __future__ import annotations

import json

import numba
import numpy as np
import pytest
import yaml
from scipy.integrate import solve_ivp

from bins500_graph.base import earth
from bins500_graph.calibration.model import TriadCalibration
from bins500_graph.base.errors import Bins500Error
from bins500_graph.sim import sensors
from bins500_graph.sim.gnss import antenna_truth
from bins500_graph.sim.kinematics import Trajectory, ideal_imu
from bins500_graph.sim.profiles import RampSignal, build_profile
from bins500_graph.sim.simulate import GM_COLUMNS, simulate
from bins500_graph.base.transform import R_en, R_to_quat, lla_to_ecef, quat_to_R, rpy_to_R
from bins500_graph.base.units import DEG_TO_RAD

# ideal IMU integrated back over a 10-min figure8 at 1 kHz: the acceptance asked for 5 cm; measured 2026-12-18
# 0.084 mm, 4.0e-7 m/s, 2.7e-10 rad, so the bounds are ~10x those
ATOL_POS_M = 1e-3
EARTH_R_M = 6.4e6

_radii = numba.njit(cache=True)(earth.radii)
_gravity = numba.njit(cache=True)(earth.gravity_normal)


# ------------------------------------------------------------------------------------------------
# reference integrators (independent of the simulator's closed-form construction)
# ------------------------------------------------------------------------------------------------
@numba.njit(cache=True)
def _rhs(y, w_b, f_b, out):
    """Full NED mechanization ODE: y = [lat, lon, h, vN, vE, vD, qw, qx, qy, qz]."""
    lat, h = y[0], y[2]
    vn, ve, vd = y[3], y[4], y[5]
    qw, qx, qy, qz = y[6], y[7], y[8], y[9]
    r_m, r_n = _radii(lat)
    g_north, g_down = _gravity(lat, h)
    om = earth.OMEGA_IE
    wie = np.array([om * np.cos(lat), 0.0, -om * np.sin(lat)])
    wen = np.array([ve / (r_n + h), -vn / (r_m + h), -ve * np.tan(lat) / (r_n + h)])
    nq = np.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    qw, qx, qy, qz = qw / nq, qx / nq, qy / nq, qz / nq
    R = np.empty((3, 3))
    R[0, 0] = 1 - 2 * (qy * qy + qz * qz); R[0, 1] = 2 * (qx * qy - qw * qz); R[0, 2] = 2 * (qx * qz + qw * qy)
    R[1, 0] = 2 * (qx * qy + qw * qz); R[1, 1] = 1 - 2 * (qx * qx + qz * qz); R[1, 2] = 2 * (qy * qz - qw * qx)
    R[2, 0] = 2 * (qx * qz - qw * qy); R[2, 1] = 2 * (qy * qz + qw * qx); R[2, 2] = 1 - 2 * (qx * qx + qy * qy)
    win = wie + wen
    w_nb = w_b - R.T @ win
    v = np.array([vn, ve, vd])
    c = 2.0 * wie + wen
    cor = np.array([c[1] * v[2] - c[2] * v[1], c[2] * v[0] - c[0] * v[2], c[0] * v[1] - c[1] * v[0]])
    acc = R @ f_b - cor + np.array([g_north, 0.0, g_down])
    out[0] = vn / (r_m + h)
    out[1] = ve / ((r_n + h) * np.cos(lat))
    out[2] = -vd
    out[3:6] = acc
    p, q, r = w_nb[0], w_nb[1], w_nb[2]
    out[6] = 0.5 * (-qx * p - qy * q - qz * r)
    out[7] = 0.5 * (qw * p + qy * r - qz * q)
    out[8] = 0.5 * (qw * q - qx * r + qz * p)
    out[9] = 0.5 * (qw * r + qx * q - qy * p)


@numba.njit(cache=True)
def _integrate_increments(y0, dtheta, dv, h_step, every):
    """RK4 of the mechanization ODE driven by rates reconstructed from the increments.

    Over each interval the rate is the quadratic whose integrals over that interval and its two
    neighbours equal the increments (exact for quadratic rates), evaluated at the RK4 stages.
    Returns the state after every ``every`` samples (row 0: y0).
    """
    n = dtheta.shape[0]
    out = np.empty((n // every + 1, 10))
    out[0] = y0
    y = y0.copy()
    k1 = np.empty(10); k2 = np.empty(10); k3 = np.empty(10); k4 = np.empty(10)
    for k in range(n):
        c = min(max(k, 1), n - 2)
        s0 = (k - c) * h_step - 0.5 * h_step  # interval start relative to the centre of interval c
        wb = np.empty((3, 3)); fb = np.empty((3, 3))  # [stage start, mid, end] x axis
        for ax in range(3):
            for src, dst in ((dtheta, wb), (dv, fb)):
                dm, d0, dp = src[c - 1, ax], src[c, ax], src[c + 1, ax]
                cc = (dp + dm - 2.0 * d0) / (2.0 * h_step ** 3)
                b = (dp - dm) / (2.0 * h_step ** 2)
                a = (d0 - cc * h_step ** 3 / 12.0) / h_step
                for j in range(3):
                    s = s0 + 0.5 * j * h_step
                    dst[j, ax] = a + b * s + cc * s * s
        _rhs(y, wb[0], fb[0], k1)
        _rhs(y + 0.5 * h_step * k1, wb[1], fb[1], k2)
        _rhs(y + 0.5 * h_step * k2, wb[1], fb[1], k3)
        _rhs(y + h_step * k3, wb[2], fb[2], k4)
        y = y + h_step / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        y[6:] = y[6:] / np.sqrt(np.sum(y[6:] ** 2))
        if (k + 1) % every == 0:
            out[(k + 1) // every] = y
    return out


def _state_from_truth(truth_row, R_nb):
    return np.concatenate([[truth_row["lat"], truth_row["lon"], truth_row["h"]],
                           [truth_row["vel_n"], truth_row["vel_e"], truth_row["vel_d"]], R_to_quat(R_nb)])


def _ned_error_m(lat, lon, h, lat_ref, lon_ref, h_ref):
    d_e = lla_to_ecef(lat, lon, h) - lla_to_ecef(lat_ref, lon_ref, h_ref)
    return np.einsum("kji,kj->ki", R_en(lat_ref, lon_ref), d_e)


@pytest.fixture(scope="module")
def figure8_ideal(drive_factory):
    return drive_factory("figure8", ideal=True, seed=3)


# ------------------------------------------------------------------------------------------------
# exactness of the kinematics and the ideal IMU
# ------------------------------------------------------------------------------------------------
def test_ideal_figure8_increments_integrate_back_to_truth(figure8_ideal):
    rec = figure8_ideal
    assert rec.duration_s == pytest.approx(600.0, abs=1e-3)
    imu = rec.imu
    assert len(imu) == 600_000 and np.all(imu["dt"].to_numpy() == 1e-3)
    truth = rec.truth
    R0 = rpy_to_R(truth["roll"].iloc[0], truth["pitch"].iloc[0], truth["heading"].iloc[0])
    y0 = _state_from_truth(truth.iloc[0], R0)
    states = _integrate_increments(y0, imu[["dtheta_x", "dtheta_y", "dtheta_z"]].to_numpy(),
                                   imu[["dv_x", "dv_y", "dv_z"]].to_numpy(), 1e-3, 10)
    # states every 10 ms == the truth rows
    assert states.shape[0] == len(truth)
    err = _ned_error_m(states[:, 0], states[:, 1], states[:, 2], truth["lat"].to_numpy(),
                       truth["lon"].to_numpy(), truth["h"].to_numpy())
    assert np.max(np.linalg.norm(err, axis=1)) < ATOL_POS_M
    vel_err = states[:, 3:6] - truth[["vel_n", "vel_e", "vel_d"]].to_numpy()
    assert np.max(np.abs(vel_err)) < 4e-6
    R_est = quat_to_R(states[:, 6:])
    R_true = rpy_to_R(truth["roll"].to_numpy(), truth["pitch"].to_numpy(), truth["heading"].to_numpy())
    att_err = np.einsum("kji,kjl->kil", R_true, R_est) - np.eye(3)
    assert np.max(np.abs(att_err)) < 3e-9  # rad
    # it is a drive, not a standstill: the loops span about 100 m
    north = (truth["lat"].to_numpy() - truth["lat"].iloc[0]) * EARTH_R_M
    assert north.max() - north.min() > 50.0


def _imu_offset_v(rec):
    """The IMU origin from the vehicle's reference point in vehicle axes, as the simulator placed it."""
    inst = rec.meta.installation
    return -(inst.R_vb @ inst.lever_imu_to_vehicle_ref_b)


@pytest.mark.parametrize("offset_v", [None, (1.4, -0.1, -0.6)])
def test_continuous_ode_of_exact_rates_matches_truth(offset_v):
    """solve_ivp (DOP853) of the full mechanization with omega_ib_b(t), f_b(t) from the trajectory; with the
    IMU at the reference point and 1.5 m from it (the rear-axle offset of a car: lateral velocity in turns)."""
    prof = build_profile("figure8", duration_s=110.0, align_s=20.0)
    traj = Trajectory.from_profile(prof, lat0=0.97, lon0=0.65, h0=200.0,
                                   R_vb=rpy_to_R(*np.radians([0.5, -0.3, 1.0])), imu_offset_v=offset_v)
    t_span = (15.0, 110.0)  # standstill, acceleration, a loop and the reversal of the turn
    ev0 = traj.evaluate(np.array([t_span[0]]))
    y0 = np.concatenate([[ev0["lat"][0], ev0["lon"][0], ev0["h"][0]], ev0["vel_n"][0], R_to_quat(ev0["R_nb"][0])])

    def fun(t, y):
        w, f = traj.imu_rates(np.array([t]))
        out = np.empty(10)
        _rhs(y, w[0], f[0], out)
        return out

    t_eval = np.linspace(*t_span, 20)
    sol = solve_ivp(fun, t_span, y0, method="DOP853", rtol=1e-11, atol=1e-12, t_eval=t_eval, max_step=0.5)
    assert sol.success
    ev = traj.evaluate(t_eval)
    err = _ned_error_m(sol.y[0], sol.y[1], sol.y[2], ev["lat"], ev["lon"], ev["h"])
    # measured 2026-12-18: 3.3e-7 m, 1.5e-8 m/s, 4.8e-11 (set by the ODE tolerances); bounds ~10x
    assert np.max(np.abs(err)) < 3e-6  # m
    assert np.max(np.abs(sol.y[3:6].T - ev["vel_n"])) < 1.5e-7  # m/s
    att_err = np.einsum("kji,kjl->kil", ev["R_nb"], quat_to_R(sol.y[6:].T)) - np.eye(3)
    assert np.max(np.abs(att_err)) < 5e-10


@pytest.mark.parametrize("offset_v", [None, (1.4, -0.1, -0.6)])
def test_position_rates_and_acceleration_are_consistent(offset_v):
    prof = build_profile("demo", duration_s=900.0, seed=5)
    traj = Trajectory.from_profile(prof, lat0=0.97, lon0=0.65, h0=200.0, imu_offset_v=offset_v)
    t = np.random.default_rng(0).uniform(600.0, 890.0, 500)
    eps = 1e-3
    ev, evp, evm = traj.evaluate(t), traj.evaluate(t + eps), traj.evaluate(t - eps)
    rates = earth.lla_rates(ev["lat"], ev["h"], *ev["vel_n"].T)
    for key, rate, scale in zip(("lat", "lon", "h"), rates, (EARTH_R_M, EARTH_R_M * np.cos(0.97), 1.0)):
        fd = (evp[key] - evm[key]) / (2 * eps)
        assert np.max(np.abs(fd - rate)) * scale < 1e-5  # m/s, the central difference's own error
    fd_acc = (evp["vel_n"] - evm["vel_n"]) / (2 * eps)
    assert np.max(np.abs(fd_acc - ev["acc_n"])) < 1e-5


def test_ramp_signal_closed_forms():
    sig = RampSignal(np.array([1.0, 4.0, 4.5]), np.array([2.0, 0.5, 3.0]), np.array([2.0, -1.0, 0.5]))
    t = np.linspace(-1.0, 10.0, 110_001)
    value, rate, integral = sig.evaluate(t)
    dt = t[1] - t[0]
    trapz = np.concatenate([[0.0], np.cumsum(0.5 * (value[1:] + value[:-1]) * dt)])
    trapz -= np.interp(0.0, t, trapz)
    assert np.max(np.abs(trapz - integral)) < 1e-6
    assert np.max(np.abs(np.gradient(value, dt)[1:-1] - rate[1:-1])) < 1e-3
    assert value[-1] == pytest.approx(1.5) and rate[-1] == 0.0
    with pytest.raises(ValueError):
        RampSignal(np.array([0.0, 1.0]), np.array([2.0, 1.0]), np.array([1.0, 1.0]))


def test_stationary_ideal_imu_equals_earth_rate_and_gravity():
    rec = simulate("static", duration_s=30.0, ideal=True, imu_rate_hz=200.0, origin_lla_deg=(42.0, -71.0, 35.0))
    truth = rec.truth
    R_nb = rpy_to_R(truth["roll"].iloc[0], truth["pitch"].iloc[0], truth["heading"].iloc[0])
    # at the IMU (the truth's point), which stands apart from the vehicle's reference point at the origin
    lat, h = float(truth["lat"].iloc[0]), float(truth["h"].iloc[0])
    omega_ie_n = np.array(earth.earth_rate_n(lat), dtype=float)
    g_north, g_down = earth.gravity_normal(lat, h)
    dt = 1.0 / 200.0
    expected_dtheta = R_nb.T @ omega_ie_n * dt
    expected_dv = -R_nb.T @ np.array([g_north, 0.0, g_down]) * dt
    dtheta = rec.imu[["dtheta_x", "dtheta_y", "dtheta_z"]].to_numpy()
    dv = rec.imu[["dv_x", "dv_y", "dv_z"]].to_numpy()
    # relative 1e-11: the sample intervals are float differences of the sample times
    assert np.max(np.abs(dtheta - expected_dtheta)) < 1e-11 * np.linalg.norm(expected_dtheta)
    assert np.max(np.abs(dv - expected_dv)) < 1e-11 * np.linalg.norm(expected_dv)
    assert np.all(truth[["vel_n", "vel_e", "vel_d"]].to_numpy() == 0.0)
    assert np.ptp(truth["lat"].to_numpy()) == 0.0 and np.ptp(truth["h"].to_numpy()) == 0.0


def test_high_latitude_drive_is_regular():
    rec = simulate("figure8", duration_s=200.0, align_s=20.0, ideal=True, origin_lla_deg=(89.5, 10.0, 0.0))
    truth = rec.truth
    assert np.all(np.isfinite(truth.to_numpy()))
    R0 = rpy_to_R(truth["roll"].iloc[0], truth["pitch"].iloc[0], truth["heading"].iloc[0])
    states = _integrate_increments(_state_from_truth(truth.iloc[0], R0),
                                   rec.imu[["dtheta_x", "dtheta_y", "dtheta_z"]].to_numpy(),
                                   rec.imu[["dv_x", "dv_y", "dv_z"]].to_numpy(), 1e-3, 10)
    err = _ned_error_m(states[:, 0], states[:, 1], states[:, 2], truth["lat"].to_numpy(),
                       truth["lon"].to_numpy(), truth["h"].to_numpy())
    assert np.max(np.linalg.norm(err, axis=1)) < 0.01
    with pytest.raises(Bins500Error):
        simulate("static", duration_s=10.0, origin_lla_deg=(90.0, 0.0, 0.0))


# ------------------------------------------------------------------------------------------------
# profiles
# ------------------------------------------------------------------------------------------------
def test_demo_profile_follows_the_cyclogram():
    prof = build_profile("demo")
    assert prof.duration_s == 1800.0 and prof.align_s == 600.0
    traj = Trajectory.from_profile(prof, lat0=0.97, lon0=0.65, h0=200.0)
    t = np.arange(0.0, 1800.0, 0.5)
    ev = traj.evaluate(t)
    still = t <= 600.0
    assert np.all(ev["speed"][still] == 0.0)
    driving = ~still
    assert np.any(ev["speed"][driving] < 1e-9)  # stops at lights
    assert ev["speed"].max() > 10.0 and ev["speed"].max() < 20.0
    yaw_rate, _, _ = prof.yaw_rate.evaluate(t)
    assert yaw_rate.max() > 0.1 and yaw_rate.min() < -0.1  # turns both ways
    grade = np.tan(ev["pitch_v"])
    assert 0.02 < np.max(np.abs(grade)) <= 0.06 + 1e-12
    assert len(prof.gnss_outages_s) >= 3
    assert all(10.0 <= e - s <= 60.0 and s > 600.0 for s, e in prof.gnss_outages_s)
    longer = build_profile("demo", duration_s=3600.0)
    assert longer.duration_s == 3600.0 and longer.accel.end_s > 3000.0


def test_walk_profile_is_a_walk():
    from bins500_graph.sim.profiles import PROFILE_VEHICLE, WALK_MAX_TURN_RATE_RPS

    prof = build_profile("walk", seed=2)
    assert prof.duration_s == 600.0 and prof.align_s == 5.0
    traj = Trajectory.from_profile(prof, lat0=0.97, lon0=0.65, h0=200.0)
    t = np.arange(0.0, 600.0, 0.1)
    ev = traj.evaluate(t)
    assert np.all(ev["speed"][t <= 5.0] == 0.0)
    walking = ev["speed"] > 0.5
    assert 1.1 <= np.median(ev["speed"][walking]) <= 1.7 and ev["speed"].max() <= 1.7 + 1e-9
    assert np.any((t > 10.0) & (ev["speed"] < 1e-9))  # stops
    yaw_rate, _, _ = prof.yaw_rate.evaluate(t)
    assert yaw_rate.max() > 0.3 and yaw_rate.min() < -0.3 and np.abs(yaw_rate).max() <= WALK_MAX_TURN_RATE_RPS + 1e-12
    assert np.all(ev["pitch_v"] == 0.0)
    assert PROFILE_VEHICLE["walk"] == "pedestrian"


def test_bad_profile_inputs():
    with pytest.raises(Bins500Error):
        build_profile("circle")
    with pytest.raises(Bins500Error):
        build_profile("figure8", duration_s=100.0, align_s=200.0)
    with pytest.raises(Bins500Error):
        simulate("figure8", imu_rate_hz=0.0)


# ------------------------------------------------------------------------------------------------
# determinism and the recording's contents
# ------------------------------------------------------------------------------------------------
def _short(seed=0, **kw):
    return simulate("figure8", duration_s=150.0, align_s=30.0, imu_rate_hz=200.0, seed=seed, **kw)


def test_same_seed_gives_identical_recordings():
    a, b, c = _short(7), _short(7), _short(8)
    for name in ("imu", "gnss", "truth", "temperature"):
        assert np.array_equal(getattr(a, name).to_numpy(), getattr(b, name).to_numpy(), equal_nan=True)
        assert np.array_equal(getattr(a, name).index.to_numpy(), getattr(b, name).index.to_numpy())
    assert json.dumps(a.meta.true_sensor_errors, sort_keys=True) == json.dumps(b.meta.true_sensor_errors,
                                                                               sort_keys=True)
    assert not np.array_equal(a.imu.to_numpy(), c.imu.to_numpy())


def test_recording_metadata_and_grids():
    rec = _short(1)
    meta = rec.meta
    assert meta.source["kind"] == "simulated" and meta.source["profile"] == "figure8"
    assert meta.source["generator_version"] and meta.sensor.output == "increments"
    assert meta.sensor.serial == "DEMO-0001" and meta.time_system == "gps"
    assert meta.alignment["coarse_s"] == pytest.approx(5.0) and meta.alignment["fine_s"] == 30.0
    json.dumps(meta.true_sensor_errors, allow_nan=False)
    json.dumps(meta.factory_calibration, allow_nan=False)
    # GNSS exactly on the 1 Hz grid, truth at 100 Hz from t = 0, IMU intervals ending at k / rate
    t_gnss = rec.gnss.index.to_numpy()
    assert np.all(t_gnss == np.round(t_gnss))
    assert rec.truth.index[0] == 0.0 and np.allclose(np.diff(rec.truth.index), 0.01)
    assert set(GM_COLUMNS) <= set(rec.truth.columns)
    assert rec.temperature["temp_c"].iloc[0] == pytest.approx(15.0, abs=0.5)
    noise = meta.true_sensor_errors["noise"]
    assert noise["gyro_gm_drift_per_s"] == pytest.approx(1.0 / noise["gyro_gm_tau_s"])
    sigma = noise["gyro_gm_sigma_dph"] * DEG_TO_RAD / 3600.0
    assert noise["gyro_gm_diffusion_rad2_per_s3"] == pytest.approx(2 * sigma ** 2 / noise["gyro_gm_tau_s"])


def test_ideal_recording_is_raw_equals_true_with_identity_factory():
    rec = _short(2, ideal=True)
    errs = rec.meta.true_sensor_errors
    assert errs["ideal"] and errs["faults"] == [] and errs["gnss_outliers"] == []
    from bins500_graph.calibration.file import calibration_from_dict
    factory = calibration_from_dict(rec.meta.factory_calibration)
    assert np.all(factory.gyro.bias == 0) and np.all(factory.accel.scale == 0)
    assert np.all(rec.truth[list(GM_COLUMNS)].to_numpy() == 0.0)
    prof = build_profile("figure8", duration_s=150.0, align_s=30.0, seed=2)
    traj = Trajectory.from_profile(prof, lat0=55.98 * DEG_TO_RAD, lon0=37.18 * DEG_TO_RAD, h0=200.0,
                                   R_vb=rpy_to_R(*np.radians([0.5, -0.3, 1.0])), imu_offset_v=_imu_offset_v(rec))
    dtheta, dv = ideal_imu(traj, rec.imu.index.to_numpy(), t_prev_s=0.0)
    assert np.array_equal(rec.imu[["dtheta_x", "dtheta_y", "dtheta_z"]].to_numpy(), dtheta)
    assert np.array_equal(rec.imu[["dv_x", "dv_y", "dv_z"]].to_numpy(), dv)


# ------------------------------------------------------------------------------------------------
# the error model
# ------------------------------------------------------------------------------------------------
def test_single_error_terms_reproduce_exactly():
    rng = np.random.default_rng(0)
    n = 5000
    true = rng.normal(0.0, 1e-4, (n, 3))
    dt = np.full(n, 1e-3)
    temp = 20.0 + 10.0 * rng.uniform(size=n)
    bias = np.array([1e-6, -2e-6, 3e-6])
    out = sensors.triad_output(true, dt, temp, TriadCalibration(bias=bias), None, 0.0, 0.0, None)
    assert np.allclose(out - true, bias * 1e-3, rtol=0, atol=1e-18)
    scale = np.array([1e-4, -2e-4, 3e-4])
    out = sensors.triad_output(true, dt, temp, TriadCalibration(scale=scale), None, 0.0, 0.0, None)
    assert np.allclose(out - true, true * scale, rtol=0, atol=1e-18)
    misalign = np.zeros((3, 3))
    misalign[0, 1], misalign[2, 0] = 2e-4, -1e-4
    out = sensors.triad_output(true, dt, temp, TriadCalibration(misalign=misalign), None, 0.0, 0.0, None)
    assert np.allclose(out - true, true @ misalign.T, rtol=0, atol=1e-18)
    bias_temp = np.array([1e-8, 0.0, -1e-8])
    out = sensors.triad_output(true, dt, temp, TriadCalibration(bias_temp=bias_temp, temp_ref_c=25.0),
                               None, 0.0, 0.0, None)
    assert np.allclose(out - true, np.outer(temp - 25.0, bias_temp) * 1e-3, rtol=0, atol=1e-18)
    gm = rng.normal(0.0, 1e-5, (n, 3))
    out = sensors.triad_output(true, dt, None, TriadCalibration(), gm, 0.0, 0.0, None)
    assert np.allclose(out - true, gm * 1e-3, rtol=0, atol=1e-18)


def test_simulated_raw_is_explained_by_the_recorded_errors():
    """raw - (true calibration applied to the ideal IMU + GM) leaves only white noise and quantisation."""
    rec = _short(4)
    errs = rec.meta.true_sensor_errors
    from bins500_graph.calibration.file import calibration_from_dict
    cal = calibration_from_dict(errs["calibration"])
    factory = calibration_from_dict(rec.meta.factory_calibration)
    # the truth is factory + residual
    resid = calibration_from_dict(errs["residual"])
    assert np.allclose(cal.gyro.bias, factory.gyro.bias + resid.gyro.bias, rtol=1e-9, atol=0)
    # the unit's residual bias is drawn around the 0.2 deg/h datasheet figure (its spread: test_unit_draws_*)
    r_bias_dph = np.abs(resid.gyro.bias) * 3600 / DEG_TO_RAD
    assert np.all((r_bias_dph > 0.02) & (r_bias_dph < 2.0))
    prof = build_profile("figure8", duration_s=150.0, align_s=30.0, seed=4)
    traj = Trajectory.from_profile(prof, lat0=55.98 * DEG_TO_RAD, lon0=37.18 * DEG_TO_RAD, h0=200.0,
                                   R_vb=rec.meta.installation.R_vb, imu_offset_v=_imu_offset_v(rec))
    t = rec.imu.index.to_numpy()
    dtheta, dv = ideal_imu(traj, t, t_prev_s=t[0] - 1 / 200.0)
    faulty = {round(f["t_s"] * 200) for f in errs["faults"]}
    ok = np.array([round(x * 200) not in faulty for x in t])
    temp = sensors.TemperatureProfile(**{k: (tuple(v) if isinstance(v, list) else v)
                                         for k, v in errs["temperature"].items() if k != "formula"}).temp_c(t)
    assert np.allclose(np.interp(rec.temperature.index, t, temp), rec.temperature["temp_c"], atol=1e-6)
    gm_truth = rec.truth[list(GM_COLUMNS)]
    k_truth = np.searchsorted(gm_truth.index.to_numpy(), t - 1e-9)  # truth row at or after the sample end
    axes = errs["noise"]["axes"]  # the unit's own white noise per axis (drawn around the datasheet)
    for triad, true_inc, cols, white, q in (
            ("gyro", dtheta, ["dtheta_x", "dtheta_y", "dtheta_z"],
             np.array([axes[f"gyro_{a}"]["arw_deg_rth"] for a in "xyz"]) * DEG_TO_RAD / 60,
             errs["noise"]["gyro_quantum_arcsec"] * DEG_TO_RAD / 3600),
            ("accel", dv, ["dv_x", "dv_y", "dv_z"], np.array([axes[f"accel_{a}"]["vrw_mps_rth"] for a in "xyz"]) / 60,
             errs["noise"]["accel_quantum_mps"])):
        gm_cols = [c for c in GM_COLUMNS if c.startswith(triad)]
        # the truth GM columns are at 100 Hz; GM moves by ~1e-5 sigma in 10 ms, negligible here
        gm = gm_truth[gm_cols].to_numpy()[np.minimum(k_truth, len(gm_truth) - 1)]
        model = cal.triad(triad).raw_from_true(true_inc, np.full(len(t), 1 / 200.0), temp) + gm / 200.0
        resid_noise = rec.imu[cols].to_numpy() - model
        expected_sd = np.sqrt(white ** 2 / 200.0 + q ** 2 / 6.0)
        sd = resid_noise[ok].std(axis=0)
        assert np.all(np.abs(sd / expected_sd - 1.0) < 0.05), (triad, sd, expected_sd)
        assert np.all(np.abs(resid_noise[ok].mean(axis=0)) < 4 * expected_sd / np.sqrt(ok.sum()) + 1e-3 * expected_sd)


def test_gauss_markov_statistics():
    rng = np.random.default_rng(11)
    sigma, tau, dt, n = 2.0, 2.0, 0.01, 1_000_000
    x = sensors.gauss_markov(n, dt, sigma, tau, rng)
    # variance: about T / (2 tau) = 2500 independent samples per axis -> 3 % relative sd
    var = x.var(axis=0)
    assert np.all(np.abs(var / sigma ** 2 - 1.0) < 0.1)
    lag = int(round(tau / dt))
    rho = np.array([np.corrcoef(x[:-lag, j], x[lag:, j])[0, 1] for j in range(3)])
    assert np.all(np.abs(rho - np.exp(-1.0)) < 0.05)
    # one-step regression coefficient = exp(-dt / tau) (sd ~ sqrt((1 - phi^2) / n) = 1.4e-4)
    phi = np.sum(x[1:] * x[:-1], axis=0) / np.sum(x[:-1] ** 2, axis=0)
    assert np.all(np.abs(phi - np.exp(-dt / tau)) < 1e-3)
    assert np.all(sensors.gauss_markov(10, dt, 0.0, tau, rng) == 0.0)


def test_gauss_markov_per_axis_parameters():
    rng = np.random.default_rng(12)
    sigma, tau, dt, n = np.array([1.0, 2.0, 4.0]), np.array([1.0, 2.0, 8.0]), 0.01, 400_000
    x = sensors.gauss_markov(n, dt, sigma, tau, rng)
    # T / (2 tau) >= 250 independent samples: variance within 4 relative sd (sqrt(2/250) = 9 %) of sigma^2
    assert np.all(np.abs(x.var(axis=0) / sigma ** 2 - 1.0) < 0.35)
    phi = np.sum(x[1:] * x[:-1], axis=0) / np.sum(x[:-1] ** 2, axis=0)
    assert np.all(np.abs(phi - np.exp(-dt / tau)) < 2e-3)


def test_unit_draws_scatter_around_the_datasheet_figures():
    """A unit is not its datasheet: the residuals and the noise are log-normal around the figures, with
    the figure as the RMS over units and the preset's spread as the sd of the log (against the preset)."""
    preset = sensors.load_sensor_preset("bins500")
    sp = preset.spread
    assert sp.residual > 0.1 and sp.white > 0.1 and sp.gm_sigma > 0.1 and sp.gm_tau > 0.1
    rng = np.random.default_rng(5)
    units = [sensors.draw_unit_noise(preset, rng) for _ in range(2000)]
    arw = np.concatenate([u.gyro_white for u in units])  # 6000 axis draws
    vrw = np.concatenate([u.accel_white for u in units])
    tau = np.concatenate([u.gyro_gm_tau_s for u in units])
    # RMS = figure (sd of the mean square ~ sqrt((e^{4 s^2} - 1) / 6000) = 1.7 % at s = 0.2)
    assert np.sqrt(np.mean(arw ** 2)) == pytest.approx(preset.gyro.white, rel=0.03)
    assert np.sqrt(np.mean(vrw ** 2)) == pytest.approx(preset.accel.white, rel=0.03)
    # sd of ln: chi with 5999 dof, relative sd 0.9 %
    assert np.std(np.log(arw)) == pytest.approx(sp.white, rel=0.03)
    assert np.std(np.log(tau)) == pytest.approx(sp.gm_tau, rel=0.03)
    # the unit differs from the datasheet: at s = 0.2 a draw lies within 1 % of the figure with p = 4 %
    assert np.mean(np.abs(arw / preset.gyro.white - 1.0) < 0.01) < 0.08
    bias = np.concatenate([np.abs(sensors.draw_residual(preset, rng).gyro.bias) for _ in range(2000)])
    assert np.sqrt(np.mean(bias ** 2)) == pytest.approx(preset.gyro.residual_bias, rel=0.06)
    assert np.std(np.log(bias)) == pytest.approx(sp.residual, rel=0.03)
    # a recording carries the realised per-axis values, not the datasheet's
    rec = simulate("figure8", duration_s=60.0, align_s=30.0, seed=3, imu_rate_hz=100.0)
    nz = rec.meta.true_sensor_errors["noise"]
    assert nz["datasheet"]["gyro_arw_deg_rth"] == pytest.approx(preset.gyro.white * 60.0 / DEG_TO_RAD)
    realised = np.array([nz["axes"][f"gyro_{a}"]["arw_deg_rth"] for a in "xyz"])
    assert not np.allclose(realised, nz["datasheet"]["gyro_arw_deg_rth"], rtol=1e-3)
    assert nz["gyro_arw_deg_rth"] == pytest.approx(np.sqrt(np.mean(realised ** 2)))


def test_quantisation_residue_does_not_accumulate():
    rng = np.random.default_rng(3)
    inc = 7.3e-6 + rng.normal(0.0, 2e-6, (200_000, 3))
    q = 1e-5
    out = sensors.quantise_running_sum(inc, q)
    counts = out / q
    assert np.allclose(counts, np.round(counts), atol=1e-6)
    residue = np.cumsum(inc, axis=0) - np.cumsum(out, axis=0)
    assert np.max(np.abs(residue)) <= 0.5 * q * (1 + 1e-6)
    # per-sample errors are as large as a quantum, their sum stays bounded
    assert np.max(np.abs(out - inc)) > 0.4 * q


def _preset_dict():
    return yaml.safe_load((sensors.SENSOR_DIR / "bins500.yaml").read_text())


def test_fault_times_are_recorded_where_the_output_differs():
    d = _preset_dict()
    for triad in ("gyro", "accel"):
        d[triad]["spike_per_h"] = 400.0
        d[triad]["stuck_per_h"] = 300.0
    d["imu"]["dropped_per_h"] = 200.0
    preset = sensors.sensor_preset_from_dict(d)
    rng = np.random.default_rng(5)
    n = 100 * 60 * 3  # 3 min at 100 Hz
    t = np.arange(1, n + 1) / 100.0
    gyro = rng.normal(0.0, 1e-5, (n, 3))
    accel = rng.normal(0.0, 1e-3, (n, 3))
    g2, a2, keep, faults = sensors.inject_faults(gyro, accel, t, preset, np.random.default_rng(6))
    assert len(faults) > 20 and {f["kind"] for f in faults} == {"spike", "stuck", "dropped"}
    recorded = set()
    for f in faults:
        k0 = int(round(f["t_s"] * 100)) - 1
        if f["kind"] == "dropped":
            assert not keep[k0]
            continue
        axis = "xyz".index(f["axis"])
        for k in range(k0, k0 + (f["size"] if f["kind"] == "stuck" else 1)):
            recorded.add((f["sensor"], k, axis))
        if f["kind"] == "spike":
            arr, orig = (g2, gyro) if f["sensor"] == "gyro" else (a2, accel)
            unit = DEG_TO_RAD if f["sensor"] == "gyro" else 1.0
            assert arr[k0, axis] - orig[k0, axis] == pytest.approx(f["size"] * unit, rel=1e-12)
    differs = {("gyro", k, j) for k, j in zip(*np.nonzero(g2 != gyro))}
    differs |= {("accel", k, j) for k, j in zip(*np.nonzero(a2 != accel))}
    assert differs == recorded
    assert (~keep).sum() == sum(f["kind"] == "dropped" for f in faults)


def test_dropped_samples_are_missing_from_the_recording(tmp_path):
    d = _preset_dict()
    d["imu"]["dropped_per_h"] = 300.0
    path = tmp_path / "faulty.yaml"
    path.write_text(yaml.safe_dump(d))
    rec = simulate("figure8", duration_s=120.0, align_s=30.0, imu_rate_hz=200.0, sensor=str(path))
    dropped = [f["t_s"] for f in rec.meta.true_sensor_errors["faults"] if f["kind"] == "dropped"]
    assert len(dropped) >= 3
    t = rec.imu.index.to_numpy()
    assert len(t) == 120 * 200 - len(dropped)
    idx = np.searchsorted(t, np.array(dropped))
    assert np.all(np.abs(t[np.minimum(idx, len(t) - 1)] - np.array(dropped)) > 1e-6)


# ------------------------------------------------------------------------------------------------
# GNSS
# ------------------------------------------------------------------------------------------------
def test_gnss_lever_arm_geometry_is_exact(figure8_ideal):
    rec = figure8_ideal
    gnss = rec.gnss
    truth = rec.truth.loc[gnss.index]
    lever = rec.meta.installation.lever_imu_to_ant_b
    R_nb = rpy_to_R(truth["roll"].to_numpy(), truth["pitch"].to_numpy(), truth["heading"].to_numpy())
    d_e = lla_to_ecef(gnss["lat"].to_numpy(), gnss["lon"].to_numpy(), gnss["h"].to_numpy()) - \
        lla_to_ecef(truth["lat"].to_numpy(), truth["lon"].to_numpy(), truth["h"].to_numpy())
    d_n = np.einsum("kji,kj->ki", R_en(truth["lat"].to_numpy(), truth["lon"].to_numpy()), d_e)
    lever_b = np.einsum("kji,kj->ki", R_nb, d_n)
    assert np.max(np.abs(lever_b - lever)) < 1e-6  # 1 um
    # antenna velocity = time derivative of the antenna's ECEF position, in the antenna's NED frame
    prof = build_profile("figure8", seed=3)
    traj = Trajectory.from_profile(prof, lat0=55.98 * DEG_TO_RAD, lon0=37.18 * DEG_TO_RAD, h0=200.0,
                                   R_vb=rec.meta.installation.R_vb, imu_offset_v=_imu_offset_v(rec))
    t = gnss.index.to_numpy()[150:400:7]
    eps = 1e-3
    *_, r_p = antenna_truth(traj, t + eps, lever)
    *_, r_m = antenna_truth(traj, t - eps, lever)
    v_e_fd = (r_p - r_m) / (2 * eps)
    g = gnss.loc[t]
    v_e = np.einsum("kij,kj->ki", R_en(g["lat"].to_numpy(), g["lon"].to_numpy()),
                    g[["vel_n", "vel_e", "vel_d"]].to_numpy())
    assert np.max(np.abs(v_e - v_e_fd)) < 1e-5
    speed_ant = np.linalg.norm(v_e, axis=1)
    assert np.max(np.abs(speed_ant - np.linalg.norm(truth.loc[t, ["vel_n", "vel_e", "vel_d"]], axis=1))) > 1e-3


def test_gnss_outliers_and_outages_are_recorded(tmp_path):
    d = _preset_dict()
    d["gnss"]["outlier_fraction"] = 0.05
    path = tmp_path / "multipath.yaml"
    path.write_text(yaml.safe_dump(d))
    rec = simulate("demo", duration_s=1000.0, imu_rate_hz=100.0, sensor=str(path), seed=2)
    errs = rec.meta.true_sensor_errors
    outliers = errs["gnss_outliers"]
    assert len(outliers) > 20
    ideal = simulate("demo", duration_s=1000.0, imu_rate_hz=100.0, ideal=True, seed=2)
    # ideal drive: no outages, exact antenna; same trajectory as the noisy one
    assert len(ideal.gnss) == 1001
    g = rec.gnss
    ref = ideal.gnss.loc[g.index]
    err = _ned_error_m(g["lat"].to_numpy(), g["lon"].to_numpy(), g["h"].to_numpy(), ref["lat"].to_numpy(),
                       ref["lon"].to_numpy(), ref["h"].to_numpy())
    t_out = np.array([o["t_s"] for o in outliers])
    is_out = np.isin(g.index.to_numpy(), t_out)
    assert is_out.sum() == len(outliers)
    recorded = np.array([[o["error_n_m"], o["error_e_m"], o["error_d_m"]] for o in outliers])
    assert np.max(np.abs(err[is_out] - recorded)) < 6.0  # the white noise on top: 0.5 m / 1 m sigma
    assert np.all(np.hypot(err[is_out, 0], err[is_out, 1]) > 2.0)
    assert np.max(np.hypot(err[~is_out, 0], err[~is_out, 1])) < 3.5  # 7 sigma of 0.5 m
    # outages: no fixes inside the recorded windows
    windows = errs["gnss_outages"]
    assert len(windows) >= 2
    for w in windows:
        inside = (g.index >= w["start_s"]) & (g.index < w["end_s"])
        assert not inside.any()
    assert len(g) == 1001 - sum(int(np.ceil(w["end_s"]) - np.ceil(w["start_s"])) for w in windows)


def test_preset_validation(tmp_path):
    d = _preset_dict()
    d["gyro"]["arw"] = 1.0
    with pytest.raises(Bins500Error, match="gyro.arw"):
        sensors.sensor_preset_from_dict(d, "x.yaml")
    d = _preset_dict()
    d["gnss"]["fix"] = "great"
    with pytest.raises(Bins500Error):
        sensors.sensor_preset_from_dict(d)
    with pytest.raises(Bins500Error):
        sensors.load_sensor_preset("no-such-preset")
    assert sensors.load_sensor_preset("mems").gyro.white > sensors.load_sensor_preset("bins500").gyro.white


# ------------------------------------------------------------------------------------------------
# command
# ------------------------------------------------------------------------------------------------
def test_simulate_command_writes_a_readable_recording(tmp_path, capsys):
    from bins500_graph.cli.commands import simulate as command
    from bins500_graph.io.mcap import read_recording

    out = tmp_path / "f8.mcap"
    info = command.run(profile="figure8", duration=90.0, align_s=30.0, imu_rate=100.0, gnss_rate=2.0,
                       origin="48.1,11.6,520", seed=1, ideal=False, sensor="bins500", output=out, json_out=True)
    printed = json.loads(capsys.readouterr().out)
    assert printed["imu_sample_count"] == info["imu_sample_count"]
    rec = read_recording(out)
    assert rec.meta.source["profile"] == "figure8"
    # the vehicle's reference point starts at the origin, the IMU origin (truth, alignment point) beside it
    assert rec.truth["lat"].iloc[0] == pytest.approx(rec.meta.alignment["lat_deg"] * DEG_TO_RAD, abs=1e-12)
    assert rec.truth["lat"].iloc[0] == pytest.approx(48.1 * DEG_TO_RAD, abs=3.0 / 6.4e6)
    assert np.allclose(np.diff(rec.gnss.index.to_numpy()), 0.5)
    assert rec.meta.true_sensor_errors["calibration"]["unit"]["serial"] == "DEMO-0001"
    for bad in ("48.1,11.6", "a,b,c", "nan,1,2"):
        with pytest.raises(Bins500Error):
            command.run(profile="figure8", duration=60.0, align_s=30.0, imu_rate=100.0, gnss_rate=1.0,
                        origin=bad, seed=1, ideal=False, sensor="bins500", output=out, json_out=False)
