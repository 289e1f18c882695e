"""The HGuide n380 car drives of PyPI ``onavdata`` 0.2.5: smoothed solution against the unit's own, and
calibration consistency between the unit's two drives.

Usage::

    .venv/bin/python bench/bench_onav.py        # needs: pip install onavdata==0.2.5 (extra `onav`)

For each drive of the installed package (read in place, never copied):
``bins500 import onav --drive NAME --installation calib/installations/onav-n380-car.yaml --reference REF``
then, in-process, :func:`bins500_graph.calibrate.calibrate` with ``bench/onav_filter.yaml`` (forward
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
import platform
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from _machine import machine  # noqa: E402 (bench/ is on sys.path)

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OUT = HERE / "out"
BINS500 = str(Path(sys.executable).with_name("bins500"))
CONFIG = HERE / "onav_filter.yaml"
INSTALLATION = ROOT / "calib" / "installations" / "onav-n380-car.yaml"
SETTLE_S = 30.0  # after the navigation start
BIAS_NAMES = ("gyro_bias_x_dph", "gyro_bias_y_dph", "gyro_bias_z_dph", "accel_bias_x_mg", "accel_bias_y_mg",
              "accel_bias_z_mg")


def factory_with_priors(rec, cfg):
    """The importer's identity snapshot with the config's smoother priors as its sigmas (the smoother takes a
    calibration file's sigmas as the priors of the corrections; a file without them cannot be refined)."""
    import dataclasses

    from bins500_graph.calibration_file import PARAMETER_NAMES, calibration_from_dict

    p = cfg["smoother"]["prior"]
    sd_of = {"gyro_bias": p["gyro_bias_sd_dph"], "accel_bias": p["accel_bias_sd_mg"],
             "gyro_scale": p["gyro_scale_sd_ppm"], "accel_scale": p["accel_scale_sd_ppm"],
             "gyro_misalign": p["gyro_misalign_sd_arcsec"], "accel_misalign": p["accel_misalign_sd_arcsec"]}
    cal = calibration_from_dict(rec.meta.factory_calibration)
    sd = {n: float(sd_of["_".join(n.split("_")[:2])]) for n in PARAMETER_NAMES if "_temp_" not in n}
    return dataclasses.replace(cal, sd=sd)


def compare(traj, ref, t_from: float) -> dict:
    """Errors of a trajectory against the unit's solution, raw and in units of the unit's sigma."""
    from bins500_graph.evaluate import navigation_errors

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
    return out


def main() -> int:
    from bins500_graph.io.onav import installed_drives

    drives = installed_drives()
    if not drives:
        print("skipped: onavdata is not installed (pip install -e '.[onav]')")
        return 0
    from bins500_graph.calibrate import calibrate
    from bins500_graph.calibration_file import calibration_from_dict
    from bins500_graph.config import load_config
    from bins500_graph.io.mcap_format import read_recording

    import pandas as pd

    OUT.mkdir(parents=True, exist_ok=True)
    work = Path(os.environ.get("TMPDIR", "/tmp")) / "bins500_bench_onav"
    work.mkdir(parents=True, exist_ok=True)
    cfg = load_config(CONFIG)
    results = {}
    for name in drives:
        rec_path, ref_path = work / f"{name}.mcap", work / f"{name}.reference.parquet"
        t0 = time.perf_counter()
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
                         "solver": run.smoothed.info.get("solver")}
        print(name, json.dumps(results[name]["smoothed"]), flush=True)
    (OUT / "onav.json").write_text(json.dumps(results, indent=2, default=str) + "\n")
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
             "reference = the unit's INS/GNSS solution in navigation mode (InsMode 4) with its stated sigma", ""]
    for name in names:
        d = r[name]
        lines += [f"## {name}", "",
                  f"{d['duration_s']:.0f} s, {d['gnss_epochs']} GNSS epochs; navigation from {d['t_nav_start_s']:.0f} s "
                  f"({(d['alignment'] or {}).get('kind', '?')} alignment); calibrate {d['calibrate_s']:.0f} s, LM "
                  f"{(d['solver'] or {}).get('iterations')} iterations.", "",
                  "| solution | horizontal: RMS / median / 95 % | unit's sd (median) | median err/sd | within 3 sd | "
                  "roll RMS (err/sd RMS) | pitch RMS (err/sd RMS) | heading RMS (err/sd RMS) | unit's sd roll/pitch/heading |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for sol in ("forward", "smoothed"):
            c = d[sol]
            lines.append(
                f"| {sol} | {c['pos_h_rms_m']:.2f} / {c['pos_h_median_m']:.2f} / {c['pos_h_p95_m']:.2f} m | "
                f"{c['sd_h_unit_median_m']:.2f} m | {c['pos_h_over_sd_median']:.2f} | {100 * c['pos_h_within_3sd']:.0f} % | "
                f"{c['roll_rms_deg']:.3f} deg ({c['roll_over_sd_rms']:.1f}) | {c['pitch_rms_deg']:.3f} deg "
                f"({c['pitch_over_sd_rms']:.1f}) | {c['heading_rms_deg']:.3f} deg ({c['heading_over_sd_rms']:.1f}) | "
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
        lines += ["", "Biases of a MEMS unit change from one switch-on to the next (turn-on repeatability), so "
                      "agreement within the posterior sigma is expected only for the part the unit keeps between "
                      "runs; the two drives are a month apart and the 2021-03-29 drive is 156 s long, most of it "
                      "before the in-motion heading alignment, so its sigmas are wide."]
    (OUT / "onav.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT / 'onav.md'}")


if __name__ == "__main__":
    raise SystemExit(main())
