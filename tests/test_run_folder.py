"""The run folder (bins500_graph.io.run_folder): table round trips, the summary builder, its JSON Schema,
stage timings.

The commands' own summaries are validated where the command tests run them (``valid_summary`` in
conftest.py); here the builder's blocks for every command shape, the schema's refusals, and the demo's
merged summary.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.flags import empty_flags, flag_counts
from bins500_graph.base.tables import NAV_COLUMNS, TRAJECTORY_SD_COLUMNS
from bins500_graph.io import run_folder

SHA = "0" * 64


def _recording_block():
    return {"path": "drive.mcap", "sha256": SHA, "duration_s": 600.0, "imu_rate_hz": 100.0, "gnss_rate_hz": 1.0}


def _accuracy(outage=None):
    return run_folder.accuracy_block({"pos_rms_h_m": 0.4, "vel_rms_h_mps": 0.02, "heading_rms_deg": 0.05,
                                      "reference": "truth"}, outage)


def _evaluate_summary(**extra):
    return run_folder.build_summary(
        "evaluate", recording=_recording_block(), timing={"read": 1.0, "prefilter": 0.5, "forward": 3.0},
        reference="truth", forward=_accuracy({"30": 1.2}), smoothed=_accuracy({"30": 0.3}),
        consistency=run_folder.consistency_block(1.1, 0.9, 1.0),
        flags=run_folder.flags_block(flag_counts(empty_flags()), flag_counts(empty_flags())), model="phi",
        config={"filter": {"model": "phi"}}, calibration_file="factory snapshot", **extra)


def _calibrate_summary():
    timer = run_folder.StageTimer()
    for stage, s in (("read", 1.0), ("prefilter", 0.5), ("forward", 3.0), ("smoother", 9.0), ("posterior", 2.0),
                     ("calibrate", 0.1)):
        timer.add(stage, s)
    return run_folder.build_summary(
        "calibrate", recording=_recording_block(), timing=timer, reference="truth", forward=_accuracy(),
        smoothed=_accuracy(), consistency=run_folder.consistency_block(1.1, 0.9, 1.0),
        calibration={"gyro_bias_x_dph": {"factory": 0.0, "refined": 0.02, "sd": 0.003, "truth": 0.021,
                                         "observable": True, "reason": "ok"}},
        solver={"iterations": 4, "initial_error": 1e5, "final_error": 1e3, "converged": True, "reason": "ok",
                "ok": True},
        observability_rule={"max_sd_ratio": 0.5},
        calibration_file={"parent": "f.yaml", "parent_sha256": SHA, "refined": "r.yaml", "refined_sha256": SHA})


def test_the_shipped_schema_is_a_valid_draft_2020_12_schema():
    import jsonschema

    schema = run_folder.summary_schema()
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    jsonschema.Draft202012Validator.check_schema(schema)
    assert set(schema["$defs"]["timing"]["required"]) == set(run_folder.STAGES) | {"total"}


def test_every_command_shape_validates():
    for summary in (_evaluate_summary(), _calibrate_summary()):
        data = run_folder.validate_summary(summary)
        for key in ("recording", "timing_s", "peak_rss_mb", "forward", "smoothed", "calibration", "consistency",
                    "calibration_gain", "predicted", "reference", "flags", "provenance"):
            assert key in data, key
    sweep = run_folder.build_summary("sweep", recording=None, timing=run_folder.StageTimer(), matrix="m.yaml",
                                     recordings=["a.mcap"], n_pairs=2, n_run=2, n_skipped=0, n_failed=0,
                                     executor="local")
    assert run_folder.validate_summary(sweep)["recording"] is None
    identify = run_folder.build_summary("identify", recording=_recording_block(), timing={"identify": 2.0},
                                        identify={"segments": 3})
    assert run_folder.validate_summary(identify)["timing_s"]["identify"] == 2.0
    plan = run_folder.build_summary("plan", recording=None, timing={},
                                    predicted={"gyro_scale_z_ppm": {"sd": 20.0, "observable": True, "reason": "turns"}})
    run_folder.validate_summary(plan)


@pytest.mark.parametrize("break_it, where", [
    (lambda s: s.pop("timing_s"), "timing_s"),
    (lambda s: s["timing_s"].pop("posterior"), "posterior"),
    (lambda s: s["timing_s"].__setitem__("forward", -1.0), "forward"),
    (lambda s: s["recording"].__setitem__("sha256", "abc"), "sha256"),
    (lambda s: s.__setitem__("reference", "map"), "reference"),
    (lambda s: s["forward"].__setitem__("outage", {}), "outage"),
    (lambda s: s["forward"].pop("vel_rms_h_mps"), "vel_rms_h_mps"),
    (lambda s: s["consistency"].pop("nis_mean"), "nis_mean"),
    (lambda s: s.pop("model"), "model"),
    (lambda s: s["flags"].__setitem__("forward", {"total": 1}), "degraded"),
])
def test_the_schema_refuses_a_broken_summary(break_it, where):
    summary = json.loads(run_folder.summary_text(_evaluate_summary()))
    break_it(summary)
    with pytest.raises(Bins500Error, match="breaks its schema") as err:
        run_folder.validate_summary(summary)
    assert where in str(err.value)


def test_calibrate_needs_its_stages_and_blocks():
    summary = json.loads(run_folder.summary_text(_calibrate_summary()))
    run_folder.validate_summary(summary)
    for key, value in (("calibration", None), ("solver", None)):
        broken = dict(summary, **{key: value})
        with pytest.raises(Bins500Error, match=key):
            run_folder.validate_summary(broken)
    broken = json.loads(json.dumps(summary))
    broken["timing_s"]["posterior"] = None
    with pytest.raises(Bins500Error, match="posterior"):
        run_folder.validate_summary(broken)


def test_contract_keys_cannot_be_passed_as_extras():
    with pytest.raises(Bins500Error, match="contract keys"):
        run_folder.build_summary("forward", recording=None, timing={}, provenance={})


def test_stage_timer_reports_every_stage_and_a_split():
    timer = run_folder.StageTimer()
    with timer("forward"):
        pass
    timer.add("forward", 2.0)
    timer.take("prefilter", 0.5, from_stage="forward")
    timer.add("smoother", None)
    timing = timer.timing_s()
    assert list(timing)[:len(run_folder.STAGES)] == list(run_folder.STAGES) and list(timing)[-1] == "total"
    assert timing["prefilter"] == 0.5 and 1.5 <= timing["forward"] < 1.6
    assert timing["smoother"] is None and timing["report"] is None and timing["total"] >= 0.0


def test_record_stage_time_keeps_the_rest_of_the_summary(tmp_path):
    summary = _evaluate_summary()
    run_folder.write_summary(tmp_path, summary)
    run_folder.record_stage_time(tmp_path, "report", 3.5)
    back = run_folder.validate_summary(tmp_path)
    assert back["timing_s"]["report"] == 3.5 and list(back["timing_s"])[-1] == "total"
    assert back["forward"] == json.loads(run_folder.summary_text(summary))["forward"]


def test_demo_summary_merges_the_calibration_run(tmp_path):
    from bins500_graph.cli.commands.demo import demo_summary

    evaluate = json.loads(run_folder.summary_text(_evaluate_summary()))
    calibrate = json.loads(run_folder.summary_text(_calibrate_summary()))
    merged = demo_summary(evaluate, calibrate, calib_dir=tmp_path / "calibrate", refined=tmp_path / "r.yaml",
                          factory=tmp_path / "f.yaml", t_calibrate_s=20.0, t_evaluate_s=60.0)
    data = run_folder.validate_summary(merged)
    assert data["calibration"] == calibrate["calibration"] and data["demo_timing_s"]["evaluate"] == 60.0
    assert data["calibration_run"]["timing_s"]["posterior"] == 2.0


def test_calibration_gain_block_validates_and_states_the_reduction(tmp_path):
    """calibration_gain from two evaluate summaries of one drive: the schema accepts it, the reduction is
    1 - refined / factory per outage length, and a missing length gives None, not an error."""
    from bins500_graph.cli.commands.demo import calibration_gain, demo_summary, gain_lines

    factory = json.loads(run_folder.summary_text(_evaluate_summary()))
    factory["forward"]["outage"] = {"30": 1.2, "60": 2.0, "120": None}
    refined = json.loads(run_folder.summary_text(_evaluate_summary()))
    refined["forward"]["outage"] = {"30": 0.9, "60": 1.0, "120": 3.0}
    calibrate = json.loads(run_folder.summary_text(_calibrate_summary()))
    merged = demo_summary(refined, calibrate, calib_dir=tmp_path / "calibrate", refined=tmp_path / "r.yaml",
                          factory=tmp_path / "f.yaml", t_calibrate_s=20.0, t_evaluate_s=60.0)
    merged["calibration_gain"] = gain = calibration_gain(factory, merged, calibrated_on=tmp_path / "cal.mcap",
                                                         calibration=merged["calibration"])
    data = run_folder.validate_summary(merged)
    assert data["calibration_gain"]["reduction"] == {"30": pytest.approx(0.25), "60": pytest.approx(0.5), "120": None}
    assert gain["refined_parameters"] == ["gyro_bias_x_dph"] and gain["recording"] == refined["recording"]
    text = "\n".join(gain_lines(gain))
    assert "-50%" in text and "cal.mcap" in text
    bad = dict(merged, calibration_gain={"recording": "x", "factory": {"outage": {"60 s": 1.0}}, "refined": {"outage": {}}})
    with pytest.raises(Bins500Error):
        run_folder.validate_summary(bad)


def test_forward_tables_and_covariance_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    t = np.arange(5.0)
    traj = pd.DataFrame(rng.standard_normal((5, 18)), columns=list(NAV_COLUMNS + TRAJECTORY_SD_COLUMNS),
                        index=pd.Index(t, name="t_s"))
    traj.attrs["t0_ns"] = 123
    A = rng.standard_normal((5, 9, 9))
    cov = np.einsum("kij,klj->kil", A, A)
    paths = run_folder.save_forward(tmp_path, {"trajectory": traj, "nav_cov": run_folder.covariance_table(t, cov),
                                               "flags": empty_flags()}, {"state_set": "nav15", "x": np.nan})
    assert {p.name for p in paths} == {"forward_trajectory.parquet", "forward_nav_cov.parquet",
                                       "forward_flags.parquet", "forward_info.json"}
    tables, info = run_folder.load_forward(tmp_path)
    pd.testing.assert_frame_equal(tables["trajectory"], traj)
    assert tables["trajectory"].attrs["t0_ns"] == 123
    np.testing.assert_array_equal(run_folder.covariance_from_table(tables["nav_cov"]), cov)
    assert info == {"state_set": "nav15", "x": None}
    with pytest.raises(Bins500Error, match="unknown forward tables"):
        run_folder.save_forward(tmp_path, {"trajectry": traj})


def test_residuals_round_trip_per_kind():
    rng = np.random.default_rng(4)
    residuals = {"imu": rng.standard_normal((4, 9)), "gnss_position": rng.standard_normal((3, 3)),
                 "prior": rng.standard_normal((2, 1))}
    table = run_folder.residuals_table(residuals)
    assert list(table.columns) == ["kind"] + [f"r_{i}" for i in range(9)]
    back = run_folder.residuals_from_table(table)
    assert set(back) == set(residuals)
    for kind, r in residuals.items():
        np.testing.assert_array_equal(back[kind], r)
    assert run_folder.residuals_table({}) is None and run_folder.residuals_from_table(None) == {}


def test_load_run_tables_needs_a_summary(tmp_path):
    with pytest.raises(Bins500Error, match="no summary.json"):
        run_folder.load_run_tables(tmp_path)
    with pytest.raises(Bins500Error, match="does not exist"):
        run_folder.load_run_tables(tmp_path / "absent")
    (tmp_path / "forward_trajectory.parquet").write_text("not parquet")
    run_folder.write_summary(tmp_path, _evaluate_summary())
    with pytest.raises(Bins500Error, match="cannot read parquet"):
        run_folder.load_run_tables(tmp_path)


def test_schema_is_package_data():
    """pyproject's package-data glob ships the schema (an installed wheel has it, not only a checkout)."""
    import tomllib
    from fnmatch import fnmatch
    from pathlib import Path

    root = Path(run_folder.__file__).resolve().parents[2]
    globs = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["bins500_graph"]
    rel = run_folder.SUMMARY_SCHEMA_PATH.relative_to(root / "bins500_graph").as_posix()
    assert any(fnmatch(rel, g) for g in globs), (rel, globs)
