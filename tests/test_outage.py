"""Outage protocol: windows, masks, the metric, and the ``evaluate`` command on a recording written to an
MCAP file in the fixture (its summary.json parsed)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bins500_graph.evaluation.outage import (gnss_mask, max_error_per_window, outage_windows, rms, windows_with_gnss)


def test_windows_cover_pattern_and_shift():
    w = outage_windows(600.0, 1500.0, 60.0, 180.0)
    assert w[0] == (720.0, 780.0)
    assert all(b - a == 60.0 for a, b in w)
    assert np.allclose(np.diff([a for a, _ in w]), 180.0)
    assert w[-1][1] <= 1500.0
    shifted = outage_windows(600.0, 1500.0, 60.0, 180.0, shift_s=60.0)
    assert shifted[0][0] == 780.0
    with pytest.raises(ValueError):
        outage_windows(0.0, 100.0, 60.0, 30.0)


def test_mask_metric_and_rms():
    t = np.arange(0.0, 100.0, 1.0)
    mask = gnss_mask(t, [(10.0, 20.0), (50.0, 55.0)])
    assert not mask[11] and not mask[20] and mask[10] and mask[21] and not mask[55]
    assert mask.sum() == len(t) - 15
    err = np.where(t > 50, t - 50.0, 0.0)
    m = max_error_per_window(t, err, [(50.0, 55.0), (200.0, 210.0)])
    assert m[0] == 5.0 and np.isnan(m[1])
    assert rms([3.0, 4.0, np.nan]) == pytest.approx(np.sqrt(12.5))


def test_windows_merging_with_natural_gaps_are_skipped():
    t = np.arange(0.0, 400.0, 1.0)
    usable = ~((t > 100.0) & (t <= 140.0))  # the drive's own outage
    kept, skipped = windows_with_gnss([(120.0, 180.0), (250.0, 310.0)], t, usable)
    assert kept == [(250.0, 310.0)] and skipped == [(120.0, 180.0)]


def test_evaluate_command_writes_summary(tmp_path, valid_summary):
    """``bins500 evaluate --no-smoother``: the forward half only, ``smoothed: null``."""
    from typer.testing import CliRunner

    from bins500_graph.cli.app import app
    from bins500_graph.io.mcap import write_recording
    from bins500_graph.sim.simulate import simulate

    rec = simulate("figure8", duration_s=900.0, align_s=120.0, imu_rate_hz=100.0, seed=4)
    path = write_recording(tmp_path / "drive.mcap", rec)
    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["evaluate", str(path), "--outage", "30", "--period", "90", "--no-smoother",
                                      "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "30 s" in result.output and "forward" in result.output  # the printed outage table
    summary = valid_summary(out)
    assert summary["reference"] == "truth"
    assert set(summary["forward"]) >= {"pos_rms_h_m", "vel_rms_h_mps", "heading_rms_deg", "outage"}
    assert summary["smoothed"] is None
    assert 0.0 < summary["forward"]["outage"]["30"] < 1.0  # measured 2026-12-18: 0.347 m
    assert set(summary["timing_s"]) >= {"read", "prefilter", "forward", "smoother", "total"}
    assert summary["timing_s"]["smoother"] is None and summary["timing_s"]["forward"] > 0
    assert summary["recording"]["sha256"] and summary["recording"]["imu_rate_hz"] == pytest.approx(100.0)
    assert set(summary["consistency"]) == {"forward_nees_mean", "smoothed_nees_mean", "nis_mean"}
    details = json.loads((out / "evaluate_outages.json").read_text())
    assert len(details["30"]["max_h_error_m"]) >= 6
    assert (out / "forward_trajectory.parquet").exists()
    assert not (out / "smoothed_trajectory.parquet").exists()
    assert details["30"]["smoothed"] is None


def test_evaluate_rejects_unknown_model(tmp_path, drive_file):
    """An unknown ``--model`` on an existing, valid recording: one line naming the model, exit code 2, no run."""
    import subprocess
    import sys

    path = drive_file("figure8", duration_s=120.0, align_s=30.0, imu_rate_hz=100.0, seed=11)
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "bins500_graph.cli.app", "evaluate", str(path), "--model",
                           "no-such-filter", "--no-smoother", "--out", str(out)], capture_output=True, text=True)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown --model 'no-such-filter'" in lines[0], done.stderr
    assert "bins500-17" in lines[0] and "Traceback" not in done.stderr  # the valid names are listed
    assert not out.exists()


def test_outage_table_text():
    from bins500_graph.cli.commands.evaluate import outage_table

    text = outage_table({"reference": "truth", "forward": {"outage": {"60": 0.9, "30": 0.6}, "pos_rms_h_m": 0.2,
                                                           "vel_rms_h_mps": 0.01, "heading_rms_deg": 0.1},
                         "smoothed": {"outage": {"60": 0.18, "30": 0.15}, "pos_rms_h_m": 0.05,
                                      "vel_rms_h_mps": None, "heading_rms_deg": None}})
    lines = text.splitlines()
    assert "vs truth" in lines[0]
    assert lines[2].split()[:2] == ["30", "s"] and lines[3].split()[:2] == ["60", "s"]  # sorted by length
    assert lines[3].split()[-1] == "0.20"  # smoothed / forward
    assert "smoothed GNSS-aided RMS: horizontal 0.050 m" in text
    none = outage_table({"reference": "gnss", "forward": {"outage": {"30": 1.0}}, "smoothed": None})
    assert none.splitlines()[2].split()[-1] == "-"


def test_window_running_into_the_end_of_the_drive_is_skipped():
    """No GNSS after a window: the end of the data, not an outage (nothing for a smoother to bridge to)."""
    from bins500_graph.evaluation.outage import windows_with_gnss

    t = np.arange(0.0, 1000.0, 1.0)
    usable = np.ones_like(t, bool)
    kept, skipped = windows_with_gnss([(500.0, 560.0), (960.0, 1020.0)], t, usable)
    assert kept == [(500.0, 560.0)] and skipped == [(960.0, 1020.0)]
    usable[(t > 560.0)] = False  # the receiver never comes back after the first window
    kept, skipped = windows_with_gnss([(500.0, 560.0)], t, usable)
    assert kept == [] and skipped == [(500.0, 560.0)]
