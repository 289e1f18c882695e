"""The accuracy report (``bins500 report RUN/``) and the Foxglove trajectory file, on real run folders.

A short simulated urban drive is written to MCAP, replayed by ``bins500 evaluate`` (one outage
length to keep the test short) and ``bins500 forward``; the report is checked against the
simulator's truth (GNSS gaps, gyro drift during alignment), the run's own summary (outage table),
a synthetic smoothed solution with a known offset (separation), the published Foxglove JSON
schemas (jsonschema) and the frame conventions (heading of the pose's forward axis).
"""

from __future__ import annotations

import base64
import json
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytestmark = pytest.mark.xdist_group("report")  # one set of module fixtures per run

ATOL_GAP_S = 1.5  # GNSS gap edges: one fix interval + rounding
ATOL_DRIFT_DPH = 0.06  # 10 s means over a 100 s standstill: ARW / sqrt(100 s) ~ 0.02 deg/h
ATOL_SEPARATION_M = 0.02


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    from bins500_graph.io.mcap import write_recording
    from bins500_graph.sim.simulate import simulate

    root = tmp_path_factory.mktemp("report")
    rec = simulate("demo", duration_s=480.0, align_s=120.0, imu_rate_hz=100.0, seed=5)
    path = root / "drive.mcap"
    write_recording(path, rec)
    return root, path, rec


@pytest.fixture(scope="module")
def evaluate_run(drive, valid_summary):
    from bins500_graph.cli.commands import evaluate

    root, path, _ = drive
    out = root / "evaluate"
    evaluate.run(recording=path, calib=None, config=None, model="phi", outage=30.0, period=90.0, out=out)
    valid_summary(out)
    return out


@pytest.fixture(scope="module")
def forward_run(drive, valid_summary):
    from bins500_graph.cli.commands import forward

    root, path, _ = drive
    out = root / "forward"
    forward.run(recording=path, config=None, calib=None, model="phi", no_gnss=False, init=None, method=None,
                imu_rate=None, out=out, json_out=False)
    valid_summary(out)
    return out


@pytest.fixture(scope="module")
def evaluate_report(evaluate_run):
    from bins500_graph.report import write_report

    kept: list = []
    from bins500_graph.report import html as report_html

    original = report_html.new_figure

    def keep(*args, **kwargs):
        fig = original(*args, **kwargs)
        kept.append(fig)
        return fig

    report_html.new_figure = keep
    try:
        paths = write_report(evaluate_run)
    finally:
        report_html.new_figure = original
    return paths, kept


def _png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def _images(page: str) -> list[bytes]:
    return [base64.b64decode(m) for m in re.findall(r'<img[^>]+src="data:image/png;base64,([^"]+)"', page)]


def test_report_is_self_contained_with_every_figure(evaluate_report, evaluate_run):
    (html_path, mcap_path), _ = evaluate_report
    assert html_path == evaluate_run / "report.html" and mcap_path == evaluate_run / "trajectory.mcap"
    page = html_path.read_text()
    images = _images(page)
    assert len(images) >= 12
    assert len(images) == page.count("<img")
    for png in images:
        w, h = _png_size(png)
        assert w > 100 and h > 50
    # nothing is fetched from anywhere: no external src/href, no stylesheet links
    assert not re.search(r'(src|href)="(https?:)?//', page)
    assert "<link" not in page
    summary = json.loads((evaluate_run / "summary.json").read_text())
    assert summary["recording"]["sha256"] in page and summary["recording"]["path"] in page
    for heading in ("Krasovsky", "fig. 16", "fig. 12", "figs. 14-15", "figs. 8-9", "Outage protocol"):
        assert heading in page
    # no smoother in this run: labelled placeholders, not silent gaps
    for name in ("separation", "residual_hist", "solver_log"):
        assert re.search(rf'id="fig-{name}".*?<figcaption>[^<]*<span class="na">\(not in this run\)', page), name
    assert "Solver log: not in this run" in page


def test_no_figure_of_a_real_run_is_a_failure_placeholder(evaluate_report, forward_run, tmp_path):
    """Every figure of the evaluate and forward runs' reports was drawn: none replaced by "could not be drawn"."""
    from bins500_graph.report import write_report

    paths, _ = evaluate_report
    forward_paths = write_report(forward_run, tmp_path / "forward.html", foxglove=False, strict=False)
    for p in (paths, forward_paths):
        page = p.html.read_text()
        assert p.failed == {}
        assert 'data-figures-failed="0"' in page and 'class="failed"' not in page
        assert "could not be drawn" not in page


