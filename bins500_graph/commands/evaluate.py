"""``bins500 evaluate``: the outage protocol for the forward (and, later, smoothed) solutions.

Writes ``RUN/summary.json`` (DESIGN.md keys; ``smoothed: null`` until the smoother is wired in),
``RUN/evaluate_outages.json`` (every window and its maximum error) and the GNSS-aided forward
result files (:meth:`bins500_graph.filter.result.ForwardResult.save`).
"""

from __future__ import annotations

import logging
from pathlib import Path

log = logging.getLogger(__name__)

MODELS = ("phi",)


def run(recording: Path, calib: Path | None, config: Path | None, model: str, outage: float | None,
        period: float | None, out: Path, json_out: bool = False) -> dict:
    """Run the protocol and write the run folder; returns the summary dict."""
    from bins500_graph.calibration_file import load_calibration
    from bins500_graph.config import load_config
    from bins500_graph.errors import Bins500Error
    from bins500_graph.evaluate import evaluate
    from bins500_graph.io.mcap_format import read_recording
    from bins500_graph.run import Timer, recording_summary, to_json, write_json, write_summary

    if model not in MODELS:
        raise Bins500Error(f"--model {model!r} is not implemented in the forward filter (available: {MODELS})")
    if period is not None and outage is None:
        raise Bins500Error("--period needs --outage")
    timer = Timer()
    with timer("read"):
        rec = read_recording(recording)
        cfg = load_config(config)
        cal = load_calibration(calib) if calib is not None else None
    with timer("forward"):
        result = evaluate(rec, cfg, cal, outage_s=outage, period_s=period)
    forward_result = result.pop("result")
    forward_result.save(out)
    write_json(Path(out) / "evaluate_outages.json", result["details"])
    summary = {
        "command": "evaluate",
        "recording": recording_summary(recording, rec),
        "timing_s": timer.summary(),
        "forward": result["forward"],
        "smoothed": None,
        "calibration": None,
        "consistency": result["consistency"],
        "reference": result["reference"],
        "model": model,
        "state_set": forward_result.info.get("state_set"),
    }
    # the forward stage ran the protocol (1 + 3 per outage length runs); the prefilter time is one run's
    summary["timing_s"]["prefilter"] = forward_result.info.get("timing_s", {}).get("prefilter")
    write_summary(out, summary)
    if json_out:
        print(to_json(summary))
    return summary
