"""Side by side on one simulated drive: our forward filter against pyins (PyPI ``python-ins``) with a
comparable 15-state error model: wall time, outage accuracy, bias recovery.

Usage::

    .venv/bin/python bench/bench_pyins.py [--duration 1800] [--imu-rate 200] [--outage 60 --period 180]

The drive: ``demo`` profile, seed 0, BINS-500 sensor preset, 1 Hz GNSS, at ``--imu-rate`` (pyins costs
about 8 min per hour at 1 kHz, DESIGN.md pitfall 9, hence 200 Hz by default).  Both filters get the
same input: the increments after our prefilter with the factory calibration (so both see the same
residual sensor errors), the same GNSS positions (antenna, lever arm given to both) and velocities,
the same noise (our config's ARW/VRW, GNSS sigmas = the recording's median sigma) and the same
initial state: truth at our filter's navigation start with its post-alignment sigmas.  Our filter
runs with ``state_set: nav15`` (9 navigation + 3 gyro bias + 3 accelerometer bias); pyins with
``EstimationModel(bias_sd, noise, bias_walk)`` for both triads (15 states).  The outage protocol:
the windows of :func:`bins500_graph.outage.outage_windows` (3 shifted patterns), GNSS removed inside
them for both filters (pyins: the measurement rows dropped); metric = RMS over the outages of the
maximum horizontal error against truth.  Bias recovery: the estimates at the end of the GNSS-aided
run against the true residual (simulator calibration minus factory calibration).

Writes ``bench/out/pyins.md`` and ``bench/out/pyins.json``; skips (exit 0) without pyins.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from _machine import machine  # noqa: E402 (bench/ is on sys.path)

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OUT = HERE / "out"
DATA = ROOT / "data"
MATCH_TOL_S = 1e-6  # GNSS epoch to increment time


def pyins_inputs(imu, gnss, t_start: float, mask=None):
    """pyins increments (from our prefiltered increments) and measurement frames from ``t_start`` on."""
    import pandas as pd
    from pyins import strapdown

    sel = imu.index.to_numpy(float) >= t_start
    sub = imu.loc[sel]
    before = imu.loc[~sel].iloc[-1:] if (~sel).any() else sub.iloc[:1]
    both = pd.concat([before, sub])
    frame = pd.DataFrame({"gyro_x": both["dtheta_x"], "gyro_y": both["dtheta_y"], "gyro_z": both["dtheta_z"],
                          "accel_x": both["dv_x"], "accel_y": both["dv_y"], "accel_z": both["dv_z"]},
                         index=both.index.to_numpy(float))
    inc = strapdown.compute_increments_from_imu(frame, "increment")
    t_inc = inc.index.to_numpy(float)
    g = gnss if mask is None else gnss.loc[mask]
    g = g[(g["fix"].to_numpy() > 0) & (g.index.to_numpy(float) > t_inc[0])]
    k = np.searchsorted(t_inc, g.index.to_numpy(float))
    k = np.clip(k, 0, len(t_inc) - 1)
    ok = np.abs(t_inc[k] - g.index.to_numpy(float)) < MATCH_TOL_S
    g, k = g[ok], k[ok]
    pos = pd.DataFrame({"lat": np.degrees(g["lat"].to_numpy()), "lon": np.degrees(g["lon"].to_numpy()),
                        "alt": g["h"].to_numpy()}, index=t_inc[k])
    vel = pd.DataFrame({"VN": g["vel_n"].to_numpy(), "VE": g["vel_e"].to_numpy(), "VD": g["vel_d"].to_numpy()},
                       index=t_inc[k])
    return inc, pos, vel


def run_pyins(inc, pos, vel, init_row, lever_b, sd, gnss_sd):
    import pandas as pd
    from pyins import filters, inertial_sensor, measurements

    pva = pd.Series({"lat": np.degrees(init_row["lat"]), "lon": np.degrees(init_row["lon"]), "alt": init_row["h"],
                     "VN": init_row["vel_n"], "VE": init_row["vel_e"], "VD": init_row["vel_d"],
                     "roll": np.degrees(init_row["roll"]), "pitch": np.degrees(init_row["pitch"]),
                     "heading": np.degrees(init_row["heading"])})
    pva.name = float(inc.index[0] - inc["dt"].iloc[0])  # the time of the state: before the first increment
    gyro = inertial_sensor.EstimationModel(bias_sd=sd["gyro_bias"], noise=sd["arw"], bias_walk=sd["gyro_walk"])
    accel = inertial_sensor.EstimationModel(bias_sd=sd["accel_bias"], noise=sd["vrw"], bias_walk=sd["accel_walk"])
    meas = [measurements.Position(pos, gnss_sd["pos"], imu_to_antenna_b=np.asarray(lever_b, float))]
    # velocity measurement at the antenna: the lever-arm rate term is below the GNSS sigma here
    meas.append(measurements.NedVelocity(vel, gnss_sd["vel"]))
    return filters.run_feedback_filter(pva, sd["pos0"], sd["vel0"], sd["level0_deg"], sd["azimuth0_deg"], inc,
                                       gyro_model=gyro, accel_model=accel, measurements=meas, time_step=0.1)


def pyins_traj(result):
    """pyins trajectory in our column names and units (rad)."""
    import pandas as pd

    tr = result.trajectory
    return pd.DataFrame({"lat": np.radians(tr["lat"]), "lon": np.radians(tr["lon"]), "h": tr["alt"],
                         "vel_n": tr["VN"], "vel_e": tr["VE"], "vel_d": tr["VD"], "roll": np.radians(tr["roll"]),
                         "pitch": np.radians(tr["pitch"]), "heading": np.radians(tr["heading"])},
                        index=pd.Index(tr.index.to_numpy(float), name="t_s"))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=1800.0)
    parser.add_argument("--imu-rate", type=float, default=200.0)
    parser.add_argument("--outage", type=float, default=60.0)
    parser.add_argument("--period", type=float, default=180.0)
    args = parser.parse_args()
    try:
        import pyins  # noqa: F401
    except ImportError:
        print("skipped: pyins (python-ins) not installed")
        return 0
    from importlib.metadata import version

    from bins500_graph.calibration_file import calibration_from_dict, flat_parameters
    from bins500_graph.config import load_config
    from bins500_graph.evaluate import navigation_errors
    from bins500_graph.filter.forward import run_forward
    from bins500_graph.io.mcap_format import read_recording, write_recording
    from bins500_graph.outage import SHIFT_FRACTIONS, gnss_mask, max_error_per_window, outage_windows, rms
    from bins500_graph.prefilter import prefilter
    from bins500_graph.sim.simulate import simulate
    from bins500_graph.units import DEG_RTH_TO_RAD_RTS, DPH_TO_RPS, MG_TO_MPS2, MPS_RTH_TO_MPS_RTS

    OUT.mkdir(parents=True, exist_ok=True)
    path = DATA / f"bench_pyins_demo_{int(args.duration)}s_{int(args.imu_rate)}hz.mcap"
    if not path.exists():
        DATA.mkdir(parents=True, exist_ok=True)
        write_recording(path, simulate("demo", duration_s=args.duration, imu_rate_hz=args.imu_rate, gnss_rate_hz=1.0,
                                       seed=0))
    rec = read_recording(path)
    factory = calibration_from_dict(rec.meta.factory_calibration)
    cfg = load_config(overrides={"filter": {"state_set": "nav15"}})
    f = cfg["filter"]
    imu = prefilter(rec.imu, factory, cfg.get("prefilter"), rec.temperature).imu
    lever_b = rec.meta.installation.lever_imu_to_ant_b

    # ours: GNSS-aided run (timed twice: the first compiles numba when the cache is cold)
    walls = []
    for _ in range(2):
        t0 = time.perf_counter()
        ours = run_forward(rec, cfg, factory)
        walls.append(time.perf_counter() - t0)
    t_nav = ours.t_nav_start_s
    truth = rec.truth
    i0 = int(np.searchsorted(truth.index.to_numpy(float), t_nav))
    init_row = truth.iloc[i0]
    t_start = float(truth.index[i0])
    g_ok = rec.gnss[rec.gnss["fix"] > 0]
    gnss_sd = {"pos": float(np.nanmedian(g_ok[["sd_n", "sd_e", "sd_d"]].to_numpy())),
               "vel": float(np.nanmedian(g_ok[["sd_vel_n", "sd_vel_e", "sd_vel_d"]].to_numpy()))}
    sd = {"gyro_bias": f["prior"]["gyro_bias_sd_dph"] * DPH_TO_RPS, "accel_bias": f["prior"]["accel_bias_sd_mg"] * MG_TO_MPS2,
          "arw": f["noise"]["gyro_arw_deg_rth"] * DEG_RTH_TO_RAD_RTS, "vrw": f["noise"]["accel_vrw_mps_rth"] * MPS_RTH_TO_MPS_RTS,
          "gyro_walk": f["drift_model"]["gyro_bias_diffusion_dph_per_rth"] * DPH_TO_RPS / 60.0,
          "accel_walk": f["drift_model"]["accel_bias_diffusion_mg_per_rth"] * MG_TO_MPS2 / 60.0,
          "pos0": 0.05, "vel0": 0.01, "level0_deg": 0.005, "azimuth0_deg": 0.02}

    inc, pos, vel = pyins_inputs(imu, rec.gnss, t_start)
    # the initial state at the time pyins starts from (the sample before the first increment)
    from bins500_graph.evaluate import _truth_at

    t_init = float(inc.index[0] - inc["dt"].iloc[0])
    init_row = {k: float(v[0]) for k, v in _truth_at(truth, np.array([t_init])).items()}
    t0 = time.perf_counter()
    py = run_pyins(inc, pos, vel, init_row, lever_b, sd, gnss_sd)
    wall_py = time.perf_counter() - t0
    print(f"ours {walls} s, pyins {wall_py:.1f} s", flush=True)

    # outage protocol, same windows for both
    t_gnss = rec.gnss.index.to_numpy(float)
    t_end = float(rec.imu.index[-1])
    max_ours, max_py, n_win = [], [], 0
    wall_ours_p, wall_py_p = 0.0, 0.0
    for frac in SHIFT_FRACTIONS:
        windows = outage_windows(t_nav, t_end, args.outage, args.period, shift_s=frac * args.period)
        mask = gnss_mask(t_gnss, windows)
        t0 = time.perf_counter()
        r = run_forward(rec, cfg, factory, gnss_mask=mask)
        wall_ours_p += time.perf_counter() - t0
        e = navigation_errors(r.trajectory, truth)["pos_h"]
        max_ours.extend(max_error_per_window(e.index.to_numpy(float), e.to_numpy(), windows).tolist())
        inc_m, pos_m, vel_m = pyins_inputs(imu, rec.gnss, t_start, mask)
        t0 = time.perf_counter()
        rp = run_pyins(inc_m, pos_m, vel_m, init_row, lever_b, sd, gnss_sd)
        wall_py_p += time.perf_counter() - t0
        tr = pyins_traj(rp)
        tr = tr.iloc[::max(1, int(round(args.imu_rate / 10.0)))]  # 10 Hz, as our output
        ep = navigation_errors(tr, truth)["pos_h"]
        max_py.extend(max_error_per_window(ep.index.to_numpy(float), ep.to_numpy(), windows).tolist())
        n_win += len(windows)
        print(f"shift {frac:.2f}: ours {rms(max_ours):.3f} m, pyins {rms(max_py):.3f} m", flush=True)

    # bias recovery at the end of the GNSS-aided run
    true_flat = flat_parameters(calibration_from_dict(rec.meta.true_sensor_errors["calibration"]))
    fac_flat = flat_parameters(factory)
    se = ours.sensor_errors.iloc[-1]
    bias_rows = []
    for triad, unit, to_si in (("gyro", "dph", DPH_TO_RPS), ("accel", "mg", MG_TO_MPS2)):
        for i, a in enumerate("xyz"):
            name = f"{triad}_bias_{a}_{unit}"
            truth_res = true_flat[name] - fac_flat[name]
            o = float(se[f"{triad}_bias_{a}"]) / to_si
            o_sd = float(se[f"sd_{triad}_bias_{a}"]) / to_si
            p = float(getattr(py, triad).iloc[-1][f"bias_{a}"]) / to_si
            p_sd = float(getattr(py, f"{triad}_sd").iloc[-1][f"bias_{a}"]) / to_si
            bias_rows.append({"name": name, "truth": truth_res, "ours": o, "ours_sd": o_sd, "pyins": p, "pyins_sd": p_sd})
    err_ours = navigation_errors(ours.trajectory[ours.trajectory.index > t_nav], truth)
    err_py = navigation_errors(pyins_traj(py).iloc[::max(1, int(round(args.imu_rate / 10.0)))], truth)
    res = {"recording": path.name, "n_imu": len(rec.imu), "pyins_version": version("python-ins"),
           "wall_ours_s": min(walls), "wall_ours_first_s": walls[0], "wall_pyins_s": wall_py,
           "wall_ours_protocol_s": wall_ours_p, "wall_pyins_protocol_s": wall_py_p, "t_nav_start_s": t_nav,
           "outage_s": args.outage, "period_s": args.period, "n_outages": n_win,
           "outage_ours_m": rms(max_ours), "outage_pyins_m": rms(max_py),
           "aided_pos_rms_ours_m": rms(err_ours["pos_h"]), "aided_pos_rms_pyins_m": rms(err_py["pos_h"]),
           "aided_heading_rms_ours_deg": float(np.degrees(rms(err_ours["heading"]))),
           "aided_heading_rms_pyins_deg": float(np.degrees(rms(err_py["heading"]))),
           "bias": bias_rows, "gnss_sd": gnss_sd, "sd": sd}
    (OUT / "pyins.json").write_text(json.dumps(res, indent=2, default=float) + "\n")
    lines = [
        "# Side by side: our forward filter and pyins (15 states, same drive, same noise, same GNSS)", "",
        f"- date: {datetime.now(timezone.utc):%Y-%m-%dT%H:%M:%S}+00:00",
        f"- machine: {machine()} (shared)",
        f"- command: `python bench/bench_pyins.py --duration {args.duration:g} --imu-rate {args.imu_rate:g} "
        f"--outage {args.outage:g} --period {args.period:g}`",
        f"- drive: `simulate('demo', duration_s={args.duration:g}, imu_rate_hz={args.imu_rate:g}, gnss_rate_hz=1, seed=0)` "
        f"({len(rec.imu):,} IMU samples); both filters from truth at our navigation start ({t_nav:.0f} s) on the "
        "prefiltered increments; ours `state_set: nav15`, pyins "
        f"{res['pyins_version']} `run_feedback_filter` with `EstimationModel(bias_sd, noise, bias_walk)` per triad; "
        f"GNSS position sd {gnss_sd['pos']:.3f} m, velocity sd {gnss_sd['vel']:.3f} m/s for pyins (ours: per-epoch sigmas)",
        "",
        "| | ours | pyins | ratio pyins / ours |", "| --- | --- | --- | --- |",
        f"| wall time, GNSS-aided run (ours from alignment) | {res['wall_ours_s']:.1f} s | {wall_py:.1f} s | "
        f"{wall_py / res['wall_ours_s']:.1f} |",
        f"| wall time, {n_win} outage runs | {wall_ours_p:.1f} s | {wall_py_p:.1f} s | {wall_py_p / wall_ours_p:.1f} |",
        f"| {args.outage:g} s outages every {args.period:g} s ({n_win}): RMS of max horizontal error | "
        f"{res['outage_ours_m']:.3f} m | {res['outage_pyins_m']:.3f} m | {res['outage_pyins_m'] / res['outage_ours_m']:.2f} |",
        f"| GNSS-aided horizontal RMS | {res['aided_pos_rms_ours_m']:.3f} m | {res['aided_pos_rms_pyins_m']:.3f} m | "
        f"{res['aided_pos_rms_pyins_m'] / res['aided_pos_rms_ours_m']:.2f} |",
        f"| GNSS-aided heading RMS | {res['aided_heading_rms_ours_deg']:.4f} deg | {res['aided_heading_rms_pyins_deg']:.4f} deg | "
        f"{res['aided_heading_rms_pyins_deg'] / res['aided_heading_rms_ours_deg']:.2f} |",
        "", "Bias recovery at the end of the GNSS-aided run (true residual = simulator calibration - factory):", "",
        "| parameter | truth | ours (sd) | pyins (sd) |", "| --- | --- | --- | --- |"]
    for b in bias_rows:
        lines.append(f"| {b['name']} | {b['truth']:+.4f} | {b['ours']:+.4f} ({b['ours_sd']:.4f}) | "
                     f"{b['pyins']:+.4f} ({b['pyins_sd']:.4f}) |")
    (OUT / "pyins.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT / 'pyins.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