def test_a_figure_that_raises_is_reported_as_failed(forward_run, tmp_path, monkeypatch):
    """A broken figure still gives a page (with a labelled placeholder), but write_report raises and
    ``bins500 report`` exits 1 with one line naming the figure: never a silent replacement."""
    from typer.testing import CliRunner

    from bins500_graph.cli.app import app
    from bins500_graph.report import ReportFigureError, write_report
    from bins500_graph.report import figures as fg

    def broken(*args, **kwargs):
        raise ValueError("deliberately broken")

    monkeypatch.setattr(fg, "plot_attitude", broken)
    run = tmp_path / "run"
    shutil.copytree(forward_run, run)
    with pytest.raises(ReportFigureError) as info:
        write_report(run, foxglove=False)
    assert info.value.failed == {"attitude": "ValueError: deliberately broken"} and info.value.exit_code == 1
    page = (run / "report.html").read_text()  # written all the same, the failure stated on it
    assert 'data-figures-failed="1"' in page
    assert re.search(r'<figure id="fig-attitude" class="failed">.*?could not be drawn: ValueError: deliberately '
                     r'broken', page)
    assert "1 figure(s) could not be drawn: attitude (ValueError: deliberately broken)" in page
    relaxed = write_report(run, tmp_path / "relaxed.html", foxglove=False, strict=False)
    assert relaxed.failed == {"attitude": "ValueError: deliberately broken"}
    result = CliRunner().invoke(app, ["report", str(run), "-o", str(tmp_path / "cli.html")])
    assert result.exit_code == 1
    lines = [x for x in result.output.splitlines() if "error" in x]
    assert len(lines) == 1 and "figure(s) could not be drawn: attitude" in lines[0], result.output


def test_every_axis_label_names_its_unit(evaluate_report):
    _, figures = evaluate_report
    assert len(figures) >= 12
    checked = 0
    for fig in figures:
        axes = [ax for ax in fig.axes if ax.get_xticks().size or ax.get_yticks().size]
        for ax in axes:
            if not ax.get_yticks().size:  # a placeholder panel has no ticks
                continue
            assert "[" in ax.get_ylabel() and "]" in ax.get_ylabel(), (fig.axes[0].get_title(), ax.get_ylabel())
            group = ax.get_shared_x_axes().get_siblings(ax)
            xlabels = [a.get_xlabel() for a in group if a.get_xlabel()]
            assert xlabels and all("[" in x for x in xlabels), (ax.get_title(), xlabels)
            checked += 1
    assert checked >= 25


def test_outage_table_repeats_the_summary(evaluate_run, evaluate_report):
    from bins500_graph.report import availability, tables
    from bins500_graph.report import data as rd

    data = rd.load_run(evaluate_run)
    rows = tables.outage_rows(data)
    summary = json.loads((evaluate_run / "summary.json").read_text())
    assert [r["outage_s"] for r in rows] == [30.0]
    assert rows[0]["forward_m"] == pytest.approx(summary["forward"]["outage"]["30"])
    assert rows[0]["smoothed_m"] is None
    details = json.loads((evaluate_run / "evaluate_outages.json").read_text())["30"]
    assert rows[0]["outages"] == len(details["windows"])
    # the unshifted pattern: windows one period apart
    windows = availability.protocol_windows(data)
    starts = np.array([w[0] for w in windows])
    assert len(windows) >= 1 and np.allclose(np.diff(starts) % 90.0, 0.0, atol=1e-6)
    page = (evaluate_run / "report.html").read_text()
    assert f"{summary['forward']['outage']['30']:.3f}" in page


def test_gnss_gaps_and_availability_match_the_simulated_outages(evaluate_run, drive):
    from bins500_graph.report import availability
    from bins500_graph.report import data as rd

    _, _, rec = drive
    data = rd.load_run(evaluate_run)
    gaps = availability.natural_gaps(data)
    true = rec.meta.true_sensor_errors["gnss_outages"]
    assert len(gaps) == len(true)
    for (a, b), o in zip(gaps, true):
        assert a == pytest.approx(o["start_s"], abs=ATOL_GAP_S) and b == pytest.approx(o["end_s"], abs=ATOL_GAP_S)
    avail = availability.gnss_availability(data)
    t = avail.index.to_numpy()
    for o in true:
        inside = (t > o["start_s"] + 1) & (t < o["end_s"] - 1)
        assert np.all(avail["available"].to_numpy()[inside] == 0)
    assert avail["available"].mean() > 0.9
    assert avail["protocol"].sum() > 0


