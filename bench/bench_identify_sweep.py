"""Identified drift model against a drift_model_scale sweep on the demo drive (issue 11 acceptance).

Run:  .venv/bin/python bench/bench_identify_sweep.py [--duration S --rate HZ --seed K]

Default input: the demo drive (``bins500_graph.sim.ensure_demo_recording()``, ``data/demo.mcap``, 1 kHz,
1800 s, 600 s alignment).  With ``--duration``/``--rate`` a ``demo``-profile drive of that length and rate
is simulated instead (kept in a temporary folder).

1. ``bins500 identify REC --out RUN/ -o MODEL.yaml`` on the drive itself (its standstills: the
   cyclogram's alignment and any stop of at least 60 s);
2. the forward 60 s-outage metric (``bins500_graph.evaluation.protocol.evaluate(rec, config, None, 60, 180)``: RMS
   over all outages of the maximum horizontal error, three shifted patterns, vs truth) for the default
   configuration with ``filter.drift_model.drift_model_scale`` 0.1, 1 and 10, and for MODEL.yaml;
3. acceptance: the identified model's metric within 10 % of the best of the three scales.

Writes ``bench/out/identify_sweep.md`` and ``.json`` (date, machine, command, metrics, identified and
default coefficients, timing).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bins500_graph.base.files import atomic_write_text  # noqa: E402
from _machine import machine  # noqa: E402

OUT = Path(__file__).resolve().parent / "out"
SCALES = (0.1, 1.0, 10.0)
KEYS = ("gyro_bias_drift_per_h", "gyro_bias_diffusion_dph_per_rth", "accel_bias_drift_per_h",
        "accel_bias_diffusion_mg_per_rth")


def compare(path: Path, work: Path, outage_s: float = 60.0, period_s: float = 180.0) -> dict:
    """Identify on ``path``, then the outage metric of the scale sweep and of the identified model."""
    from bins500_graph.cli.commands.identify import run as identify_run
    from bins500_graph.config import dump_config, load_config
    from bins500_graph.evaluation.protocol import evaluate
    from bins500_graph.identify.emit import model_config
    from bins500_graph.io.mcap import read_recording

    model = work / "model.yaml"
    t0 = time.perf_counter()
    summary = identify_run(recording=path, out=work / "identify", output=model)
    t_id = time.perf_counter() - t0
    rec = read_recording(path)
    configs = {f"scale {s:g}": load_config(None, {"filter.drift_model.drift_model_scale": s}) for s in SCALES}
    configs["identified"] = load_config(model)
    # the same identification with every drift coefficient written as its point estimate, even where its
    # interval is open (model_config(require_bounded=False)): what the configuration would be without the
    # identifiability rule
    report = json.loads((work / "identify" / "identify.json").read_text())
    point = work / "model_point_estimates.yaml"
    dump_config(model_config(report, {"kind": "identified", "note": "point estimates (require_bounded=False)"},
                             require_bounded=False), point)
    configs["identified, point estimates"] = load_config(point)
    metrics, timing = {}, {"identify": t_id}
    for name, cfg in configs.items():
        t0 = time.perf_counter()
        ev = evaluate(rec, cfg, None, outage_s, period_s)
        timing[name] = time.perf_counter() - t0
        metrics[name] = float(ev["forward"]["outage"][f"{outage_s:g}"])
    best_name = min((k for k in metrics if k.startswith("scale")), key=metrics.get)
    ratio = metrics["identified"] / metrics[best_name]
    return {"metrics_m": metrics, "best": best_name, "ratio_to_best": ratio, "accepted": ratio <= 1.10,
            "ratio_point_estimates_to_best": metrics["identified, point estimates"] / metrics[best_name],
            "identified": {k: configs["identified"]["filter"]["drift_model"][k] for k in KEYS}
            | {k: configs["identified"]["filter"]["noise"][k] for k in ("gyro_arw_deg_rth", "accel_vrw_mps_rth")},
            "point_estimates": {k: configs["identified, point estimates"]["filter"]["drift_model"][k] for k in KEYS},
            "not_identified": configs["identified"]["provenance"]["drift_model_not_identified"],
            "innovation_scan": configs["identified"]["provenance"].get("drift_model_innovations"),
            "default": {k: configs["scale 1"]["filter"]["drift_model"][k] for k in KEYS}
            | {k: configs["scale 1"]["filter"]["noise"][k] for k in ("gyro_arw_deg_rth", "accel_vrw_mps_rth")},
            "segments": summary["identify"]["segments"], "standstill_s": summary["identify"]["standstill_s"],
            "timing_s": timing, "samples": len(rec.imu)}



def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=None)
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    from bins500_graph.sim.simulate import ensure_demo_recording, simulate
    from bins500_graph.io.mcap import write_recording

    OUT.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="bench_identify_sweep_") as tmp:
        work = Path(tmp)
        if args.duration is None:
            path, what = ensure_demo_recording(), "data/demo.mcap (demo drive, seed 0, 1800 s at 1 kHz)"
            cmd = "python bench/bench_identify_sweep.py"
        else:
            path = write_recording(work / "drive.mcap", simulate("demo", duration_s=args.duration,
                                                                  imu_rate_hz=args.rate, seed=args.seed))
            what = f"simulated demo profile, seed {args.seed}, {args.duration:g} s at {args.rate:g} Hz"
            cmd = f"python bench/bench_identify_sweep.py --duration {args.duration:g} --rate {args.rate:g} --seed {args.seed}"
        t0 = time.perf_counter()
        res = compare(Path(path), work)
        wall = time.perf_counter() - t0
    m = res["metrics_m"]
    lines = ["# Identified drift model vs drift_model_scale sweep (demo drive)", "",
             f"- date: {datetime.now(timezone.utc).isoformat(timespec='seconds')}",
             f"- machine: {machine()}; load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}",
             f"- command: `{cmd}`",
             f"- input: {what}; {res['samples']:,} IMU samples; identified from {res['segments']} standstill "
             f"segment(s), {res['standstill_s']:.0f} s",
             "- metric: forward filter, 60 s outages every 180 s (three shifted patterns), RMS of the maximum "
             "horizontal error per outage vs truth (`evaluate(rec, config, None, 60, 180)`)", "",
             "| configuration | 60 s outage metric [m] |", "|---|---:|"]
    lines += [f"| {k} | {v:.3f} |" for k, v in m.items()]
    lines += ["", f"- identified / best ({res['best']}): {res['ratio_to_best']:.3f} "
                  f"({'within' if res['accepted'] else 'NOT within'} 10 %); point estimates / best: "
                  f"{res['ratio_point_estimates_to_best']:.3f}", "",
              "| coefficient | default (scale 1) | identified (written) | point estimate |", "|---|---:|---:|---:|"]
    lines += [f"| {k} | {res['default'][k]:.4g} | {res['identified'][k]:.4g} | "
              f"{res['point_estimates'].get(k, res['identified'][k]):.4g} |" for k in res["default"]]
    lines += [""] + [f"- {msg}" for msg in res["not_identified"]]
    for triad, sc in (res.get("innovation_scan") or {}).items():
        ci = ", ".join("open" if v is None else f"{v:.4g}" for v in sc["ci"])
        lines.append(f"- {triad} drift density from the GNSS innovations of the whole drive (no truth; "
                     f"`identify.innovation`): {sc['density']:.4g} {sc['unit']}, 95 % interval [{ci}], "
                     f"{'written' if sc['bounded'] else 'open: configured kept'} ({sc['points']} forward passes)")
    lines.append("- point estimate = the standstill zero-offset fits written even where their interval is open "
                 "(`model_config(require_bounded=False)`, no innovation scan)")
    lines += ["", f"- wall time {wall:.0f} s (identify {res['timing_s']['identify']:.1f} s; each evaluate "
                  f"{', '.join(f'{v:.0f}' for k, v in res['timing_s'].items() if k != 'identify')} s)", ""]
    atomic_write_text(OUT / "identify_sweep.md", "\n".join(lines))
    record = {"command": cmd, "machine": machine(), "input": what, "date": datetime.now(timezone.utc).isoformat(), **res}
    atomic_write_text(OUT / "identify_sweep.json", json.dumps(record, indent=1))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
