"""``bins500 calibrate``: smooth the drive and write the refined, observability-gated calibration file.

Order of the writes (crash safety: every file is written to a temporary name and moved into place,
so ``kill -9`` never leaves a partial file): the forward result as soon as the forward filter ends,
then the smoothed result (:meth:`~bins500_graph.smoother.result.SmoothedResult.save`) and the
per-parameter table ``calibration.parquet`` (factory, refined, sd, gate verdict;
:func:`bins500_graph.io.run_folder.save_calibration_table`), then the refined calibration file, and
``summary.json`` last (its presence means the run completed).  An existing calibration file is
refused before any computation unless ``--force`` (exit code 3).

``timing_s``: ``read``, ``prefilter``, ``forward``, ``smoother``, ``posterior`` (the joint posterior
covariance), ``calibrate`` (the observability gate, the refined calibration composed and its file
written), ``write`` (the run folder's tables).
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.files import file_sha256, sha256_in_background
from bins500_graph.io import run_folder
from bins500_graph.calibration.file import calibration_from_dict, flat_parameters, load_calibration, new_provenance, save_calibration
from bins500_graph.calibration.pipeline import calibrate
from bins500_graph.cli.commands.tuning import apply_tune, check_tune
from bins500_graph.config import config_hash, load_config
from bins500_graph.evaluation.metrics import forward_metrics, smoothed_metrics
from bins500_graph.io.mcap import read_recording

log = logging.getLogger(__name__)


def _calibration_block(run, truth_flat: dict | None, predicted: dict | None = None) -> dict:
    out = {}
    for name, row in run.table.iterrows():
        v = run.verdicts[name]
        extra = {}
        if predicted is not None and name in predicted:
            extra = {"predicted_sd": predicted[name].get("sd"), "predicted_observable": predicted[name].get("observable")}
        out[name] = {**extra, "posterior_sd": None if not np.isfinite(row["posterior_sd"]) else float(row["posterior_sd"]),
                     "factory": float(row["factory"]), "refined": float(row["refined"]),
                     "sd": None if not np.isfinite(row["sd"]) else float(row["sd"]),
                     "truth": None if truth_flat is None else truth_flat.get(name),
                     "observable": bool(v.observable), "reason": v.reason, "sd_ratio": v.sd_ratio,
                     "correlated_with": [{"parameter": p, "correlation": c} for p, c in v.correlated_with],
                     "correction": None if not np.isfinite(row["correction"]) else float(row["correction"])}
    return out


def _read_plan(plan: Path | None) -> dict | None:
    """The ``predicted`` block of a ``bins500 plan`` run folder (None without ``--plan``)."""
    if plan is None:
        return None
    folder = Path(plan) if Path(plan).is_dir() else Path(plan).parent
    path = folder / run_folder.SUMMARY_FILE
    predicted = run_folder.read_summary(folder).get("predicted")
    if not isinstance(predicted, dict) or not predicted:
        raise Bins500Error("summary.json has no predicted block (not a bins500 plan run)", path)
    return predicted


def run(recording: Path, calib: Path, output: Path, config: Path | None, force: bool, out: Path,
        json_out: bool, plan: Path | None = None, tune: str | None = None) -> None:
    """Calibrate on ``recording`` starting from ``calib``; write ``output`` and ``out/summary.json``.

    ``plan``: a ``bins500 plan`` run folder of this route; its predicted sigmas and verdicts go beside the
    achieved ones (``calibration.<name>.predicted_sd``, ``summary.json`` ``predicted``, the report).
    ``tune`` ``auto``: the noise identified from the drive's standstills first (:mod:`.tuning`).
    """

    output, out = Path(output), Path(out)
    if output.exists() and not force:
        raise Bins500Error("exists; refusing to overwrite (use --force)", output, exit_code=3)
    if output.resolve() == Path(calib).resolve():
        raise Bins500Error("the refined calibration would replace its parent; choose another -o", output)
    check_tune(tune)
    predicted = _read_plan(plan)
    timer = run_folder.StageTimer()
    with timer("read"):
        digest = sha256_in_background(recording)  # on another core while the recording is read
        rec = read_recording(recording)
        cfg = load_config(config, {"filter": {"tune": tune}})
        factory = load_calibration(calib)
        rec_block = run_folder.recording_block(recording, rec, sha256=digest())
        parent_sha = file_sha256(calib)
    with timer("tune"):
        cfg, tune_block = apply_tune(rec, cfg, factory)
    provenance = new_provenance(
        "refined", source_recording_sha256=rec_block["sha256"], parent_calibration_sha256=parent_sha,
        config_sha256=config_hash(cfg), source_recording=str(recording), parent_calibration=str(calib),
        unit_model=factory.provenance.get("unit_model", "unknown"),
        notes="bins500 calibrate: factory calibration composed with the observable corrections of the "
              "smoother (docs/calibration-output.md)")

    def _timed_save(fwd) -> float:
        t = time.perf_counter()
        fwd.save(out)
        return time.perf_counter() - t

    # the forward tables are written by a thread while the smoother runs (pyarrow encodes without the GIL)
    writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="bins500-write")
    saving = []
    try:
        t_pipeline = time.perf_counter()
        run_ = calibrate(rec, factory, cfg, provenance=provenance,
                         on_forward=lambda fwd: saving.append(writer.submit(_timed_save, fwd)))
        t_pipeline = time.perf_counter() - t_pipeline
        write_s = sum(f.result() for f in saving)
    finally:
        writer.shutdown(wait=True)
    for stage in ("prefilter", "forward", "smoother", "posterior"):
        timer.add(stage, run_.timing_s.get(stage, 0.0))
    # the rest of the pipeline's wall time: the observability gate and the refined calibration composed
    timer.add("calibrate", max(t_pipeline - sum(run_.timing_s.values()), 0.0))
    timer.add("write", write_s)  # beside the smoother, not after it

    with timer("write"):
        run_.smoothed.save(out)
        run_folder.save_calibration_table(out, run_.table)
    with timer("calibrate"):
        save_calibration(run_.refined, output, overwrite=force,
                         header=f"Refined calibration of unit {factory.unit_serial} written by bins500 calibrate "
                                f"from {Path(recording).name}\n(observability-gated: see the observability block)")

    truth_flat = None
    if rec.meta.true_sensor_errors and rec.meta.true_sensor_errors.get("calibration"):
        truth_flat = flat_parameters(calibration_from_dict(rec.meta.true_sensor_errors["calibration"]))
    fm = forward_metrics(run_.forward, rec)
    sm = smoothed_metrics(run_.smoothed, rec, run_.forward.t_nav_start_s)
    solver = run_.smoothed.info.get("solver", {})
    summary = run_folder.build_summary(
        "calibrate", recording=rec_block, timing=timer, reference=fm["reference"],
        forward=run_folder.accuracy_block(fm), smoothed=run_folder.accuracy_block(sm),
        calibration=_calibration_block(run_, truth_flat, predicted), predicted=predicted,
        consistency=run_folder.consistency_block(forward_nees_mean=fm["forward_nees_mean"],
                                                 smoothed_nees_mean=sm["smoothed_nees_mean"], nis_mean=fm["nis_mean"]),
        flags=run_folder.flags_block(forward=run_.forward.info.get("flags"), smoothed=run_.smoothed.info.get("flags")),
        config=cfg, config_sha256=provenance["config_sha256"],
        calibration_file={"parent": str(calib), "parent_sha256": parent_sha, "refined": str(output),
                          "refined_sha256": file_sha256(output)},
        observability_rule=run_.info["gate"],
        solver={k: solver.get(k) for k in ("iterations", "initial_error", "final_error", "converged", "reason", "ok")},
        smoother_info={k: run_.smoothed.info.get(k) for k in ("n_keyframes", "n_factors", "chi2", "timing")},
        clock=run_.forward.info.get("clock"), tune=tune_block)
    path = run_folder.write_summary(out, summary)
    if json_out:
        print(path.read_text())
    else:
        names = [n for n, v in run_.verdicts.items() if v.observable]
        print(f"calibrate: {len(names)} of {run_.info['n_estimated']} estimated parameters observable "
              f"({', '.join(names) or 'none'}); wrote {output}; summary: {path}")
