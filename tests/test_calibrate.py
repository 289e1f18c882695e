"""bins500 calibrate: composition of corrections, the observability gate, simulated drives, crash safety."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

import gtsam  # a core dependency: a broken install fails here, never skips

from bins500_graph.calibration.posterior import bias_mean_sd  # noqa: E402
from bins500_graph.calibration.compose import compose_triad, refine_calibration
from bins500_graph.calibration.model import MISALIGN_PAIRS, TriadCalibration  # noqa: E402
from bins500_graph.calibration.file import (calibration_from_dict, demo_factory_path, flat_parameters,  # noqa: E402
                                            load_calibration, load_demo_factory)
from bins500_graph.io.mcap import write_recording  # noqa: E402
from bins500_graph.calibration.observability import GatingRule, gate  # noqa: E402
from bins500_graph.sim.simulate import simulate  # noqa: E402
from conftest import read_valid_summary  # noqa: E402  (tests/ is on sys.path)

IMU_RATE_HZ = 200.0  # the demo acceptance runs at 1 kHz; 200 Hz keeps the test short
ATOL_COMPOSE = 1e-15  # exact algebra, float round-off only
HORIZONTAL_GYRO_BIAS_TOL_DPH = 0.02
Z_GYRO_SCALE_SD_TARGET_PPM = 50.0
N_SIGMA = 3.0


def _random_triad(rng, size=1e-3):
    misalign = np.zeros((3, 3))
    for (i, j), v in zip(MISALIGN_PAIRS, rng.normal(0, size, 6)):
        misalign[i, j] = v
    return TriadCalibration(bias=rng.normal(0, 1e-5, 3), scale=rng.normal(0, size, 3), misalign=misalign,
                            bias_temp=rng.normal(0, 1e-7, 3), scale_temp=rng.normal(0, 1e-6, 3))


# ------------------------------------------------------------------------------------------------
# composition (C1)


def test_composition_is_exact():
    """raw made with the composed calibration, calibrated with the factory one, is (I + dE) u + r h."""
    rng = np.random.default_rng(0)
    factory = _random_triad(rng)
    dE = rng.normal(0, 5e-4, (3, 3))
    r = rng.normal(0, 1e-5, 3)
    new = compose_triad(factory, dE, r)
    u = rng.normal(0, 1e-2, (50, 3))
    dt = np.full(50, 0.01)
    raw = new.raw_from_true(u, dt)
    y = factory.true_from_raw(raw, dt)
    assert np.allclose(y, u @ (np.eye(3) + dE).T + r * dt[:, None], rtol=0, atol=ATOL_COMPOSE)
    inv_new = np.linalg.inv(np.eye(3) + new.error_matrix())
    inv_seq = np.linalg.inv(np.eye(3) + dE) @ np.linalg.inv(np.eye(3) + factory.error_matrix())
    assert np.allclose(inv_new, inv_seq, rtol=0, atol=ATOL_COMPOSE)
    assert np.array_equal(new.bias_temp, factory.bias_temp) and np.array_equal(new.scale_temp, factory.scale_temp)


def test_refine_changes_only_accepted_parameters():
    factory = load_demo_factory()
    refined = refine_calibration(factory, {"gyro_scale_z_ppm": 120.0, "gyro_bias_x_dph": 0.25},
                                 {"gyro_scale_z_ppm": 20.0, "gyro_bias_x_dph": 0.01})
    f, r = flat_parameters(factory), flat_parameters(refined)
    changed = {n for n in f if f[n] != r[n]}
    assert changed == {"gyro_scale_z_ppm", "gyro_bias_x_dph"}
    # (1 + s_f)(1 + ds) - 1 and b_f + (I + E_f) r
    s_f = 450e-6
    assert r["gyro_scale_z_ppm"] == pytest.approx(((1 + s_f) * (1 + 120e-6) - 1) * 1e6, abs=1e-6)
    assert r["gyro_bias_x_dph"] == pytest.approx(1.5 + (1 + 320e-6) * 0.25, abs=1e-4)  # misalign terms 0 (r_y, r_z = 0)
    assert refined.sd["gyro_scale_z_ppm"] == 20.0 and refined.sd["gyro_scale_x_ppm"] == factory.sd["gyro_scale_x_ppm"]


# ------------------------------------------------------------------------------------------------
# the gate


def _posterior(H, R_sd, prior_sd):
    info = H.T @ H / R_sd ** 2 + np.diag(1.0 / np.asarray(prior_sd) ** 2)
    return np.linalg.inv(info)


def test_gate_bias_scale_tradeoff():
    """A level drive sees db_z + g ds_z only: the scale passes the sigma ratio but is not refined."""
    g_mg = 9.80665e3 * 1e-6  # mg per ppm of accelerometer scale at 1 g
    names = ["accel_bias_z_mg", "accel_scale_z_ppm", "gyro_bias_x_dph"]
    prior = np.array([0.2, 200.0, 0.2])
    H = np.array([[1.0, g_mg, 0.0], [0.0, 0.0, 1.0]])
    cov = _posterior(H, 0.001, prior)
    v = gate(names, cov, prior, GatingRule())
    assert not v["accel_bias_z_mg"].observable and "not observable" in v["accel_bias_z_mg"].reason
    assert v["accel_scale_z_ppm"].sd_ratio < 0.5
    assert not v["accel_scale_z_ppm"].observable
    assert "accel_bias_z_mg" in v["accel_scale_z_ppm"].reason and "correlated" in v["accel_scale_z_ppm"].reason
    assert v["accel_scale_z_ppm"].correlated_with[0][0] == "accel_bias_z_mg"
    assert abs(v["accel_scale_z_ppm"].correlated_with[0][1]) > 0.99
    assert v["gyro_bias_x_dph"].observable and v["gyro_bias_x_dph"].sd_ratio < 0.01
    d = v["accel_scale_z_ppm"].to_dict()
    assert set(d) >= {"observable", "reason", "sd_ratio", "correlated_with"}


def test_gate_keeps_correlated_pair_of_observables():
    names = ["a", "b"]
    prior = np.array([1.0, 1.0])
    cov = np.array([[0.04, 0.038], [0.038, 0.04]])  # both ratio 0.2, correlation 0.95
    v = gate(names, cov, prior, GatingRule())
    assert v["a"].observable and v["b"].observable


def test_gate_rejects_a_pair_that_trades_off():
    """The rtklib signature: z bias and z scale both 'observable' alone, correlated -0.9999."""
    names = ["accel_bias_z_mg", "accel_scale_z_ppm", "gyro_bias_x_dph"]
    prior = np.array([20.0, 20000.0, 1.0])
    sd = np.array([9.8, 9662.0, 0.1])
    corr = np.array([[1.0, -0.9999, 0.0], [-0.9999, 1.0, 0.0], [0.0, 0.0, 1.0]])
    v = gate(names, corr * np.outer(sd, sd), prior, GatingRule())
    assert not v["accel_bias_z_mg"].observable and not v["accel_scale_z_ppm"].observable
    assert "trades off with accel_scale_z_ppm" in v["accel_bias_z_mg"].reason
    assert v["gyro_bias_x_dph"].observable


def test_gate_rejects_a_correction_outside_the_prior():
    """Step 4: an estimate far outside its prior is not refined; the statistic is |x| / sqrt(P0 - P)."""
    names = ["gyro_scale_y_ppm", "gyro_scale_x_ppm", "gyro_bias_z_dph"]
    prior = np.array([20000.0, 20000.0, 1000.0])
    H = np.eye(3)
    cov = _posterior(H, np.array([8000.0, 9000.0, 20.0]), prior)  # well observed, all sd ratio < 0.5
    rng = np.random.default_rng(4)
    spread = np.sqrt(prior ** 2 - np.diag(cov))
    est = np.array([219189.0, 0.5 * spread[1], rng.normal(0.0, spread[2])])  # rtklib's +22 % gyro y scale
    v = gate(names, cov, prior, GatingRule(), estimate=est)
    y = v["gyro_scale_y_ppm"]
    assert not y.observable and "sigma outside the factory prior (inconsistent)" in y.reason
    z = float(y.reason.split("correction ")[1].split(" sigma")[0])
    assert z == pytest.approx(219189.0 / spread[0], abs=0.05)
    assert v["gyro_scale_x_ppm"].observable and v["gyro_bias_z_dph"].observable
    # without estimates step 4 is skipped; a looser threshold lets the +22 % through
    assert gate(names, cov, prior, GatingRule())["gyro_scale_y_ppm"].observable
    assert gate(names, cov, prior, GatingRule(max_prior_sigma=20.0), estimate=est)["gyro_scale_y_ppm"].observable


def test_bias_mean_sd_limits():
    s, tau = 0.01, 1800.0
    assert bias_mean_sd(s, tau, 1e-3 * tau) == pytest.approx(s, rel=1e-3)
    assert bias_mean_sd(s, tau, 1e4 * tau) == pytest.approx(s * np.sqrt(2 * tau / (1e4 * tau)), rel=1e-3)
    # Monte Carlo of the exact discrete process
    rng = np.random.default_rng(3)
    dt, T, n_mc = 10.0, 3600.0, 4000
    phi = np.exp(-dt / tau)
    b = rng.normal(0, s, n_mc)
    acc = np.zeros(n_mc)
    n = int(T / dt)
    for _ in range(n):
        b = phi * b + s * np.sqrt(1 - phi ** 2) * rng.standard_normal(n_mc)
        acc += b
    assert np.std(acc / n) == pytest.approx(bias_mean_sd(s, tau, T), rel=0.06)


# ------------------------------------------------------------------------------------------------
# simulated drives through the command


def _calibrate_cli(tmp, rec_path, refined, run_dir, force=False):
    from bins500_graph.cli.commands.calibrate import run

    run(recording=rec_path, calib=demo_factory_path(), output=refined, config=None, force=force, out=run_dir,
        json_out=False)
    return read_valid_summary(run_dir)


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("calib_demo")
    rec = simulate("demo", duration_s=1800.0, imu_rate_hz=IMU_RATE_HZ, seed=1)
    path = tmp / "demo.mcap"
    write_recording(path, rec)
    summary = _calibrate_cli(tmp, path, tmp / "refined.yaml", tmp / "run")
    return tmp, path, summary


def test_demo_summary_layout_and_provenance(demo_run):
    tmp, path, s = demo_run
    cal = s["calibration"]
    assert set(cal) == set(flat_parameters(load_demo_factory()))
    for name, e in cal.items():
        assert set(e) >= {"factory", "refined", "sd", "truth", "observable", "reason", "sd_ratio", "correlated_with"}
        assert e["truth"] is not None
        if not e["observable"]:
            assert e["refined"] == e["factory"], name
    for key in ("forward", "smoothed"):
        assert set(s[key]) >= {"pos_rms_h_m", "vel_rms_h_mps", "heading_rms_deg", "outage"}
    assert s["smoothed"]["pos_rms_h_m"] < s["forward"]["pos_rms_h_m"]
    assert set(s["timing_s"]) >= {"read", "prefilter", "forward", "smoother", "posterior", "calibrate", "total"}
    assert all(s["timing_s"][k] > 0 for k in ("read", "prefilter", "forward", "smoother", "posterior", "calibrate"))
    assert s["solver"]["ok"] and s["solver"]["iterations"] > 0 and s["solver"]["final_error"] < s["solver"]["initial_error"]
    assert 0.2 < s["consistency"]["smoothed_nees_mean"] < 5.0
    assert s["peak_rss_mb"] > 0 and s["reference"] == "truth"
    for name in ("smoothed_trajectory", "smoothed_bias", "smoothed_calibration", "smoothed_residuals",
                 "solver_log", "forward_trajectory", "calibration"):
        assert len(pd.read_parquet(tmp / "run" / f"{name}.parquet")) > 0
    table = pd.read_parquet(tmp / "run" / "calibration.parquet")
    assert set(table.index) == set(cal) and table["observable"].sum() == sum(e["observable"] for e in cal.values())
    refined = load_calibration(tmp / "refined.yaml")
    prov = refined.provenance
    assert prov["kind"] == "refined" and prov["created_utc"] and prov["software"].startswith("bins500-graph")
    assert prov["source_recording_sha256"] == s["recording"]["sha256"]
    assert len(prov["parent_calibration_sha256"]) == 64 and len(prov["config_sha256"]) == 64
    assert prov["solver"]["ok"] is True
    assert refined.observability["gyro_scale_x_ppm"]["reason"]


def test_demo_observable_parameters_within_3_sigma(demo_run):
    _, _, s = demo_run
    observable = {n: e for n, e in s["calibration"].items() if e["observable"]}
    assert "gyro_bias_x_dph" in observable and "gyro_bias_y_dph" in observable
    for name, e in observable.items():
        assert abs(e["refined"] - e["truth"]) < N_SIGMA * e["sd"], (name, e)
    # pitfall 7: the accelerometer z scale never passes alone (it trades off with the z bias)
    assert not s["calibration"]["accel_scale_z_ppm"]["observable"]
    assert not s["calibration"]["gyro_scale_x_ppm"]["observable"]


def test_demo_z_gyro_scale_sigma(demo_run):
    _, _, s = demo_run
    e = s["calibration"]["gyro_scale_z_ppm"]
    assert e["sd_ratio"] * 100.0 <= Z_GYRO_SCALE_SD_TARGET_PPM


def test_refined_file_feeds_the_forward_command(demo_run, tmp_path):
    from bins500_graph.cli.commands.forward import run as forward_run

    tmp, path, _ = demo_run
    forward_run(recording=path, config=None, calib=tmp / "refined.yaml", model="phi", no_gnss=False, init=None,
                method=None, imu_rate=None, out=tmp_path / "fwd", json_out=False)
    s = read_valid_summary(tmp_path / "fwd")
    assert s["calibration_file"] == str(tmp / "refined.yaml")
    # measured 2026-12-18: 0.245 m with the refined file, 0.244 m with the factory one (GNSS-aided: the fixes
    # dominate; the gain shows in outages, tested elsewhere); the refined file must not make it worse
    factory = demo_run[2]["forward"]["pos_rms_h_m"]
    assert np.isfinite(s["forward"]["pos_rms_h_m"]) and s["forward"]["pos_rms_h_m"] < min(0.5, 1.05 * factory)


def test_existing_file_refused_with_exit_code_3(demo_run):
    from bins500_graph.base.errors import Bins500Error

    tmp, path, _ = demo_run
    before = (tmp / "refined.yaml").read_bytes()
    with pytest.raises(Bins500Error) as err:
        _calibrate_cli(tmp, path, tmp / "refined.yaml", tmp / "run2")
    assert err.value.exit_code == 3 and "\n" not in str(err.value)
    assert (tmp / "refined.yaml").read_bytes() == before


def _drive_effective_gyro_bias_dph(rec):
    """The constant gyro bias a file can hold for this drive: the true bias at the reference temperature,
    plus the drive mean of the Gauss-Markov wander and of the residual thermal term [deg/h]."""
    from bins500_graph.base.units import RPS_TO_DPH

    true = calibration_from_dict(rec.meta.true_sensor_errors["calibration"]).gyro
    fac = calibration_from_dict(rec.meta.factory_calibration).gyro
    temp = rec.temperature["temp_c"].to_numpy()
    thermal = np.mean(np.subtract.outer(temp, true.temp_ref_c), axis=0) * (true.bias_temp - fac.bias_temp)
    gm = rec.truth[[f"gyro_gm_{a}" for a in "xyz"]].to_numpy().mean(axis=0)
    return (true.bias + thermal + gm) * RPS_TO_DPH


def test_straight_drive_gyro_biases(tmp_path):
    """30 min straight road at 20 m/s: horizontal gyro biases within 0.02 deg/h of the drive's bias, and
    every bias within 3 sigma of the true constant (the sigma includes the drive mean of the wander)."""
    rec = simulate("straight", duration_s=1800.0, imu_rate_hz=100.0, seed=3)
    path = tmp_path / "straight.mcap"
    write_recording(path, rec)
    s = _calibrate_cli(tmp_path, path, tmp_path / "refined.yaml", tmp_path / "run")
    cal = s["calibration"]
    effective = _drive_effective_gyro_bias_dph(rec)
    for k, axis in enumerate("xyz"):
        e = cal[f"gyro_bias_{axis}_dph"]
        assert abs(e["refined"] - e["truth"]) < N_SIGMA * e["sd"], e
        if axis != "z":
            assert e["observable"] and abs(e["refined"] - effective[k]) < HORIZONTAL_GYRO_BIAS_TOL_DPH, (e, effective)


# ------------------------------------------------------------------------------------------------
# crash safety


def test_kill_during_calibrate_leaves_no_partial_files(tmp_path):
    rec = simulate("straight", duration_s=600.0, align_s=120.0, imu_rate_hz=100.0, seed=2)
    path = tmp_path / "rec.mcap"
    write_recording(path, rec)
    refined, run_dir = tmp_path / "refined.yaml", tmp_path / "run"
    cmd = [sys.executable, "-m", "bins500_graph.cli.app", "calibrate", str(path), "--calib", str(demo_factory_path()),
           "-o", str(refined), "--out", str(run_dir)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120.0
    # kill -9 once the forward result is on disk: the smoother is running
    while not (run_dir / "forward_trajectory.parquet").exists() and proc.poll() is None:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    killed = proc.poll() is None
    if killed:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    if killed:
        assert not refined.exists()
        assert not (run_dir / "summary.json").exists()
    for f in run_dir.glob("*.parquet"):
        pd.read_parquet(f)  # every file in place is complete
    done = subprocess.run(cmd + (["--force"] if refined.exists() else []), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert load_calibration(refined).provenance["kind"] == "refined"
    assert read_valid_summary(run_dir)["solver"]["ok"]
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 3 and len(again.stderr.strip().splitlines()) == 1


# ------------------------------------------------------------------------------------------------
# cross-drive: calibrate on a figure-8, navigate a demo drive of the same unit


@pytest.mark.slow
def test_cross_drive_outage_improves(tmp_path):
    """Calibrate on a figure-8 calibration drive (10 Hz GNSS, 30 min), replay a demo drive of the same unit.

    The replay uses the basic 15-state filter (the operational real-time filter: its state has no
    calibration augmentation, so what the factory file gets wrong stays wrong unless the refined file
    fixes it).  Measured: 2.59 m (factory) -> 0.84 m (refined) at 200 Hz.
    """
    from bins500_graph.config import load_config
    from bins500_graph.evaluation.protocol import outage_metric
    from bins500_graph.filter.forward import run_forward

    unit = 7
    f8 = simulate("figure8", duration_s=1800.0, imu_rate_hz=200.0, gnss_rate_hz=10.0, seed=unit, unit_seed=unit)
    demo = simulate("demo", duration_s=1800.0, imu_rate_hz=200.0, seed=unit + 100, unit_seed=unit)
    for triad in ("gyro", "accel"):  # the same unit (provenance notes name the drive)
        assert demo.meta.true_sensor_errors["calibration"][triad] == f8.meta.true_sensor_errors["calibration"][triad]
    path = tmp_path / "f8.mcap"
    write_recording(path, f8)
    _calibrate_cli(tmp_path, path, tmp_path / "refined.yaml", tmp_path / "run")
    refined = load_calibration(tmp_path / "refined.yaml")
    factory = calibration_from_dict(demo.meta.factory_calibration)
    cfg = load_config(None, {"filter": {"state_set": "nav15"}})
    t_nav = run_forward(demo, cfg, factory).t_nav_start_s
    m_f = outage_metric(demo, cfg, factory, 60.0, 180.0, t_nav)["max_h_error_rms_m"]
    m_r = outage_metric(demo, cfg, refined, 60.0, 180.0, t_nav)["max_h_error_rms_m"]
    assert m_r < 0.7 * m_f, (m_f, m_r)


def test_unit_seed_keeps_the_unit_and_changes_the_noise():
    kw = dict(duration_s=60.0, align_s=30.0, imu_rate_hz=50.0)
    a = simulate("straight", seed=4, unit_seed=9, **kw)
    b = simulate("straight", seed=5, unit_seed=9, **kw)
    c = simulate("straight", seed=4, **kw)
    d = simulate("straight", seed=4, unit_seed=4, **kw)
    for triad in ("gyro", "accel"):
        assert a.meta.true_sensor_errors["calibration"][triad] == b.meta.true_sensor_errors["calibration"][triad]
        assert a.meta.true_sensor_errors["calibration"][triad] != c.meta.true_sensor_errors["calibration"][triad]
    assert not np.array_equal(a.imu.to_numpy(), b.imu.to_numpy())
    assert np.array_equal(c.imu.to_numpy(), d.imu.to_numpy())  # default: the unit follows the seed


def test_factory_file_without_sigmas(tmp_path):
    """Imported recordings carry a sigma-free identity calibration: the refined file is still complete."""
    from bins500_graph.calibration.model import Calibration
    from bins500_graph.calibration.file import save_calibration
    from bins500_graph.cli.commands.calibrate import run

    rec = simulate("figure8", duration_s=300.0, align_s=60.0, imu_rate_hz=100.0, seed=2)
    path = tmp_path / "f8.mcap"
    write_recording(path, rec)
    factory = tmp_path / "factory.yaml"
    save_calibration(Calibration(unit_serial="NO-SD"), factory)
    run(recording=path, calib=factory, output=tmp_path / "refined.yaml", config=None, force=False,
        out=tmp_path / "run", json_out=False)
    refined = load_calibration(tmp_path / "refined.yaml")
    summary = read_valid_summary(tmp_path / "run")
    for name, entry in summary["calibration"].items():
        if "_temp_" not in name:
            assert name in refined.sd and np.isfinite(refined.sd[name]) and refined.sd[name] > 0, name
        if entry["observable"]:  # the summary and the file state the same (posterior) sigma
            assert entry["sd"] == pytest.approx(refined.sd[name])
    assert any(e["observable"] for e in summary["calibration"].values())
