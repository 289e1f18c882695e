"""Strapdown mechanization against exact scenarios and analytic error theory.

Independent references: a closed-form ideal IMU at rest and in steady eastward flight, the linearised
INS error equations at rest (Titterton & Weston 2004 ch. 12; Groves 2013 sec. 14.2) solved with a
matrix exponential, the classical coning motion in closed form (exact increments) with the coning
error series of each algorithm, and the simulator's truth for a figure-of-eight drive.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from bins500_graph.base import earth
from bins500_graph.strapdown import ned as sd
from bins500_graph.prefilter.stage import decimate
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import IMU_COLUMNS, make_table
from bins500_graph.base.transform import R_en, R_to_quat, quat_to_R, quat_to_rotvec, rpy_to_quat, rpy_to_R
from bins500_graph.base.units import DPH_TO_RPS, MG_TO_MPS2

LAT0, LON0, H0 = 0.95, 0.6, 150.0  # 54.4 deg N
R_NB0 = rpy_to_R(0.01, -0.02, 0.7)
ATOL_STATIONARY_POS_M = 1e-3  # 1 mm over 1 h

G_N, G_D = earth.gravity_normal(LAT0, H0)
F_N_REST = -np.array([G_N, 0.0, G_D])  # specific force of a point at rest [m/s^2], NED
OMEGA_IE_N = np.array(earth.earth_rate_n(LAT0))
R_M0, R_N0 = earth.radii(LAT0)


def _nav0(R_nb=R_NB0, vel_n=(0.0, 0.0, 0.0)):
    return sd.nav_state(LAT0, LON0, H0, vel_n, R_to_quat(R_nb))


def _constant_imu(omega_b, f_b, rate_hz, n):
    """Exact increments of constant body rate [rad/s] and specific force [m/s^2]."""
    dt = np.full(n, 1.0 / rate_hz)
    return np.tile(omega_b / rate_hz, (n, 1)), np.tile(f_b / rate_hz, (n, 1)), dt


def _run(nav0, dtheta, dv, dt, method):
    out = np.empty((len(dt), sd.NAV_SIZE))
    sd.propagate(nav0, dtheta, dv, dt, sd.METHOD_IDS[method], dtheta[0], dv[0], out)
    return out


def _north_east_m(nav, lat=LAT0, lon=LON0):
    return (nav[:, sd.NAV_LAT] - lat) * (R_M0 + H0), (nav[:, sd.NAV_LON] - lon) * (R_N0 + H0) * np.cos(lat)


# ---------------------------------------------------------------------------------------------
# stationary and steady-flight scenarios with constant, exact increments


@pytest.mark.parametrize("method", sd.METHODS)
def test_stationary_ideal_imu_stays_put_for_one_hour(method):
    rate_hz, n = 100.0, 360_000
    dtheta, dv, dt = _constant_imu(R_NB0.T @ OMEGA_IE_N, R_NB0.T @ F_N_REST, rate_hz, n)
    nav0 = _nav0()
    nav0_copy = nav0.copy()
    out = _run(nav0, dtheta, dv, dt, method)
    np.testing.assert_array_equal(nav0, nav0_copy)  # input untouched
    north, east = _north_east_m(out)
    assert np.max(np.hypot(north, east)) < ATOL_STATIONARY_POS_M
    assert np.max(np.abs(out[:, sd.NAV_H] - H0)) < 1e-2  # vertical channel: unstable, still < 1 cm
    assert np.max(np.abs(out[:, sd.NAV_VEL])) < 1e-5
    q_err = np.abs(np.abs(np.sum(out[:, sd.NAV_Q] * nav0[sd.NAV_Q], axis=1)) - 1.0)
    assert q_err.max() < 1e-12


@pytest.mark.parametrize("method", ["two_sample", "high_order"])
def test_steady_eastward_motion_along_a_parallel(method):
    """Constant NED velocity east at constant height: lat stays, lon grows linearly (transport rate,
    Coriolis and the n-frame rotation all exercised; the increments are constant and exact)."""
    speed, rate_hz, n = 25.0, 100.0, 60_000  # 10 min
    vel_n = np.array([0.0, speed, 0.0])
    w_en = np.array(earth.transport_rate_n(LAT0, H0, 0.0, speed))
    # body fixed in n: omega_ib_b = R_bn (omega_ie + omega_en); dv/dt = 0 -> f = (2 w_ie + w_en) x v - g
    R_nb = rpy_to_R(0.0, 0.0, np.pi / 2)
    f_n = np.cross(2.0 * OMEGA_IE_N + w_en, vel_n) + F_N_REST
    dtheta, dv, dt = _constant_imu(R_nb.T @ (OMEGA_IE_N + w_en), R_nb.T @ f_n, rate_hz, n)
    out = _run(_nav0(R_nb, vel_n), dtheta, dv, dt, method)
    t = np.arange(1, n + 1) / rate_hz
    north, _ = _north_east_m(out)
    east_err = (out[:, sd.NAV_LON] - LON0 - speed * t / ((R_N0 + H0) * np.cos(LAT0))) * (R_N0 + H0) * np.cos(LAT0)
    assert np.max(np.abs(north)) < 1e-3
    assert np.max(np.abs(east_err)) < 1e-3
    assert np.max(np.abs(out[:, sd.NAV_VEL] - vel_n)) < 1e-5
    att_err = quat_to_rotvec(_quat_error(out, R_nb))
    assert np.max(np.linalg.norm(att_err, axis=1)) < 1e-9


def _quat_error(out, R_nb_true):
    """Attitude error quaternion q_est * q_true^-1 (n frame), shape (k, 4)."""
    return R_to_quat(quat_to_R(out[:, sd.NAV_Q]) @ R_nb_true.T)


# ---------------------------------------------------------------------------------------------
# Schuler oscillation and error growth against the linearised error equations


def _error_model_at_rest(accel_bias_n, gyro_drift_n, t_s):
    """Horizontal INS error [dr_n, dr_e, dv_n, dv_e, psi_n, psi_e, psi_d] at rest (vertical excluded).

    phi-angle model: R_nb_est = (I - [psi x]) R_nb; d(psi)/dt = -eps_n - omega_ie x psi + d(omega_in),
    d(dv)/dt = -psi x f_n + b_n - 2 omega_ie x dv (Titterton & Weston 2004 ch. 12, phi-angle form).
    """
    g = -F_N_REST[2]
    om = earth.OMEGA_IE
    s, c = np.sin(LAT0), np.cos(LAT0)
    r_m, r_n = R_M0 + H0, R_N0 + H0
    F = np.zeros((8, 8))  # last state: constant 1 carrying the forcing terms
    # position
    F[0, 2] = F[1, 3] = 1.0
    # velocity: -psi x f = (g psi_e, -g psi_n, 0); Coriolis -2 omega_ie x dv
    F[2, 5], F[2, 3], F[2, 7] = g, -2.0 * om * s, accel_bias_n[0]
    F[3, 4], F[3, 2], F[3, 7] = -g, 2.0 * om * s, accel_bias_n[1]
    # attitude
    F[4, 5], F[4, 0], F[4, 3], F[4, 7] = -om * s, -om * s / r_m, 1.0 / r_n, -gyro_drift_n[0]
    F[5, 4], F[5, 6], F[5, 2], F[5, 7] = om * s, om * c, -1.0 / r_m, -gyro_drift_n[1]
    F[6, 5], F[6, 0], F[6, 3], F[6, 7] = -om * c, -om * c / r_m, -np.tan(LAT0) / r_n, -gyro_drift_n[2]
    x0 = np.zeros(8)
    x0[7] = 1.0
    step = expm(F * (t_s[1] - t_s[0]))
    out = np.empty((len(t_s), 7))
    x = x0 if t_s[0] == 0.0 else expm(F * t_s[0]) @ x0
    for i in range(len(t_s)):
        out[i] = x[:7]
        x = step @ x
    return out


def _free_inertial_with_height_aiding(accel_bias_n, gyro_drift_n, rate_hz, duration_s, chunk_s=10.0):
    """Stationary IMU with biases; height and vertical velocity reset to truth every chunk.

    The free-inertial vertical channel diverges (time constant ~570 s) and would couple into the east
    channel through Coriolis; resetting it between `propagate` calls is ideal height aiding, leaving the
    horizontal channels free-inertial.  Returns t_s and the states after each sample.
    """
    n = int(round(duration_s * rate_hz))
    omega_b = R_NB0.T @ (OMEGA_IE_N + gyro_drift_n)
    f_b = R_NB0.T @ (F_N_REST + accel_bias_n)
    dtheta, dv, dt = _constant_imu(omega_b, f_b, rate_hz, n)
    out = np.empty((n, sd.NAV_SIZE))
    nav = _nav0()
    chunk = int(round(chunk_s * rate_hz))
    prev_dtheta, prev_dv = dtheta[0].copy(), dv[0].copy()
    for start in range(0, n, chunk):
        block = slice(start, min(start + chunk, n))
        sd.propagate(nav, dtheta[block], dv[block], dt[block], sd.METHOD_IDS["two_sample"],
                     prev_dtheta, prev_dv, out[block])
        nav = out[block.stop - 1].copy()
        nav[sd.NAV_H], nav[5] = H0, 0.0
        prev_dtheta, prev_dv = dtheta[block.stop - 1], dv[block.stop - 1]
    return np.arange(1, n + 1) / rate_hz, out


def _zero_crossings(t, y):
    idx = np.nonzero(np.sign(y[:-1]) * np.sign(y[1:]) < 0)[0]
    return t[idx] - y[idx] * (t[idx + 1] - t[idx]) / (y[idx + 1] - y[idx])


def test_schuler_period_and_error_growth_from_accelerometer_bias():
    bias = 0.1 * MG_TO_MPS2  # 1e-4 g north
    accel_bias_n = np.array([bias, 0.0, 0.0])
    t, out = _free_inertial_with_height_aiding(accel_bias_n, np.zeros(3), rate_hz=10.0, duration_s=4 * 3600.0)
    north, east = _north_east_m(out)

    # period from the zero crossings of the north velocity error (Foucault modulation keeps them at
    # k pi / w with w = sqrt(w_s^2 + (Omega sin L)^2) for the stationary error equations)
    crossings = _zero_crossings(t, out[:, 3])
    assert len(crossings) >= 5
    period_s = 2.0 * np.mean(np.diff(crossings))
    w_s = np.sqrt(-F_N_REST[2] / (R_M0 + H0))
    w_f = earth.OMEGA_IE * np.sin(LAT0)
    assert period_s == pytest.approx(2 * np.pi / np.sqrt(w_s ** 2 + w_f ** 2), rel=5e-4)
    assert period_s / 60.0 == pytest.approx(84.4, rel=5e-3)

    # short-time theory: dr_n = b / w_s^2 (1 - cos w_s t), first hour (Foucault mixing ~2 %)
    first_hour = t <= 3600.0
    simple = bias / w_s ** 2 * (1.0 - np.cos(w_s * t[first_hour]))
    assert np.max(np.abs(north[first_hour] - simple)) < 0.02 * simple.max()

    # full linearised error model over 4 h, Earth-rate coupling included
    ref = _error_model_at_rest(accel_bias_n, np.zeros(3), t[::600])
    amplitude = np.max(np.abs(ref[:, 0]))
    assert np.max(np.abs(north[::600] - ref[:, 0])) < 1e-3 * amplitude
    assert np.max(np.abs(east[::600] - ref[:, 1])) < 1e-3 * amplitude


def test_error_growth_from_east_gyro_drift():
    drift = 0.01 * DPH_TO_RPS
    gyro_drift_n = np.array([0.0, drift, 0.0])
    t, out = _free_inertial_with_height_aiding(np.zeros(3), gyro_drift_n, rate_hz=10.0, duration_s=2 * 3600.0)
    north, east = _north_east_m(out)
    w_s = np.sqrt(-F_N_REST[2] / (R_M0 + H0))

    # short-time theory (Groves 2013 sec. 14.2.3): dr_n = -R eps (t - sin(w_s t) / w_s); the sign:
    # a positive east drift tilts the computed frame so that gravity leaks into -north
    first_hour = t <= 3600.0
    simple = -(R_M0 + H0) * drift * (t[first_hour] - np.sin(w_s * t[first_hour]) / w_s)
    assert np.max(np.abs(north[first_hour] - simple)) < 0.03 * np.abs(simple).max()

    ref = _error_model_at_rest(np.zeros(3), gyro_drift_n, t[::600])
    scale = np.max(np.abs(ref[:, :2]))
    assert np.max(np.abs(north[::600] - ref[:, 0])) < 1e-3 * scale
    assert np.max(np.abs(east[::600] - ref[:, 1])) < 1e-3 * scale


# ---------------------------------------------------------------------------------------------
# classical coning: exact increments, exact attitude R_nb(t) = R_ni(t) R_ib(t)


def _cone_R(a, omega, t):
    """Attitude of the classical coning motion q(t) = [cos a/2, sin a/2 cos wt, sin a/2 sin wt, 0]."""
    t = np.asarray(t, dtype=float)
    q = np.stack([np.full_like(t, np.cos(a / 2)), np.sin(a / 2) * np.cos(omega * t),
                  np.sin(a / 2) * np.sin(omega * t), np.zeros_like(t)], axis=-1)
    return quat_to_R(q)


def _R_nb_coning(a, omega, t):
    """Exact R_nb(t) of an IMU at rest on the rotating Earth performing classical coning."""
    ang = earth.OMEGA_IE * np.asarray(t, dtype=float)
    R_ei = np.zeros(ang.shape + (3, 3))  # Rz(Omega t)^T
    R_ei[..., 0, 0] = R_ei[..., 1, 1] = np.cos(ang)
    R_ei[..., 0, 1], R_ei[..., 1, 0] = np.sin(ang), -np.sin(ang)
    R_ei[..., 2, 2] = 1.0
    R_en0 = R_en(LAT0, LON0)
    C0 = _cone_R(a, omega, 0.0)
    return R_en0.T @ R_ei @ R_en0 @ R_NB0 @ C0.T @ _cone_R(a, omega, t)


def _coning_increments(a, omega, rate_hz, n):
    T = 1.0 / rate_hz
    t1 = np.arange(n) * T
    t2 = t1 + T
    # body rate [-w sin a sin wt, w sin a cos wt, -2 w sin^2(a/2)] integrated in closed form
    dtheta = np.stack([np.sin(a) * (np.cos(omega * t2) - np.cos(omega * t1)),
                       np.sin(a) * (np.sin(omega * t2) - np.sin(omega * t1)),
                       np.full(n, -2.0 * np.sin(a / 2) ** 2 * omega * T)], axis=-1)
    # dv = integral of R_bn(t) f_n (IMU at rest): Gauss-Legendre, 6 nodes per sample
    nodes, weights = np.polynomial.legendre.leggauss(6)
    dv = np.zeros((n, 3))
    for x, w in zip(nodes, weights):
        R_nb = _R_nb_coning(a, omega, t1 + 0.5 * T * (x + 1.0))
        dv += 0.5 * T * w * np.einsum("kji,j->ki", R_nb, F_N_REST)
    return t2, dtheta, dv, np.full(n, T)


def _coning_drift_theory(a, omega, T):
    """Coning drift rate [rad/s] of each method (second-order coning error series).

    Classical coning: dtheta_i x dtheta_j = B^2 sin((j - i) x) along the cone axis, x = omega T,
    B = 2 omega sin(a) sin(x/2) / omega; exact per-sample coning B^2 (x - sin x) / (8 sin^2(x/2)).
    """
    x = omega * T
    B2 = 4.0 * np.sin(a) ** 2 * np.sin(x / 2) ** 2
    exact = (x - np.sin(x)) / (8.0 * np.sin(x / 2) ** 2)
    return {"rate": B2 * exact / T,  # ~ omega^3 sin^2 a T^2 / 12
            "two_sample": B2 * (exact - np.sin(x) / 12.0) / T,  # ~ omega^5 sin^2 a T^4 / 60
            "high_order": B2 * (exact - 7.0 / 60.0 * np.sin(x) + np.sin(2 * x) / 60.0) / T}  # ~ x^7/280


def test_coning_orders_the_methods_as_theory_says():
    a, omega, rate_hz, duration_s = 0.05, 2 * np.pi * 5.0, 100.0, 20.0
    n = int(duration_s * rate_hz)
    t, dtheta, dv, dt = _coning_increments(a, omega, rate_hz, n)
    R_true = _R_nb_coning(a, omega, t)
    nav0 = sd.nav_state(LAT0, LON0, H0, np.zeros(3), R_to_quat(_R_nb_coning(a, omega, 0.0)))
    cone_axis_n = R_NB0 @ _cone_R(a, omega, 0.0).T @ np.array([0.0, 0.0, 1.0])
    theory = _coning_drift_theory(a, omega, 1.0 / rate_hz)
    drift, vel_err = {}, {}
    for method in sd.METHODS:
        out = np.empty((n, sd.NAV_SIZE))
        sd.propagate(nav0, dtheta, dv, dt, sd.METHOD_IDS[method], np.zeros((2, 3)), np.zeros((2, 3)), out)
        psi_n = quat_to_rotvec(R_to_quat(quat_to_R(out[:, sd.NAV_Q]) @ np.swapaxes(R_true, 1, 2)))
        drift[method] = abs(np.polyfit(t, psi_n @ cone_axis_n, 1)[0])
        vel_err[method] = np.max(np.linalg.norm(out[:, sd.NAV_VEL], axis=1))
    assert drift["rate"] == pytest.approx(theory["rate"], rel=0.01)
    assert drift["two_sample"] == pytest.approx(theory["two_sample"], rel=0.01)
    # third-order (Bortz) terms the algorithms leave out show at this level
    assert drift["high_order"] == pytest.approx(theory["high_order"], rel=0.05)
    assert drift["rate"] > 20 * drift["two_sample"] > 20 * 20 * drift["high_order"]
    # the IMU at rest under coning is a sculling motion for the gravity reaction
    assert vel_err["rate"] > 5 * vel_err["two_sample"] > 5 * 5 * vel_err["high_order"]


# ---------------------------------------------------------------------------------------------
# chunked calls, decimation, API checks


def _random_motion_imu(rate_hz, n, seed):
    """Constant-plus-random increments (not physical, but exercises every term)."""
    rng = np.random.default_rng(seed)
    dtheta = (R_NB0.T @ OMEGA_IE_N) / rate_hz + rng.normal(0.0, 2e-4, (n, 3))
    dv = (R_NB0.T @ F_N_REST) / rate_hz + rng.normal(0.0, 2e-3, (n, 3))
    return dtheta, dv, np.full(n, 1.0 / rate_hz)


@pytest.mark.parametrize("method", sd.METHODS)
def test_chunked_propagation_equals_one_call(method):
    dtheta, dv, dt = _random_motion_imu(200.0, 1000, seed=1)
    nav0 = _nav0(vel_n=(3.0, -2.0, 0.1))
    hist0 = np.zeros((2, 3))
    whole = np.empty((1000, sd.NAV_SIZE))
    sd.propagate(nav0, dtheta, dv, dt, sd.METHOD_IDS[method], hist0, hist0, whole)
    parts = np.empty((1000, sd.NAV_SIZE))
    split = 377
    sd.propagate(nav0, dtheta[:split], dv[:split], dt[:split], sd.METHOD_IDS[method], hist0, hist0, parts[:split])
    # two_sample needs one previous sample, high_order two
    sd.propagate(parts[split - 1].copy(), dtheta[split:], dv[split:], dt[split:], sd.METHOD_IDS[method],
                 dtheta[split - 2:split], dv[split - 2:split], parts[split:])
    np.testing.assert_array_equal(parts, whole)
    if method != "high_order":
        one_row = np.empty((1000 - split, sd.NAV_SIZE))
        sd.propagate(parts[split - 1].copy(), dtheta[split:], dv[split:], dt[split:], sd.METHOD_IDS[method],
                     dtheta[split - 1], dv[split - 1], one_row)
        np.testing.assert_array_equal(one_row, whole[split:])


def _imu_table(dtheta, dv, dt, t0_s=0.0):
    t_s = t0_s + np.cumsum(dt)
    cols = {"dt": dt}
    for i, axis in enumerate("xyz"):
        cols[f"dtheta_{axis}"] = dtheta[:, i]
    for i, axis in enumerate("xyz"):
        cols[f"dv_{axis}"] = dv[:, i]
    return make_table(t_s, cols, t0_ns=123)


def test_decimation_preserves_totals_and_times():
    dtheta, dv, dt = _random_motion_imu(1000.0, 10_007, seed=2)
    imu = _imu_table(dtheta, dv, dt)
    for rate_hz in (500.0, 200.0, 100.0):
        dec = decimate(imu, rate_hz)
        ratio = int(1000 / rate_hz)
        n_used = len(dec) * ratio
        assert len(dec) == 10_007 // ratio
        assert list(dec.columns) == list(IMU_COLUMNS)
        np.testing.assert_allclose(dec.to_numpy().sum(axis=0), imu.to_numpy()[:n_used].sum(axis=0),
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(dec["dt"].to_numpy(), 1.0 / rate_hz, rtol=1e-12)
        np.testing.assert_array_equal(dec.index.to_numpy(), imu.index.to_numpy()[ratio - 1:n_used:ratio])
        assert dec.attrs["t0_ns"] == 123
    with pytest.raises(Bins500Error, match="not an integer"):
        decimate(imu, 300.0)


def test_integrate_table_and_start_time():
    rate_hz, n = 100.0, 6000
    dtheta, dv, dt = _constant_imu(R_NB0.T @ OMEGA_IE_N, R_NB0.T @ F_N_REST, rate_hz, n)
    imu = _imu_table(dtheta, dv, dt, t0_s=5.0)
    traj = sd.integrate(imu, _nav0(), method="two_sample", t_start=10.0)
    assert list(traj.columns) == list(sd.TRAJECTORY_COLUMNS)
    assert traj.index[0] == pytest.approx(10.0)
    assert traj.index[1] == pytest.approx(10.01)
    assert len(traj) == n - 500 + 1
    roll, pitch, heading = traj[["roll", "pitch", "heading"]].to_numpy()[-1]
    assert (roll, pitch, heading) == pytest.approx((0.01, -0.02, 0.7), abs=1e-9)
    assert traj.attrs["t0_ns"] == 123
    with pytest.raises(Bins500Error, match="unknown strapdown method"):
        sd.integrate(imu, _nav0(), method="euler")
    with pytest.raises(Bins500Error, match="unit quaternion"):
        sd.nav_state(LAT0, LON0, H0, [0, 0, 0], [1.0, 0.1, 0.0, 0.0])


# ---------------------------------------------------------------------------------------------
# replay of the simulator's ideal IMU


@pytest.fixture(scope="module")
def figure8_ideal(drive_factory):
    return drive_factory("figure8", duration_s=600, imu_rate_hz=1000, ideal=True, seed=0)


def _replay_h_rms(rec, imu, method="two_sample"):
    truth = rec.truth
    t0 = float(truth.index[0])
    row = truth.iloc[0]
    nav0 = sd.nav_state(row["lat"], row["lon"], row["h"], row[["vel_n", "vel_e", "vel_d"]].to_numpy(float),
                        rpy_to_quat(row["roll"], row["pitch"], row["heading"]))
    traj = sd.integrate(imu, nav0, method=method, t_start=t0)
    t_traj = traj.index.to_numpy()
    t_truth = truth.index.to_numpy()
    idx = np.clip(np.searchsorted(t_traj, t_truth), 0, len(t_traj) - 1)
    matched = np.abs(t_traj[idx] - t_truth) < 1e-6
    assert matched.mean() > 0.99
    est = traj.iloc[idx[matched]]
    ref = truth.iloc[np.nonzero(matched)[0]]
    d_n, d_e = earth.horizontal_error_wgs84(est["lat"].to_numpy(), est["lon"].to_numpy(),
                                            ref["lat"].to_numpy(), ref["lon"].to_numpy(), ref["h"].to_numpy())
    return float(np.sqrt(np.mean(d_n ** 2 + d_e ** 2)))


@pytest.mark.xdist_group("strapdown_figure8")
@pytest.mark.parametrize("method", ["two_sample", "high_order"])
def test_figure8_ideal_imu_replays_within_a_third_of_a_mm(figure8_ideal, method):
    # measured 0.035 mm (two_sample) and 0.029 mm (high_order) horizontal RMS over 10 min: bound 10x
    assert _replay_h_rms(figure8_ideal, figure8_ideal.imu, method) < 3.5e-4


@pytest.mark.xdist_group("strapdown_figure8")
def test_figure8_decimated_to_200_hz_still_replays(figure8_ideal):
    imu_200 = decimate(figure8_ideal.imu, 200.0)
    assert _replay_h_rms(figure8_ideal, imu_200, "two_sample") < 0.01  # measured 0.4 mm
