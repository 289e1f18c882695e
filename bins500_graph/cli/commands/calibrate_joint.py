"""``bins500 calibrate REC1 REC2 ...``: one calibration of the unit from several drives (joint, gated).

Each drive is calibrated on its own (its navigation and turn-on bias states), the drives' Schur
complements on the shared calibration block are summed with the turn-on repeatability
(:mod:`bins500_graph.calibration.joint`), the joint posterior is gated and the observable corrections,
thermal coefficients included, are composed with the factory file.  Writes ``calibration.parquet``
(per parameter: factory, refined, sd, joint verdict and each drive's own verdict), the refined file and
``summary.json`` last (``drives``: every drive with its path, sha256, mean temperature, duration and
what it made observable alone).  An existing calibration file is refused (exit code 3) unless
``--force``.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.files import file_sha256
from bins500_graph.calibration.file import (calibration_from_dict, flat_parameters, load_calibration,
                                            new_provenance, save_calibration)
from bins500_graph.calibration.joint import joint_calibrate
from bins500_graph.config import config_hash, load_config
from bins500_graph.io import run_folder
from bins500_graph.io.mcap import read_recording

log = logging.getLogger(__name__)


def _finite(v) -> float | None:
    return float(v) if v is not None and np.isfinite(v) else None


def _solver_block(per_drive: list[dict]) -> dict:
    """The drives' smoother solves in one ``solver`` block (iterations summed, errors summed)."""
    def total(key):
        vals = [d.get(key) for d in per_drive]
        return float(sum(vals)) if all(v is not None for v in vals) else None
    return {"iterations": int(sum(int(d.get("iterations") or 0) for d in per_drive)),
            "initial_error": total("initial_error"), "final_error": total("final_error"),
            "converged": all(bool(d.get("converged")) for d in per_drive), "ok": all(bool(d.get("ok")) for d in per_drive),
            "reason": "; ".join(str(d.get("reason")) for d in per_drive)}


