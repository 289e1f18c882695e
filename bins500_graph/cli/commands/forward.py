"""``bins500 forward``: replay the forward navigation of a recording and write ``RUN/``.

Two modes: ``--no-gnss --init truth`` is the free-inertial replay of the mechanization alone
(:func:`bins500_graph.evaluation.replay.free_inertial`); otherwise the full forward filter
(:func:`bins500_graph.filter.forward.run_forward`: alignment, robust Kalman filter, GNSS updates;
with ``--no-gnss`` every GNSS fix is withheld after alignment-free start from truth).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.files import sha256_in_background
from bins500_graph.io import run_folder
from bins500_graph.calibration.file import calibration_from_dict, load_calibration
from bins500_graph.cli.reference_options import reference_summary
from bins500_graph.cli.commands.tuning import apply_tune, check_tune
from bins500_graph.config import load_config
from bins500_graph.evaluation.metrics import navigation_errors
from bins500_graph.evaluation.outage import rms
from bins500_graph.io.mcap import read_recording

log = logging.getLogger(__name__)


def load_inputs(recording: Path, config: Path | None, calib: Path | None, overrides: dict | None = None):
    """Read the recording, the merged configuration and the calibration the prefilter applies.

    The calibration is ``calib`` when given, else the factory snapshot stored in the recording.
    """

    rec = read_recording(recording)
    cfg = load_config(config, overrides)
    if calib is not None:
        cal = load_calibration(calib)
    elif rec.meta.factory_calibration:
        cal = calibration_from_dict(rec.meta.factory_calibration, path=recording)
    else:
        from bins500_graph.calibration.model import Calibration

        log.warning("%s carries no factory calibration; the prefilter applies none", recording)
        cal = Calibration()
    return rec, cfg, cal


def run(recording: Path, config: Path | None, calib: Path | None, model: str, no_gnss: bool,
        init: str | None, method: str | None, imu_rate: float | None, out: Path, json_out: bool,
        reference=None, tune: str | None = None) -> None:
    """Run the forward replay and write ``out/summary.json`` (+ trajectory parquet).

    ``tune``: ``auto`` identifies the noise from the drive's standstills first (:mod:`.tuning`); None:
    the configuration's ``filter.tune``.

    ``reference``: ``--reference FILE`` and its options
    (:class:`bins500_graph.cli.reference_options.ReferenceOptions`); the errors are computed against it
    where the recording has no truth.
    """

    if model is not None and model not in ("phi", "bins500-17"):
        raise Bins500Error(f"unknown --model {model!r} (phi or bins500-17)")
    if init not in (None, "truth"):
        raise Bins500Error(f"unknown --init {init!r} (only 'truth')")
    check_tune(tune)
    out = Path(out)
    timer = run_folder.StageTimer()
    overrides = {"strapdown": {"method": method, "imu_rate_hz": imu_rate}, "filter": {"model": model, "tune": tune}}
    with timer("read"):
        digest = sha256_in_background(recording)  # on another core while the recording is read
        rec, cfg, cal = load_inputs(recording, config, calib, overrides)
        if reference is not None:
            rec = reference.attach(rec)
        rec_block = run_folder.recording_block(recording, rec, sha256=digest())
    with timer("tune"):
        cfg, tune_block = apply_tune(rec, cfg, cal)
    common = {"config": cfg, "calibration_file": str(calib) if calib else "factory snapshot", "tune": tune_block,
              **reference_summary(rec)}
    if no_gnss and init == "truth":
        from bins500_graph.evaluation.replay import free_inertial

        with timer("forward"):
            traj, info = free_inertial(rec, cal, cfg, init="truth")
        with timer("write"):
            run_folder.save_forward(out, {"trajectory": traj})
        err = navigation_errors(traj, rec.truth)
        accuracy = {"pos_rms_h_m": rms(err["pos_h"]), "vel_rms_h_mps": rms(err["vel_h"]),
                    "heading_rms_deg": float(np.degrees(rms(err["heading"])))}
        summary = run_folder.build_summary(
            "forward", recording=rec_block, timing=timer, reference="truth",
            forward=run_folder.accuracy_block(accuracy, pos_max_h_m=float(err["pos_h"].max()),
                                              method=info["method"], imu_rate_hz=info["imu_rate_hz"]),
            mode="free_inertial", prefilter=info["prefilter"], **common)
    else:
        from bins500_graph.evaluation.metrics import forward_metrics
        from bins500_graph.filter.forward import run_forward

        mask = np.zeros(len(rec.gnss), bool) if no_gnss else None
        if no_gnss and init is None:
            raise Bins500Error("--no-gnss needs --init truth (without GNSS there is nothing to align to)")
        with timer("forward"):
            result = run_forward(rec, cfg, cal, gnss_mask=mask, init=init)
        # the filter's own split of its wall time: the prefilter ran inside the call
        timer.take("prefilter", result.info.get("timing_s", {}).get("prefilter"), from_stage="forward")
        with timer("write"):
            result.save(out)
        metrics = forward_metrics(result, rec)
        summary = run_folder.build_summary(
            "forward", recording=rec_block, timing=timer, reference=metrics["reference"],
            forward=run_folder.accuracy_block(metrics),
            consistency=run_folder.consistency_block(forward_nees_mean=metrics["forward_nees_mean"],
                                                     nis_mean=metrics["nis_mean"]),
            flags=run_folder.flags_block(forward=result.info.get("flags")),
            mode="forward_filter", sensor_errors=result.final_sensor_errors, **common)
    path = run_folder.write_summary(out, summary)
    if json_out:
        print(path.read_text())
    else:
        fwd = summary["forward"]
        print(f"forward ({summary['mode']}): horizontal RMS {fwd['pos_rms_h_m']:.3f} m vs {summary['reference']}; "
              f"summary: {path}")
