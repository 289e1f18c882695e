"""``bins500 evaluate``: the outage protocol for the forward and the smoothed solutions.

Writes into ``RUN/``:

- the GNSS-aided forward result files (:meth:`bins500_graph.filter.result.ForwardResult.save`),
  written as soon as the protocol ends;
- the smoothed run without protocol outages
  (:meth:`bins500_graph.smoother.result.SmoothedResult.save`, as ``bins500 calibrate`` writes it) so
  that ``bins500 report RUN/`` draws forward against smoothed;
- ``evaluate_outages.json``: every window, its maximum error (forward and smoothed) and the skipped
  windows, per outage length;
- ``summary.json`` last (DESIGN.md keys; ``smoothed`` is null with ``--no-smoother``).

Every file is written atomically (temporary name + ``os.replace``; the names are
:mod:`bins500_graph.io.run_folder`'s).
"""

from __future__ import annotations

import logging
from pathlib import Path

from bins500_graph.io import run_folder
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.files import sha256_in_background
from bins500_graph.calibration.file import load_calibration
from bins500_graph.cli.reference_options import reference_summary
from bins500_graph.cli.commands.tuning import apply_tune, check_tune
from bins500_graph.config import load_config
from bins500_graph.evaluation.protocol import evaluate
from bins500_graph.io.mcap import read_recording

log = logging.getLogger(__name__)

MODELS = ("phi", "bins500-17")


def run(recording: Path, calib: Path | None, config: Path | None, model: str, outage: float | None,
        period: float | None, out: Path, json_out: bool = False, smoother: bool = False,
        quiet: bool = False, reference=None, tune: str | None = None, workers: int | None = None) -> dict:
    """Run the protocol and write the run folder; returns the summary dict.

    Parameters
    ----------
    recording : path  MCAP recording
    calib : path, optional  calibration file the prefilter applies (default: the factory snapshot)
    config : path, optional  configuration YAML
    model : str or None  filter model (``phi``, ``bins500-17``); None: the configuration's ``filter.model``
    outage, period : float, optional  one pattern [s]; default 30, 60 and 120 s with period 3x
    out : path  run folder
    json_out : bool  print ``summary.json``
    smoother : bool
        Also run the smoothed half of the protocol.  The CLI passes ``--smoother`` (default on) /
        ``--no-smoother``; direct callers (tests, the sweep) get the forward half only unless they ask.
    quiet : bool  print nothing (the demo prints its own summary)
    reference : ReferenceOptions, optional
        ``--reference FILE`` and its lever arm and time offset
        (:class:`bins500_graph.cli.reference_options.ReferenceOptions`): the errors are computed against it
        where the recording has no truth.
    workers : int, optional  processes for the masked runs (None or 0: every available core; 1: none)
    """

    if model is not None and model not in MODELS:
        raise Bins500Error(f"unknown --model {model!r} (available: {', '.join(MODELS)})")
    if period is not None and outage is None:
        raise Bins500Error("--period needs --outage")
    check_tune(tune)
    out = Path(out)
    timer = run_folder.StageTimer()
    with timer("read"):
        digest = sha256_in_background(recording)  # on another core while the recording is read
        rec = read_recording(recording)
        if reference is not None:
            rec = reference.attach(rec)
        cfg = load_config(config, {"filter": {"model": model, "tune": tune}})  # None: the file (or default) decides
        cal = load_calibration(calib) if calib is not None else None
        rec_block = run_folder.recording_block(recording, rec, sha256=digest())
    with timer("tune"):  # tune "auto": the noise identified from the drive's standstills (.tuning)
        cfg, tune_block = apply_tune(rec, cfg, cal)
    result = evaluate(rec, cfg, cal, outage_s=outage, period_s=period, smoothed=smoother, workers=workers)
    # the protocol's runs (1 + 3 per outage length, forward and smoothed) on one shared prefilter pass:
    # forward and smoother are summed over the worker processes; their parts follow
    # (forward_aided, forward_patterns, smoother_aided, smoother_patterns, patterns_wall)
    for stage, seconds in result["timing_s"].items():
        if not stage.startswith("smoother") or smoother:
            timer.add(stage, seconds)
    forward_result = result.pop("result")
    smoothed_result = result.pop("smoothed_result")
    with timer("write"):
        forward_result.save(out)
        if smoothed_result is not None:
            smoothed_result.save(out)
        run_folder.save_outage_details(out, result["details"])
    extra = {}
    if result["smoother_errors"]:
        extra["smoother_errors"] = result["smoother_errors"]
    if smoothed_result is not None:
        solver = smoothed_result.info.get("solver", {})
        extra["solver"] = {k: solver.get(k) for k in ("iterations", "initial_error", "final_error", "converged",
                                                      "reason", "ok")}
    summary = run_folder.build_summary(
        "evaluate", recording=rec_block, timing=timer, reference=result["reference"], forward=result["forward"],
        smoothed=result["smoothed"], consistency=result["consistency"],
        flags=run_folder.flags_block(forward=forward_result.info.get("flags"),
                                     smoothed=smoothed_result.info.get("flags") if smoothed_result is not None
                                     else None),
        config=cfg, calibration_file=str(calib) if calib is not None else "factory snapshot",
        model=cfg["filter"]["model"], state_set=forward_result.info.get("state_set"), tune=tune_block, **reference_summary(rec),
        workers=result["workers"],
        **extra)
    path = run_folder.write_summary(out, summary)
    if json_out:
        print(run_folder.summary_text(summary))
    elif not quiet:
        print(outage_table(summary))
        print(f"evaluate: summary: {path}")
    return summary


def outage_table(summary: dict) -> str:
    """A plain-text table of the outage metric, forward against smoothed [m]."""
    fwd = (summary.get("forward") or {}).get("outage") or {}
    smo = (summary.get("smoothed") or {}).get("outage") or {}
    lines = [f"outage protocol (RMS of the max horizontal error per outage, vs {summary.get('reference')}):",
             f"  {'outage':>8} {'forward':>10} {'smoothed':>10} {'ratio':>7}"]
    for key in sorted(set(fwd) | set(smo), key=float):
        f, s = fwd.get(key), smo.get(key)
        fs = f"{f:8.3f} m" if f is not None else f"{'-':>10}"
        ss = f"{s:8.3f} m" if s is not None else f"{'-':>10}"
        ratio = f"{s / f:7.2f}" if f and s is not None else f"{'-':>7}"
        lines.append(f"  {key + ' s':>8} {fs} {ss} {ratio}")
    for label in ("forward", "smoothed"):
        block = summary.get(label) or {}
        if block.get("pos_rms_h_m") is not None:
            extra = ""
            if block.get("vel_rms_h_mps") is not None:
                extra = (f", velocity {block['vel_rms_h_mps']:.4f} m/s, heading "
                         f"{block['heading_rms_deg']:.4f} deg")
            lines.append(f"  {label} GNSS-aided RMS: horizontal {block['pos_rms_h_m']:.3f} m{extra}")
    return "\n".join(lines)