def run(recordings: Sequence[Path], calib: Path, output: Path, config: Path | None, force: bool, out: Path,
        json_out: bool, workers: int = 1, outer_iterations: int = 1) -> None:
    """Jointly calibrate on ``recordings`` from ``calib``; write ``output`` and ``out/summary.json``."""
    output, out = Path(output), Path(out)
    if output.exists() and not force:
        raise Bins500Error("exists; refusing to overwrite (use --force)", output, exit_code=3)
    if output.resolve() == Path(calib).resolve():
        raise Bins500Error("the refined calibration would replace its parent; choose another -o", output)
    paths = [Path(p) for p in recordings]
    if len({p.resolve() for p in paths}) != len(paths):
        raise Bins500Error("a recording is given twice (each drive once)", paths[0])
    timer = run_folder.StageTimer()
    with timer("read"):
        recs = [read_recording(p) for p in paths]
        cfg = load_config(config)
        factory = load_calibration(calib)
        blocks = [run_folder.recording_block(p, r) for p, r in zip(paths, recs)]
        parent_sha = file_sha256(calib)
    serials = {r.meta.factory_calibration.get("unit", {}).get("serial") if isinstance(
        r.meta.factory_calibration, dict) else None for r in recs}
    serials.discard(None)
    if len(serials) > 1:
        log.warning("joint calibrate: the recordings name different units (%s)", ", ".join(sorted(map(str, serials))))
    labels = [p.stem for p in paths]
    if len(set(labels)) != len(labels):
        labels = [f"{i + 1}_{p.stem}" for i, p in enumerate(paths)]
    provenance = new_provenance(
        "refined", source_recording_sha256=blocks[0]["sha256"], parent_calibration_sha256=parent_sha,
        config_sha256=config_hash(cfg), source_recordings=[{"path": str(p), "sha256": b["sha256"]}
                                                           for p, b in zip(paths, blocks)],
        parent_calibration=str(calib), unit_model=factory.provenance.get("unit_model", "unknown"),
        notes=f"bins500 calibrate (joint, {len(paths)} drives): factory calibration composed with the observable "
              "corrections of the joint posterior (docs/calibration-planning.md)")

    t0 = time.perf_counter()
    jr = joint_calibrate(recs, factory, cfg, labels=labels, provenance=provenance, workers=workers,
                         outer_iterations=outer_iterations)
    timer.add("calibrate", time.perf_counter() - t0)
    with timer("write"):
        run_folder.save_calibration_table(out, jr.table)
    with timer("calibrate"):
        save_calibration(jr.refined, output, overwrite=force,
                         header=f"Refined calibration of unit {factory.unit_serial} written by bins500 calibrate "
                                f"from {len(paths)} drives: {', '.join(p.name for p in paths)}\n"
                                "(joint, observability-gated: see the observability block)")
    truth_flat = None
    te = recs[0].meta.true_sensor_errors
    def _triads(r):
        c = (r.meta.true_sensor_errors or {}).get("calibration") or {}
        return {t: c.get(t) for t in ("gyro", "accel")}

    # simulated drives of one unit: the same true triads (the provenance notes name each drive)
    if te and te.get("calibration") and all(_triads(r) == _triads(recs[0]) for r in recs):
        truth_flat = flat_parameters(calibration_from_dict(te["calibration"]))
    calibration = {}
    for name, row in jr.table.iterrows():
        v = jr.verdicts[name]
        calibration[name] = {
            "factory": float(row["factory"]), "refined": float(row["refined"]), "sd": _finite(row["sd"]),
            "truth": None if truth_flat is None else truth_flat.get(name), "observable": bool(v.observable),
            "reason": v.reason, "sd_ratio": v.sd_ratio, "correction": _finite(row["correction"]),
            "correlated_with": [{"parameter": p, "correlation": c} for p, c in v.correlated_with],
            "observable_in": [d.label for d in jr.drives if bool(row[f"observable_{d.label}"])]}
    drives = []
    for d, b, tm, sv in zip(jr.drives, blocks, jr.info["per_drive_timing_s"], jr.info["per_drive_solver"]):
        drives.append({**b, "label": d.label, "temp_delta_c": _finite(d.temp_delta_c), "drive_s": d.duration_s,
                       "observable": [n for n in jr.table.index if bool(jr.table.loc[n, f"observable_{d.label}"])],
                       "turn_on_bias": jr.info["turn_on_bias"][d.label], "timing_s": tm, "solver": sv})
    for stage in ("prefilter", "forward", "smoother", "posterior"):
        timer.take(stage, sum(t.get(stage, 0.0) for t in jr.info["per_drive_timing_s"]), from_stage="calibrate")
    summary = run_folder.build_summary(
        "calibrate", recording=None, timing=timer, reference="truth" if truth_flat is not None else None,
        calibration=calibration, config=cfg, config_sha256=provenance["config_sha256"],
        calibration_file={"parent": str(calib), "parent_sha256": parent_sha, "refined": str(output),
                          "refined_sha256": file_sha256(output)},
        observability_rule=jr.info["gate"], solver=_solver_block(jr.info["per_drive_solver"]), drives=drives,
        joint={"n_drives": jr.info["n_drives"], "n_estimated": jr.info["n_estimated"],
               "n_observable": jr.info["n_observable"], "gained": jr.info["gained"],
               "turn_on_sd": jr.info["turn_on_sd"], "bias_repeatability": jr.info["bias_repeatability"],
               "bias_repeatability_source": jr.info["bias_repeatability_source"],
               "outer_iterations": jr.info["outer_iterations"],
               "outer_shift_sigma": jr.info["outer_shift_sigma"]})
    path = run_folder.write_summary(out, summary)
    if json_out:
        print(path.read_text())
    else:
        names = [n for n, v in jr.verdicts.items() if v.observable]
        print(f"calibrate (joint, {len(paths)} drives): {len(names)} of {jr.info['n_estimated']} estimated "
              f"parameters observable ({', '.join(names) or 'none'}); {len(jr.info['gained'])} that no single drive "
              f"makes observable ({', '.join(jr.info['gained']) or 'none'}); wrote {output}; summary: {path}")