def test_alignment_drift_matches_true_residual_drift(evaluate_run, drive):
    from bins500_graph.calibration.file import calibration_from_dict, flat_parameters
    from bins500_graph.report import data as rd
    from bins500_graph.report import sensors
    from bins500_graph.base.units import RPS_TO_DPH

    _, _, rec = drive
    data = rd.load_run(evaluate_run)
    drift = sensors.alignment_drift(data)
    align = rec.meta.alignment
    assert len(drift) == int((align["fine_s"] - align["coarse_s"]) // 10)
    residual = flat_parameters(calibration_from_dict(rec.meta.true_sensor_errors["residual"]))
    tr = rec.truth
    span = (tr.index > align["coarse_s"]) & (tr.index <= align["fine_s"])
    for ax in "xyz":
        expected = residual[f"gyro_bias_{ax}_dph"] + tr.loc[span, f"gyro_gm_{ax}"].mean() * RPS_TO_DPH
        assert drift[f"gyro_{ax}_dph"].mean() == pytest.approx(expected, abs=ATOL_DRIFT_DPH), ax


def test_sensor_error_truth_is_residual_plus_gauss_markov(evaluate_run, drive):
    from bins500_graph.calibration.file import calibration_from_dict, flat_parameters
    from bins500_graph.report import data as rd
    from bins500_graph.report import sensors
    from bins500_graph.base.units import RPS_TO_DPH

    _, _, rec = drive
    data = rd.load_run(evaluate_run)
    t = np.array([150.0, 300.0])
    truth = sensors.sensor_error_truth(data, t)
    residual = flat_parameters(calibration_from_dict(rec.meta.true_sensor_errors["residual"]))
    gm = np.interp(t, rec.truth.index.to_numpy(), rec.truth["gyro_gm_z"].to_numpy()) * RPS_TO_DPH
    # temperature terms are small (residual coefficient x a few deg C)
    assert truth["gyro_bias_z_dph"].to_numpy() == pytest.approx(residual["gyro_bias_z_dph"] + gm, abs=0.02)


def test_position_errors_krasovsky_and_wgs84(evaluate_run):
    from bins500_graph.report import accuracy
    from bins500_graph.report import data as rd

    data = rd.load_run(evaluate_run)
    pe = accuracy.position_errors(data, data.forward["trajectory"])
    assert pe["reference"] == "truth"
    ds, hz = pe["dS_krasovsky_m"], pe["h_wgs84_m"]
    assert len(ds) > 100 and len(hz) > 100
    assert ds.index.min() >= data.t_nav_start_s
    # the median circular error of the forward solution: measured 2026-12-18 0.85 m
    assert 0.3 < float(np.median(ds)) < 2.5
    summary = data.summary["forward"]["pos_rms_h_m"]
    assert float(np.sqrt(np.mean(hz ** 2))) == pytest.approx(summary, rel=0.05)


def _add_synthetic_smoother(run: Path, shift_north_m: float) -> None:
    """Smoother tables in the run-folder layout: the forward trajectory moved north, tighter sigma."""
    from bins500_graph.base import earth
    from bins500_graph.base.tables import EULER_SD_COLUMNS, NAV_COLUMNS, TRAJECTORY_SD_COLUMNS
    from bins500_graph.io import run_folder

    fw = pd.read_parquet(run / "forward_trajectory.parquet")
    sm = fw.iloc[::10][list(NAV_COLUMNS)].copy()
    r_m, _ = earth.radii(sm["lat"].to_numpy())
    sm["lat"] = sm["lat"] + shift_north_m / (r_m + sm["h"].to_numpy())
    for col in TRAJECTORY_SD_COLUMNS[:3]:
        sm[col] = fw[col].iloc[::10].to_numpy() * 0.5
    for col in TRAJECTORY_SD_COLUMNS[3:6]:
        sm[col] = 0.005
    for col in TRAJECTORY_SD_COLUMNS[6:] + EULER_SD_COLUMNS:
        sm[col] = 1e-4
    se = pd.read_parquet(run / "forward_sensor_errors.parquet").iloc[::10]
    bias_cols = [f"{t}_bias_{a}" for t in ("gyro", "accel") for a in "xyz"]
    rng = np.random.default_rng(11)
    res = pd.DataFrame({"kind": ["gnss_position"] * 300 + ["imu"] * 300,
                        "r_0": rng.standard_normal(600), "r_1": rng.standard_normal(600)})
    log = pd.DataFrame({"iteration": [0, 1, 2, 3], "error": [1e6, 2e4, 1.1e3, 1.05e3],
                        "lambda": [1e-9, 1e-10, 1e-11, 1e-12], "accepted": [True, True, True, False]})
    run_folder.save_smoothed(run, {"trajectory": sm, "bias": se[bias_cols + [f"sd_{c}" for c in bias_cols]] * 1.0,
                                   "residuals": res, "solver_log": log})


def test_smoothed_data_is_drawn_when_present(evaluate_run, tmp_path):
    from bins500_graph.report import accuracy, tables
    from bins500_graph.report import data as rd
    from bins500_graph.report import write_report

    run = tmp_path / "run"
    shutil.copytree(evaluate_run, run)
    _add_synthetic_smoother(run, shift_north_m=1.0)
    data = rd.load_run(run)
    assert data.has_smoothed
    sep = accuracy.separation(data)
    # forward minus smoothed = -1 m north, 0 east
    assert np.median(sep["d_n"]) == pytest.approx(-1.0, abs=ATOL_SEPARATION_M)
    assert np.median(np.abs(sep["d_e"])) < ATOL_SEPARATION_M
    # sigma of the difference: sqrt(sd_f^2 - (sd_f/2)^2) = sd_f * sqrt(3)/2
    fw = data.forward["trajectory"]
    k = len(sep) // 2
    sd_f = np.interp(sep.index[k], fw.index, fw["sd_pos_n"])
    assert sep["sd_d_n"].iloc[k] == pytest.approx(sd_f * np.sqrt(3) / 2, rel=1e-3)
    assert set(tables.smoothed_residuals_by_kind(data)) == {"gnss_position", "imu"}
    page = write_report(run).html.read_text()
    assert "(not in this run)" not in page
    assert "Solver log: not in this run" not in page


def test_report_without_the_recording_still_renders(forward_run, tmp_path):
    from bins500_graph.report import write_report

    run = tmp_path / "moved"
    shutil.copytree(forward_run, run)
    summary = json.loads((run / "summary.json").read_text())
    summary["recording"]["path"] = str(tmp_path / "gone.mcap")
    (run / "summary.json").write_text(json.dumps(summary))
    page = write_report(run).html.read_text()
    assert "Recording not available" in page
    assert len(_images(page)) >= 12
    assert re.search(r'id="fig-raw_prefiltered".*?<span class="na">\(not in this run\)', page)


def test_foxglove_mcap_validates_against_the_schemas(evaluate_report, evaluate_run, drive):
    import jsonschema
    from mcap.reader import make_reader

    from bins500_graph.report.foxglove import GPS_MINUS_UTC_S, GPS_TO_UNIX_S

    _, _, rec = drive
    (_, mcap_path), _ = evaluate_report
    fw = pd.read_parquet(evaluate_run / "forward_trajectory.parquet")
    counts: dict[str, int] = {}
    first: dict[str, tuple] = {}
    validators: dict = {}
    with open(mcap_path, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages():
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            body = json.loads(message.data)
            validators.setdefault(schema.id, jsonschema.Draft202012Validator(json.loads(schema.data))).validate(body)
            assert body["timestamp"]["sec"] * 1_000_000_000 + body["timestamp"]["nsec"] == message.log_time
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            first.setdefault(channel.topic, (message.log_time, body))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert set(counts) == {"/forward/fix", "/forward/pose"}
    assert counts["/forward/fix"] == counts["/forward/pose"] > 100
    t_log, fix = first["/forward/fix"]
    # the recording's own time base (GPS-epoch ns), so the run overlays its recording in Foxglove
    assert t_log == rec.meta.t0_ns + round(fw.index[0] * 1e9)
    assert fix["latitude"] == pytest.approx(np.degrees(fw["lat"].iloc[0]), abs=1e-12)
    assert fix["position_covariance_type"] == 2
    assert meta["bins500_trajectory"]["frame_id"] == "bins500_enu"
    # and the true UTC start is stated: a 2026 drive -> Unix time in 2026
    t0_unix = int(meta["bins500_trajectory"]["t0_unix_ns"])
    assert t0_unix == rec.meta.t0_ns + (GPS_TO_UNIX_S - GPS_MINUS_UTC_S) * 1_000_000_000
    assert 1.77e9 < t0_unix / 1e9 < 1.80e9


def test_pose_forward_axis_points_along_the_heading():
    from bins500_graph.report.foxglove import enu_pose

    heading = np.radians([0.0, 90.0, 30.0, -120.0])
    traj = pd.DataFrame({"lat": np.full(4, 0.9), "lon": np.full(4, 0.6), "h": np.full(4, 100.0),
                         "roll": np.zeros(4), "pitch": np.radians([0.0, 0.0, 10.0, 0.0]), "heading": heading})
    pos, q_xyzw = enu_pose(traj, 0.9, 0.6, 100.0)
    assert np.allclose(pos, 0.0, atol=1e-9)
    x, y, z, w = q_xyzw.T
    # rotate the body forward axis (1, 0, 0) by the quaternion: first column of the rotation matrix
    fwd = np.stack([1 - 2 * (y ** 2 + z ** 2), 2 * (x * y + w * z), 2 * (x * z - w * y)], axis=1)
    pitch = traj["pitch"].to_numpy()
    expected = np.stack([np.sin(heading) * np.cos(pitch), np.cos(heading) * np.cos(pitch), np.sin(pitch)], axis=1)
    assert np.allclose(fwd, expected, atol=1e-12)


def test_cli_report_writes_the_named_file(forward_run, tmp_path):
    out = tmp_path / "elsewhere.html"
    proc = subprocess.run([sys.executable, "-m", "bins500_graph.cli.app", "report", str(forward_run), "-o", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert f"report: {out.resolve()}" in proc.stdout
    assert out.exists() and len(_images(out.read_text())) >= 12
    assert (forward_run / "trajectory.mcap").exists()


def test_cli_report_on_a_folder_without_summary_is_a_one_line_error(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "bins500_graph.cli.app", "report", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "no summary.json" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_foxglove_times_share_the_recording_timeline(tmp_path):
    """trajectory.mcap log times are the recording's own (t0_ns + t_s), so both overlay in Foxglove."""
    import pandas as pd
    from mcap.reader import make_reader

    from bins500_graph.report.foxglove import write_trajectory_mcap

    t0_ns = 1_464_336_018 * 1_000_000_000  # a GPS-epoch time
    t_s = np.arange(0.0, 5.0, 0.5)
    traj = pd.DataFrame({"lat": np.full(t_s.size, 0.97), "lon": np.full(t_s.size, 0.65), "h": np.full(t_s.size, 200.0),
                         "vel_n": 0.0, "vel_e": 0.0, "vel_d": 0.0, "roll": 0.0, "pitch": 0.0, "heading": 0.3},
                        index=pd.Index(t_s, name="t_s"))
    path = tmp_path / "trajectory.mcap"
    write_trajectory_mcap(path, {"forward": traj}, t0_ns=t0_ns, time_system="gps")
    with open(path, "rb") as fh:
        times = sorted({m.log_time for _, _, m in make_reader(fh).iter_messages(topics=["/forward/fix"])})
    assert times == [t0_ns + int(round(t * 1e9)) for t in t_s]


def test_flagged_segments_are_tabled_and_shaded(forward_run, tmp_path):
    """forward_flags.parquet rows appear in the report's flag table; degraded spans feed the shading."""
    import pandas as pd

    from bins500_graph.report import data as rd
    from bins500_graph.report import tables
    from bins500_graph.report import write_report

    run = tmp_path / "flagged"
    shutil.copytree(forward_run, run)
    flags = pd.read_parquet(run / "forward_flags.parquet")
    extra = pd.DataFrame([{"t_start_s": 200.0, "t_end_s": 205.0, "source": "prefilter", "kind": "stuck",
                           "severity": "degraded", "count": 1, "detail": "gyro z: 500 samples"}])
    pd.concat([flags, extra], ignore_index=True).astype({"count": "int64"}).to_parquet(run / "forward_flags.parquet")
    data = rd.load_run(run, load_recording=False)
    assert (200.0, 205.0) in tables.flag_spans(data, "forward")
    assert tables.flag_spans(data, "smoothed") == []
    page = write_report(run).html.read_text()
    assert 'id="flags"' in page and "gyro z: 500 samples" in page and "Flagged segments (" in page
    info = json.loads((run / "forward_info.json").read_text())
    assert info["flags"]["total"] == len(flags)
