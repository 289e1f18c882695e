"""`bins500 forward --no-gnss --init truth` end to end: real MCAP file, real CLI, parsed summary."""

import hashlib
import subprocess
import sys

import pytest

from bins500_graph.io.mcap import write_recording
from bins500_graph.sim.simulate import simulate

ATOL_IDEAL_POS_M = 1.5e-3  # measured 2026-12-18: 0.14 mm horizontal RMS over 300 s (ideal IMU, from truth)


def _bins500(*args):
    return subprocess.run([sys.executable, "-m", "bins500_graph.cli.app", *args], capture_output=True, text=True,
                          timeout=600)


@pytest.fixture(scope="module")
def ideal_figure8(drive_file):
    return drive_file("figure8", duration_s=300, imu_rate_hz=200, ideal=True, seed=3)


def test_free_inertial_replay_of_ideal_drive(ideal_figure8, tmp_path, valid_summary):
    before = ideal_figure8.read_bytes()
    proc = _bins500("forward", str(ideal_figure8), "--no-gnss", "--init", "truth", "--out", str(tmp_path / "run"))
    assert proc.returncode == 0, proc.stderr
    summary = valid_summary(tmp_path / "run")
    assert summary["reference"] == "truth"
    assert summary["mode"] == "free_inertial"
    assert 0.0 <= summary["forward"]["pos_rms_h_m"] < ATOL_IDEAL_POS_M
    assert summary["recording"]["imu_rate_hz"] == pytest.approx(200.0)
    assert summary["recording"]["duration_s"] == pytest.approx(300.0, abs=0.01)
    assert set(summary["timing_s"]) >= {"read", "prefilter", "forward", "smoother", "total"}
    assert summary["timing_s"]["forward"] > 0 and summary["timing_s"]["smoother"] is None
    assert ideal_figure8.read_bytes() == before  # the recording is never modified
    # hashed in a thread while the recording is read (base.files.sha256_in_background): the file's digest
    assert summary["recording"]["sha256"] == hashlib.sha256(before).hexdigest()
    assert (tmp_path / "run" / "forward_trajectory.parquet").exists()


def test_method_and_rate_flags_change_the_replay(ideal_figure8, tmp_path, valid_summary):
    results = {}
    for method in ("rate", "two_sample"):
        out = tmp_path / method
        proc = _bins500("forward", str(ideal_figure8), "--no-gnss", "--init", "truth", "--method", method,
                        "--imu-rate", "100", "--out", str(out))
        assert proc.returncode == 0, proc.stderr
        summary = valid_summary(out)
        assert summary["forward"]["imu_rate_hz"] == pytest.approx(100.0)
        results[method] = summary["forward"]["pos_rms_h_m"]
    # first-order integration without sculling is far worse than the two-sample method
    # (measured 2026-12-18: 0.40 m against 0.46 mm, a factor 860)
    assert results["rate"] > 100 * results["two_sample"]


def test_unknown_model_is_a_one_line_error(ideal_figure8, tmp_path):
    proc = _bins500("forward", str(ideal_figure8), "--model", "nope", "--out", str(tmp_path / "x"))
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_init_truth_needs_truth(tmp_path):
    rec = simulate("figure8", duration_s=60, align_s=20, imu_rate_hz=100, ideal=True, seed=1)
    rec = rec.replace(truth=None)
    path = tmp_path / "nt.mcap"
    write_recording(path, rec)
    proc = _bins500("forward", str(path), "--no-gnss", "--init", "truth", "--out", str(tmp_path / "r"))
    assert proc.returncode == 2
    assert "truth" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "r" / "summary.json").exists()
