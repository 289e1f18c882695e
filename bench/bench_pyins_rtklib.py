"""pyins (PyPI ``python-ins``) on the real rtklib-drive-0708 car drive beside our forward filter, each with and
without the non-holonomic constraint (issue 16 item 7).

Usage::

    .venv/bin/python bench/bench_pyins_rtklib.py [--data /work/shared/data/rtklib-drive-0708] [--shifts 1]
        [--recording REC.mcap] [--duration S] [--config bench/rtklib_filter.yaml]

``--recording``: an imported recording of the drive (default ``bench/out/land_rtklib.mcap``, imported by
``bench_land_rtklib.py`` when missing; import it again after an importer change: the velocity-lag repair and
the installation's time offset).  ``--duration``: only the first S seconds (a reduced-size check; pyins is a
Python loop).  ``--config``: the noise both filters are told (default the tuned one).

Both filters navigate on our prefiltered increments of the drive (``bench/rtklib_filter.yaml``), start at our
forward filter's navigation start (after its in-motion alignment) from our state and sigmas there, and get
the same GNSS fixes (antenna lever arm for both), with 15 s outages every 60 s
(:func:`bins500_graph.evaluation.outage.outage_windows`, ``--shifts`` of the three shifted patterns).  The
metric: RMS over the outages of the largest horizontal distance between the IMU position and the cut-out
RTK fixes (the 5 cm lever arm left in, the same for every filter).

- ours: ``filter.nhc.enabled`` false / auto (the installation says land; scale21 states, the config's noise);
- pyins 1.0.1 ``run_feedback_filter`` with ``EstimationModel`` (bias, noise, bias walk) per triad from the
  same configuration (bias-only: fewer states than ours), ``Position`` and ``NedVelocity`` with the config's
  sigma floors, and for the constraint a measurement built on pyins's own body-velocity Jacobian
  (``error_model.body_velocity_error_jacobian``, the rows of the vehicle's lateral and vertical axes through
  ``R_vb``; pyins's ``BodyVelocity`` measures all three axes, and the drive has no wheel speed), at 10 Hz with
  our default sigma 0.1 m/s and the same speed gate (1 m/s).  pyins takes each GNSS fix at the nearest
  increment time (the fixes are on a 4 Hz grid, the IMU jitters by ~1 ms: at most 5 cm at 10 m/s).

Writes ``bench/out/pyins_rtklib.md`` and ``.json``.  Skips (exit 0) without pyins or the data.
"""

from __future__ import annotations

import argparse
import json
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from bins500_graph.base.files import atomic_write_text
from _machine import machine  # noqa: E402 (bench/ is on sys.path)
from bench_pyins import pyins_traj  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OUT = HERE / "out"
CONFIG = HERE / "rtklib_filter.yaml"
NHC_RATE_HZ, NHC_SD_MPS, NHC_MIN_SPEED_MPS = 10.0, 0.1, 1.0


def horizontal_errors(traj: pd.DataFrame, gnss: pd.DataFrame, windows) -> list[float]:
    """Largest horizontal distance [m] between the trajectory (interpolated) and the fixes inside each window."""
    from bins500_graph.base.earth import radii

    t = traj.index.to_numpy(float)
    out = []
    for a, b in windows:
        g = gnss[(gnss.index > a) & (gnss.index < b) & (gnss["fix"] > 0)]
        tg = g.index.to_numpy(float)
        lat = np.interp(tg, t, traj["lat"].to_numpy(float))
        lon = np.interp(tg, t, traj["lon"].to_numpy(float))
        R_n, R_e = radii(g["lat"].to_numpy(float))
        dn = (lat - g["lat"].to_numpy(float)) * R_n
        de = (lon - g["lon"].to_numpy(float)) * R_e * np.cos(g["lat"].to_numpy(float))
        out.append(float(np.max(np.hypot(dn, de))) if len(tg) else float("nan"))
    return out


