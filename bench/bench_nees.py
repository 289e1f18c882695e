"""Monte-Carlo consistency of the forward filter and the smoother on the demo drive: default configuration,
own alignment.

Usage::

    .venv/bin/python bench/bench_nees.py [--seeds 20] [--duration 1800] [--imu-rate 200] [--no-smoother]

The smoother (default configuration, initialised from the forward run, the factory calibration) gets the
same bands at the same epochs, its NEES from ``SmoothedResult.nav_covariance`` (the keyframe nearest each
epoch).

Each seed is a new simulated unit (its residual calibration and noise drawn around the datasheet
figures the filter is configured with: the filter is never told the unit's values) on a new demo route;
the filter runs with the default configuration from its own static alignment (no truth start).

Band: the NEES per dof at a fixed epoch, averaged over ``N`` independent runs, is ``chi2(9 N) / (9 N)``
for a consistent filter; its 95 % band is ``[chi2.ppf(0.025, 9 N), chi2.ppf(0.975, 9 N)] / (9 N)``.  The
epochs are GNSS epochs after the alignment, every ``--every`` seconds (one band per epoch; the
time-averaged NEES of each run is reported too, its band is not chi-square because the epochs of one run are
correlated).  Writes ``bench/out/bench_nees.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from _machine import machine  # noqa: E402 (bench/ is on sys.path)
from bins500_graph.base.files import atomic_write_text

OUT = Path(__file__).resolve().parent / "out"


def nees_at_epochs(rec, res, epochs):
    from bins500_graph.evaluation.metrics import nees_per_dof

    nees = nees_per_dof(res, rec.truth)
    t = res.epochs.index.to_numpy(float)[:len(nees)]
    return np.array([nees[np.argmin(np.abs(t - te))] for te in epochs]), float(np.nanmean(nees[t > res.t_nav_start_s]))


def smoothed_nees_at_epochs(rec, sm, epochs, t_start):
    from bins500_graph.evaluation.metrics import navigation_errors, trajectory_nees_per_dof

    nees = trajectory_nees_per_dof(sm.trajectory, sm.nav_covariance, rec.truth)
    t = navigation_errors(sm.trajectory, rec.truth).index.to_numpy(float)
    return np.array([nees[np.argmin(np.abs(t - te))] for te in epochs]), float(np.nanmean(nees[t > t_start]))


def band_summary(per_epoch, n):
    lo, hi = chi2.ppf(0.025, 9 * n) / (9 * n), chi2.ppf(0.975, 9 * n) / (9 * n)
    means = np.nanmean(per_epoch, axis=0)
    inside = (means >= lo) & (means <= hi)
    return {"mc_mean_nees_per_dof": means.tolist(), "inside_band": int(inside.sum()),
            "mean_over_epochs": float(np.mean(means))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=200)
    parser.add_argument("--duration", type=float, default=1800.0)
    parser.add_argument("--imu-rate", type=float, default=200.0)
    parser.add_argument("--every", type=float, default=150.0, help="epoch spacing of the fixed-epoch bands [s]")
    parser.add_argument("--no-smoother", dest="smoother", action="store_false")
    args = parser.parse_args()

    from bins500_graph.config import load_config
    from bins500_graph.filter.forward import run_forward
    from bins500_graph.prefilter.stage import clean_imu
    from bins500_graph.sim.simulate import simulate
    from bins500_graph.smoother import smooth
    from bins500_graph.smoother.initial import forward_initial

    align_s = 600.0 * args.duration / 1800.0
    epochs = np.arange(align_s + args.every, args.duration - 1.0, args.every)
    per_epoch, run_means, walls, sm_epoch, sm_means = [], [], [], [], []
    cpu0 = time.process_time()
    for k in range(args.seeds):
        seed = args.first_seed + k
        rec = simulate("demo", duration_s=args.duration, imu_rate_hz=args.imu_rate, seed=seed)
        t0 = time.perf_counter()
        cfg = load_config()
        imu = clean_imu(rec, None, cfg)
        res = run_forward(rec, cfg, imu=imu)
        walls.append(time.perf_counter() - t0)
        v, m = nees_at_epochs(rec, res, epochs)
        per_epoch.append(v)
        run_means.append(m)
        line = f"seed {seed}: time-averaged NEES/dof forward {m:.3f} ({walls[-1]:.1f} s)"
        if args.smoother:
            sm = smooth(rec, imu, forward_initial(res), cfg)
            v, m = smoothed_nees_at_epochs(rec, sm, epochs, align_s)
            sm_epoch.append(v)
            sm_means.append(m)
            line += f", smoothed {m:.3f}"
        print(line, flush=True)
    per_epoch = np.array(per_epoch)
    n = args.seeds
    lo, hi = chi2.ppf(0.025, 9 * n) / (9 * n), chi2.ppf(0.975, 9 * n) / (9 * n)
    means = np.nanmean(per_epoch, axis=0)
    inside = (means >= lo) & (means <= hi)
    result = {"date_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"), "machine": machine(),
              "told": "default configuration (datasheet figures), own static alignment, each seed a new unit drawn "
                      "around the datasheet",
              "seeds": n, "first_seed": args.first_seed, "duration_s": args.duration, "imu_rate_hz": args.imu_rate,
              "band_95": [lo, hi], "epochs_s": epochs.tolist(), "mc_mean_nees_per_dof": means.tolist(),
              "inside_band": int(inside.sum()), "n_epochs": int(len(epochs)),
              "mean_over_epochs": float(np.mean(means)),
              "run_time_averaged": run_means, "mean_run_time_averaged": float(np.mean(run_means)),
              "wall_s_per_run": float(np.mean(walls)), "cpu_s_total": time.process_time() - cpu0}
    if args.smoother:
        result["smoother"] = band_summary(np.array(sm_epoch), n) | {
            "told": "smoother default configuration (bias_model as in the defaults), initialised from the forward run",
            "run_time_averaged": sm_means, "mean_run_time_averaged": float(np.mean(sm_means))}
    OUT.mkdir(parents=True, exist_ok=True)
    atomic_write_text(OUT / "bench_nees.json", json.dumps(result, indent=2))
    print(f"95 % band [{lo:.3f}, {hi:.3f}] for {n} runs; MC mean NEES/dof at {len(epochs)} epochs: "
          + ", ".join(f"{m:.2f}" for m in means) + f"; {int(inside.sum())}/{len(epochs)} inside; "
          f"mean of the runs' time averages {np.mean(run_means):.3f}")
    if args.smoother:
        sm = result["smoother"]
        print("smoother: MC mean NEES/dof at the epochs: " + ", ".join(f"{m:.2f}" for m in sm["mc_mean_nees_per_dof"])
              + f"; {sm['inside_band']}/{len(epochs)} inside; mean of the runs' time averages "
              f"{sm['mean_run_time_averaged']:.3f}")


if __name__ == "__main__":
    main()
