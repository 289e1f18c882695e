"""``--tune auto`` (bins500_graph.identify.tune): the noise identified from the drive's standstills, without
the truth attitude, against the simulated unit's realised values (which the datasheet defaults are not)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.stats import chi2

from bins500_graph.base.earth import OMEGA_IE, gravity_normal
from bins500_graph.base.units import DPH_TO_RPS, MG_TO_MPS2
from bins500_graph.config import load_config
from bins500_graph.identify.tune import TuneSettings, auto_tune, bias_bounds
from bins500_graph.prefilter.stage import clean_imu

LAT, H = math.radians(55.98), 200.0


def _mean(omega_b, f_b, T=20.0):
    return {"start_s": 0.0, "end_s": T, "T_s": T, "omega_b": np.asarray(omega_b, float), "f_b": np.asarray(f_b, float)}


def test_bias_bounds_hold_for_any_attitude():
    """|b| >= |mean rate| - Omega and |b| >= ||mean f| - g| for random attitudes and biases (analytic)."""
    rng = np.random.default_rng(3)
    _, g = gravity_normal(LAT, H)
    from bins500_graph.base.earth import earth_rate_n
    from bins500_graph.base.transform import rpy_to_R

    w_n = np.array(earth_rate_n(LAT))
    for _ in range(200):
        R_nb = rpy_to_R(*rng.uniform(-np.pi, np.pi, 3))
        b_g = rng.normal(0.0, 500.0, 3) * DPH_TO_RPS
        b_a = rng.normal(0.0, 10.0, 3) * MG_TO_MPS2
        m = _mean(R_nb.T @ w_n + b_g, R_nb.T @ np.array([0.0, 0.0, -g]) + b_a)
        bb = bias_bounds([m], 0.0, 0.0, LAT, H, TuneSettings(gravity_margin_mg=0.0))
        assert bb["gyro_lo"] <= np.linalg.norm(b_g) + 1e-12 <= bb["gyro_hi"] + 1e-12
        assert bb["accel_lo"] <= np.linalg.norm(b_a) + 1e-12


def test_bias_bounds_prove_nothing_for_a_datasheet_fog():
    """A FOG with 0.2 deg/h bias and 0.1 mg accelerometer bias: nothing beyond the noise of a 20 s mean."""
    _, g = gravity_normal(LAT, H)
    m = _mean([OMEGA_IE * math.cos(LAT) + 0.2 * DPH_TO_RPS, 0.0, -OMEGA_IE * math.sin(LAT)],
              [0.0, 0.1 * MG_TO_MPS2, -g])
    bb = bias_bounds([m], 0.005 * math.radians(1) / 60, 0.01 / 60, LAT, H)
    assert bb["gyro_lo"] == 0.0 and bb["accel_lo"] == 0.0


@pytest.fixture(scope="module")
def mems_drive(drive_factory):
    """A MEMS unit (STIM300-like preset) on a short drive with a 60 s standstill: far from the BINS-500 defaults."""
    return drive_factory("figure8", duration_s=180.0, align_s=60.0, imu_rate_hz=100.0, seed=7, sensor="mems")


def test_auto_tune_identifies_the_units_noise_without_truth(mems_drive):
    rec = mems_drive
    cfg = load_config(None, {"filter.tune": "auto"})
    tuned, block = auto_tune(rec, clean_imu(rec, None, cfg), cfg)
    assert block["status"] == "tuned" and block["standstill_s"] > 50.0
    nz = rec.meta.true_sensor_errors["noise"]
    arw = tuned["filter"]["noise"]["gyro_arw_deg_rth"]
    vrw = tuned["filter"]["noise"]["accel_vrw_mps_rth"]
    # the unit's realised RMS over its axes (not the 0.15 / 0.06 datasheet figures the preset was drawn around);
    # 55 s at 100 Hz bound the white density to a few per cent per axis
    assert arw == pytest.approx(nz["gyro_arw_deg_rth"], rel=0.08)
    assert vrw == pytest.approx(nz["accel_vrw_mps_rth"], rel=0.08)
    assert block["identified"]["filter.noise.gyro_arw_deg_rth"]["configured"] == 0.005
    # the 60 s standstill cannot bound a MEMS drift model: the configured one is kept and the reason given
    assert any("drift model not identified" in r for r in block["reasons"]) or "filter.drift_model" in json.dumps(block)
    assert tuned["filter"]["tune"] == "auto"


def test_auto_tune_raises_the_bias_prior_a_standstill_contradicts(mems_drive):
    """A gyro bias of 0.2 deg/s (a car MEMS unit) injected into the standstill: the 0.2 deg/h prior is
    contradicted and widened to cover it, the accelerometer prior (no contradiction) stays."""
    rec = mems_drive
    imu = rec.imu.copy()
    bias = np.array([0.15, -0.1, 0.05]) * math.radians(1.0)  # rad/s
    for k, a in enumerate("xyz"):
        imu[f"dtheta_{a}"] += bias[k] * imu["dt"]
    rec2 = rec.replace(imu=imu)
    cfg = load_config(None)
    tuned, block = auto_tune(rec2, clean_imu(rec2, None, cfg), cfg)
    sd = tuned["filter"]["prior"]["gyro_bias_sd_dph"] * DPH_TO_RPS
    assert sd >= np.linalg.norm(bias) and sd <= np.linalg.norm(bias) + 3 * OMEGA_IE
    assert tuned["smoother"]["prior"]["gyro_bias_sd_dph"] == tuned["filter"]["prior"]["gyro_bias_sd_dph"]
    assert any("gyro bias of at least" in r for r in block["reasons"])


def test_auto_tune_without_standstill_keeps_the_configuration(mems_drive):
    """The figure8 drive never stops after its initial standstill: cut that off and nothing is identified."""
    from dataclasses import replace as dc_replace

    rec = mems_drive
    moving = rec.replace(imu=rec.imu[rec.imu.index > 65.0], meta=dc_replace(rec.meta, alignment={}))
    cfg = load_config(None)
    tuned, block = auto_tune(moving, clean_imu(moving, None, cfg), cfg)
    assert block["status"] == "unchanged" and block["identified"] == {}
    assert tuned["filter"]["noise"] == cfg["filter"]["noise"]


def test_cli_forward_tune_auto_records_what_it_identified(tmp_path, mems_drive, valid_summary):
    from typer.testing import CliRunner

    from bins500_graph.cli.app import app
    from bins500_graph.io.mcap import write_recording

    path = write_recording(tmp_path / "mems.mcap", mems_drive)
    res = CliRunner().invoke(app, ["forward", str(path), "--tune", "maybe", "--out", str(tmp_path / "bad")])
    assert res.exit_code == 2 and "unknown --tune 'maybe'" in res.output
    res = CliRunner().invoke(app, ["forward", str(path), "--tune", "auto", "--out", str(tmp_path / "run")])
    assert res.exit_code == 0, res.output
    s = valid_summary(tmp_path / "run")
    assert s["tune"]["status"] == "tuned"
    assert s["config"]["filter"]["noise"]["gyro_arw_deg_rth"] == s["tune"]["identified"][
        "filter.noise.gyro_arw_deg_rth"]["identified"]
    assert np.isfinite(s["forward"]["pos_rms_h_m"])
    # the motion step: the MEMS unit's scale and misalignment errors (500 ppm, 1 mrad) exceed the BINS-500
    # priors the tune keeps (not observable at rest), so the GNSS innovations at the standstill noise are
    # inconsistent and the scale absorbs them (measured 3.9 with this seed)
    motion = s["tune"]["motion"]
    assert motion["passes"][0]["scale"] == 1.0 and motion["passes"][0]["median_nis_ratio"] > 1.0
    assert 1.0 < motion["scale"] <= 10.0


def test_motion_noise_scale_interpolates_the_consistent_scale(monkeypatch):
    """The median NIS ratio of a pass falls as the noise grows: the scale where it crosses 1, by log-log
    interpolation between the bracketing grid points; never below 1, at most the grid's end."""
    import pandas as pd
    from scipy.stats import chi2 as _chi2

    from bins500_graph.cli.commands import tuning

    def fake(ratio_of_scale):
        def run(rec, cfg, cal=None):
            s = cfg["filter"]["noise"]["gyro_arw_deg_rth"] / 0.005
            nis = ratio_of_scale(s) * _chi2.median(3)
            return type("R", (), {"innovations": pd.DataFrame({"kind": ["gnss_pos"] * 5, "nis": [nis] * 5,
                                                               "dof": [3] * 5, "status": ["accepted"] * 5,
                                                               "t_s": np.arange(5.0)}),
                                  "info": {}})()
        return run

    cfg = load_config(None)
    monkeypatch.setattr(tuning, "run_forward", fake(lambda s: 20.0 / s ** 2))  # crosses 1 at sqrt(20)
    s, passes = tuning.motion_noise_scale(None, cfg)
    # the grid, then the lock check at the interpolated scale (no re-initialisation: it is kept)
    assert s == pytest.approx(math.sqrt(20.0), rel=1e-9)
    assert [p["scale"] for p in passes] == pytest.approx([1.0, 3.0, 10.0, math.sqrt(20.0)])
    monkeypatch.setattr(tuning, "run_forward", fake(lambda s: 0.8 / s))  # consistent at rest already
    assert tuning.motion_noise_scale(None, cfg)[0] == 1.0
    monkeypatch.setattr(tuning, "run_forward", fake(lambda s: 1e4 / s))  # beyond the grid: its end
    assert tuning.motion_noise_scale(None, cfg)[0] == 10.0


