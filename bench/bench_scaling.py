"""Cost against drive length: speed per stage and peak RSS of ``bins500 calibrate`` and ``bins500 evaluate``.

Usage::

    nice -n 10 .venv/bin/python bench/bench_scaling.py [--durations 1800 3600 7200 14400] [--imu-rate 1000]
                                                       [--outage 60 --period 180]

For each duration a ``demo``-profile drive (seed 0, 1 kHz IMU, 1 Hz GNSS) is simulated once and cached
in ``data/`` (git-ignored; ``data/bench_forward_demo_3600s_1000hz.mcap`` is the forward/smoother
benchmarks' drive; the 30-min 1 kHz drive is the demo's own ``data/demo.mcap`` when present, the same
simulation).  Each command runs in a fresh process (so its peak RSS is its own and numba's
on-disk cache is warm after the first) and the numbers are read from the ``summary.json`` it wrote
(``timing_s``, ``peak_rss_mb``):

- ``bins500 calibrate REC --calib <factory snapshot> -o NEW.yaml --out RUN/`` (prefilter, forward,
  smoother with calibration states and the joint posterior);
- ``bins500 evaluate REC --outage 60 --period 180 --out RUN/`` (one outage length, three shifted
  patterns: 1 + 3 forward runs and 1 + 3 smoother runs, the masked ones on the machine's cores).

CPU time (user + system of the command and its worker processes, ``getrusage(RUSAGE_CHILDREN)``) is
given beside the wall time: on a shared machine it is the steadier figure.  The growth exponent of a
column is the least-squares slope of log(value) on log(duration) over the drives (1 = linear).

Writes ``bench/out/scaling.md`` and ``bench/out/scaling.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from _machine import machine  # noqa: E402 (bench/ is on sys.path)

LOAD0 = os.getloadavg()[0]
HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OUT = HERE / "out"
DATA = ROOT / "data"
BINS500 = str(Path(sys.executable).with_name("bins500"))


def drive(duration_s: float, imu_rate_hz: float) -> Path:
    """The cached simulated drive of this length (simulated in a subprocess when absent)."""
    path = DATA / f"bench_forward_demo_{int(duration_s)}s_{int(imu_rate_hz)}hz.mcap"
    demo = DATA / "demo.mcap"  # bins500 demo's drive: simulate("demo", seed=0), 1800 s at 1 kHz, 1 Hz GNSS
    if not path.exists() and duration_s == 1800.0 and imu_rate_hz == 1000.0 and demo.exists():
        return demo
    if not path.exists():
        DATA.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        subprocess.run([BINS500, "simulate", "--profile", "demo", "--duration", f"{duration_s:g}",
                        "--imu-rate", f"{imu_rate_hz:g}", "--gnss-rate", "1", "--seed", "0", "-o", str(path)],
                       check=True, cwd=ROOT)
        print(f"simulated {path.name} in {time.perf_counter() - t0:.0f} s", flush=True)
    return path


def factory_file(rec_path: Path, work: Path) -> Path:
    """Write the recording's factory-calibration snapshot as a calibration file (the parent)."""
    code = ("import sys; from bins500_graph.io.mcap import read_recording; "
            "from bins500_graph.calibration.file import calibration_from_dict, save_calibration; "
            "r = read_recording(sys.argv[1]); "
            "save_calibration(calibration_from_dict(r.meta.factory_calibration), sys.argv[2], overwrite=True)")
    path = work / "factory.yaml"
    subprocess.run([sys.executable, "-c", code, str(rec_path), str(path)], check=True, cwd=ROOT)
    return path