def nhc_measurement(times, R_vb):
    """A pyins measurement: zero lateral and vertical velocity of the vehicle at ``times``."""
    from pyins import transform
    from pyins.measurements import Measurement

    class VehicleNhc(Measurement):
        def __init__(self):
            # the two constrained vehicle axes (pyins names its innovation table's columns after the data's)
            t = np.asarray(times, float)
            super().__init__(pd.DataFrame({"VY_vehicle": np.zeros(len(t)), "VZ_vehicle": np.zeros(len(t))},
                                          index=pd.Index(t)))
            self.R = NHC_SD_MPS ** 2 * np.eye(2)

        def compute_matrices(self, time, pva, error_model):
            if time not in self.data.index:
                return None
            R_nb = transform.mat_from_rph(pva[["roll", "pitch", "heading"]])
            v_v = R_vb @ (R_nb.T @ pva[["VN", "VE", "VD"]].to_numpy(float))
            if v_v[0] < NHC_MIN_SPEED_MPS:
                return None
            H = R_vb[1:3] @ error_model.body_velocity_error_jacobian(pva)
            return v_v[1:3], H, self.R

    return VehicleNhc()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="/work/shared/data/rtklib-drive-0708")
    ap.add_argument("--shifts", type=int, default=1, help="how many of the three shifted patterns")
    ap.add_argument("--recording", default=None, help="imported recording (default bench/out/land_rtklib.mcap)")
    ap.add_argument("--duration", type=float, default=None, help="only the first S seconds (reduced size)")
    ap.add_argument("--config", default=str(CONFIG), help="filter configuration both are told")
    ap.add_argument("--tag", default="", help="suffix of the output files")
    args = ap.parse_args(argv)
    try:
        from pyins import filters, inertial_sensor, measurements, strapdown
    except ImportError:
        print("skip: pyins (python-ins) not installed")
        return 0
    rec_path = Path(args.recording) if args.recording else OUT / "land_rtklib.mcap"
    if not rec_path.exists():
        import bench_land_rtklib  # noqa: E402

        if not (Path(args.data) / "imu_1934.csv").exists():
            print(f"skip: {args.data} not found")
            return 0
        bench_land_rtklib.main(["--data", args.data])
    from bins500_graph.base.units import DEG_RTH_TO_RAD_RTS, DPH_TO_RPS, MG_TO_MPS2, MPS_RTH_TO_MPS_RTS
    from bins500_graph.evaluation.outage import SHIFT_FRACTIONS, gnss_mask, outage_windows, windows_with_gnss
    from bins500_graph.filter.forward import run_forward
    from bins500_graph.io.mcap import read_recording
    from bins500_graph.prefilter.stage import clean_imu

    rec = read_recording(rec_path)
    if args.duration:
        import dataclasses

        t_cut = float(rec.imu.index[0]) + args.duration
        rec = dataclasses.replace(rec, imu=rec.imu[rec.imu.index < t_cut], gnss=rec.gnss[rec.gnss.index < t_cut])
    base = yaml.safe_load(Path(args.config).read_text())
    cfg = {"off": json.loads(json.dumps(base)), "on": json.loads(json.dumps(base))}
    cfg["off"]["filter"]["nhc"] = {"enabled": False}
    cfg["on"]["filter"]["nhc"] = {"enabled": "auto"}
    imu = clean_imu(rec, config=base)
    ref = run_forward(rec, cfg["off"], imu=imu)
    t0 = float(ref.t_nav_start_s)
    f = base["filter"]
    sd = {"gyro_bias": f["prior"]["gyro_bias_sd_dph"] * DPH_TO_RPS, "accel_bias": f["prior"]["accel_bias_sd_mg"] * MG_TO_MPS2,
          "arw": f["noise"]["gyro_arw_deg_rth"] * DEG_RTH_TO_RAD_RTS,
          "vrw": f["noise"]["accel_vrw_mps_rth"] * MPS_RTH_TO_MPS_RTS,
          "gyro_walk": f["drift_model"]["gyro_bias_diffusion_dph_per_rth"] * DPH_TO_RPS / 60.0,
          "accel_walk": f["drift_model"]["accel_bias_diffusion_mg_per_rth"] * MG_TO_MPS2 / 60.0}
    g_all = rec.gnss
    t_g = g_all.index.to_numpy(float)
    usable = (g_all["fix"].to_numpy() > 0)
    t_end = float(rec.imu.index[-1])
    R_vb = np.asarray(rec.meta.installation.R_vb, float)
    lever = np.asarray(rec.meta.installation.lever_imu_to_ant_b, float)
    g_ok = g_all[g_all["fix"] > 0]
    gnss_sd = {"pos": np.maximum(np.nanmedian(g_ok[["sd_n", "sd_e", "sd_d"]].to_numpy(), axis=0),
                                 f["gnss"]["pos_sd_floor_m"]),
               "vel": max(float(np.nanmedian(g_ok[["sd_vel_n", "sd_vel_e", "sd_vel_d"]].to_numpy())),
                          f["gnss"]["vel_sd_floor_mps"])}

    # pyins inputs from the navigation start: increments, the state and sigmas there
    sub = imu.imu[imu.imu.index.to_numpy(float) >= t0]
    frame = pd.DataFrame({"gyro_x": sub["dtheta_x"], "gyro_y": sub["dtheta_y"], "gyro_z": sub["dtheta_z"],
                          "accel_x": sub["dv_x"], "accel_y": sub["dv_y"], "accel_z": sub["dv_z"]},
                         index=sub.index.to_numpy(float))
    inc = strapdown.compute_increments_from_imu(frame, "increment")
    t_inc = inc.index.to_numpy(float)
    tr0 = ref.trajectory
    t_init = float(t_inc[0] - inc["dt"].iloc[0])
    row = {c: float(np.interp(t_init, tr0.index.to_numpy(float), tr0[c].to_numpy(float)))
           for c in ("lat", "lon", "h", "vel_n", "vel_e", "vel_d", "roll", "pitch")}
    row["heading"] = float(np.interp(t_init, tr0.index.to_numpy(float), np.unwrap(tr0["heading"].to_numpy(float))))
    sd_row = {c: float(np.interp(t_init, tr0.index.to_numpy(float), tr0[c].to_numpy(float)))
              for c in tr0.columns if c.startswith("sd_")}
    pva = pd.Series({"lat": np.degrees(row["lat"]), "lon": np.degrees(row["lon"]), "alt": row["h"],
                     "VN": row["vel_n"], "VE": row["vel_e"], "VD": row["vel_d"], "roll": np.degrees(row["roll"]),
                     "pitch": np.degrees(row["pitch"]), "heading": np.degrees(row["heading"])}, name=t_init)
    init_sd = {"pos0": max(sd_row.get("sd_pos_n", 0.1), 0.05), "vel0": max(sd_row.get("sd_vel_n", 0.05), 0.02),
               "level0_deg": max(np.degrees(sd_row.get("sd_att_n", np.radians(0.5))), 0.05),
               "azimuth0_deg": max(np.degrees(sd_row.get("sd_att_d", np.radians(2.0))), 0.1)}

    def pyins_run(mask, nhc: bool):
        g = g_all[mask & usable & (t_g > t_inc[0]) & (t_g < t_inc[-1])]
        k = np.clip(np.searchsorted(t_inc, g.index.to_numpy(float)), 1, len(t_inc) - 1)
        tg = g.index.to_numpy(float)
        k = np.where(np.abs(t_inc[k - 1] - tg) < np.abs(t_inc[k] - tg), k - 1, k)
        keep = np.concatenate([[True], np.diff(k) > 0])
        g, k = g[keep], k[keep]
        pos = pd.DataFrame({"lat": np.degrees(g["lat"].to_numpy()), "lon": np.degrees(g["lon"].to_numpy()),
                            "alt": g["h"].to_numpy()}, index=t_inc[k])
        vel = pd.DataFrame({"VN": g["vel_n"].to_numpy(), "VE": g["vel_e"].to_numpy(), "VD": g["vel_d"].to_numpy()},
                           index=t_inc[k]).dropna()  # a fix without a velocity (the last one after the lag repair)
        meas = [measurements.Position(pos, gnss_sd["pos"], imu_to_antenna_b=lever),
                measurements.NedVelocity(vel, gnss_sd["vel"], imu_to_antenna_b=lever)]
        if nhc:
            step = max(1, int(round(1.0 / (NHC_RATE_HZ * float(np.median(np.diff(t_inc)))))))
            meas.append(nhc_measurement(t_inc[::step], R_vb))
        gyro = inertial_sensor.EstimationModel(bias_sd=sd["gyro_bias"], noise=sd["arw"], bias_walk=sd["gyro_walk"])
        accel = inertial_sensor.EstimationModel(bias_sd=sd["accel_bias"], noise=sd["vrw"], bias_walk=sd["accel_walk"])
        res = filters.run_feedback_filter(pva, init_sd["pos0"], init_sd["vel0"], init_sd["level0_deg"],
                                          init_sd["azimuth0_deg"], inc, gyro_model=gyro, accel_model=accel,
                                          measurements=meas, time_step=0.1)
        return pyins_traj(res)

    maxima = {k: [] for k in ("ours off", "ours on", "pyins off", "pyins on")}
    wall = {k: 0.0 for k in maxima}
    all_windows = []
    for frac in SHIFT_FRACTIONS[: max(1, min(args.shifts, len(SHIFT_FRACTIONS)))]:
        windows, _ = windows_with_gnss(outage_windows(t0, t_end, 15.0, 60.0, shift_s=frac * 60.0), t_g, usable)
        mask = gnss_mask(t_g, windows)
        all_windows += windows
        for name in maxima:
            t_start = time.perf_counter()
            if name.startswith("ours"):
                traj = run_forward(rec, cfg[name.split()[1]], gnss_mask=mask, imu=imu).trajectory
            else:
                traj = pyins_run(mask, name.endswith("on"))
            wall[name] += time.perf_counter() - t_start
            maxima[name] += horizontal_errors(traj, g_all, windows)
            print(name, f"shift {frac:.2f}", np.round(maxima[name][-len(windows):], 2).tolist(), flush=True)
    rms = {k: float(np.sqrt(np.nanmean(np.square(v)))) for k, v in maxima.items()}
    result = {"machine": machine(), "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
              "t_nav_start_s": t0, "windows": all_windows, "maxima_m": maxima, "rms_m": rms, "wall_s": wall,
              "init_sd": init_sd, "gnss_sd": {"pos": gnss_sd["pos"].tolist(), "vel": gnss_sd["vel"]}}
    OUT.mkdir(exist_ok=True)
    result.update({"recording": str(rec_path), "duration_s": args.duration, "config": args.config})
    atomic_write_text(OUT / f"pyins_rtklib{args.tag}.json", json.dumps(result, indent=2, default=str))
    cmd = " ".join(["--shifts", str(args.shifts)] + (["--duration", f"{args.duration:g}"] if args.duration else [])
                   + (["--config", args.config] if args.config != str(CONFIG) else []))
    lines = ["## pyins beside ours on the real rtklib drive, with and without the non-holonomic constraint", "",
             f"`.venv/bin/python bench/bench_pyins_rtklib.py {cmd}` ({result['date']}); "
             f"{len(all_windows)} outages of 15 s every 60 s from our navigation start {t0:.1f} s; both filters on our "
             f"prefiltered increments, started from our state there, told {args.config}.", "",
             "| filter | NHC | RMS of max horizontal error [m] | wall [s] |", "| --- | --- | --- | --- |"]
    for k in maxima:
        who, sw = k.split()
        lines.append(f"| {who} | {sw} | {rms[k]:.2f} | {wall[k]:.0f} |")
    atomic_write_text(OUT / f"pyins_rtklib{args.tag}.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
