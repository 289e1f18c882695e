"""Benchmark of the joint calibration and the route planner (issue 20).

Usage::

    nice -n 10 .venv/bin/python bench/bench_joint.py [--minutes 30] [--imu-rate 1000] [--plan-minutes 30]

Drives (one simulated unit, ``unit_seed`` 7, the ``bins500`` preset: its errors differ from the factory
file's by the preset's residual ranges): ``demo`` (seed 11, temperature law -20 degC), ``figure8``
(seed 12, +0 degC), ``straight`` (seed 13, +20 degC), each ``--minutes`` long, and a fourth ``demo``
drive (seed 14, +10 degC) for the replay; cached in ``data/`` (git-ignored).

1. ``bins500 calibrate`` of each drive alone and ``bins500 calibrate D1 D2 D3`` (joint), each a
   subprocess (wall time of the whole command, CPU time of the child): target joint <= 3.3 x one drive.
2. Replay of the fourth drive with the factory file, each single-drive file and the joint file: the
   forward filter's 60 s outage metric (RMS over the outages of the maximum horizontal error; basic
   15-state filter, as ``tests/test_calibrate.py::test_cross_drive_outage_improves``; the filter is told
   the configuration's default noise, started by its own alignment).
3. ``bins500 plan --profile demo --duration <plan-minutes * 60>`` (route and the four manoeuvres simulated
   at the planner's 50 Hz): target <= 10 s.

Writes ``bench/out/joint.md`` and ``bench/out/joint.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "bench" / "out"
DATA = ROOT / "data"
sys.path.insert(0, str(ROOT / "bench"))
from _machine import machine  # noqa: E402

TARGET_RATIO = 3.3
TARGET_PLAN_S = 10.0
DRIVES = (("demo", 11, -20.0), ("figure8", 12, 0.0), ("straight", 13, 20.0))
REPLAY = ("demo", 14, 10.0)
UNIT_SEED = 7

_WRAPPER = r"""
import json, resource, subprocess, sys, time
t0 = time.perf_counter()
p = subprocess.run(sys.argv[1:], capture_output=True, text=True)
wall = time.perf_counter() - t0
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"rc": p.returncode, "wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime,
                  "peak_rss_mb": ru.ru_maxrss / 1024.0, "stdout": p.stdout[-3000:], "stderr": p.stderr[-3000:]}))