def test_motion_noise_scale_goes_up_until_the_filter_keeps_its_lock(monkeypatch):
    """A scale whose median NIS is consistent but whose pass re-initialises (the filter lost its aiding in
    a hard stretch) is not taken: the next grid value up that needs no re-initialisation is; a
    re-initialisation that follows a jump of the GNSS solution itself does not count against the lock."""
    import pandas as pd
    from scipy.stats import chi2 as _chi2

    from bins500_graph.cli.commands import tuning

    def fake(reinit_below, t_from=50.0):
        def run(rec, cfg, cal=None):
            s = cfg["filter"]["noise"]["gyro_arw_deg_rth"] / 0.005
            nis = 20.0 / s ** 2 * _chi2.median(3)
            events = [{"t_from_s": t_from}] if s < reinit_below else []
            return type("R", (), {"innovations": pd.DataFrame({"kind": ["gnss_pos"] * 5, "nis": [nis] * 5,
                                                               "dof": [3] * 5, "status": ["accepted"] * 5,
                                                               "t_s": np.arange(5.0)}),
                                  "info": {"reinit": events}})()
        return run

    cfg = load_config(None)
    no_jumps = type("Rec", (), {"gnss": None})()
    monkeypatch.setattr(tuning, "run_forward", fake(reinit_below=9.0))
    s, passes = tuning.motion_noise_scale(no_jumps, cfg)
    assert s == 10.0  # sqrt(20) = 4.47 re-initialises; 10 does not
    assert passes[-1]["scale"] == pytest.approx(math.sqrt(20.0)) and passes[-1]["reinit"] == 1
    monkeypatch.setattr(tuning, "run_forward", fake(reinit_below=1e9))
    assert tuning.motion_noise_scale(no_jumps, cfg)[0] == 30.0  # never locked: the lock grid's end
    # the same re-initialisations, each starting at a jump of the solution: the fixes', not the filter's
    monkeypatch.setattr(tuning, "run_forward", fake(reinit_below=1e9, t_from=50.0))
    monkeypatch.setattr(tuning, "position_jumps", lambda gnss: np.array([49.8]))
    with_gnss = type("Rec", (), {"gnss": [0.0]})()
    assert tuning.motion_noise_scale(with_gnss, cfg)[0] == pytest.approx(math.sqrt(20.0))


