"""``bins500 plan``: predict what a route will make observable, and which manoeuvre adds the most.

The route is a simulator profile (``--profile NAME [--duration S]``: a drive of the unit's preset with
its noise; its truth is the planned trajectory) or a recording (``ROUTE.mcap``: its truth when it has
one, else its forward solution) or a bare trajectory (``ROUTE.csv``: times and positions, optional
heading; smoothed, its kinematics derived and the unit's IMU and GNSS simulated along it,
:mod:`bins500_graph.sim.route`; format in ``docs/calibration-planning.md``).  No smoother solve: the
graph is linearised at the trajectory (:mod:`bins500_graph.calibration.planner`).

Writes ``plan.parquet`` (per parameter: predicted sd, prior sd, sd ratio, verdict, reason),
``plan_manoeuvres.parquet`` (the candidates, best first, with the parameters each would make
observable and the mean sd gain) and ``summary.json`` (``predicted: {parameter: {sd, observable,
reason}}`` with calibrate's parameter names; ``manoeuvres``) last.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.files import file_sha256
from bins500_graph.calibration.file import load_calibration
from bins500_graph.calibration.planner import (DEFAULT_PLAN_IMU_RATE_HZ, MANOEUVRES, plan_route, route_from_csv,
                                               simulate_route)
from bins500_graph.config import config_hash, load_config
from bins500_graph.io import run_folder

log = logging.getLogger(__name__)


def run(route: Path | None, profile: str | None, duration: float | None, calib: Path, config: Path | None,
        out: Path, json_out: bool = False, imu_rate: float = DEFAULT_PLAN_IMU_RATE_HZ, seed: int = 0,
        sensor: str = "bins500", manoeuvres: bool = True,
        origin: tuple[float, float, float] | None = None) -> None:
    """Plan ``route`` (a recording) or ``profile`` (simulated) with the unit ``calib``; write ``out/``."""
    out = Path(out)
    if (route is None) == (profile is None):
        raise Bins500Error("give a ROUTE (.mcap or .csv) or --profile NAME, not both and not neither")
    timer = run_folder.StageTimer()
    with timer("read"):
        cfg = load_config(config)
        factory = load_calibration(calib)
        rec_block = None
        csv_block = None
        if route is not None and Path(route).suffix.lower() == ".csv":
            route = Path(route)
            rec, csv_block = route_from_csv(route, imu_rate_hz=imu_rate, seed=seed, sensor=sensor, origin_lla_deg=origin)
            csv_block = dict(csv_block, sha256=file_sha256(route))
        elif route is not None:
            route = Path(route)
            from bins500_graph.io.mcap import read_recording

            rec = read_recording(route)
            rec_block = run_folder.recording_block(route, rec)
        else:
            rec = simulate_route(profile, duration_s=duration, imu_rate_hz=imu_rate, seed=seed, sensor=sensor)
    t0 = time.perf_counter()
    plan = plan_route(rec, factory, cfg, manoeuvres=None if manoeuvres else {}, imu_rate_hz=imu_rate, sensor=sensor,
                      seed=seed)
    timer.add("plan", time.perf_counter() - t0)
    with timer("write"):
        run_folder.save_plan_tables(out, plan.table, plan.manoeuvres.reset_index())
    predicted = {n: {"sd": None if v.posterior_sd is None or not np.isfinite(v.posterior_sd) else float(v.posterior_sd),
                     "observable": bool(v.observable), "reason": v.reason,
                     "sd_ratio": v.sd_ratio, "prior_sd": v.prior_sd} for n, v in plan.verdicts.items()}
    man = [{"manoeuvre": str(name), "description": str(row["description"]),
            "n_newly_observable": int(row["n_newly_observable"]),
            "newly_observable": [s for s in str(row["newly_observable"]).split(", ") if s],
            "mean_sd_gain": float(row["mean_sd_gain"]),
            "sd_after": plan.gains[str(name)]} for name, row in plan.manoeuvres.iterrows()]
    summary = run_folder.build_summary(
        "plan", recording=rec_block, timing=timer, predicted=predicted, manoeuvres=man,
        route={"source": str(route) if route is not None else f"profile {profile}",
               "duration_s": float(rec.duration_s), "imu_rate_hz": float(rec.meta.sensor.imu_rate_hz),
               **({"csv": csv_block} if csv_block is not None else {})},
        config=cfg, config_sha256=config_hash(cfg),
        calibration_file=str(calib), calibration_sha256=file_sha256(calib),
        observability_rule=plan.info["gate"],
        plan_timing_s=plan.timing_s)
    path = run_folder.write_summary(out, summary)
    if json_out:
        print(path.read_text())
        return
    obs = [n for n, v in plan.verdicts.items() if v.observable]
    lines = [f"plan: {len(obs)} of {plan.info['n_estimated']} estimated parameters predicted observable "
             f"({', '.join(obs) or 'none'})"]
    for name, row in plan.manoeuvres.iterrows():
        lines.append(f"  + {name} ({MANOEUVRES.get(str(name), ('', 0, ''))[2]}): {int(row['n_newly_observable'])} more "
                     f"({row['newly_observable'] or '-'}), mean sd gain {100 * row['mean_sd_gain']:.0f} %")
    lines.append(f"summary: {path}")
    print("\n".join(lines))
