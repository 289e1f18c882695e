"""Issue 19's UAV case at the reported size: an autopilot-style CSV through ``bins500 import csv`` and ``evaluate``.

The flight is the simulator's MEMS unit on a figure-eight (``--duration`` s, 30 s standstill, 50 Hz IMU written as
rates and specific force, 5 Hz fixes held and repeated at 50 Hz, empty rows before the first fix and during a
10 s loss of fix, no sigma columns); the CSV writer is the one of ``tests/test_uav_csv.py`` (the test runs the
same case at 150 s).  The CSV has no truth: the metrics are against the recording's own GNSS.  Both commands
run as subprocesses, as a user would; wall times include the interpreter start and numba's cache load.

Usage: ``.venv/bin/python bench/bench_uav_csv.py [--duration 489]``; writes ``bench/out/uav_csv.md`` and
``bench/out/uav_csv.json``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine  # noqa: E402 (bench/ is on sys.path)

ROOT = Path(__file__).resolve().parent.parent
OUT = Path(__file__).resolve().parent / "out"
CLI = [sys.executable, "-m", "bins500_graph.cli.app"]


def _writer():
    spec = importlib.util.spec_from_file_location("uav_csv_writer", ROOT / "tests" / "test_uav_csv.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _m(value) -> str:
    return "-" if value is None else f"{value:.1f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=489.0, help="flight length [s] (the report: 489 s)")
    args = ap.parse_args()
    from bins500_graph.sim.simulate import simulate

    writer = _writer()
    load0 = os.getloadavg()[0]
    rec = simulate("figure8", duration_s=args.duration, align_s=writer.ALIGN_S, imu_rate_hz=writer.IMU_RATE_HZ,
                   gnss_rate_hz=writer.GNSS_RATE_HZ, sensor="mems", seed=3)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        mapping, epochs, empty = writer._write_uav_csv(rec, folder)
        t0 = time.perf_counter()
        imp = subprocess.run(CLI + ["import", "csv", "--mapping", str(mapping), "-o", str(folder / "uav.mcap")],
                             capture_output=True, text=True)
        t_import = time.perf_counter() - t0
        t0 = time.perf_counter()
        ev = subprocess.run(CLI + ["evaluate", str(folder / "uav.mcap"), "--out", str(folder / "run")],
                            capture_output=True, text=True)
        t_eval = time.perf_counter() - t0
        summary = json.loads((folder / "run" / "summary.json").read_text()) if ev.returncode == 0 else None
    info = {"date_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"), "machine": machine(),
            "command": f"python bench/bench_uav_csv.py --duration {args.duration:g}", "duration_s": args.duration,
            "imu_rows": len(rec.imu), "empty_gnss_rows": empty, "gnss_epochs": epochs,
            "import_exit": imp.returncode, "import_wall_s": t_import, "evaluate_exit": ev.returncode,
            "evaluate_wall_s": t_eval, "load_average": [load0, os.getloadavg()[0]],
            "evaluate_stderr_tail": ev.stderr.strip().splitlines()[-1:] if ev.returncode else [],
            "forward": summary and summary["forward"], "smoothed": summary and summary["smoothed"],
            "timing_s": summary and summary["timing_s"], "flags": summary and summary["flags"]["forward"]["by_kind"]}
    OUT.mkdir(exist_ok=True)
    (OUT / "uav_csv.json").write_text(json.dumps(info, indent=1) + "\n")
    lines = ["## UAV autopilot CSV end to end (`bench/bench_uav_csv.py`)", "",
             f"- Date: {info['date_utc']}; machine: {info['machine']}; load average {load0:.1f} before, "
             f"{info['load_average'][1]:.1f} after", f"- Command: `{info['command']}`",
             f"- Data: simulated MEMS unit, {args.duration:g} s figure-eight, {info['imu_rows']:,} IMU rows at 50 Hz, "
             f"GNSS held at 50 Hz with {empty:,} empty rows, {epochs:,} fixes at 5 Hz, no sigma columns; metrics "
             "against the recording's GNSS (no truth in a CSV)", "",
             "| step | exit code | wall time [s] |", "|---|---:|---:|",
             f"| `bins500 import csv` | {imp.returncode} | {t_import:.1f} |",
             f"| `bins500 evaluate` (30/60/120 s outages, forward and smoother) | {ev.returncode} | {t_eval:.1f} |"]
    if summary:
        tm = summary["timing_s"]
        lines += ["", f"Stages of evaluate: forward {tm['forward']:.1f} s, smoother {tm['smoother']:.1f} s (all "
                  "protocol runs). GNSS-aided horizontal RMS: forward "
                  f"{summary['forward']['pos_rms_h_m']:.2f} m, smoothed {summary['smoothed']['pos_rms_h_m']:.2f} m; "
                  "outage metric [m]: " + ", ".join(
                      f"{k} s {_m(summary['forward']['outage'][k])} / {_m(summary['smoothed']['outage'][k])}"
                      for k in summary["forward"]["outage"]) + " (forward / smoothed).",
                  "Repairs flagged: " + ", ".join(sorted(k for k in info["flags"] if k.startswith("gnss_"))) + "."]
    (OUT / "uav_csv.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
