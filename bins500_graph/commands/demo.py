"""``bins500 demo``: simulate the demo drive if absent, run the main job on it, print where the result is."""

from __future__ import annotations

import importlib.util
import json
import logging
from pathlib import Path

log = logging.getLogger(__name__)


def _available(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def run(out: Path) -> None:
    """Run the demo job: simulate (cached), info, and every later stage that this version has."""
    from bins500_graph.io.mcap_format import read_info
    from bins500_graph.sim.simulate import ensure_demo_recording

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rec_path = ensure_demo_recording()
    info = read_info(rec_path)
    print(f"demo recording: {rec_path}")
    from bins500_graph.commands import info as info_command

    info_command.run(recording=rec_path, json_out=False)
    (out / "info.json").write_text(json.dumps(info, indent=2, default=str) + "\n")
    if _available("bins500_graph.evaluate"):
        from bins500_graph.commands import evaluate

        evaluate.run(recording=rec_path, calib=None, config=None, model="phi", outage=None, period=None,
                     out=out, json_out=False)
    summary = out / "summary.json"
    report = out / "report.html"
    if summary.exists() and _available("matplotlib"):
        from bins500_graph.report import write_report

        write_report(out, report)
    if report.exists():
        print(f"report: {report.resolve()}")
    elif summary.exists():
        print(f"summary: {summary.resolve()}")
    else:
        print(f"info: {(out / 'info.json').resolve()}")
