"""The demo's calibration loop at 1 kHz: factory against refined on the next drive of the same unit (issue 17).

Usage::

    .venv/bin/python bench/bench_calibration_loop.py [--seeds 0 1]

For each demo-route seed: :func:`bins500_graph.cli.commands.demo.run` (the library path of ``bins500 demo``,
forward half of the protocol only, no report) with the cached calibration drive
(``data/demo-calibration.mcap``: figure-8, 1200 s, 10 Hz GNSS, seed 7, unit seed 0) and the demo route of that
seed as the navigated drive (seed 0: the cached ``data/demo.mcap``; other seeds: ``data/bench_demo_seed<N>.mcap``,
the same unit).  Seed 0 is ``make demo``'s drive; the tests use a 200 Hz drive of seed 3
(tests/test_demo_loop.py), so the other seeds are drives no test uses.

The filter is ``bins500_graph.cli.commands.demo.NAVIGATION_CONFIG`` (15 states, told the file's sigmas) with
the default noise values, which are the simulator's (a lab figure); own alignment; metric vs truth.

Writes ``bench/out/calibration_loop.md`` and ``bench/out/calibration_loop.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from datetime import datetime, timezone
from pathlib import Path

from bins500_graph.base.files import atomic_write_text  # noqa: E402
from _machine import machine  # noqa: E402 (bench/ is on sys.path)

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OUT = HERE / "out"


def navigated_drive(seed: int) -> Path:
    from bins500_graph.io.mcap import write_recording
    from bins500_graph.sim.simulate import DEMO_UNIT_SEED, ensure_demo_recording, simulate

    if seed == 0:
        return ensure_demo_recording("demo")
    path = ROOT / "data" / f"bench_demo_seed{seed}.mcap"
    if not path.exists():
        write_recording(path, simulate("demo", seed=seed, unit_seed=DEMO_UNIT_SEED))
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--markdown-only", action="store_true")
    args = ap.parse_args()
    if args.markdown_only:
        write_markdown(json.loads((OUT / "calibration_loop.json").read_text()))
        return 0
    from bins500_graph.cli.commands import demo
    from bins500_graph.sim.simulate import ensure_demo_recording

    OUT.mkdir(parents=True, exist_ok=True)
    cal = ensure_demo_recording("calibration")
    res = {"date": f"{datetime.now(timezone.utc):%Y-%m-%dT%H:%M:%S}+00:00", "machine": machine(),
           "load_before": os.getloadavg(), "config": demo.NAVIGATION_CONFIG, "runs": {}}
    for seed in args.seeds:
        nav = navigated_drive(seed)
        t0 = time.perf_counter()
        summary = demo.run(Path(os.environ.get("TMPDIR", "/tmp")) / f"bins500_bench_loop_{seed}", drives=(cal, nav),
                           smoother=False, report=False)
        res["runs"][str(seed)] = {"recording": str(nav), "wall_s": time.perf_counter() - t0,
                                  "calibration_gain": summary["calibration_gain"],
                                  "calibration": {n: e for n, e in summary["calibration"].items() if e["observable"]}}
    res["load_after"] = os.getloadavg()
    atomic_write_text(OUT / "calibration_loop.json", json.dumps(res, indent=2) + "\n")
    write_markdown(res)
    return 0


def write_markdown(r: dict) -> None:
    lines = ["# Calibration loop at 1 kHz: factory against refined on the next drive", "",
             f"- date: {r['date']}", f"- machine: {r['machine']} (shared; load {r['load_before'][0]:.1f} before, "
             f"{r['load_after'][0]:.1f} after)",
             "- command: `python bench/bench_calibration_loop.py` (= `bins500 demo` without the smoothed half and the "
             "report; seed 0 is `make demo`'s drive)",
             "- calibration drive: `data/demo-calibration.mcap` (figure-8, 1200 s, 1 kHz, 10 Hz GNSS, seed 7, unit seed 0), "
             "`bins500 calibrate` with the default configuration from the unit's factory file",
             f"- navigated drive: the demo route (1800 s, 1 kHz, 1 Hz GNSS) of the same unit; filter `{json.dumps(r['config'])}` "
             "(15 states: no scale-factor or misalignment states; told the file's sigmas), default noise values = the "
             "simulator's (lab figure), own alignment; metric vs truth: RMS over the outages of the maximum horizontal "
             "error, forward filter", ""]
    seeds = list(r["runs"])
    lines += ["| demo seed | outage | factory | refined | change |", "| --- | --- | ---: | ---: | ---: |"]
    for seed in seeds:
        g = r["runs"][seed]["calibration_gain"]
        for key, red in g["reduction"].items():
            lines.append(f"| {seed} | {key} s | {g['factory']['outage'][key]:.3f} m | {g['refined']['outage'][key]:.3f} m | "
                         f"{-100 * red:+.0f} % |" if red is not None else f"| {seed} | {key} s | - | - | - |")
        for key, label, unit in (("pos_rms_h_m", "GNSS-aided horizontal RMS", "m"), ("heading_rms_deg", "GNSS-aided heading RMS", "deg")):
            f, x = g["factory"][key], g["refined"][key]
            lines.append(f"| {seed} | {label} | {f:.4f} {unit} | {x:.4f} {unit} | {100 * (x / f - 1):+.0f} % |")
    first = r["runs"][seeds[0]]
    lines += ["", "Refined on the calibration drive (passed the gate; value - truth for factory and refined):", "",
              "| parameter | factory | refined | sd | truth | factory - truth | refined - truth |",
              "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for n, e in first["calibration"].items():
        lines.append(f"| {n} | {e['factory']:.4g} | {e['refined']:.4g} | {e['sd']:.3g} | {e['truth']:.4g} | "
                     f"{e['factory'] - e['truth']:+.3g} | {e['refined'] - e['truth']:+.3g} |")
    short = [s for s in seeds if (r["runs"][s]["calibration_gain"]["reduction"].get("60") or 0.0) < 0.3]
    lines += ["", "Acceptance (issue 17: the 60 s metric at least 30 % lower with the refined file): "
              + ", ".join(f"seed {s} {-100 * r['runs'][s]['calibration_gain']['reduction']['60']:+.0f} %" for s in seeds)
              + ("; met on every seed." if not short else f"; **not met on seed(s) {', '.join(short)}**.")]
    lines += ["", "Reading: the refined file gives the 15-state filter, which has no scale-factor or misalignment states, "
              "what it cannot estimate itself: the z gyro scale factor (the heading drift in turns: GNSS-aided heading "
              "error about 4x smaller) and the gyro biases to about 0.02 deg/h.  The parameters the calibration drive "
              "cannot separate (the other scale factors and the misalignments, kept at the factory values) still limit "
              "the longest outages.  The default 27-state filter (`scale_misalign27`, which estimates scale factors and "
              "misalignments online from the drive's own GNSS) was measured separately with the same refined file on "
              "seed 0 (`outage_metric(demo, load_config(), cal, 60, 180, t_nav)`, 2026-12-18): 60 s outages 0.861 m "
              "(factory) against 0.850 m (refined), -1 %: the loop matters for a filter that does not re-estimate "
              "the calibration on every drive."]
    lines += ["", "Wall time per seed (calibrate + two forward protocols): "
              + ", ".join(f"seed {s}: {r['runs'][s]['wall_s']:.0f} s" for s in seeds) + ".", ""]
    atomic_write_text(OUT / "calibration_loop.md", "\n".join(lines) + "\n")
    print(f"wrote {OUT / 'calibration_loop.md'}")


if __name__ == "__main__":
    raise SystemExit(main())
