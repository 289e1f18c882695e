"""Variant sweeps: the matrix, the local pool against a real Dask cluster on loopback (equal metrics),
the prefilter cache against the uncached pipeline, failed variants, re-runs that skip finished work,
``kill -9`` in the middle of a sweep, and the comparison report.

The drive is a short simulated figure-8 written to a real MCAP file in a fixture.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bins500_graph.config import load_config
from bins500_graph.base.errors import Bins500Error

OUTAGE = {"length_s": 30, "period_s": 90}
METRICS = ("forward_pos_rms_h_m", "forward_vel_rms_h_mps", "forward_heading_rms_deg", "forward_outage_30_m",
           "forward_nees_mean", "nis_mean")


def _write_matrix(path: Path, content: dict) -> Path:
    import yaml

    path.write_text(yaml.safe_dump(content, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    from bins500_graph.io.mcap import write_recording
    from bins500_graph.sim.simulate import simulate

    folder = tmp_path_factory.mktemp("sweep")
    rec = simulate("figure8", duration_s=150.0, align_s=30.0, imu_rate_hz=100.0, seed=3)
    return write_recording(folder / "f8.mcap", rec)


@pytest.fixture(scope="module")
def matrix(drive):
    return _write_matrix(drive.parent / "matrix.yaml", {
        "recordings": [drive.name],
        "axes": {"imu_rate_hz": [100, 50], "drift_model_scale": [1.0, 10.0]},
        "variants": [{"state_set": "nav99"}],  # invalid value: this variant fails, the others run
        "outage": OUTAGE,
    })


@pytest.fixture(scope="module")
def local_run(matrix):
    from bins500_graph.report.sweep_report import write_sweep_report
    from bins500_graph.sweep import load_matrix, run_sweep

    out = matrix.parent / "local"
    m = load_matrix(matrix)
    outcome = run_sweep(m, out, workers=2)
    write_sweep_report(out, outcome.table, matrix=m)
    return outcome


# ------------------------------------------------------------------------------------------------
# the matrix

def test_matrix_product_aliases_and_explicit_variants(matrix):
    from bins500_graph.sweep import load_matrix

    m = load_matrix(matrix)
    assert len(m.variants) == 5
    assert m.variants[0].overrides == {"strapdown.imu_rate_hz": 100, "filter.drift_model.drift_model_scale": 1.0}
    assert m.variants[-1].overrides == {"filter.state_set": "nav99"}
    assert m.axis_names == ("imu_rate_hz", "drift_model_scale", "state_set")
    assert m.outages == ((30.0, 90.0),)


def test_matrix_dotted_keys_prefilter_and_smoother_axes(drive):
    from bins500_graph.sweep import load_matrix
    from bins500_graph.sweep.tasks import build_tasks

    path = _write_matrix(drive.parent / "m_dotted.yaml", {
        "recordings": [drive.name], "base": {"filter": {"state_set": "nav15"}},
        "axes": {"filter.noise.gyro_arw_deg_rth": [0.002, 0.004], "prefilter": [{}, {"enabled": False}],
                 "smoother": [False, True], "keyframe_interval_s": [1.0], "method": ["rate"]},
        "outage": {"length_s": 30}})
    m = load_matrix(path)
    assert len(m.variants) == 8
    assert m.outages == ((30.0, 90.0),)
    assert {v.smoothed for v in m.variants} == {False, True}
    tasks = build_tasks(m)
    cfgs = [t.config for t in tasks]
    assert all(c["filter"]["state_set"] == "nav15" and c["strapdown"]["method"] == "rate" for c in cfgs)
    assert {c["prefilter"]["enabled"] for c in cfgs} == {True, False}
    assert {c["filter"]["noise"]["gyro_arw_deg_rth"] for c in cfgs} == {0.002, 0.004}
    assert len({t.variant_hash for t in tasks}) == 8  # the smoother flag is part of the hash


@pytest.mark.parametrize("axes, word", [({"imu_rate": [100]}, "imu_rate"),
                                        ({"filter.noise.gyro_arw": [1.0]}, "filter.noise.gyro_arw")])
def test_unknown_axis_is_one_line_naming_file_and_key(drive, axes, word):
    from bins500_graph.sweep import load_matrix

    path = _write_matrix(drive.parent / "m_bad.yaml", {"recordings": [drive.name], "axes": axes})
    with pytest.raises(Bins500Error) as err:
        load_matrix(path)
    msg = str(err.value)
    assert "\n" not in msg and str(path) in msg and repr(word) in msg


def test_cli_rejects_unknown_axis_with_exit_code(drive, tmp_path):
    from typer.testing import CliRunner

    from bins500_graph.cli.app import app

    path = _write_matrix(drive.parent / "m_cli_bad.yaml", {"recordings": [drive.name], "axes": {"rate": [1]}})
    res = CliRunner().invoke(app, ["sweep", str(path), "--out", str(tmp_path / "s")])
    assert res.exit_code == 2
    assert "unknown axis 'rate'" in res.output and str(path) in res.output


# ------------------------------------------------------------------------------------------------
# the local pool

def test_local_sweep_tables_failed_variant_and_files(local_run, matrix):
    out = local_run.out_dir
    csv = pd.read_csv(out / "results.csv")
    pq = pd.read_parquet(out / "results.parquet")
    assert len(csv) == len(pq) == 5
    ok = pq[pq["status"] == "ok"]
    failed = pq[pq["status"] == "failed"]
    assert len(ok) == 4 and len(failed) == 1
    assert "nav99" in failed["error"].iloc[0] and "matrix.yaml" in failed["error"].iloc[0]
    for col in (*METRICS, "imu_rate_hz", "drift_model_scale", "state_set", "cpu_s", "wall_s",
                "recording_sha256", "variant_hash"):
        assert col in pq.columns
    assert np.all(np.isfinite(ok[list(METRICS)].to_numpy(float)))
    assert set(ok["imu_rate_used_hz"]) == {100.0, 50.0}
    assert (ok["n_outages_30"] >= 1).all()
    assert (pq["recording_sha256"].str.len() == 64).all()
    for key in ok["key"]:
        traj = pd.read_parquet(out / "variants" / key / "forward_trajectory.parquet")
        assert {"lat", "lon", "vel_n", "vel_e"} <= set(traj.columns)
        row = json.loads((out / "variants" / f"{key}.json").read_text())
        assert row["status"] == "ok" and row["config"]["filter"]["state_set"] == load_config(None)["filter"]["state_set"]
    page = (out / "report.html").read_text()
    assert 'id="fig-mistuning"' in page and "data:image/png;base64," in page
    assert "Best variant per metric" in page and "http://" not in page and "https://" not in page
    assert 'data-figures-failed="0"' in page and "could not be drawn" not in page  # every figure was drawn


def test_sweep_report_states_a_figure_that_raised(local_run, monkeypatch):
    from bins500_graph.report import sweep_report
    from bins500_graph.sweep.analysis import best_variants

    def broken(*args, **kwargs):
        raise RuntimeError("deliberately broken")

    monkeypatch.setattr(sweep_report, "plot_cost_by_variant", broken)
    table = local_run.table
    page = sweep_report.build_sweep_html(table, best_variants(table))
    assert 'data-figures-failed="1"' in page
    assert "1 figure(s) could not be drawn: cost (RuntimeError: deliberately broken)" in page


def test_cached_prefilter_equals_uncached_pipeline(local_run, drive):
    """The shared prefiltered/decimated increments give the metrics of the plain pipeline."""
    from bins500_graph.calibration.file import calibration_from_dict
    from bins500_graph.config import load_config
    from bins500_graph.evaluation.protocol import evaluate
    from bins500_graph.io.mcap import read_recording

    table = local_run.table
    row = table[(table["imu_rate_hz"] == 50.0) & (table["drift_model_scale"] == 10.0)].iloc[0]
    rec = read_recording(drive)
    cfg = load_config(overrides={"strapdown.imu_rate_hz": 50.0, "filter.drift_model.drift_model_scale": 10.0})
    cal = calibration_from_dict(rec.meta.factory_calibration)
    direct = evaluate(rec, cfg, cal, outage_s=30.0, period_s=90.0)
    assert row["forward_outage_30_m"] == direct["forward"]["outage"]["30"]
    assert row["forward_pos_rms_h_m"] == direct["forward"]["pos_rms_h_m"]
    assert row["forward_nees_mean"] == direct["consistency"]["forward_nees_mean"]


def test_worker_cache_holds_the_prefilter_stage_value(matrix, drive):
    """The worker cache keeps ``CleanImu`` values (fault table and calibration included) equal to
    ``clean_imu`` of the task's configuration: a hit returns the same object, a second rate reuses the
    prefiltered increments at the recorded rate and counts as a miss."""
    from bins500_graph.prefilter.stage import CleanImu, clean_imu
    from bins500_graph.sweep import load_matrix
    from bins500_graph.sweep.tasks import build_tasks
    from bins500_graph.sweep.worker import WorkerCache

    tasks = [t for t in build_tasks(load_matrix(matrix)) if t.error is None]
    by_rate: dict = {}
    for t in tasks:
        by_rate.setdefault(t.config["strapdown"]["imu_rate_hz"], []).append(t)
    assert sorted(by_rate) == [50, 100] and all(len(v) == 2 for v in by_rate.values())
    cache = WorkerCache()
    rec = cache.recording(str(drive), tasks[0].recording_sha256)
    cal = cache.calibration(tasks[0], rec)
    first, cached, _ = cache.clean_imu(by_rate[50][0], rec, cal)
    assert isinstance(first, CleanImu) and not cached
    again, cached, seconds = cache.clean_imu(by_rate[50][1], rec, cal)
    assert again is first and cached and seconds == 0.0
    native, cached, _ = cache.clean_imu(by_rate[100][0], rec, cal)
    assert not cached and (cache.hits, cache.misses) == (1, 2)
    for task, value in ((by_rate[50][0], first), (by_rate[100][0], native)):
        direct = clean_imu(rec, cal, task.config)
        pd.testing.assert_frame_equal(value.imu, direct.imu, check_exact=True)
        pd.testing.assert_frame_equal(value.faults, direct.faults)
        assert value.calibration is cal and value.recorded_interval_s == direct.recorded_interval_s
        assert value.rate_hz == pytest.approx(task.config["strapdown"]["imu_rate_hz"])


def test_rerun_skips_done_and_recomputes_missing(local_run, matrix):
    from bins500_graph.sweep import run_sweep

    out = local_run.out_dir
    before = pd.read_parquet(out / "results.parquet")
    again = run_sweep(matrix, out, workers=0)
    assert again.n_skipped == 4 and again.n_run == 1  # only the failed (invalid) variant is retried
    # remove one result and leave a torn temporary file and a corrupt JSON behind: both re-run
    victim, corrupt = before[before["status"] == "ok"]["key"].iloc[:2]
    (out / "variants" / f"{victim}.json").unlink()
    (out / "variants" / f"{corrupt}.json").write_text('{"schema": 1, "key": "')
    (out / "variants" / f".{victim}.json.abc.tmp").write_text("{")
    third = run_sweep(matrix, out, workers=0)
    assert third.n_run == 3 and third.n_skipped == 2
    assert not list((out / "variants").glob(".*.tmp"))
    after = pd.read_parquet(out / "results.parquet")
    cols = ["key", *METRICS]
    pd.testing.assert_frame_equal(before[cols].sort_values("key").reset_index(drop=True),
                                  after[cols].sort_values("key").reset_index(drop=True))


# ------------------------------------------------------------------------------------------------
# Dask on loopback

def test_dask_cluster_metrics_equal_local(local_run, matrix):
    import distributed  # dask[distributed] is a core dependency: fail, never skip
    from bins500_graph.sweep import run_sweep

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        outcome = run_sweep(matrix, matrix.parent / "dask", scheduler=cluster.scheduler_address)
    assert outcome.executor == "dask" and outcome.workers == 2
    dask_t = outcome.table.sort_values("key").reset_index(drop=True)
    local_t = local_run.table.sort_values("key").reset_index(drop=True)
    assert list(dask_t["key"]) == list(local_t["key"])
    assert list(dask_t["status"]) == list(local_t["status"])
    ok = dask_t["status"] == "ok"
    for col in (*METRICS, "n_outages_30", "t_nav_start_s"):
        assert dask_t.loc[ok, col].tolist() == local_t.loc[ok, col].tolist(), col  # exactly equal
    assert dask_t.loc[ok, "worker"].str.split(":").str[1].nunique() >= 1


# ------------------------------------------------------------------------------------------------
# kill -9

def test_kill9_leaves_no_corrupt_result_and_rerun_completes(drive, tmp_path, valid_summary):
    from bins500_graph.sweep.store import read_result

    matrix = _write_matrix(drive.parent / "m_kill.yaml", {
        "recordings": [drive.name], "axes": {"drift_model_scale": [0.1, 1.0, 3.0, 10.0]},
        "outage": OUTAGE, "workers": 1})
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "bins500_graph.cli.app", "sweep", str(matrix), "--out", str(out)]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 240.0
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if len(list((out / "variants").glob("*.json"))) >= 1:
                break
            time.sleep(0.02)
        assert proc.poll() is None, proc.stderr.read().decode()
        os.killpg(proc.pid, signal.SIGKILL)  # the CLI and its pool worker (same session)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    stored = list((out / "variants").glob("*.json"))
    assert 1 <= len(stored) < 4
    assert not (out / "results.csv").exists()
    for path in stored:  # every result file that exists is complete
        row = read_result(path)
        assert row is not None and row["status"] == "ok"
    done = subprocess.run(cmd, capture_output=True, timeout=300)
    assert done.returncode == 0, done.stderr.decode()
    summary = valid_summary(out)
    assert summary["n_skipped"] == len(stored) and summary["n_run"] == 4 - len(stored)
    table = pd.read_csv(out / "results.csv")
    assert len(table) == 4 and (table["status"] == "ok").all()


# ------------------------------------------------------------------------------------------------
# report pieces

def test_best_variants_rules():
    from bins500_graph.sweep.analysis import best_variants

    table = pd.DataFrame({
        "recording": ["a", "a", "a", "b", "b", "b"], "variant_hash": ["h1", "h2", "h3"] * 2,
        "variant": ["v1", "v2", "v3"] * 2, "status": ["ok", "ok", "ok", "ok", "ok", "failed"],
        "forward_outage_60_m": [1.0, 2.0, 0.1, 1.0, 0.5, np.nan],
        "forward_nees_mean": [0.5, 1.2, 1.0, 0.5, 1.2, np.nan]})
    best = {r["metric"]: r for r in best_variants(table)}
    # v3 failed on recording b: not ranked; v2 mean 1.25 > v1 mean 1.0
    assert best["forward_outage_60_m"]["best_variant"] == "v1"
    assert best["forward_outage_60_m"]["best_value"] == pytest.approx(1.0)
    assert best["forward_nees_mean"]["best_variant"] == "v2"  # |log 1.2| < |log 0.5|
    assert best["forward_nees_mean"]["rule"] == "closest to 1"


def test_plot_functions_label_every_axis_with_unit():
    from matplotlib.figure import Figure

    from bins500_graph.report.sweep_report import (plot_cost_by_variant, plot_metric_by_variant,
                                                   plot_velocity_mistuning)

    t = np.arange(0.0, 100.0, 0.1)
    rng = np.random.default_rng(1)
    traj = pd.DataFrame({"vel_e": np.sin(t / 10), "vel_n": np.cos(t / 10)}, index=pd.Index(t, name="t_s"))
    gnss = pd.DataFrame({"vel_e": np.sin(t[::10] / 10) + rng.normal(0, 0.01, 100),
                         "vel_n": np.cos(t[::10] / 10)}, index=pd.Index(t[::10], name="t_s"))
    fig = Figure(figsize=(8, 8))
    axes = fig.subplots(4, 1)
    plot_velocity_mistuning(axes, {"x1": traj, "x10": traj * 1.01}, gnss, [(40.0, 70.0)])
    fig2 = Figure()
    ax_m, ax_c = fig2.subplots(2, 1)
    values = pd.DataFrame({"value": [0.3, 0.5]}, index=["a", "b"])
    plot_metric_by_variant(ax_m, values, "forward_outage_60_m", smoothed=pd.Series([0.05, 0.1], index=["a", "b"]))
    plot_cost_by_variant(ax_c, pd.DataFrame({"cpu_s": [1.0, 2.0], "wall_s": [1.1, 2.2]}, index=["a", "b"]))
    for ax in [*axes, ax_m, ax_c]:
        for label in (ax.get_xlabel(), ax.get_ylabel()):
            assert "[" in label and "]" in label, label
    assert ax_m.get_xlabel().endswith("[m]")


def test_error_model_is_a_state_set_value(drive):
    """Issue 8: the 17-state model is selectable on the state_set axis (``bins500-17/nav15``) and by
    ``model``; the variant's validated configuration carries both keys; the error models agree with
    the configuration's own choices."""
    from bins500_graph.config.load import _load_defaults, default_config
    from bins500_graph.sweep import load_matrix
    from bins500_graph.sweep.matrix import ERROR_MODELS
    from bins500_graph.sweep.tasks import build_tasks

    schema = _load_defaults(str(Path(__import__("bins500_graph").__file__).parent / "data" / "config"))[1]
    assert tuple(schema["filter"]["model"]["choices"]) == ERROR_MODELS
    path = _write_matrix(drive.parent / "m_model.yaml", {
        "recordings": [drive.name], "axes": {"state_set": ["nav15", "bins500-17/nav15", "bins500-17"]},
        "variants": [{"model": "bins500-17", "state_set": "full33"}], "outage": OUTAGE})
    m = load_matrix(path)
    assert [v.overrides for v in m.variants] == [
        {"filter.state_set": "nav15"}, {"filter.model": "bins500-17", "filter.state_set": "nav15"},
        {"filter.model": "bins500-17"}, {"filter.model": "bins500-17", "filter.state_set": "full33"}]
    cfgs = [t.config["filter"] for t in build_tasks(m)]
    default_set = default_config()["filter"]["state_set"]
    assert [(c["model"], c["state_set"]) for c in cfgs] == [
        ("phi", "nav15"), ("bins500-17", "nav15"), ("bins500-17", default_set), ("bins500-17", "full33")]


def test_sweep_runs_the_17_state_model(drive, tmp_path):
    from bins500_graph.evaluation.protocol import evaluate
    from bins500_graph.io.mcap import read_recording
    from bins500_graph.sweep import run_sweep

    path = _write_matrix(drive.parent / "m_model_run.yaml", {
        "recordings": [drive.name], "axes": {"state_set": ["bins500-17/nav15"]}, "outage": OUTAGE})
    res = run_sweep(path, tmp_path / "out", workers=1)
    row = pd.read_parquet(tmp_path / "out" / "results.parquet").iloc[0]
    assert row["status"] == "ok", row.get("error")
    # the same number as a direct evaluate of the 17-state model (an independent path: no sweep cache)
    direct = evaluate(read_recording(drive), {"filter": {"model": "bins500-17", "state_set": "nav15"}}, None,
                      OUTAGE["length_s"], OUTAGE["period_s"])
    assert direct["result"].info["model"] == "bins500-17"
    col = [c for c in row.index if c.startswith("forward_outage_")][0]
    assert row[col] == pytest.approx(direct["forward"]["outage"][str(int(OUTAGE["length_s"]))], rel=1e-6)
    assert res is not None