"""


def _bins500() -> list[str]:
    return [sys.executable, "-m", "bins500_graph.cli.app"]


def measure(cmd: list[str]) -> dict:
    p = subprocess.run([sys.executable, "-c", _WRAPPER, *cmd], capture_output=True, text=True, check=True)
    out = json.loads(p.stdout)
    if out["rc"] != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {out['stderr']}")
    return out


def ensure_drive(profile: str, seed: int, temp: float, minutes: float, rate: float) -> Path:
    from bins500_graph.io.mcap import write_recording
    from bins500_graph.sim.simulate import simulate

    path = DATA / f"bench_joint_{profile}_s{seed}_t{temp:+.0f}_{int(minutes * 60)}s_{int(rate)}hz.mcap"
    if not path.exists():
        DATA.mkdir(parents=True, exist_ok=True)
        kw = {"align_s": 300.0} if profile == "straight" or (profile == "demo" and minutes < 20.0) else {}
        rec = simulate(profile, duration_s=minutes * 60.0, imu_rate_hz=rate, seed=seed, unit_seed=UNIT_SEED,
                       temp_offset_c=temp, **kw)
        write_recording(path, rec)
    return path


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--imu-rate", type=float, default=1000.0)
    ap.add_argument("--plan-minutes", type=float, default=30.0)
    args = ap.parse_args(argv)
    from bins500_graph.calibration.file import calibration_from_dict, load_calibration, save_calibration
    from bins500_graph.config import load_config
    from bins500_graph.evaluation.protocol import outage_metric
    from bins500_graph.filter.forward import run_forward
    from bins500_graph.io.mcap import read_recording

    load_before = os.getloadavg()[0]
    paths = [ensure_drive(p, s, t, args.minutes, args.imu_rate) for p, s, t in DRIVES]
    replay_path = ensure_drive(*REPLAY, args.minutes, args.imu_rate)
    tmp = Path(tempfile.mkdtemp(prefix="bench_joint_"))
    rec4 = read_recording(replay_path)
    factory = calibration_from_dict(rec4.meta.factory_calibration)
    fpath = tmp / "factory.yaml"
    save_calibration(factory, fpath)
    single = {}
    for path in paths:
        refined = tmp / f"refined_{path.stem}.yaml"
        single[path.stem] = measure(_bins500() + ["calibrate", str(path), "--calib", str(fpath), "-o", str(refined),
                                                  "--force", "--out", str(tmp / f"run_{path.stem}")])
        single[path.stem]["file"] = str(refined)
    joint_file = tmp / "refined_joint.yaml"
    joint = measure(_bins500() + ["calibrate", *map(str, paths), "--calib", str(fpath), "-o", str(joint_file),
                                  "--force", "--out", str(tmp / "run_joint")])
    js = json.loads((tmp / "run_joint" / "summary.json").read_text())
    plan = measure(_bins500() + ["plan", "--profile", "demo", "--duration", str(args.plan_minutes * 60.0), "--calib",
                                 str(fpath), "--out", str(tmp / "run_plan")])
    ps = json.loads((tmp / "run_plan" / "summary.json").read_text())

    cfg = load_config(None, {"filter": {"state_set": "nav15"}})
    t_nav = run_forward(rec4, cfg, factory).t_nav_start_s
    replay = {"factory": outage_metric(rec4, cfg, factory, 60.0, 180.0, t_nav)["max_h_error_rms_m"]}
    for name, m in single.items():
        replay[name] = outage_metric(rec4, cfg, load_calibration(m["file"]), 60.0, 180.0, t_nav)["max_h_error_rms_m"]
    replay["joint"] = outage_metric(rec4, cfg, load_calibration(joint_file), 60.0, 180.0, t_nav)["max_h_error_rms_m"]
    best_single = min(replay[n] for n in single)

    one = single[paths[0].stem]
    mean_single = sum(m["wall_s"] for m in single.values()) / len(single)
    res = {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"), "machine": machine(),
           "load_before": load_before, "load_after": os.getloadavg()[0], "minutes": args.minutes,
           "imu_rate_hz": args.imu_rate,
           "single": {k: {kk: v[kk] for kk in ("wall_s", "cpu_s", "peak_rss_mb")} for k, v in single.items()},
           "joint": {kk: joint[kk] for kk in ("wall_s", "cpu_s", "peak_rss_mb")},
           "ratio_wall_vs_first": joint["wall_s"] / one["wall_s"], "ratio_wall_vs_mean": joint["wall_s"] / mean_single,
           "ratio_cpu_vs_mean": joint["cpu_s"] / (sum(m["cpu_s"] for m in single.values()) / len(single)),
           "gained": js["joint"]["gained"],
           "observable_joint": [n for n, e in js["calibration"].items() if e["observable"]],
           "plan": {"wall_s": plan["wall_s"], "cpu_s": plan["cpu_s"], "stages": ps["timing_s"],
                    "plan_timing_s": ps.get("plan_timing_s"),
                    "observable": [n for n, e in ps["predicted"].items() if e["observable"]],
                    "manoeuvres": [(m["manoeuvre"], m["newly_observable"], m["mean_sd_gain"]) for m in ps["manoeuvres"]]},
           "replay_60s_m": replay, "best_single_m": best_single}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "joint.json").write_text(json.dumps(res, indent=2))
    lines = [f"- date: {res['date']}; machine: {res['machine']}; load average {load_before:.1f} before, "
             f"{res['load_after']:.1f} after (shared machine)",
             f"- command: `nice -n 10 .venv/bin/python bench/bench_joint.py --minutes {args.minutes:g} --imu-rate "
             f"{args.imu_rate:g} --plan-minutes {args.plan_minutes:g}`",
             f"- drives: one simulated unit (unit seed {UNIT_SEED}), {args.minutes:g} min at {args.imu_rate:g} Hz: "
             + ", ".join(f"{p} (seed {s}, {t:+.0f} degC)" for p, s, t in DRIVES),
             "", "| run | wall s | CPU s | peak RSS MB |", "| --- | --- | --- | --- |"]
    for k, v in single.items():
        lines.append(f"| calibrate {k} | {v['wall_s']:.1f} | {v['cpu_s']:.1f} | {v['peak_rss_mb']:.0f} |")
    lines.append(f"| calibrate (joint, 3 drives) | {joint['wall_s']:.1f} | {joint['cpu_s']:.1f} | "
                 f"{joint['peak_rss_mb']:.0f} |")
    lines.append(f"| plan --profile demo --duration {args.plan_minutes * 60:g} | {plan['wall_s']:.1f} | "
                 f"{plan['cpu_s']:.1f} | {plan['peak_rss_mb']:.0f} |")
    lines += ["", f"- joint / first drive wall time: **{res['ratio_wall_vs_first']:.2f}x**; joint / mean single: "
              f"{res['ratio_wall_vs_mean']:.2f}x (CPU {res['ratio_cpu_vs_mean']:.2f}x); target <= {TARGET_RATIO}x",
              f"- plan wall time (whole command): **{plan['wall_s']:.1f} s**; target <= {TARGET_PLAN_S:g} s",
              f"- joint observable: {len(res['observable_joint'])}; gained (no single drive): {', '.join(res['gained'])}",
              "", "Replay of the fourth drive (demo, seed 14, +10 degC; nav15 forward filter, own alignment, "
              "default noise): 60 s outage metric [m]", "", "| calibration | 60 s outage [m] |", "| --- | --- |"]
    for k, v in replay.items():
        lines.append(f"| {k} | {v:.2f} |")
    lines += ["", f"- joint {replay['joint']:.2f} m vs best single {best_single:.2f} m vs factory {replay['factory']:.2f} m "
              f"({100 * (1 - replay['joint'] / replay['factory']):.0f} % better than factory)"]
    (OUT / "joint.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