@pytest.fixture(scope="module")
def rtk_like_drives(drive_factory):
    """The MEMS drive without the simulator's multipath outlier (every fix consistent), and the same drive
    with one genuinely bad fix: 5 m north at t = 150 s under the stated 0.5 m sigma."""
    import dataclasses

    from bins500_graph.base.earth import radii

    rec = drive_factory("figure8", duration_s=180.0, align_s=60.0, imu_rate_hz=100.0, seed=7, sensor="mems")
    g = rec.gnss
    bad_t = [o["t_s"] for o in rec.meta.true_sensor_errors["gnss_outliers"]]
    clean = dataclasses.replace(rec, gnss=g.drop(index=[t for t in g.index if any(abs(t - b) < 1e-6 for b in bad_t)]))
    g2 = clean.gnss.copy()
    i = int(np.argmin(np.abs(g2.index.to_numpy() - 150.0)))
    r_n, _ = radii(float(g2["lat"].iloc[i]))
    g2.iloc[i, g2.columns.get_loc("lat")] += 5.0 / (r_n + float(g2["h"].iloc[i]))
    return clean, dataclasses.replace(clean, gnss=g2), float(g2.index[i])


def test_tune_accepts_every_consistent_fix_and_rejects_a_bad_one(rtk_like_drives):
    """Issue 16: "no fix rejected while the filter is consistent".  On a drive whose fixes are all consistent
    the tuned filter accepts every GNSS update and never re-initialises; with one fix 5 m off (10 sigma)
    exactly that fix is rejected, found as a jump of the solution by the GNSS table alone, and classified as
    the fixes' inconsistency (none left to the filter)."""
    from bins500_graph.cli.commands.tuning import apply_tune

    cfg = load_config(None, {"filter.tune": "auto"})
    clean, bad, t_bad = rtk_like_drives
    _, block = apply_tune(clean, cfg)
    rej = block["rejections"]
    assert rej["gnss_updates"] > 200 and rej["gnss_rejected"] == 0 and rej["reinit"] == 0
    assert block["velocity_window"]["window_s"] == 0.0  # the simulator's velocity is the one at its epoch
    assert rej["gnss_jumps_t_s"] == []
    _, block = apply_tune(bad, cfg)
    rej = block["rejections"]
    assert rej["gnss_jumps_t_s"][0] == pytest.approx(t_bad)  # the step out (and back, the next epoch)
    assert rej["gnss_rejected"] == 1 and rej["rejected_after_gnss_jump"] == 1
    assert rej["rejected_filter_inconsistent"] == 0 and rej["reinit"] == 0


