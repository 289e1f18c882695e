"""The smoothed half of the outage protocol: ``bins500 evaluate`` with the smoother on a short drive.

A short simulated urban drive (100 Hz IMU, 1 Hz GNSS) is written to MCAP and replayed by the
``evaluate`` command with the smoother on.  Checked: the summary layout (DESIGN.md keys, forward and
smoothed side by side), the smoothed outage metric below the forward one, one pattern recomputed by
hand with an independent geodesy (pymap3d geodetic -> ENU against the simulator's truth) from the
smoother run with the same mask, the run folder readable by the report, and the GNSS reference on a
copy of the drive without truth.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

pytestmark = pytest.mark.xdist_group("evaluate_smoothed")

OUTAGE_S, PERIOD_S = 30.0, 90.0


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    from bins500_graph.io.mcap import write_recording
    from bins500_graph.sim.simulate import simulate

    root = tmp_path_factory.mktemp("evaluate_smoothed")
    rec = simulate("demo", duration_s=660.0, align_s=120.0, imu_rate_hz=100.0, seed=11)
    path = write_recording(root / "drive.mcap", rec)
    return root, path, rec


@pytest.fixture(scope="module")
def run_dir(drive):
    from bins500_graph.cli.commands import evaluate as evaluate_command

    root, path, _ = drive
    out = root / "run"
    evaluate_command.run(recording=path, calib=None, config=None, model="phi", outage=OUTAGE_S, period=PERIOD_S,
                         out=out, json_out=False, smoother=True, quiet=True)
    return out


def test_summary_layout_and_smoothed_below_forward(run_dir, valid_summary):
    summary = valid_summary(run_dir)
    keys = {"pos_rms_h_m", "vel_rms_h_mps", "heading_rms_deg", "outage"}
    assert set(summary["forward"]) == keys and set(summary["smoothed"]) == keys
    assert summary["reference"] == "truth"
    assert set(summary["consistency"]) == {"forward_nees_mean", "smoothed_nees_mean", "nis_mean"}
    assert summary["consistency"]["smoothed_nees_mean"] is not None
    f, s = summary["forward"]["outage"]["30"], summary["smoothed"]["outage"]["30"]
    # measured 2026-12-18: forward 0.612 m, smoothed 0.099 m (ratio 0.16); issue 5's acceptance is <= 0.25
    assert 0.0 < s <= 0.25 * f, (f, s)
    # measured: aided horizontal RMS forward 0.201 m, smoothed 0.069 m (ratio 0.34)
    assert summary["smoothed"]["pos_rms_h_m"] < 0.5 * summary["forward"]["pos_rms_h_m"]
    assert set(summary["timing_s"]) >= {"read", "prefilter", "forward", "smoother", "total", "forward_aided",
                                        "forward_patterns", "smoother_aided", "smoother_patterns", "patterns_wall"}
    assert summary["timing_s"]["smoother"] > 0.0
    assert summary["solver"]["ok"] is True and "smoother_errors" not in summary
    details = json.loads((run_dir / "evaluate_outages.json").read_text())["30"]
    maxima_s = details["smoothed"]["max_h_error_m"]
    assert len(maxima_s) == len(details["max_h_error_m"]) == len(details["windows"]) >= 6
    assert np.sqrt(np.mean(np.square(maxima_s))) == pytest.approx(s, rel=1e-9)
    for name in ("forward_trajectory", "smoothed_trajectory", "smoothed_bias", "smoothed_residuals",
                 "solver_log"):
        assert (run_dir / f"{name}.parquet").exists(), name


def test_run_folder_gives_the_results_back(run_dir):
    """ForwardResult.load / SmoothedResult.load read back what the command saved; one sigma scheme."""
    from bins500_graph.base.tables import EULER_SD_COLUMNS, NAV_COLUMNS, TRAJECTORY_SD_COLUMNS
    from bins500_graph.filter.result import ForwardResult
    from bins500_graph.smoother.result import SmoothedResult

    fwd = ForwardResult.load(run_dir)
    sm = SmoothedResult.load(run_dir)
    assert fwd.nav_cov.shape == (len(fwd.epochs), 9, 9) and np.all(np.isfinite(fwd.nav_cov))
    assert np.allclose(np.sqrt(np.diagonal(fwd.nav_cov, axis1=1, axis2=2)),
                       fwd.epochs[list(TRAJECTORY_SD_COLUMNS)].to_numpy(), rtol=1e-12)
    for traj in (fwd.trajectory, sm.trajectory):
        assert set(NAV_COLUMNS + TRAJECTORY_SD_COLUMNS) <= set(traj.columns)
    assert set(EULER_SD_COLUMNS) <= set(sm.trajectory.columns)
    assert set(sm.residuals) >= {"imu", "gnss_position"}
    assert sm.residuals["gnss_position"].shape[1] == 3 and np.all(np.isfinite(sm.residuals["imu"]))
    assert sm.calibration_covariance.shape == (len(sm.calibration), len(sm.calibration))
    assert sm.info["solver"]["ok"] is True


def test_one_pattern_recomputed_independently(drive, run_dir):
    """First pattern: forward + smoother with the same mask, max error vs truth through pymap3d ENU."""
    import pymap3d

    from bins500_graph.smoother.initial import forward_initial
    from bins500_graph.config import load_config
    from bins500_graph.filter.forward import run_forward
    from bins500_graph.prefilter.stage import clean_imu
    from bins500_graph.calibration.file import calibration_from_dict
    from bins500_graph.smoother import smooth

    _, _, rec = drive
    details = json.loads((run_dir / "evaluate_outages.json").read_text())["30"]
    windows = [tuple(w) for w in details["windows"]]
    # the unshifted pattern: windows on the grid of the first one (the first len(pattern) entries)
    first = windows[0][0]
    pattern = [w for w in windows if abs(((w[0] - first) / PERIOD_S) - round((w[0] - first) / PERIOD_S)) < 1e-9]
    n = len(pattern)
    assert windows[:n] == pattern
    t_gnss = rec.gnss.index.to_numpy(float)
    keep = np.ones(len(t_gnss), bool)
    for a, b in pattern:
        keep &= ~((t_gnss > a) & (t_gnss <= b))
    cfg = load_config()
    factory = calibration_from_dict(rec.meta.factory_calibration)
    fwd = run_forward(rec, cfg, factory, gnss_mask=keep)
    imu = clean_imu(rec, factory, cfg)
    sm = smooth(rec, imu, forward_initial(fwd), cfg, factory, gnss_mask=keep)
    traj = sm.trajectory
    t = traj.index.to_numpy(float)
    tt = rec.truth.index.to_numpy(float)
    lat_t = np.interp(t, tt, rec.truth["lat"].to_numpy())
    lon_t = np.interp(t, tt, rec.truth["lon"].to_numpy())
    h_t = np.interp(t, tt, rec.truth["h"].to_numpy())
    e, nn, _ = pymap3d.geodetic2enu(np.degrees(traj["lat"].to_numpy()), np.degrees(traj["lon"].to_numpy()),
                                    traj["h"].to_numpy(), np.degrees(lat_t), np.degrees(lon_t), h_t, deg=True)
    err = np.hypot(e, nn)
    expected = [float(np.max(err[(t > a) & (t <= b)])) for a, b in pattern]
    np.testing.assert_allclose(details["smoothed"]["max_h_error_m"][:n], expected, rtol=2e-3, atol=2e-3)


def test_report_draws_the_smoothed_figures(run_dir, valid_summary):
    import re

    from bins500_graph.report import write_report

    html_path, _ = write_report(run_dir)
    page = html_path.read_text()
    assert "This run has no smoothed solution" not in page
    for name in ("separation", "residual_hist", "solver_log"):
        m = re.search(rf'<figure id="fig-{name}">.*?</figcaption>', page, re.S)
        assert m is not None, name
        assert "(not in this run)" not in m.group(0), name
    assert "Solver log: not in this run" not in page
    # the outage table shows both columns with the summary's numbers
    summary = valid_summary(run_dir)
    for block in ("forward", "smoothed"):
        assert f">{summary[block]['outage']['30']:.3f}<" in page, block
    # the report's own time is recorded in the summary; the provenance tables every stage
    assert summary["timing_s"]["report"] > 0
    assert "Stage timings" in page
    for stage in ("read", "prefilter", "forward", "smoother", "report", "total", "forward_aided", "forward_patterns",
                  "smoother_aided", "smoother_patterns", "patterns_wall"):
        assert f'<td class="l">{stage}</td>' in page, stage
    assert "summed over the worker processes" in page  # the protocol's parts say what they measure


def _fix_noise_floor(rec, outage_s: float) -> float:
    """The typical largest horizontal error of the fixes themselves over one outage window: the maximum of
    ``n`` Rayleigh draws of the fixes' per-axis sigma, ``sigma sqrt(2 ln n)`` (a perfect solution judged against
    the fixes scores this)."""
    sigma = float(np.median(rec.gnss["sd_n"]))
    n = outage_s * (len(rec.gnss) - 1) / float(rec.gnss.index[-1] - rec.gnss.index[0])
    return sigma * float(np.sqrt(2.0 * np.log(n)))


def test_gnss_reference_without_truth(drive):
    from bins500_graph.evaluation.protocol import evaluate

    _, _, rec = drive
    no_truth = dataclasses.replace(rec, truth=None)
    res = evaluate(no_truth, None, None, outage_s=60.0, period_s=180.0, smoothed=True)
    assert res["reference"] == "gnss"
    assert res["details"]["60"]["smoothed"]["errors"] == []
    f, s = res["forward"]["outage"]["60"], res["smoothed"]["outage"]["60"]
    # both are judged against the noisy fixes: the smoothed metric sits at the fixes' own noise floor (measured
    # 2026-12-18: forward 1.57 m with the land aiding, 2.25 m before it; smoothed 1.42 m, floor 1.43 m)
    floor = _fix_noise_floor(rec, 60.0)
    assert np.isfinite(f) and np.isfinite(s) and 0.0 < s < f and 0.8 * floor < s < 1.15 * floor, (f, s, floor)
    assert res["smoothed"]["vel_rms_h_mps"] is None and res["consistency"]["smoothed_nees_mean"] is None


@pytest.mark.slow
def test_demo_drive_smoothed_60s_at_most_quarter_of_forward(tmp_path):
    """Issue 5 item 6 on the demo drive (30 min at 1 kHz): smoothed 60 s-outage metric <= 0.25 x forward.

    Measured 2026-12-12: forward 0.817 m, smoothed 0.160 m (ratio 0.20); about 70 s of CPU.
    """
    from bins500_graph.evaluation.protocol import evaluate
    from bins500_graph.io.mcap import read_recording
    from bins500_graph.sim.simulate import ensure_demo_recording

    rec = read_recording(ensure_demo_recording())
    res = evaluate(rec, None, None, outage_s=60.0, period_s=180.0, smoothed=True)
    f, s = res["forward"]["outage"]["60"], res["smoothed"]["outage"]["60"]
    assert res["reference"] == "truth" and len(res["details"]["60"]["windows"]) >= 15
    assert s <= 0.25 * f, (f, s)


def test_gnss_reference_with_fixes_off_the_keyframe_grid(drive):
    """The cut-out fixes are compared at keyframes placed on them (masked fixes too): with a keyframe
    spacing (0.7071 s) that almost never lands on the 1 Hz fixes the smoothed metric is still finite and below the
    forward one (a real drive's 4 Hz fixes at fractional seconds gave no comparison at all before)."""
    from bins500_graph.evaluation.protocol import evaluate

    _, _, rec = drive
    no_truth = dataclasses.replace(rec, truth=None)
    res = evaluate(no_truth, {"smoother": {"keyframe_interval_s": 0.7071}}, None, outage_s=60.0, period_s=180.0,
                   smoothed=True)
    maxima = np.asarray(res["details"]["60"]["smoothed"]["max_h_error_m"], float)
    assert len(maxima) and np.all(np.isfinite(maxima)), maxima
    f, s = res["forward"]["outage"]["60"], res["smoothed"]["outage"]["60"]
    # measured 2026-12-18: 1.71 m and 1.42 m (floor 1.43 m), as on the fix grid
    floor = _fix_noise_floor(rec, 60.0)
    assert 0.0 < s < f and 0.8 * floor < s < 1.15 * floor, (f, s, floor)
