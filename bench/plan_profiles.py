"""The planner's numbers for the simulator's profiles (docs/calibration-planning.md).

Usage::

    nice -n 10 .venv/bin/python bench/plan_profiles.py [--profiles demo figure8 ...] [--no-manoeuvres]

Each profile at its default duration (seed 0, the ``bins500`` preset, 50 Hz, default configuration and
the demo unit's factory file as priors) through :func:`bins500_graph.calibration.planner.plan_route`.
Writes ``bench/out/plan_profiles.md`` and ``.json``: per profile the predicted sd ratio of the 24
estimated parameters (``*`` = predicted observable) and the manoeuvres ranked.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "bench" / "out"
PROFILES = ("demo", "figure8", "straight", "sine", "static", "spin", "hills")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profiles", nargs="+", default=list(PROFILES))
    ap.add_argument("--no-manoeuvres", action="store_true")
    args = ap.parse_args(argv)
    from bins500_graph.calibration.file import load_demo_factory
    from bins500_graph.calibration.planner import plan_route, simulate_route
    from bins500_graph.config import load_config

    cfg, factory = load_config(), load_demo_factory()
    res = {}
    for prof in args.profiles:
        t0 = time.perf_counter()
        rec = simulate_route(prof)
        plan = plan_route(rec, factory, cfg, manoeuvres={} if args.no_manoeuvres else None)
        tab = plan.table[plan.table["sd"].notna()]
        res[prof] = {"duration_s": rec.duration_s, "wall_s": time.perf_counter() - t0,
                     "sd_ratio": tab["sd_ratio"].round(3).to_dict(), "observable": tab.index[tab["observable"]].tolist(),
                     "sd": tab["sd"].to_dict(),
                     "manoeuvres": [{"manoeuvre": n, "newly_observable": r["newly_observable"],
                                     "mean_sd_gain": round(float(r["mean_sd_gain"]), 3)}
                                    for n, r in plan.manoeuvres.iterrows()]}
        print(prof, f"{res[prof]['wall_s']:.1f} s", res[prof]["observable"], flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "plan_profiles.json").write_text(json.dumps(res, indent=2))
    names = list(next(iter(res.values()))["sd_ratio"])
    lines = ["| parameter | " + " | ".join(f"{p} ({res[p]['duration_s']:.0f} s)" for p in res) + " |",
             "| --- | " + " | ".join("---" for _ in res) + " |"]
    for n in names:
        cells = [f"{res[p]['sd_ratio'][n]:.2f}{'*' if n in res[p]['observable'] else ''}" for p in res]
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    lines.append("| **observable** | " + " | ".join(str(len(res[p]["observable"])) for p in res) + " |")
    if not args.no_manoeuvres:
        lines += ["", "| route | manoeuvres, best first: newly observable (mean sd gain) |", "| --- | --- |"]
        for p in res:
            lines.append(f"| {p} | " + "; ".join(f"{m['manoeuvre']}: {m['newly_observable'] or '-'} "
                                                 f"({100 * m['mean_sd_gain']:.0f} %)" for m in res[p]["manoeuvres"]) + " |")
    (OUT / "plan_profiles.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