def test_tune_classifies_a_fix_its_own_velocities_dispute(rtk_like_drives):
    """The rtklib drive's fix at 492.5 s, at reduced size: an excursion of the solution (here the heights of
    three consecutive fixes 3, 6, 3 m low under a stated 1 m: no horizontal step, so no jump) is rejected by
    the tuned filter at its centre, and the GNSS table alone disputes that fix (its offset from the track
    its velocities integrate, 6.8 m down, NIS 45.7 against the 0.999 quantile 16.3): classified
    ``rejected_gnss_inconsistent`` with its evidence, none left to the filter.  On the consistent drive (the
    simulator's sigmas are the true ones) the check is not optimistic: median NIS 1.76 against the
    chi-square(3) median 2.37, none beyond the limit (the rtklib drive, whose stated sigmas are generous: 0.26)."""
    import dataclasses

    from bins500_graph.cli.commands.tuning import apply_tune
    from bins500_graph.io.importers.gnss import doppler_track_check

    clean, _, _ = rtk_like_drives
    g = clean.gnss.copy()
    i = int(np.argmin(np.abs(g.index.to_numpy() - 150.0)))
    col = g.columns.get_loc("h")
    for j, drop in ((i - 1, 3.0), (i, 6.0), (i + 1, 3.0)):
        g.iloc[j, col] -= drop
    rej = apply_tune(dataclasses.replace(clean, gnss=g), load_config(None, {"filter.tune": "auto"}))[1]["rejections"]
    assert rej["gnss_jumps_t_s"] == [] and rej["rejected_after_gnss_jump"] == 0
    assert rej["rejected_gnss_inconsistent"] == rej["gnss_rejected"] >= 1
    assert rej["rejected_filter_inconsistent"] == 0 and rej["reinit"] == 0
    assert float(g.index[i]) in rej["rejected_gnss_inconsistent_t_s"]
    ev = [e for e in rej["evidence"] if e["t_s"] == pytest.approx(float(g.index[i]))][0]
    assert ev["class"] == "gnss_inconsistent" and ev["nis"] > rej["track_nis_limit"] and ev["dev_ned_m"][2] > 4.0
    nis = np.array([c["nis"] for c in doppler_track_check(clean.gnss, clean.gnss.index[10:-10])])
    assert 0.5 < np.nanmedian(nis) < chi2.median(3) and np.nanmax(nis) < rej["track_nis_limit"]
