"""Side by side: our forward filter and KF-GINS (i2Nav-WHU, C++ 21-state EKF) on the same data, with the same
noise, the same GNSS and the same outages; a simulated navigation-grade drive and the real rtklib car drive.

Usage::

    KFGINS_BIN=/path/to/KF-GINS .venv/bin/python bench/bench_kfgins.py [--kfgins-bin PATH] [--duration 2400]
        [--data ../shared/data/rtklib-drive-0708] [--only sim|real]

KF-GINS is not part of this project (GPL-3): build it yourself, elsewhere, and give its executable with
``--kfgins-bin`` or ``$KFGINS_BIN``.  Without one this benchmark prints one line and exits 0.
``bench/kfgins.py`` writes its input files and reads its outputs (formats in that module's docstring).

Both filters get, on each drive:

- the same increments: the recording's IMU (identity factory calibration on both drives; ours runs its
  prefilter on them, KF-GINS takes them as they are);
- the same noise: ARW, VRW, bias random walk and the bias and scale-factor priors of our configuration
  (``load_config`` overrides), mapped to KF-GINS's YAML by :func:`kfgins.noise_from_config`; ours with
  ``state_set: scale21`` (9 navigation + 3 + 3 biases + 3 + 3 scale factors), KF-GINS's own 21 states;
- the same GNSS: antenna positions with the sigmas ours uses (``max(sd * pos_sd_scale, pos_sd_floor_m)``),
  the lever arm to both, no GNSS velocity (KF-GINS has no velocity update: ours with
  ``gnss.use_velocity: false``; ours with velocity as well is an extra row);
- the same outage windows (fixes removed for both).

Simulated drive: ``simulate('sine', sensor='navgrade', imu_rate_hz=200, gnss_rate_hz=1, seed=0)``, the
pull-away dropped (the drive starts at 10 m/s, no standstill), 2,400 s; a FOG unit (0.004 deg/rth,
0.01 m/s/rth, 0.1-0.3 deg/h residual bias, 100-300 ppm scale, 10-60 arcsec misalignment), 2 cm RTK fixes.
Outages of 30, 60 and 120 s every 300 s from 600 s (one pattern per length); metric = RMS over the outages
of the maximum horizontal error inside each outage against truth.  KF-GINS starts from truth (small
sigmas, as its own example); ours (i) from its own in-motion alignment and (ii) from truth.  The noise
given to both is the simulator's own (a best case for both: DESIGN.md pitfall 11).

Real drive: ``bins500 import rtklib`` of ``rtklib-drive-0708`` (into ``bench/out/``, never into the
repository), noise of ``bench/rtklib_filter.yaml`` ("tuned") and the publisher's datasheet ARW/VRW
("datasheet", 13x and 12x lower); 15 s outages every 60 s after our alignment; metric against the RTK fixes
(antenna positions: each solution carried to the antenna with its own attitude).  KF-GINS starts from our
in-motion alignment's state (and its sigmas, biases included) at our navigation start.

Writes ``bench/out/kfgins.json`` and ``bench/out/kfgins.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import shutil
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pandas as pd

# the product, only through these names (kept together: they will be re-pathed)
from bins500_graph.config import load_config
from bins500_graph.evaluation.metrics import navigation_errors
from bins500_graph.filter.forward import run_forward
from bins500_graph.io.mcap import read_recording, write_recording
from bins500_graph.evaluation.outage import gnss_mask, outage_windows, rms
from bins500_graph.base.files import atomic_write_text
from bins500_graph.sim.simulate import simulate

import kfgins  # noqa: E402 (bench/ is on sys.path)
from _machine import machine  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OUT = HERE / "out"
WORK = OUT / "kfgins_work"
DATA = ROOT / "data"
BINS500 = str(Path(sys.executable).with_name("bins500"))
RTKLIB_CONFIG = HERE / "rtklib_filter.yaml"
INSTALLATION = ROOT / "calib" / "installations" / "rtklib-drive-0708.yaml"
REAL_DATA = Path("shared") / "data" / "rtklib-drive-0708"

SIM = {"profile": "sine", "sensor": "navgrade", "imu_rate_hz": 200.0, "gnss_rate_hz": 1.0, "seed": 0}
SINE_RUNUP_S = 30.0  # = bins500_graph.sim.profiles.SINE_RUNUP_S: pull-away and the first quarter periods
SIM_OUTAGES_S = (30.0, 60.0, 120.0)
SIM_PERIOD_S = 300.0
SIM_FIRST_OUTAGE_S = 600.0
REAL_OUTAGE_S, REAL_PERIOD_S = 15.0, 60.0
AIDED_SETTLE_S = 60.0  # GNSS-aided RMS from this long after the start (the alignment transient apart)
OUTPUT_RATE_HZ = 10.0  # KF-GINS rows kept for the metrics (ours writes 10 Hz too)
DIVERGED_M = 100.0  # a maximum horizontal error above this (or non-finite) is called a divergence
WGS84_A, WGS84_E2 = 6378137.0, 6.69437999014e-3

# the filter model both run: the simulator's own noise (bins500/navgrade preset: 0.004 deg/rth, 0.01 m/s/rth,
# Gauss-Markov bias 0.01 deg/h over 1800 s and 0.005 mg over 900 s as random walks of the same density,
# priors = RMS of the residual ranges), 21 states, positions only
SIM_FILTER = {"state_set": "scale21",
              "noise": {"gyro_arw_deg_rth": 0.004, "accel_vrw_mps_rth": 0.01},
              "drift_model": {"gyro_bias_drift_per_h": 0.0, "gyro_bias_diffusion_dph_per_rth": 0.02,
                              "accel_bias_drift_per_h": 0.0, "accel_bias_diffusion_mg_per_rth": 0.015,
                              "scale_diffusion_ppm_per_rth": 0.0},
              "prior": {"use_calibration_sd": False, "gyro_bias_sd_dph": 0.21, "accel_bias_sd_mg": 0.11,
                        "gyro_scale_sd_ppm": 220.0, "accel_scale_sd_ppm": 110.0},
              "init_truth": {"pos_sd_m": 0.01, "vel_sd_mps": 0.005, "att_sd_deg": 0.005},
              "gnss": {"use_velocity": False},
              # the same information as KF-GINS (no odometer given to it): our land aiding off except in the
              # rows that say NHC
              "nhc": {"enabled": False}, "standstill": {"enabled": False}}
# the publisher's datasheet figures of the real drive's MEMS unit (rtklib_filter.yaml comments)
DATASHEET_NOISE = {"gyro_arw_deg_rth": 0.228, "accel_vrw_mps_rth": 0.042}


# --------------------------------------------------------------------------------------------- helpers
def _rpy_to_R(roll, pitch, heading) -> np.ndarray:
    """R_nb (k, 3, 3) = Rz(heading) Ry(pitch) Rx(roll)."""
    roll, pitch, heading = (np.asarray(a, float) for a in (roll, pitch, heading))
    cr, sr, cp, sp, cy, sy = (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(heading),
                              np.sin(heading))
    return np.stack([np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
                     np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
                     np.stack([-sp, cp * sr, cp * cr], -1)], -2)


def _wrap(a):
    return (np.asarray(a, float) + np.pi) % (2.0 * np.pi) - np.pi


def _rms_deg(x) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.degrees(np.sqrt(np.mean(x ** 2)))) if len(x) else float("nan")


def _window_max(t, err, windows) -> list[float]:
    """Maximum of ``err`` inside each window ``(start, end]`` (NaN where empty)."""
    t, err = np.asarray(t, float), np.asarray(err, float)
    out = []
    for a, b in windows:
        sel = (t > a) & (t <= b)
        out.append(float(np.max(err[sel])) if np.any(sel) and np.all(np.isfinite(err[sel])) else
                   (float("inf") if np.any(sel) else float("nan")))
    return out


def _drop_runup(rec, cut_s: float):
    """The recording from ``cut_s`` on, times shifted so that it starts at 0 (epoch moved by ``cut_s``)."""
    shift_ns = int(round(cut_s * 1e9))

    def cut(df, keep_first: bool):
        if df is None:
            return None
        t = df.index.to_numpy(float)
        sel = t >= cut_s if keep_first else t > cut_s
        out = df.loc[sel].copy()
        out.index = pd.Index(np.round(t[sel] - cut_s, 9), name=df.index.name)
        out.attrs = dict(df.attrs)
        if "t0_ns" in out.attrs:
            out.attrs["t0_ns"] = int(out.attrs["t0_ns"]) + shift_ns
        return out

    meta = dataclasses.replace(rec.meta, t0_ns=int(rec.meta.t0_ns) + shift_ns,
                               alignment={**(rec.meta.alignment or {}), "coarse_s": 0.0, "fine_s": 0.0})
    return rec.replace(imu=cut(rec.imu, False), gnss=cut(rec.gnss, True), truth=cut(rec.truth, True),
                       temperature=cut(rec.temperature, True), meta=meta)


def _antenna_errors_vs_fixes(traj: pd.DataFrame, gnss: pd.DataFrame, lever_b) -> pd.DataFrame:
    """Horizontal error [m] of the solution carried to the antenna (its own attitude) against every fix
    inside its time span; the solution is interpolated to the fix times.  Index ``t_s``: ``pos_n, pos_e,
    pos_h``."""
    g = gnss[(gnss["fix"] > 0) & np.all(np.isfinite(gnss[["lat", "lon", "h"]].to_numpy()), axis=1)]
    tt = traj.index.to_numpy(float)
    t = g.index.to_numpy(float)
    sel = (t >= tt[0]) & (t <= tt[-1])
    g, t = g.loc[sel], t[sel]
    ip = lambda c, unwrap=False: np.interp(t, tt, np.unwrap(traj[c].to_numpy(float)) if unwrap  # noqa: E731
                                           else traj[c].to_numpy(float))
    lat, lon, h = ip("lat"), ip("lon", True), ip("h")
    lever_n = _rpy_to_R(ip("roll", True), ip("pitch"), ip("heading", True)) @ np.asarray(lever_b, float)
    s2 = np.sin(lat) ** 2
    r_n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * s2)
    r_m = r_n * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s2)
    d_n = (lat - g["lat"].to_numpy()) * (r_m + h) + lever_n[:, 0]
    d_e = _wrap(lon - g["lon"].to_numpy()) * (r_n + h) * np.cos(lat) + lever_n[:, 1]
    return pd.DataFrame({"pos_n": d_n, "pos_e": d_e, "pos_h": np.hypot(d_n, d_e)}, index=pd.Index(t, name="t_s"))


def _ours_solution(result) -> pd.DataFrame:
    """Our output-rate trajectory with the GNSS-epoch rows merged in (sorted, unique times)."""
    cols = ["lat", "lon", "h", "vel_n", "vel_e", "vel_d", "roll", "pitch", "heading"]
    both = pd.concat([result.trajectory[cols], result.epochs[cols]]).sort_index()
    return both[~both.index.duplicated(keep="first")]


@dataclasses.dataclass
class Row:
    """One filter x start on one drive: its metrics and diagnostics (JSON-ready)."""

    drive: str
    filter: str
    start: str
    noise: str = "simulator"
    outage_m: dict = dataclasses.field(default_factory=dict)  # "<len_s>": RMS of per-outage max [m]
    outage_max_m: dict = dataclasses.field(default_factory=dict)  # "<len_s>": [per-outage max] [m]
    heading_at_outage_deg: dict = dataclasses.field(default_factory=dict)  # "<len_s>": heading error at starts
    aided_pos_rms_h_m: float = float("nan")
    aided_heading_rms_deg: float = float("nan")
    aided_heading_rms_all_deg: float = float("nan")
    aided_max_h_m: float = float("nan")
    wall_s: float = float("nan")
    wall_protocol_s: float = 0.0
    t_start_s: float = float("nan")
    diverged: bool = False
    error: str | None = None
    sensor_errors_end: dict = dataclasses.field(default_factory=dict)
    notes: list = dataclasses.field(default_factory=list)


# --------------------------------------------------------------------------------------------- filters
class Peer:
    """KF-GINS on one drive: the IMU file written once, a run per GNSS mask."""

    def __init__(self, exe: Path, rec, name: str, cfg: dict, init: kfgins.InitialState, noise: dict | None = None):
        self.exe, self.rec, self.cfg, self.init = exe, rec, cfg, init
        self.folder = WORK / name
        self.folder.mkdir(parents=True, exist_ok=True)
        self.week = kfgins.WeekTime.of(rec, float(rec.imu.index[-1]))
        self.imu_file = self.folder / "imu_all.txt"
        if not self.imu_file.exists():
            kfgins.write_imu(self.imu_file, rec.imu, self.week)
        self.noise = noise if noise is not None else kfgins.noise_from_config(cfg["filter"])
        self.sd = kfgins.gnss_sigmas_as_ours(rec.gnss, cfg["filter"]["gnss"])
        self.rate = float(rec.imu_rate_hz)
        self.every = max(1, int(round(self.rate / OUTPUT_RATE_HZ)))
        usable = (rec.gnss["fix"].to_numpy() >= cfg["filter"]["gnss"]["min_fix"])
        self.usable = usable

    def run(self, tag: str, keep=None):
        k = self.usable if keep is None else (self.usable & keep)
        return kfgins.run(self.exe, self.folder / tag, self.imu_file, self.rec.gnss, self.sd, k, self.week,
                          self.init, self.rate, self.noise, self.rec.meta.installation.lever_imu_to_ant_b,
                          every=self.every)


def _ours(rec, cfg, mask, init):
    t0 = time.perf_counter()
    r = run_forward(rec, cfg, gnss_mask=mask, init=init)
    return r, time.perf_counter() - t0


def _ours_sensor_end(result) -> dict:
    se = result.sensor_errors.iloc[-1]
    out = {}
    for triad, unit, f in (("gyro_bias", "dph", kfgins.RPS_TO_DPH), ("accel_bias", "mgal", 1.0 / kfgins.MGAL_TO_MPS2),
                           ("gyro_scale", "ppm", 1e6), ("accel_scale", "ppm", 1e6)):
        for a in "xyz":
            c = f"{triad}_{a}"
            if c in se.index:
                out[f"{c}_{unit}"] = float(se[c]) * f
                out[f"sd_{c}_{unit}"] = float(se[f"sd_{c}"]) * f
    return out


def _peer_sensor_end(run) -> dict:
    se = run.sensor_errors.iloc[-1]
    return {k: float(v) for k, v in se.items()}


# --------------------------------------------------------------------------------------------- sim drive
def sim_drive(exe: Path, duration_s: float, rows: list, extra: dict) -> None:
    path = DATA / f"bench_kfgins_sine_{int(duration_s + SINE_RUNUP_S)}s_{int(SIM['imu_rate_hz'])}hz.mcap"
    if not path.exists():
        DATA.mkdir(parents=True, exist_ok=True)
        write_recording(path, simulate(SIM["profile"], duration_s=duration_s + SINE_RUNUP_S,
                                       imu_rate_hz=SIM["imu_rate_hz"], gnss_rate_hz=SIM["gnss_rate_hz"],
                                       sensor=SIM["sensor"], seed=SIM["seed"]))
    rec = _drop_runup(read_recording(path), SINE_RUNUP_S)
    truth = rec.truth
    t_end = float(rec.imu.index[-1])
    cfg = load_config(overrides={"filter": SIM_FILTER})
    cfg_vel = load_config(overrides={"filter": {**SIM_FILTER, "gnss": {"use_velocity": True}}})
    cfg_27 = load_config(overrides={"filter": {**SIM_FILTER, "state_set": "scale_misalign27"}})
    cfg_nhc = load_config(overrides={"filter": {**SIM_FILTER, "nhc": {"enabled": "auto"},
                                                "standstill": {"enabled": True}}})
    t0 = float(rec.imu.index[0])  # both start from truth at the end of the first IMU interval
    it = SIM_FILTER["init_truth"]
    init = kfgins.initial_state_from_truth(truth, t0, it["pos_sd_m"], it["vel_sd_mps"], np.radians(it["att_sd_deg"]))
    peer = Peer(exe, rec, f"sim_{int(duration_s)}", cfg, init)
    true_cal = rec.meta.true_sensor_errors["calibration"]
    extra["sim"] = {"recording": path.name, "duration_s": t_end, "n_imu": len(rec.imu),
                    "true_calibration": {k: true_cal[k] for k in ("gyro", "accel")},
                    "true_gm_end": {c: float(truth[c].iloc[-1]) for c in truth.columns if "_gm_" in c},
                    "kfgins_noise": peer.noise, "filter_overrides": SIM_FILTER,
                    "mean_f_b_mps2": (rec.imu[["dv_x", "dv_y", "dv_z"]].to_numpy().sum(axis=0)
                                      / rec.imu["dt"].sum()).tolist()}
    # warm numba up on a minute of data so the first timed run is not a compile
    run_forward(rec.replace(imu=rec.imu[rec.imu.index < 60.0], gnss=rec.gnss[rec.gnss.index < 60.0]), cfg,
                init="truth")

    variants = [("KF-GINS", "truth", None), ("ours", "own alignment", cfg), ("ours", "truth", cfg),
                ("ours, GNSS velocity too", "truth", cfg_vel), ("ours, scale_misalign27", "truth", cfg_27),
                ("ours, NHC (our default for a land vehicle)", "own alignment", cfg_nhc)]
    results: dict = {}
    for name, start, c in variants:
        row = Row(drive="sim", filter=name, start=start)
        t_w = time.perf_counter()
        if name == "KF-GINS":
            run = peer.run("aided")
            traj, row.wall_s, row.t_start_s = run.trajectory, run.wall_s, t0
            row.sensor_errors_end = _peer_sensor_end(run)
        else:
            try:
                res, row.wall_s = _ours(rec, c, None, "truth" if start == "truth" else None)
            except Exception as exc:  # an alignment refusal is a result: record it, try a lower threshold
                row.error = f"{type(exc).__name__}: {exc}"
                rows.append(row)
                print(f"sim {name} / {start}: {row.error}", flush=True)
                c = load_config(overrides={"filter": {**SIM_FILTER, "alignment": {"in_motion_min_speed_mps": 2.0}}})
                row = Row(drive="sim", filter=name, start=start + " (in_motion_min_speed_mps 2)")
                res, row.wall_s = _ours(rec, c, None, None)
            traj, row.t_start_s = _ours_solution(res), res.t_nav_start_s
            row.sensor_errors_end = _ours_sensor_end(res)
            al = res.info.get("alignment", {})
            if al.get("kind") == "in_motion":
                true_hd = kfgins.initial_state_from_truth(truth, al["t_heading_s"], 0.0, 0.0, 0.0).rpy[2]
                e_h = float(np.degrees(_wrap(al["heading"] - true_hd)))
                row.notes.append(f"in-motion alignment at {al['t_heading_s']:.1f} s ({al['levelling']}): heading "
                                 f"error {e_h:+.3f} deg at hand-over (sigma {np.degrees(al['sd_heading']):.2f} deg)")
            row.notes += _ours_notes(res)
        err = navigation_errors(traj, truth)
        late = err[err.index > row.t_start_s + AIDED_SETTLE_S]
        row.aided_pos_rms_h_m = rms(late["pos_h"])
        row.aided_heading_rms_deg = _rms_deg(late["heading"])
        row.aided_heading_rms_all_deg = _rms_deg(err["heading"][err.index > row.t_start_s])
        row.aided_max_h_m = float(np.max(err["pos_h"])) if len(err) else float("nan")
        results[(name, start)] = (row, c, traj)
        for length in SIM_OUTAGES_S:
            windows = outage_windows(0.0, t_end, length, SIM_PERIOD_S, settle_s=SIM_FIRST_OUTAGE_S)
            mask = gnss_mask(rec.gnss.index.to_numpy(float), windows)
            if name == "KF-GINS":
                r = peer.run(f"outage_{length:g}", mask)
                traj_o, w = r.trajectory, r.wall_s
            else:
                res_o, w = _ours(rec, c, mask, "truth" if start == "truth" else None)
                traj_o = _ours_solution(res_o)
            row.wall_protocol_s += w
            e_o = navigation_errors(traj_o, truth)
            maxima = _window_max(e_o.index.to_numpy(), e_o["pos_h"].to_numpy(), windows)
            row.outage_m[f"{length:g}"] = rms(maxima)
            row.outage_max_m[f"{length:g}"] = maxima
            hd = np.degrees(np.interp([a for a, _ in windows], e_o.index.to_numpy(), e_o["heading"].to_numpy()))
            row.heading_at_outage_deg[f"{length:g}"] = hd.tolist()
        row.diverged = not np.isfinite(row.aided_max_h_m) or row.aided_max_h_m > DIVERGED_M
        rows.append(row)
        print(f"sim {name} / {start}: " + ", ".join(f"{k} s {v:.3f} m" for k, v in row.outage_m.items())
              + f"; aided {row.aided_pos_rms_h_m:.4f} m, heading {row.aided_heading_rms_deg:.4f} deg, "
              f"wall {row.wall_s:.1f} s (+{row.wall_protocol_s:.1f} s), {time.perf_counter() - t_w:.0f} s in all",
              flush=True)


# --------------------------------------------------------------------------------------------- real drive
REAL_VARIANTS = (  # ours on the real drive: name, config overrides on top of the noise set (positions only)
    ("ours", {}),
    ("ours, prefilter off", {"prefilter": {"enabled": False}}),
    ("ours, prefilter and robust gate off", {"prefilter": {"enabled": False},
                                             "filter": {"robust": {"enabled": False}}}),
    ("ours, GNSS velocity too", {"filter": {"gnss": {"use_velocity": True}}}),
    ("ours, NHC (our default for a land vehicle)", {"filter": {"nhc": {"enabled": "auto"},
                                                               "standstill": {"enabled": True}}}),
)


def _real_config(noise_name: str, overrides: dict) -> dict:
    over = {"prefilter": dict(overrides.get("prefilter", {})),
            "filter": {"gnss": {"use_velocity": False}, "nhc": {"enabled": False}, "standstill": {"enabled": False},
                       **overrides.get("filter", {})}}
    if "gnss" in overrides.get("filter", {}):
        over["filter"]["gnss"] = {"use_velocity": False, **overrides["filter"]["gnss"]}
    if noise_name == "datasheet":
        over["filter"]["noise"] = DATASHEET_NOISE
    return load_config(RTKLIB_CONFIG, overrides={k: v for k, v in over.items() if v})


def _ours_notes(res) -> list[str]:
    notes = []
    faults = res.info.get("prefilter_faults") or {}
    if any(faults.values()):
        notes.append("prefilter: " + ", ".join(f"{v} {k}" for k, v in faults.items() if v))
    inn = res.innovations
    if len(inn):
        counts = inn["status"].value_counts()
        if counts.get("rejected", 0) or counts.get("inflated", 0):
            notes.append(f"robust gate: {int(counts.get('rejected', 0))} GNSS updates rejected, "
                         f"{int(counts.get('inflated', 0))} inflated")
    if res.info.get("monitor_events"):
        notes.append(f"consistency monitor inflated the covariance {len(res.info['monitor_events'])} times")
    return notes


def real_drive(exe: Path, data: Path, rows: list, extra: dict) -> None:
    rec_path = OUT / "kfgins_rtklib-drive-0708.mcap"
    t_imp = time.perf_counter()
    proc = subprocess.run([BINS500, "import", "rtklib", "--imu", str(data / "imu_1934.csv"), "--imu-tag",
                           str(data / "imu_1934.csv.tag"), "--gnss", str(data / "gnss_1934_sf.pos"),
                           "--installation", str(INSTALLATION), "-o", str(rec_path), "--force"],
                          cwd=ROOT, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"bins500 import rtklib failed: {proc.stderr.strip()[-500:]}")
    rec = read_recording(rec_path)
    extra["real"] = {"recording": rec_path.name, "import_s": time.perf_counter() - t_imp,
                     "duration_s": rec.duration_s, "n_imu": len(rec.imu), "imu_rate_hz": rec.imu_rate_hz}
    lever_b = np.asarray(rec.meta.installation.lever_imu_to_ant_b, float)
    # the windows: after our alignment with the tuned noise (the same for every filter and noise set)
    al_run, _ = _ours(rec, _real_config("tuned", {}), None, None)
    t_nav = al_run.t_nav_start_s
    t_end = float(rec.imu.index[-1])
    windows = outage_windows(t_nav, t_end, REAL_OUTAGE_S, REAL_PERIOD_S)
    mask = gnss_mask(rec.gnss.index.to_numpy(float), windows)
    # no true heading on a real drive: the reference is ours as configured (GNSS velocity too, tuned noise)
    heading_ref = _ours_solution(run_forward(rec, load_config(RTKLIB_CONFIG)))
    extra["real"].update({"t_nav_start_s": t_nav, "windows": windows, "alignment": {
        k: v for k, v in al_run.info.get("alignment", {}).items() if isinstance(v, (int, float, str))}})
    for noise_name in ("tuned", "datasheet"):
        cfg = _real_config(noise_name, {})
        entries = []
        for name, over in REAL_VARIANTS:
            row = Row(drive="rtklib-drive-0708", filter=name, start="own alignment", noise=noise_name)
            try:
                res, row.wall_s = _ours(rec, _real_config(noise_name, over), None, None)
                res_o, row.wall_protocol_s = _ours(rec, _real_config(noise_name, over), mask, None)
            except Exception as exc:  # a refusal is a result
                row.error = f"{type(exc).__name__}: {exc}"
                rows.append(row)
                continue
            row.t_start_s = res.t_nav_start_s
            row.sensor_errors_end = _ours_sensor_end(res)
            row.notes = _ours_notes(res)
            entries.append((row, _ours_solution(res), _ours_solution(res_o)))
            if name == "ours":
                init, sigmas = kfgins.initial_state_from_forward(res)
        noise = {**kfgins.noise_from_config(cfg["filter"]), **sigmas}
        extra["real"][f"kfgins_init_{noise_name}"] = dataclasses.asdict(init)
        extra["real"][f"kfgins_noise_{noise_name}"] = noise
        peer = Peer(exe, rec, "real", cfg, init, noise)
        row_k = Row(drive="rtklib-drive-0708", filter="KF-GINS", start="our alignment's state", noise=noise_name,
                    t_start_s=init.t_s)
        try:
            run_a = peer.run(f"aided_{noise_name}")
            run_o = peer.run(f"outage_{noise_name}", mask)
            row_k.wall_s, row_k.wall_protocol_s = run_a.wall_s, run_o.wall_s
            row_k.sensor_errors_end = _peer_sensor_end(run_a)
            entries.insert(0, (row_k, run_a.trajectory, run_o.trajectory))
        except kfgins.KfginsError as exc:
            row_k.error = str(exc)
            rows.append(row_k)
        for row, traj, traj_o in entries:
            e = _antenna_errors_vs_fixes(traj, rec.gnss, lever_b)
            e = e[e.index > row.t_start_s]
            late = e[e.index > row.t_start_s + AIDED_SETTLE_S]
            row.aided_pos_rms_h_m = rms(late["pos_h"])
            row.aided_max_h_m = float(np.max(e["pos_h"])) if len(e) else float("nan")
            e_o = _antenna_errors_vs_fixes(traj_o, rec.gnss, lever_b)
            maxima = _window_max(e_o.index.to_numpy(), e_o["pos_h"].to_numpy(), windows)
            row.outage_m[f"{REAL_OUTAGE_S:g}"] = rms(maxima)
            row.outage_max_m[f"{REAL_OUTAGE_S:g}"] = maxima
            tt = traj.index.to_numpy(float)
            sel = tt > row.t_start_s + AIDED_SETTLE_S
            d = (np.interp(tt[sel], heading_ref.index.to_numpy(float), np.unwrap(heading_ref["heading"].to_numpy()))
                 - traj["heading"].to_numpy()[sel])
            row.aided_heading_rms_deg = _rms_deg(_wrap(d))
            row.diverged = (not np.isfinite(row.aided_max_h_m) or row.aided_max_h_m > DIVERGED_M
                            or not all(np.isfinite(maxima)) or max(maxima, default=0.0) > DIVERGED_M)
            rows.append(row)
            print(f"real {noise_name} {row.filter}: {REAL_OUTAGE_S:g} s {row.outage_m[f'{REAL_OUTAGE_S:g}']:.3f} m, "
                  f"aided {row.aided_pos_rms_h_m:.3f} m (max {row.aided_max_h_m:.2f} m), heading vs ref "
                  f"{row.aided_heading_rms_deg:.3f} deg, wall {row.wall_s:.2f} s; {'; '.join(row.notes)}", flush=True)


# --------------------------------------------------------------------------------------------- report
def _fmt(v, digits=3) -> str:
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "-"
    if isinstance(v, float) and not np.isfinite(v):
        return "inf"
    return f"{v:.{digits}f}"


def report(rows: list[Row], extra: dict, args, exe: Path, date: str) -> str:
    lines = ["# Side by side: our forward filter and KF-GINS (same data, noise, GNSS and outages)", "",
             f"- date: {date}", f"- machine: {machine()} (shared)",
             f"- command: `KFGINS_BIN=... python bench/bench_kfgins.py --duration {args.duration:g}"
             + (f" --only {args.only}" if args.only else "") + "`",
             f"- KF-GINS: i2Nav-WHU/KF-GINS built by hand outside this repository (`{exe.name}`); "
             "inputs and outputs through `bench/kfgins.py`",
             "- both filters: 21 states (ours `state_set: scale21`), the same ARW/VRW, bias random walk "
             "(KF-GINS: Gauss-Markov with a 1000 h correlation time and the same driving noise), bias and "
             "scale priors, the same GNSS positions and sigmas, positions only unless a row says otherwise, "
             "the same outage windows", ""]
    sim = [r for r in rows if r.drive == "sim"]
    if sim:
        s = extra.get("sim", {})
        lines += ["## Simulated navigation-grade drive", "",
                  f"`simulate('sine', sensor='navgrade', imu_rate_hz=200, gnss_rate_hz=1, seed=0)`, pull-away "
                  f"dropped: {s.get('duration_s', float('nan')):.0f} s at 10 +- 2 m/s weaving +-37 deg, no "
                  "standstill, FOG unit, 2 cm RTK fixes at 1 Hz; outages every 300 s from 600 s, one pattern per "
                  "length; metric: RMS over the outages of the maximum horizontal error inside each, against "
                  f"truth; aided RMS and heading RMS from {AIDED_SETTLE_S:g} s after the start (heading RMS "
                  "over the whole drive in brackets).  The noise given to both is the simulator's own.", "",
                  "| filter | start | 30 s [m] | 60 s [m] | 120 s [m] | aided RMS [m] | heading RMS [deg] | "
                  "wall, aided run [s] | wall, 3 outage runs [s] |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for r in sim:
            if r.error:
                lines.append(f"| {r.filter} | {r.start} | refused: {r.error} | | | | | | |")
                continue
            lines.append(f"| {r.filter} | {r.start} | " + " | ".join(_fmt(r.outage_m.get(f"{L:g}"))
                                                                   for L in SIM_OUTAGES_S)
                         + f" | {_fmt(r.aided_pos_rms_h_m, 4)} | {_fmt(r.aided_heading_rms_deg, 4)} "
                         f"({_fmt(r.aided_heading_rms_all_deg, 3)}) | {_fmt(r.wall_s, 1)} | "
                         f"{_fmt(r.wall_protocol_s, 1)} |")
        lines += ["", "Notes:"] + [f"- {r.filter} / {r.start}: {n}" for r in sim for n in r.notes]
        lines += ["", "Sensor errors at the end of the GNSS-aided run against the simulator's (bias + Gauss-Markov "
                  "state at the end; for the accelerometer biases plus misalignment x the drive's mean specific "
                  "force, which the 21-state models absorb into the bias, so the scale_misalign27 column is to be "
                  "read against the bias alone; the z bias and z scale trade off at constant f_z):", "",
                  "| | " + " | ".join(f"{r.filter} / {r.start}" for r in sim if not r.error) + " | truth |",
                  "| --- |" + " --- |" * (sum(1 for r in sim if not r.error) + 1)]
        cal = s.get("true_calibration", {})
        gm = s.get("true_gm_end", {})
        for key, unit, f_gm in (("gyro_bias", "dph", kfgins.RPS_TO_DPH),
                                ("accel_bias", "mgal", 1.0 / kfgins.MGAL_TO_MPS2),
                                ("gyro_scale", "ppm", None), ("accel_scale", "ppm", None)):
            for a in "xyz":
                name = f"{key}_{a}_{unit}"
                triad, kind = key.split("_")
                if kind == "bias":
                    base = cal[triad][f"bias_{'dph' if triad == 'gyro' else 'mg'}"][a]
                    base = base if triad == "gyro" else base * kfgins.MG_TO_MGAL
                    true_v = base + gm.get(f"{triad}_gm_{a}", 0.0) * f_gm
                    if triad == "accel":  # what a state set without misalignment absorbs: M f, mean f_b
                        f_b = s.get("mean_f_b_mps2", [0.0, 0.0, 0.0])
                        mis = cal[triad]["misalign_arcsec"]
                        m_row = [0.0 if b == a else mis.get(a + b, 0.0) * np.pi / 180.0 / 3600.0 for b in "xyz"]
                        true_v += float(np.dot(m_row, f_b)) * 1e5
                else:
                    true_v = cal[triad]["scale_ppm"][a]
                cells = []
                for r in sim:
                    if r.error:
                        continue
                    v, sdv = r.sensor_errors_end.get(name), r.sensor_errors_end.get(f"sd_{name}")
                    cells.append("-" if v is None else f"{v:+.3f} ({sdv:.3f})" if unit == "dph"
                                 else f"{v:+.1f} ({sdv:.1f})")
                lines.append(f"| {name} | " + " | ".join(cells) + f" | {true_v:+.3f} |")
        lines.append("")
    real = [r for r in rows if r.drive != "sim"]
    if real:
        x = extra.get("real", {})
        lines += ["## Real drive rtklib-drive-0708 (MEMS IMU, RTK at 4 Hz)", "",
                  "Imported with `bins500 import rtklib ... --installation "
                  "calib/installations/rtklib-drive-0708.yaml` "
                  f"({x.get('duration_s', float('nan')):.0f} s, {x.get('imu_rate_hz', float('nan')):.0f} Hz); "
                  f"{REAL_OUTAGE_S:g} s outages every {REAL_PERIOD_S:g} s from our navigation start "
                  f"({x.get('t_nav_start_s', float('nan')):.1f} s; {len(x.get('windows', []))} outages); metric "
                  "against the RTK fixes, at the antenna; aided RMS from "
                  f"{AIDED_SETTLE_S:g} s after the start (aided max: from the start); no true heading: the "
                  "heading column is the RMS difference to ours as configured (bench/rtklib_filter.yaml as it is: "
                  "tuned noise, GNSS velocity too).  `tuned`: bench/rtklib_filter.yaml "
                  "(ARW 3.0 deg/rth, VRW 0.5 m/s/rth); `datasheet`: its publisher figures (0.228, 0.042).", "",
                  "| noise | filter | start | 15 s [m] | aided RMS [m] | aided max [m] | heading diff RMS [deg] | "
                  "diverged | wall, aided run [s] |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for r in real:
            if r.error:
                lines.append(f"| {r.noise} | {r.filter} | {r.start} | failed: {r.error} | | | | | |")
                continue
            lines.append(f"| {r.noise} | {r.filter} | {r.start} | {_fmt(r.outage_m.get(f'{REAL_OUTAGE_S:g}'))} | "
                         f"{_fmt(r.aided_pos_rms_h_m)} | {_fmt(r.aided_max_h_m, 2)} | "
                         f"{_fmt(r.aided_heading_rms_deg)} | {'yes' if r.diverged else 'no'} | {_fmt(r.wall_s, 2)} |")
        lines += ["", "Notes:"] + [f"- {r.noise} / {r.filter}: {n}" for r in real for n in r.notes]
        lines.append("")
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kfgins-bin", default=None, help=f"KF-GINS executable (default ${kfgins.KFGINS_ENV})")
    parser.add_argument("--duration", type=float, default=2400.0, help="simulated drive after the pull-away [s]")
    # ../shared beside the repository (a git worktree one level deeper: ../../shared)
    default_data = next((p for p in (ROOT.parent / REAL_DATA, ROOT.parent.parent / REAL_DATA) if p.is_dir()),
                        ROOT.parent / REAL_DATA)
    parser.add_argument("--data", type=Path, default=default_data)
    parser.add_argument("--only", choices=("sim", "real"), default=None)
    parser.add_argument("--keep-work", action="store_true", help="keep bench/out/kfgins_work (KF-GINS inputs)")
    args = parser.parse_args()
    # the library's warnings (consistency monitor events) are counted in the notes instead
    logging.getLogger("bins500_graph").setLevel(logging.ERROR)
    exe, why = kfgins.find_executable(args.kfgins_bin)
    if exe is None:
        print(f"skipped: {why}")
        return 0
    OUT.mkdir(parents=True, exist_ok=True)
    date = f"{datetime.now(timezone.utc):%Y-%m-%dT%H:%M:%S}+00:00"
    rows: list[Row] = []
    extra: dict = {}
    if args.only in (None, "sim"):
        sim_drive(exe, args.duration, rows, extra)
    if args.only in (None, "real"):
        if (args.data / "imu_1934.csv").exists():
            real_drive(exe, args.data, rows, extra)
        else:
            print(f"real drive skipped: {args.data} not found")
    res = {"date": date, "machine": machine(), "kfgins_bin": str(exe), "rows": [dataclasses.asdict(r) for r in rows],
           **extra}
    atomic_write_text(OUT / "kfgins.json", json.dumps(res, indent=2, default=float) + "\n")
    md = report(rows, extra, args, exe, date)
    atomic_write_text(OUT / "kfgins.md", md)
    print(md)
    if not args.keep_work:
        shutil.rmtree(WORK, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
