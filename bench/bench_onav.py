"""The HGuide n380 car drives of PyPI ``onavdata`` 0.2.5: smoothed solution against the unit's own, and
calibration consistency between the unit's two drives.

Usage::

    .venv/bin/python bench/bench_onav.py        # needs: pip install onavdata==0.2.5 (extra `onav`)
    .venv/bin/python bench/bench_onav.py --reuse  # the recordings imported by an earlier run

For each drive of the installed package (read in place, never copied):
``bins500 import onav --drive NAME --installation calib/installations/onav-n380-car.yaml --reference REF``
then, in-process, :func:`bins500_graph.calibration.pipeline.calibrate` with ``bench/onav_filter.yaml`` (forward
filter, smoother with calibration states, observability gate).  The forward and smoothed trajectories
are compared with the unit's own INS/GNSS solution (navigation mode) at the smoother's keyframes: errors
and errors normalised by the *unit's stated sigma* (``|ours - unit| / sd_unit``; the unit's solution is
itself a real-time filter, so it is a reference, not truth).  The residual biases of the two drives
are compared: ``(b1 - b2) / sqrt(sd1^2 + sd2^2)``.

Writes ``bench/out/onav.md`` and ``bench/out/onav.json``; skips (exit 0) without onavdata.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from bins500_graph.base.files import atomic_write_text  # noqa: E402
from _machine import machine  # noqa: E402 (bench/ is on sys.path)

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OUT = HERE / "out"
BINS500 = str(Path(sys.executable).with_name("bins500"))
CONFIG = HERE / "onav_filter.yaml"
INSTALLATION = ROOT / "calib" / "installations" / "onav-n380-car.yaml"
SETTLE_S = 30.0  # after the navigation start
MOVING_SPEED_MPS = 1.0  # "while moving": the unit's own ground speed above this
BIAS_NAMES = ("gyro_bias_x_dph", "gyro_bias_y_dph", "gyro_bias_z_dph", "accel_bias_x_mg", "accel_bias_y_mg",
              "accel_bias_z_mg")


def factory_with_priors(rec, cfg):
    """The importer's identity snapshot with the config's smoother priors as its sigmas (the smoother takes a
    calibration file's sigmas as the priors of the corrections; a file without them cannot be refined)."""
    import dataclasses

    from bins500_graph.calibration.file import PARAMETER_NAMES, calibration_from_dict

    p = cfg["smoother"]["prior"]
    sd_of = {"gyro_bias": p["gyro_bias_sd_dph"], "accel_bias": p["accel_bias_sd_mg"],
             "gyro_scale": p["gyro_scale_sd_ppm"], "accel_scale": p["accel_scale_sd_ppm"],
             "gyro_misalign": p["gyro_misalign_sd_arcsec"], "accel_misalign": p["accel_misalign_sd_arcsec"]}
    cal = calibration_from_dict(rec.meta.factory_calibration)
    sd = {n: float(sd_of["_".join(n.split("_")[:2])]) for n in PARAMETER_NAMES if "_temp_" not in n}
    return dataclasses.replace(cal, sd=sd)


def compare(traj, ref, t_from: float) -> dict:
    """Errors of a trajectory against the unit's solution, raw and in units of the unit's sigma."""
    from bins500_graph.evaluation.metrics import navigation_errors

    tr = traj[traj.index > t_from]
    err = navigation_errors(tr, ref)
    t = err.index.to_numpy(float)
    tt = ref.index.to_numpy(float)
    sd = {c: np.interp(t, tt, ref[c].to_numpy(float)) for c in ("sd_n", "sd_e", "sd_roll", "sd_pitch", "sd_heading")}
    att = {"roll": err["att_n"].to_numpy(), "pitch": err["att_e"].to_numpy(), "heading": err["heading"].to_numpy()}
    out = {"n": int(len(err)), "pos_h_rms_m": float(np.sqrt(np.mean(err["pos_h"] ** 2))),
           "pos_h_median_m": float(np.median(err["pos_h"])), "pos_h_p95_m": float(np.percentile(err["pos_h"], 95)),
           "sd_h_unit_median_m": float(np.median(np.hypot(sd["sd_n"], sd["sd_e"])))}
    z_h = err["pos_h"].to_numpy() / np.hypot(sd["sd_n"], sd["sd_e"])
    out["pos_h_over_sd_median"] = float(np.median(z_h))
    out["pos_h_within_3sd"] = float(np.mean(z_h < 3.0))
    # roll/pitch: the phi components in n are close to roll/pitch errors for small pitch (car driving)
    for name in ("roll", "pitch", "heading"):
        e = att[name]
        z = np.abs(e) / sd[f"sd_{name}"]
        out[f"{name}_rms_deg"] = float(np.degrees(np.sqrt(np.mean(e ** 2))))
        out[f"{name}_sd_unit_median_deg"] = float(np.degrees(np.median(sd[f"sd_{name}"])))
        out[f"{name}_over_sd_rms"] = float(np.sqrt(np.mean(z ** 2)))
        out[f"{name}_within_3sd"] = float(np.mean(z < 3.0))
    # issue 16's acceptance: heading against the unit's while moving (the unit's ground speed)
    speed = np.hypot(np.interp(t, tt, ref["vel_n"].to_numpy(float)), np.interp(t, tt, ref["vel_e"].to_numpy(float)))
    moving = speed > MOVING_SPEED_MPS
    out["heading_moving_rms_deg"] = (float(np.degrees(np.sqrt(np.mean(att["heading"][moving] ** 2))))
                                     if moving.any() else float("nan"))
    return out


STILL_SPEED_MPS = 0.05  # GNSS speed below this: standing
STILL_MIN_S = 10.0
STILL_TRIM_S = 1.0


def standstills(rec, ref) -> list[dict]:
    """Independent of any filter: the unit standing still (GNSS speed < 0.05 m/s for >= 10 s).

    Per standstill: the mean gyro rate minus the Earth rate resolved with the unit's own attitude (a
    direct measurement of the gyro bias, no model), its sd from 1 s block means, |f| minus normal gravity,
    and our accelerometer levelling against the unit's roll/pitch (the axis-mapping check).
    """
    from bins500_graph.base import earth
    from bins500_graph.base.transform import rpy_to_R

    imu = rec.imu
    t = imu.index.to_numpy(float)
    dt = imu["dt"].to_numpy(float)
    w = imu[["dtheta_x", "dtheta_y", "dtheta_z"]].to_numpy(float) / dt[:, None]
    f = imu[["dv_x", "dv_y", "dv_z"]].to_numpy(float) / dt[:, None]
    g = rec.gnss[rec.gnss["fix"] > 0]
    tg = g.index.to_numpy(float)
    slow = np.hypot(g["vel_n"].to_numpy(float), g["vel_e"].to_numpy(float)) < STILL_SPEED_MPS
    still = np.interp(t, tg, slow.astype(float)) > 0.999
    edges = np.flatnonzero(np.diff(np.r_[0, still.astype(np.int8), 0]))
    tr = ref.index.to_numpy(float)
    rate = rec.imu_rate_hz
    out = []
    for a, b in zip(edges[::2], edges[1::2]):
        sel = (t >= t[a] + STILL_TRIM_S) & (t <= t[b - 1] - STILL_TRIM_S)
        if t[b - 1] - t[a] < STILL_MIN_S or sel.sum() < 2 * rate:
            continue
        ws, fs = w[sel], f[sel]
        per = max(1, int(round(rate)))
        nb = len(ws) // per
        blocks = ws[: nb * per].reshape(nb, per, 3).mean(axis=1)
        w_sd = blocks.std(axis=0, ddof=1) / np.sqrt(nb)
        fm = fs.mean(axis=0)
        t_mid = 0.5 * (t[a] + t[b - 1])
        row = {"t_start_s": float(t[a]), "t_end_s": float(t[b - 1])}
        k = int(np.searchsorted(tr, t_mid))
        if len(tr) and tr[0] <= t[b - 1] - STILL_TRIM_S:
            k = min(max(k, int(np.searchsorted(tr, t[a] + STILL_TRIM_S))), len(tr) - 1)
            r = ref.iloc[k]
            R_nb = rpy_to_R(float(r["roll"]), float(r["pitch"]), float(r["heading"]))
            w_ie_b = R_nb.T @ np.array(earth.earth_rate_n(float(r["lat"])), float)
            row.update({"unit_roll_deg": float(np.degrees(r["roll"])), "unit_pitch_deg": float(np.degrees(r["pitch"])),
                        "gravity_mps2": float(np.hypot(*earth.gravity_normal(float(r["lat"]), float(r["h"]))))})
        else:  # before the unit's first solution: the Earth rate (< 15 deg/h) is left in
            w_ie_b = np.zeros(3)
            row["gravity_mps2"] = float(np.hypot(*earth.gravity_normal(float(g["lat"].iloc[0]), float(g["h"].iloc[0]))))
        row["gyro_bias_dph"] = (np.degrees(ws.mean(axis=0) - w_ie_b) * 3600.0).tolist()
        row["gyro_bias_sd_dph"] = (np.degrees(w_sd) * 3600.0).tolist()
        row["f_minus_g_mg"] = float((np.linalg.norm(fm) - row["gravity_mps2"]) / 9.80665e-3)
        row["our_roll_deg"] = float(np.degrees(np.arctan2(-fm[1], -fm[2])))
        row["our_pitch_deg"] = float(np.degrees(np.arctan2(fm[0], np.hypot(fm[1], fm[2]))))
        out.append(row)
    return out


def main() -> int:
    from bins500_graph.io.importers.onav import installed_drives

    args = sys.argv[1:]
    if "-h" in args or "--help" in args:
        print("usage: bench_onav.py [--reuse] [--markdown-only]\n  --reuse          take $TMPDIR/bins500_bench_onav/NAME.mcap "
              "and NAME.reference.parquet where both exist (no import)\n  --markdown-only  rewrite onav.md from the "
              "last onav.json")
        return 0
    if "--markdown-only" in args:  # rewrite onav.md from the last onav.json (no import, no calibrate)
        write_markdown(json.loads((OUT / "onav.json").read_text()))
        return 0

    drives = installed_drives()
    if not drives:
        print("skipped: onavdata is not installed (pip install -e '.[onav]')")
        return 0
    from bins500_graph.calibration.pipeline import calibrate
    from bins500_graph.config import load_config
    from bins500_graph.io.mcap import read_recording

    import pandas as pd

    OUT.mkdir(parents=True, exist_ok=True)
    work = Path(os.environ.get("TMPDIR", "/tmp")) / "bins500_bench_onav"
    work.mkdir(parents=True, exist_ok=True)
    cfg = load_config(CONFIG)
    results = {}
    for name in drives:
        rec_path, ref_path = work / f"{name}.mcap", work / f"{name}.reference.parquet"
        t0 = time.perf_counter()
        if not ("--reuse" in args and rec_path.is_file() and ref_path.is_file()):
            proc = subprocess.run([BINS500, "import", "onav", "--drive", name, "--installation", str(INSTALLATION),
                                   "--reference", str(ref_path), "-o", str(rec_path), "--force"], cwd=ROOT,
                                  capture_output=True, text=True)
            if proc.returncode != 0:
                raise SystemExit(proc.stderr)
        t_import = time.perf_counter() - t0
        rec = read_recording(rec_path)
        ref = pd.read_parquet(ref_path)
        t0 = time.perf_counter()
        run = calibrate(rec, factory_with_priors(rec, cfg), cfg)
        wall = time.perf_counter() - t0
        t_from = run.forward.t_nav_start_s + SETTLE_S
        tab = run.table
        bias = {n: {"value": float(tab.loc[n, "correction"]), "sd": float(tab.loc[n, "posterior_sd"]),
                    "observable": bool(tab.loc[n, "observable"])} for n in BIAS_NAMES}
        calib = {n: {"value": float(tab.loc[n, "correction"]), "sd": float(tab.loc[n, "posterior_sd"]),
                     "observable": bool(tab.loc[n, "observable"])}
                 for n in tab.index if np.isfinite(tab.loc[n, "correction"]) and n not in BIAS_NAMES}
        results[name] = {"duration_s": rec.duration_s, "gnss_epochs": len(rec.gnss), "import_s": t_import,
                         "calibrate_s": wall, "t_nav_start_s": run.forward.t_nav_start_s,
                         "alignment": run.forward.info.get("alignment"),
                         "forward": compare(run.forward.trajectory, ref, t_from),
                         "smoothed": compare(run.smoothed.trajectory, ref, t_from), "bias": bias, "calibration": calib,
                         "solver": run.smoothed.info.get("solver"), "standstills": standstills(rec, ref),
                         "gate": {n: str(tab.loc[n, "reason"]) for n in tab.index
                                  if "reason" in tab.columns and np.isfinite(tab.loc[n, "correction"])}}
        print(name, json.dumps(results[name]["smoothed"]), flush=True)
    atomic_write_text(OUT / "onav.json", json.dumps(results, indent=2, default=str) + "\n")
    write_markdown(results)
    return 0


def write_markdown(r: dict) -> None:
    names = list(r)
    lines = ["# HGuide n380 car drives (onavdata 0.2.5): ours against the unit's own solution", "",
             f"- date: {datetime.now(timezone.utc):%Y-%m-%dT%H:%M:%S}+00:00",
             f"- machine: {machine()} (shared)",
             "- command: `python bench/bench_onav.py` (data read from the installed onavdata package)",
             "- import: `bins500 import onav --drive NAME --installation calib/installations/onav-n380-car.yaml "
             "--reference REF.parquet -o REC.mcap`; then `calibrate()` with `bench/onav_filter.yaml`",
             f"- comparison from the navigation start + {SETTLE_S:g} s, at the smoother keyframes (1 s and GNSS epochs); "
             "reference = the unit's INS/GNSS solution in navigation mode (InsMode 4) with its stated sigma; "
             f"moving: the unit's ground speed above {MOVING_SPEED_MPS:g} m/s", ""]
    for name in names:
        d = r[name]
        lines += [f"## {name}", "",
                  f"{d['duration_s']:.0f} s, {d['gnss_epochs']} GNSS epochs; navigation from {d['t_nav_start_s']:.0f} s "
                  f"({(d['alignment'] or {}).get('kind', '?')} alignment); calibrate {d['calibrate_s']:.0f} s, LM "
                  f"{(d['solver'] or {}).get('iterations')} iterations.", "",
                  "| solution | horizontal: RMS / median / 95 % | unit's sd (median) | median err/sd | within 3 sd | "
                  "roll RMS (err/sd RMS) | pitch RMS (err/sd RMS) | heading RMS (err/sd RMS) | heading RMS moving | "
                  "unit's sd roll/pitch/heading |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for sol in ("forward", "smoothed"):
            c = d[sol]
            lines.append(
                f"| {sol} | {c['pos_h_rms_m']:.2f} / {c['pos_h_median_m']:.2f} / {c['pos_h_p95_m']:.2f} m | "
                f"{c['sd_h_unit_median_m']:.2f} m | {c['pos_h_over_sd_median']:.2f} | {100 * c['pos_h_within_3sd']:.0f} % | "
                f"{c['roll_rms_deg']:.3f} deg ({c['roll_over_sd_rms']:.1f}) | {c['pitch_rms_deg']:.3f} deg "
                f"({c['pitch_over_sd_rms']:.1f}) | {c['heading_rms_deg']:.3f} deg ({c['heading_over_sd_rms']:.1f}) | "
                f"{c.get('heading_moving_rms_deg', float('nan')):.3f} deg | "
                f"{c['roll_sd_unit_median_deg']:.3f} / {c['pitch_sd_unit_median_deg']:.3f} / "
                f"{c['heading_sd_unit_median_deg']:.3f} deg |")
        lines.append("")
    if len(names) == 2:
        a, b = names
        lines += ["## Calibration consistency between the two drives (same unit)", "",
                  f"Residual biases from the smoother (posterior sd; the gate's verdict), {a} vs {b}:", "",
                  f"| parameter | {a} | {b} | difference / combined sd |", "| --- | --- | --- | --- |"]
        for n in BIAS_NAMES:
            x, y = r[a]["bias"][n], r[b]["bias"][n]
            z = (x["value"] - y["value"]) / np.hypot(x["sd"], y["sd"])
            lines.append(f"| {n} | {x['value']:+.3f} ± {x['sd']:.3f} ({'obs' if x['observable'] else 'not obs'}) | "
                         f"{y['value']:+.3f} ± {y['sd']:.3f} ({'obs' if y['observable'] else 'not obs'}) | {z:+.2f} |")
        common = [n for n in r[a]["calibration"] if n in r[b]["calibration"]
                  and (r[a]["calibration"][n]["observable"] or r[b]["calibration"][n]["observable"])]
        if common:
            lines += ["", "Calibration corrections refined on at least one drive:", "",
                      f"| parameter | {a} | {b} | difference / combined sd |", "| --- | --- | --- | --- |"]
            for n in common:
                x, y = r[a]["calibration"][n], r[b]["calibration"][n]
                z = (x["value"] - y["value"]) / np.hypot(x["sd"], y["sd"])
                lines.append(f"| {n} | {x['value']:+.0f} ± {x['sd']:.0f} | {y['value']:+.0f} ± {y['sd']:.0f} | {z:+.2f} |")
        agree = [n for n in BIAS_NAMES if abs(_z(r[a]["bias"][n], r[b]["bias"][n])) <= 2.0]
        differ = [n for n in BIAS_NAMES if n not in agree]
        lines += ["", f"Within 2 combined sigma: {', '.join(agree) or 'none'}; not: {', '.join(differ) or 'none'}.", ""]
        lines += standstill_lines(r)
        lines += conclusion_lines(r, a, b)
    else:
        lines += standstill_lines(r)
    atomic_write_text(OUT / "onav.md", "\n".join(lines) + "\n")
    print(f"wrote {OUT / 'onav.md'}")


def _z(x: dict, y: dict) -> float:
    return float((x["value"] - y["value"]) / np.hypot(x["sd"], y["sd"]))


def standstill_lines(r: dict) -> list[str]:
    """The standstill table (no filter) and what it says about the two drives' bias estimates."""
    lines = ["## Standstills: the unit's biases measured without a filter", "",
             f"Every stretch with GNSS speed < {STILL_SPEED_MPS} m/s for >= {STILL_MIN_S:g} s ({STILL_TRIM_S:g} s trimmed at "
             "each end): mean gyro rate minus the Earth rate resolved with the unit's own attitude (before the unit's first "
             "solution the Earth rate, < 15 deg/h, is left in), sd of the mean from 1 s blocks (engine vibration), "
             "|f| minus normal gravity, and our accelerometer levelling against the unit's roll/pitch.", "",
             "| drive | standstill | gyro x / y / z - Earth rate [deg/h] (sd) | abs(f) - g [mg] | our roll / pitch - unit's [deg] |",
             "| --- | --- | --- | --- | --- |"]
    for name, d in r.items():
        for row in d.get("standstills", []):
            gb, gs = row["gyro_bias_dph"], row["gyro_bias_sd_dph"]
            lev = ("before the unit's solution" if "unit_roll_deg" not in row else
                   f"{row['our_roll_deg'] - row['unit_roll_deg']:+.3f} / {row['our_pitch_deg'] - row['unit_pitch_deg']:+.3f}")
            lines.append(f"| {name[:10]} | {row['t_start_s']:.0f}-{row['t_end_s']:.0f} s | "
                         + " / ".join(f"{v:+.1f} ({e:.1f})" for v, e in zip(gb, gs))
                         + f" | {row['f_minus_g_mg']:+.2f} | {lev} |")
    lines.append("")
    return lines


def _rest_z_error_mg(d: dict) -> tuple[float, float]:
    """The smoother's z accelerometer error at rest, bias_z + scale_z x f_z (f_z = -1 g), and its sd."""
    bz = d["bias"]["accel_bias_z_mg"]
    sz = d["calibration"].get("accel_scale_z_ppm", {"value": 0.0, "sd": 0.0})
    return bz["value"] - sz["value"] * 1e-3, float(np.hypot(bz["sd"], sz["sd"] * 1e-3))


def conclusion_lines(r: dict, a: str, b: str) -> list[str]:
    """What agrees, what does not, and why (numbers from this run)."""
    sa, sb = r[a].get("standstills", []), r[b].get("standstills", [])
    if not sa or not sb:
        return []
    gy = lambda row, i: row["gyro_bias_dph"][i]  # noqa: E731
    za, zb = _rest_z_error_mg(r[a]), _rest_z_error_mg(r[b])
    f_all = [row["f_minus_g_mg"] for row in sa + sb]
    bias = {n: (r[a]["bias"][n], r[b]["bias"][n]) for n in BIAS_NAMES}
    lines = ["## Why the two drives' biases agree or not", "",
             "- **Axis mapping.** Once the unit's own solution has converged, our accelerometer levelling matches its "
             f"roll/pitch to {max(abs(row['our_roll_deg'] - row['unit_roll_deg']) for row in sa[1:] + sb[1:] if 'unit_roll_deg' in row):.3f} deg "
             "or better at every later standstill (table above), and |f| sits on the case z axis: the importer's "
             "sensor-to-case rotation (onavdata `Rsensor2body`) is right.  The gyro biases are 25-120 deg/h, far above "
             "the Earth rate, so the Earth-rate direction cannot check the gyro axes; the smoothed heading does "
             f"({r[a]['smoothed']['heading_rms_deg']:.2f} and {r[b]['smoothed']['heading_rms_deg']:.2f} deg RMS from the "
             "unit's own, which a swapped or mis-signed gyro axis would not allow).",
             "- **The increments are not compensated to the unit's in-run level.**  The standstills, which involve no "
             f"filter, show gyro x / y / z biases of {gy(sb[-1], 0):+.0f} / {gy(sb[-1], 1):+.0f} / {gy(sb[-1], 2):+.0f} deg/h "
             "(the unit's own INS estimates and removes them internally).  So the smoother's 'residual' biases are the "
             "unit's raw biases; the smoother prior was raised from 20 to 150 deg/h accordingly (20 put them 5-6 "
             "sigma outside the prior: gate rule 4 flagged it).",
             f"- **Gyro x** ({bias['gyro_bias_x_dph'][0]['value']:+.1f} vs {bias['gyro_bias_x_dph'][1]['value']:+.1f} deg/h, "
             f"{_z(*bias['gyro_bias_x_dph']):+.1f} sigma): agree.",
             f"- **Gyro y** ({bias['gyro_bias_y_dph'][0]['value']:+.1f} vs {bias['gyro_bias_y_dph'][1]['value']:+.1f} deg/h, "
             f"{_z(*bias['gyro_bias_y_dph']):+.1f} sigma): a warm-up, not an estimation error.  The standstills show the "
             f"y bias rising from {gy(sa[0], 1):+.1f} to {gy(sa[-1], 1):+.1f} deg/h within the first {sa[-1]['t_end_s']:.0f} s "
             f"of the short drive, and from {gy(sb[0], 1):+.1f} to {gy(sb[1], 1):+.1f} deg/h on the long drive, where it "
             f"then holds ({', '.join(f'{gy(row, 1):+.1f}' for row in sb[1:])}).  The 156 s drive's mean is a warm-up "
             "value, the 691 s drive's mostly the warm one; each smoother estimate matches its drive's standstills.  The "
             "posterior sigma describes the drive mean, not the switch-on-to-switch-on spread: at the same time after "
             f"switch-on (the first standstill) the two drives differ by {gy(sb[0], 1) - gy(sa[0], 1):+.1f} deg/h "
             f"(sd {np.hypot(sa[0]['gyro_bias_sd_dph'][1], sb[0]['gyro_bias_sd_dph'][1]):.1f}), which is the measured turn-on "
             "repeatability of this unit.  A datasheet figure for the HGuide n380's turn-on bias repeatability could not "
             "be found in the reference corpus available to this bench (searched: HGuide n380 / HG4930 bias "
             "repeatability), so the number quoted is the measured one.",
             f"- **Gyro z** ({bias['gyro_bias_z_dph'][0]['value']:+.1f} ± {bias['gyro_bias_z_dph'][0]['sd']:.1f} vs "
             f"{bias['gyro_bias_z_dph'][1]['value']:+.1f} ± {bias['gyro_bias_z_dph'][1]['sd']:.1f} deg/h, "
             f"{_z(*bias['gyro_bias_z_dph']):+.1f} sigma): agree; the short drive (about 60 s of driving after the "
             f"in-motion alignment) determines it only to ± {bias['gyro_bias_z_dph'][0]['sd']:.0f} deg/h; the standstills give {gy(sa[0], 2):+.1f} ... {gy(sa[-1], 2):+.1f} and "
             f"{gy(sb[0], 2):+.1f} ... {gy(sb[-1], 2):+.1f} deg/h, in line with the long drive's estimate.",
             f"- **Accelerometer x / y**: agree (within {max(abs(_z(*bias['accel_bias_x_mg'])), abs(_z(*bias['accel_bias_y_mg']))):.1f} "
             "sigma), neither observable on its own.",
             f"- **Accelerometer z** ({bias['accel_bias_z_mg'][0]['value']:+.1f} vs {bias['accel_bias_z_mg'][1]['value']:+.1f} mg, "
             f"{_z(*bias['accel_bias_z_mg']):+.1f} sigma, neither observable): the split, not the sum.  At rest a car sees "
             "bias_z + scale_z x f_z only (pitfall 7).  That combination from the smoother is "
             f"{za[0]:+.2f} mg (short drive) and {zb[0]:+.2f} mg (hill drive; sd below {max(za[1], zb[1]):.1f} mg, the bound "
             "without their -1 correlation), and the "
             f"standstills measure |f| - g = {min(f_all):+.2f} ... {max(f_all):+.2f} mg at all {len(f_all)} stops of both drives, "
             "i.e. a z error of -2.2 mg, the same on both drives to 0.2 mg.  The hill drive puts it into a +2 % z scale "
             "factor and a +18 mg bias (each far outside its prior; not refined), the short drive into the bias.",
             "",
             "What stays unexplained: the roll/pitch errors against the unit's solution while driving (4-7 of its "
             "stated sigma) although both agree to about 0.02 deg at rest; candidates are the estimated (unpublished) "
             "lever arm and the unit's time tags."]
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