def run_command(args: list[str], out: Path) -> dict:
    """Run one bins500 command in a fresh process; its summary.json plus the wall time seen from here."""
    t0 = time.perf_counter()
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run([BINS500] + args + ["--out", str(out)], cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    if proc.returncode != 0:
        raise SystemExit(f"bins500 {' '.join(args)} failed ({proc.returncode}): {proc.stderr.strip()[-800:]}")
    summary = json.loads((out / "summary.json").read_text())
    return {"wall_s": wall, "cpu_s": cpu, "timing_s": summary.get("timing_s", {}), "peak_rss_mb": summary.get("peak_rss_mb"),
            "samples": summary.get("recording", {}), "smoother_info": summary.get("smoother_info"),
            "forward": summary.get("forward"), "smoothed": summary.get("smoothed")}


def _sum(*values):
    """Sum of the stage times that ran (None when none did)."""
    ran = [v for v in values if v is not None]
    return sum(ran) if ran else None


def fmt(x, digits=1) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def growth(durations: list[float], values: list) -> str:
    """Least-squares slope of log(value) on log(duration) ("-" with fewer than two positive values)."""
    pts = [(math.log(d), math.log(v)) for d, v in zip(durations, values) if v is not None and v > 0]
    if len(pts) < 2:
        return "-"
    mx = sum(p[0] for p in pts) / len(pts)
    my = sum(p[1] for p in pts) / len(pts)
    sxx = sum((p[0] - mx) ** 2 for p in pts)
    return f"{sum((p[0] - mx) * (p[1] - my) for p in pts) / sxx:.2f}" if sxx > 0 else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--durations", type=float, nargs="*", default=[1800.0, 3600.0])
    parser.add_argument("--imu-rate", type=float, default=1000.0)
    parser.add_argument("--outage", type=float, default=60.0)
    parser.add_argument("--period", type=float, default=180.0)
    parser.add_argument("--keep", action="store_true",
                        help="keep the rows of bench/out/scaling.json for durations not run now (a long drive "
                             "measured in a second run); the table says which rows")
    parser.add_argument("--work", type=Path, default=Path(os.environ.get("TMPDIR", "/tmp")) / "bins500_bench_scaling")
    args = parser.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    args.work.mkdir(parents=True, exist_ok=True)

    rows = []
    kept = []
    if args.keep and (OUT / "scaling.json").exists():
        kept = [r for r in json.loads((OUT / "scaling.json").read_text()) if r["duration_s"] not in args.durations]
    for duration in args.durations:
        rec = drive(duration, args.imu_rate)
        work = args.work / f"{int(duration)}s"
        work.mkdir(parents=True, exist_ok=True)
        cal = factory_file(rec, work)
        print(f"== {rec.name}: calibrate", flush=True)
        c = run_command(["calibrate", str(rec), "--calib", str(cal), "-o", str(work / "refined.yaml"), "--force"],
                        work / "calibrate")
        print(f"   {c['wall_s']:.1f} s (CPU {c['cpu_s']:.1f} s), {c['peak_rss_mb']:.0f} MB  {c['timing_s']}", flush=True)
        print(f"== {rec.name}: evaluate --outage {args.outage:g} --period {args.period:g}", flush=True)
        e = run_command(["evaluate", str(rec), "--outage", f"{args.outage:g}", "--period", f"{args.period:g}"],
                        work / "evaluate")
        print(f"   {e['wall_s']:.1f} s (CPU {e['cpu_s']:.1f} s), {e['peak_rss_mb']:.0f} MB  {e['timing_s']}", flush=True)
        rows.append({"duration_s": duration, "recording": rec.name, "size_mb": rec.stat().st_size / 1e6,
                     "calibrate": c, "evaluate": e, "date": f"{datetime.now(timezone.utc):%Y-%m-%dT%H:%M}Z",
                     "load": os.getloadavg()[0]})
    rows = sorted(rows + kept, key=lambda r: r["duration_s"])

    (OUT / "scaling.json").write_text(json.dumps(rows, indent=2, default=str) + "\n")
    cmd = "python bench/bench_scaling.py " + " ".join(sys.argv[1:])
    lines = [
        "# Scaling with drive length (calibrate and evaluate, 1 kHz)",
        "",
        f"- date: {datetime.now(timezone.utc):%Y-%m-%dT%H:%M:%S}+00:00",
        f"- machine: {machine()} (shared with other jobs: wall times are upper bounds)",
        f"- command: `{cmd.strip()}`",
        f"- drives: `bins500 simulate --profile demo --duration D --imu-rate {args.imu_rate:g} --gnss-rate 1 "
        "--seed 0` (cached in `data/`); each command in a fresh process, numbers from its `summary.json`",
        f"- `calibrate`: `bins500 calibrate REC --calib factory.yaml -o refined.yaml --out RUN/` (the recording's "
        "factory snapshot as the parent; smoother with the default `scale_misalign` calibration states)",
        f"- `evaluate`: `bins500 evaluate REC --outage {args.outage:g} --period {args.period:g} --out RUN/` "
        "(1 + 3 forward runs and 1 + 3 smoother runs; forward and smoother summed over the worker processes, "
        "patterns: the wall time of the masked runs)",
        f"- load average (1 min) at the start {LOAD0:.1f}, at the end {os.getloadavg()[0]:.1f} (2 cores)",
        *([f"- rows kept from an earlier run (`--keep`): " + ", ".join(f"{r['duration_s'] / 60:.0f} min" for r in kept)]
          if kept else []),
        "- each row's end (UTC) and load average then: " + ", ".join(
            f"{r['duration_s'] / 60:.0f} min {r.get('date', '?')} (load {r.get('load', float('nan')):.1f})" for r in rows),
        "",
        "| drive | IMU samples | calibrate: read | prefilter | forward | smoother (+posterior) | total | CPU | peak RSS |"
        " evaluate: forward (4 runs) | smoother (4 runs) | patterns (wall) | total | CPU | peak RSS |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        c, e = r["calibrate"]["timing_s"], r["evaluate"]["timing_s"]
        n = r["calibrate"]["samples"].get("duration_s")
        rate = r["calibrate"]["samples"].get("imu_rate_hz")
        n_samples = f"{int(round(n * rate)):,}" if n and rate else "-"
        lines.append(
            f"| {r['duration_s'] / 60:.0f} min | {n_samples} | {fmt(c.get('read'))} s | {fmt(c.get('prefilter'))} s | "
            f"{fmt(c.get('forward'))} s | {fmt(_sum(c.get('smoother'), c.get('posterior')))} s | {fmt(c.get('total'))} s | "
            f"{fmt(r['calibrate']['cpu_s'])} s | {fmt(r['calibrate']['peak_rss_mb'], 0)} MB | {fmt(e.get('forward'))} s | "
            f"{fmt(e.get('smoother'))} s | {fmt(e.get('patterns_wall'))} s | {fmt(e.get('total'))} s | "
            f"{fmt(r['evaluate']['cpu_s'])} s | {fmt(r['evaluate']['peak_rss_mb'], 0)} MB |")
    if len(rows) >= 2:
        d = [r["duration_s"] for r in rows]
        ct = [r["calibrate"]["timing_s"] for r in rows]
        et = [r["evaluate"]["timing_s"] for r in rows]
        lines.append(
            f"| growth exponent | | {growth(d, [c.get('read') for c in ct])} | {growth(d, [c.get('prefilter') for c in ct])} | "
            f"{growth(d, [c.get('forward') for c in ct])} | "
            f"{growth(d, [_sum(c.get('smoother'), c.get('posterior')) for c in ct])} | "
            f"{growth(d, [c.get('total') for c in ct])} | {growth(d, [r['calibrate']['cpu_s'] for r in rows])} | "
            f"{growth(d, [r['calibrate']['peak_rss_mb'] for r in rows])} | {growth(d, [e.get('forward') for e in et])} | "
            f"{growth(d, [e.get('smoother') for e in et])} | {growth(d, [e.get('patterns_wall') for e in et])} | "
            f"{growth(d, [e.get('total') for e in et])} | {growth(d, [r['evaluate']['cpu_s'] for r in rows])} | "
            f"{growth(d, [r['evaluate']['peak_rss_mb'] for r in rows])} |")
    if len(rows) >= 2:
        first, last = rows[0], rows[-1]
        k = last["duration_s"] / first["duration_s"]
        ct = last["calibrate"]["timing_s"].get("total") / first["calibrate"]["timing_s"].get("total")
        e_last, e_first = last["evaluate"]["timing_s"].get("total"), first["evaluate"]["timing_s"].get("total")
        et = e_last / e_first if e_last and e_first else float("nan")
        cm = last["calibrate"]["peak_rss_mb"] / first["calibrate"]["peak_rss_mb"]
        lines += ["", f"From {first['duration_s'] / 60:.0f} to {last['duration_s'] / 60:.0f} min (x{k:g}): calibrate "
                      f"time x{ct:.2f}, evaluate time x{et:.2f}, calibrate peak RSS x{cm:.2f} (linear cost would be "
                      f"x{k:g})."]
    notes = [f"- {r['duration_s'] / 60:.0f} min, evaluate: {r['evaluate']['note']}" for r in rows
             if r["evaluate"].get("note")] + [f"- {r['duration_s'] / 60:.0f} min, calibrate: {r['calibrate']['note']}"
                                              for r in rows if r["calibrate"].get("note")]
    if notes:
        lines += ["", "Notes on rows:", ""] + notes
    lines += ["", "Accuracy on the same runs (vs simulator truth):", "",
              f"| drive | calibrate: smoothed pos RMS | evaluate: forward {args.outage:g} s outage | smoothed "
              f"{args.outage:g} s outage |", "| --- | --- | --- | --- |"]
    key = f"{args.outage:g}"
    for r in rows:
        sm = r["calibrate"].get("smoothed") or {}
        ef = (r["evaluate"].get("forward") or {}).get("outage", {}).get(key)
        es = ((r["evaluate"].get("smoothed") or {}).get("outage") or {}).get(key)
        lines.append(f"| {r['duration_s'] / 60:.0f} min | {fmt(sm.get('pos_rms_h_m'), 3)} m | {fmt(ef, 3)} m | "
                     f"{fmt(es, 3)} m |")
    (OUT / "scaling.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT / 'scaling.md'}")


if __name__ == "__main__":
    main()
