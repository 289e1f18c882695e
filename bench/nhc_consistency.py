"""Consistency of the non-holonomic constraint against its update rate: normalised innovations on real drives,
NEES on a simulated land drive.

Usage::

    .venv/bin/python bench/nhc_consistency.py real REC.mcap [--config C] [--rates 2,5,10,25] [--outage 15 --period 60]
                                              [--set filter.nhc.correlation_time_s=0.5 ...]
    .venv/bin/python bench/nhc_consistency.py sim [--seeds 1,2,3] [--rates 2,5,10,25] [--set ...]

``real``: per rate, the GNSS-aided forward run (own alignment) and, with ``--outage``, the outage protocol's
forward metric (``evaluate(..., smoothed=False, workers=1)``).  From the aided run's innovation table:

- the constraint's NIS per dof (accepted and inflated updates) and the mean square of each row's normalised
  innovation ``nu = z / sqrt(S)`` (lateral, vertical): 1 for a consistent measurement model;
- the correlation of ``nu`` between consecutive constraint updates and at a lag of 1 s and 2 s (pairs of
  updates that lag apart, both taken): 0 for white innovations; a violation correlated over a time longer than
  the update interval shows as a positive value that grows with the rate;
- the GNSS position and velocity NIS per dof and the rejected GNSS updates: the independent check.  If
  frequent constraint updates make the filter overconfident, the GNSS innovations (which the constraint does
  not produce) grow against their predicted covariance.

``sim``: the mems preset on the demo route (the test's land drive: 480 s, in-motion alignment, the filter told
the preset's values: a lab figure), NEES per dof of the forward solution against truth at the GNSS epochs after
the alignment, and the RMS of the maxima of four 60 s outages.  The simulator's vehicle has no sideslip and no
suspension motion (the constraint holds exactly at its reference point), so this checks the filter's rows and
the estimated lever arm and mounting, not a time-correlated violation; that is what the real drives show.
Prints Markdown tables; writes nothing.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def _set(overrides: dict, dotted: str) -> None:
    key, value = dotted.split("=", 1)
    parts = key.split(".")
    d = overrides
    for p in parts[:-1]:
        d = d.setdefault(p, {})
    try:
        d[parts[-1]] = float(value)
    except ValueError:
        d[parts[-1]] = {"true": True, "false": False}.get(value, value)


def lag_corr(t: np.ndarray, x: np.ndarray, lag_s: float | None, dt_s: float) -> float:
    """Correlation of ``x`` between samples ``lag_s`` apart (within a quarter interval; None: consecutive)."""
    if len(x) < 10:
        return float("nan")
    if lag_s is None:
        ok = np.diff(t) < 1.5 * dt_s
        a, b = x[:-1][ok], x[1:][ok]
    else:
        j = np.searchsorted(t, t + lag_s)
        j = np.clip(j, 0, len(t) - 1)
        ok = np.abs(t[j] - t - lag_s) < 0.25 * dt_s
        a, b = x[ok], x[j[ok]]
    if len(a) < 10:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def innovation_stats(inn, rate_hz: float) -> dict:
    used = inn[inn["status"] != "rejected"]
    out = {}
    nhc = used[used["kind"] == "nhc"]
    t = nhc["t_s"].to_numpy(float)
    dt = 1.0 / rate_hz
    out["nhc_n"] = len(nhc)
    out["nhc_rejected"] = int(((inn["kind"] == "nhc") & (inn["status"] == "rejected")).sum())
    out["nhc_nis"] = float(np.mean(nhc["nis"] / nhc["dof"])) if len(nhc) else float("nan")
    for i, row in ((0, "lat"), (1, "vert")):
        nu = nhc[f"nu_{i}"].to_numpy(float)
        out[f"nu2_{row}"] = float(np.mean(nu ** 2)) if len(nu) else float("nan")
        out[f"r1_{row}"] = lag_corr(t, nu, None, dt)
        out[f"r2s_{row}"] = lag_corr(t, nu, 2.0, dt)
        out[f"r1s_{row}"] = lag_corr(t, nu, 1.0, dt)
    for kind in ("gnss_pos", "gnss_vel"):
        k = used[used["kind"] == kind]
        out[f"{kind}_nis"] = float(np.mean(k["nis"] / k["dof"])) if len(k) else float("nan")
        out[f"{kind}_rejected"] = int(((inn["kind"] == kind) & (inn["status"] == "rejected")).sum())
    return out


def outage_nees(rec, cfg, imu, outage_s: float, period_s: float) -> tuple[float, float]:
    """One masked forward run (the protocol's first pattern): the horizontal NEES per dof of the antenna position
    against the cut-out fixes, mean over every fix inside the outages and over the last fix of each (the filter's
    2x2 horizontal position covariance; the lever arm's attitude share is left out, millimetres at 1 deg)."""
    from bins500_graph.evaluation.metrics import gnss_errors
    from bins500_graph.evaluation.outage import gnss_mask, outage_windows
    from bins500_graph.filter.forward import run_forward

    t_g = rec.gnss.index.to_numpy(float)
    first = run_forward(rec, cfg, imu=imu)
    windows = outage_windows(first.t_nav_start_s, float(t_g[-1]), outage_s, period_s)
    res = run_forward(rec, cfg, imu=imu, gnss_mask=gnss_mask(t_g, windows))
    ep = res.epochs
    err = gnss_errors(ep, rec.gnss, rec.meta.installation.lever_imu_to_ant_b)
    t_ep = ep.index.to_numpy(float)
    vals, last = [], []
    for a, b in windows:
        sel = np.flatnonzero((err.index.to_numpy(float) > a) & (err.index.to_numpy(float) <= b))
        row = []
        for i in sel:
            k = int(np.argmin(np.abs(t_ep - err.index[i])))
            P = res.nav_cov[k, :2, :2]
            e = err[["pos_n", "pos_e"]].to_numpy(float)[i]
            row.append(float(e @ np.linalg.solve(P, e)) / 2.0)
        vals += row
        if row:
            last.append(row[-1])
    return float(np.mean(vals)), float(np.mean(last))


def real(args, overrides: dict) -> None:
    from bins500_graph.config import load_config
    from bins500_graph.evaluation.protocol import evaluate
    from bins500_graph.filter.forward import run_forward
    from bins500_graph.io.mcap import read_recording
    from bins500_graph.prefilter.stage import clean_imu

    rec = read_recording(args.recording)
    print(f"{args.recording}; configuration {args.config or 'package defaults'}; overrides {overrides}; own alignment\n")
    print("| NHC rate | NHC updates (rejected) | NHC NIS/dof | nu^2 lat / vert | corr next lat / vert | corr 1 s lat / vert "
          "| corr 2 s lat / vert | GNSS pos NIS/dof (rej.) | GNSS vel NIS/dof (rej.) | forward outage | aided | CPU |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for rate in args.rates:
        ov = {**overrides}
        ov.setdefault("filter", {})
        ov["filter"] = {**ov["filter"], "nhc": {**ov["filter"].get("nhc", {}), "rate_hz": rate}}
        cfg = load_config(args.config, overrides=ov)
        c0 = time.process_time()
        imu = clean_imu(rec, None, cfg)
        if args.outage:
            ev = evaluate(rec, cfg, None, args.outage, args.period, smoothed=False, imu=imu, workers=1)
            res = ev["result"]
            metric = f"{ev['forward']['outage'][f'{args.outage:g}']:.2f} m"
            n_all, n_end = outage_nees(rec, cfg, imu, args.outage, args.period)
            metric += f" (NEES/dof {n_all:.2f}, at the ends {n_end:.2f})"
            aided = f"{ev['forward']['pos_rms_h_m']:.3f} m"
        else:
            res = run_forward(rec, cfg, imu=imu)
            metric = aided = "-"
        cpu = time.process_time() - c0
        s = innovation_stats(res.innovations, rate)
        print(f"| {rate:g} Hz | {s['nhc_n']} ({s['nhc_rejected']}) | {s['nhc_nis']:.3f} | {s['nu2_lat']:.3f} / "
              f"{s['nu2_vert']:.3f} | {s['r1_lat']:.2f} / {s['r1_vert']:.2f} | {s['r1s_lat']:.2f} / {s['r1s_vert']:.2f} | "
              f"{s['r2s_lat']:.2f} / {s['r2s_vert']:.2f} | {s['gnss_pos_nis']:.2f} ({s['gnss_pos_rejected']}) | "
              f"{s['gnss_vel_nis']:.2f} ({s['gnss_vel_rejected']}) | {metric} | {aided} | {cpu:.1f} s |", flush=True)


def sim(args, overrides: dict) -> None:
    from test_land_aiding import MEMS_FILTER, _outage_maxima

    from bins500_graph.evaluation.metrics import nees_per_dof
    from bins500_graph.filter.forward import run_forward
    from bins500_graph.sim.simulate import simulate

    print(f"simulate('demo', duration_s=480, align_s=30, imu_rate_hz=100, sensor='mems', odometer=False); the filter "
          f"told the preset's values (tests/test_land_aiding.py::MEMS_FILTER: a lab figure); overrides {overrides}\n")
    print("| seed | NHC rate | NEES/dof mean (median) | NHC NIS/dof | corr next lat / vert | GNSS pos NIS/dof "
          "| 60 s outage RMS of maxima | CPU |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for seed in args.seeds:
        rec = simulate("demo", duration_s=480.0, align_s=30.0, imu_rate_hz=100.0, sensor="mems", seed=seed)
        for rate in args.rates:
            filt = {**MEMS_FILTER, **overrides.get("filter", {})}
            filt["nhc"] = {**filt.get("nhc", {}), "rate_hz": rate}
            cfg = {"filter": filt}
            c0 = time.process_time()
            res = run_forward(rec, cfg)
            nees = nees_per_dof(res, rec.truth)
            t = res.epochs.index.to_numpy(float)[:len(nees)]
            nees = nees[t > res.t_nav_start_s + 10.0]
            maxima, _ = _outage_maxima(rec, cfg)
            cpu = time.process_time() - c0
            s = innovation_stats(res.innovations, rate)
            print(f"| {seed} | {rate:g} Hz | {np.nanmean(nees):.2f} ({np.nanmedian(nees):.2f}) | {s['nhc_nis']:.3f} | "
                  f"{s['r1_lat']:.2f} / {s['r1_vert']:.2f} | {s['gnss_pos_nis']:.2f} | "
                  f"{float(np.sqrt(np.mean(maxima ** 2))):.2f} m | {cpu:.1f} s |", flush=True)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mode", choices=["real", "sim"])
    p.add_argument("recording", nargs="?")
    p.add_argument("--config")
    p.add_argument("--rates", default="2,5,10,25")
    p.add_argument("--seeds", default="1,2,3")
    p.add_argument("--outage", type=float)
    p.add_argument("--period", type=float)
    p.add_argument("--set", action="append", default=[], help="dotted.key=value override (repeatable)")
    args = p.parse_args()
    args.rates = [float(r) for r in args.rates.split(",")]
    args.seeds = [int(s) for s in args.seeds.split(",")]
    overrides: dict = {}
    for s in args.set:
        _set(overrides, s)
    logging.disable(logging.WARNING)
    if args.mode == "real":
        real(args, overrides)
    else:
        sim(args, overrides)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
