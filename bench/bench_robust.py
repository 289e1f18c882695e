"""Robustness on real drives with the DEFAULT configuration (issue 16, items 4-5): no hand tuning.

Usage::

    .venv/bin/python bench/bench_robust.py [--label after] [--data ../shared/data/rtklib-drive-0708]
    PYTHONPATH=/path/to/an/older/tree python bench/bench_robust.py --label before   # the same on older code

1. rtklib-drive-0708 (low-cost MEMS, RTK at 4 Hz): ``bins500 import rtklib ... --installation
   calib/installations/rtklib-drive-0708.yaml``, then in-process ``run_forward(rec, load_config())``: the
   package defaults (FOG noise: the filter is told a unit 50x better than this one), plus the variants in
   ``RTKLIB_VARIANTS``.  Forward GNSS-aided horizontal RMS at the antenna against every RTK fix from 60 s
   after the navigation start (max: from the start), the 15 s outage metric (RMS over the outages, every
   60 s from the navigation start, of the maximum horizontal error inside each, against the cut-out fixes),
   GNSS position updates rejected / inflated, re-initialisations and non-finite resets.
2. onavdata HGuide n380 hill drive: ``bins500 import onav --drive 2021-04-27C-car-hill-drive --installation
   calib/installations/onav-n380-car.yaml --reference REF``, default configuration, in-motion alignment (the
   drive has no standstill long enough for a static one): the heading error against the unit's own
   INS/GNSS solution at the alignment, 10 s and 60 s after it, and its RMS while moving (GNSS speed > 2
   m/s) from 30 s after the start; the heading sigma we claim at those times.

Writes ``bench/out/robust_<label>.json`` and prints one line per case; skips a drive whose data is absent.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from bins500_graph.base.files import atomic_write_text
from bins500_graph.config import load_config
from bins500_graph.evaluation.outage import gnss_mask, outage_windows, rms
from bins500_graph.filter.forward import run_forward
from bins500_graph.io.mcap import read_recording

from bench_kfgins import _antenna_errors_vs_fixes, _ours_solution, _window_max  # noqa: E402 (bench/ on sys.path)
from _machine import machine  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OUT = HERE / "out"
OUTAGE_S, PERIOD_S = 15.0, 60.0
AIDED_SETTLE_S = 60.0
MOVING_MPS = 2.0
TUNED = HERE / "rtklib_filter.yaml"
#: name -> (configuration file or None = the package defaults, overrides); the tuned ones as bench_kfgins.py
#: runs them (positions only)
RTKLIB_VARIANTS = (("default", None, {}),
                   ("default, prefilter off", None, {"prefilter": {"enabled": False}}),
                   ("tuned", TUNED, {"filter": {"gnss": {"use_velocity": False}}}),
                   ("tuned, prefilter off", TUNED, {"filter": {"gnss": {"use_velocity": False}},
                                                    "prefilter": {"enabled": False}}))


def _bins500(*args: str) -> None:
    proc = subprocess.run([sys.executable, "-m", "bins500_graph.cli.app", *args], cwd=ROOT, capture_output=True,
                          text=True)  # the package on sys.path (PYTHONPATH: an older tree)
    if proc.returncode != 0:
        raise SystemExit(f"bins500 {' '.join(args)} failed: {proc.stderr.strip()[-800:]}")


def _counts(res) -> dict:
    inn = res.innovations
    g = inn[inn["kind"] == "gnss_pos"] if len(inn) else inn
    st = g["status"].value_counts().to_dict() if len(g) else {}
    events = res.info.get("reinit") or []
    return {"gnss_pos_updates": int(len(g)), "rejected": int(st.get("rejected", 0)),
            "inflated": int(st.get("inflated", 0)),
            "reinit": sum(1 for e in events if e.get("kind") == "reinit"),
            "nonfinite_reset": sum(1 for e in events if e.get("kind") == "nonfinite_reset"),
            "prefilter_faults": {k: int(v) for k, v in (res.info.get("prefilter_faults") or {}).items() if v}}


def rtklib(data: Path, work: Path, only: list[str] | None = None) -> dict:
    rec_path = work / "drive0708.mcap"
    _bins500("import", "rtklib", "--imu", str(data / "imu_1934.csv"), "--imu-tag", str(data / "imu_1934.csv.tag"),
             "--gnss", str(data / "gnss_1934_sf.pos"), "--installation",
             str(ROOT / "calib" / "installations" / "rtklib-drive-0708.yaml"), "-o", str(rec_path), "--force")
    rec = read_recording(rec_path)
    lever_b = np.asarray(rec.meta.installation.lever_imu_to_ant_b, float)
    out = {}
    for name, path, over in RTKLIB_VARIANTS:
        if only and name not in only:
            continue
        cfg = load_config(path, overrides=over) if over else load_config(path)
        row: dict = {"config": str(path.relative_to(ROOT)) if path else "package defaults", "overrides": over}
        try:
            t0 = time.perf_counter()
            res = run_forward(rec, cfg)
            row["wall_s"] = time.perf_counter() - t0
            t_nav, t_end = res.t_nav_start_s, float(rec.imu.index[-1])
            windows = outage_windows(t_nav, t_end, OUTAGE_S, PERIOD_S)
            res_o = run_forward(rec, cfg, gnss_mask=gnss_mask(rec.gnss.index.to_numpy(float), windows))
        except Exception as exc:  # a refusal is a result
            row["error"] = f"{type(exc).__name__}: {exc}"
            out[name] = row
            print(f"rtklib {name}: {row['error']}", flush=True)
            continue
        e = _antenna_errors_vs_fixes(_ours_solution(res), rec.gnss, lever_b)
        e = e[e.index > t_nav]
        late = e[e.index > t_nav + AIDED_SETTLE_S]
        e_o = _antenna_errors_vs_fixes(_ours_solution(res_o), rec.gnss, lever_b)
        maxima = _window_max(e_o.index.to_numpy(), e_o["pos_h"].to_numpy(), windows)
        row.update({"t_nav_start_s": t_nav, "alignment": res.info.get("alignment", {}).get("kind"),
                    "aided_rms_h_m": rms(late["pos_h"]), "aided_max_h_m": float(e["pos_h"].max()),
                    "outage_15_m": rms(maxima), "outage_15_max_m": maxima, **_counts(res),
                    "outage_run": _counts(res_o)})
        out[name] = row
        print(f"rtklib {name}: aided RMS {row['aided_rms_h_m']:.3f} m (max {row['aided_max_h_m']:.2f}), 15 s "
              f"{row['outage_15_m']:.3f} m; rejected {row['rejected']} of {row['gnss_pos_updates']}, inflated "
              f"{row['inflated']}, reinit {row['reinit']}, nonfinite {row['nonfinite_reset']}; "
              f"prefilter {row['prefilter_faults']}", flush=True)
    return out


def onav_hill(work: Path) -> dict | None:
    try:
        from bins500_graph.io.importers.onav import installed_drives
    except ImportError:
        return None
    name = "2021-04-27C-car-hill-drive"
    if name not in installed_drives():
        return None
    from bins500_graph.base.transform import wrap_angle

    rec_path, ref_path = work / f"{name}.mcap", work / f"{name}.reference.parquet"
    _bins500("import", "onav", "--drive", name, "--installation",
             str(ROOT / "calib" / "installations" / "onav-n380-car.yaml"), "--reference", str(ref_path),
             "-o", str(rec_path), "--force")
    rec = read_recording(rec_path)
    ref = pd.read_parquet(ref_path)
    t0 = time.perf_counter()
    res = run_forward(rec, load_config(None))
    wall = time.perf_counter() - t0
    traj = res.trajectory
    t_nav = res.t_nav_start_s
    tr = traj[traj.index > t_nav]
    t = tr.index.to_numpy(float)
    tt = ref.index.to_numpy(float)
    h_ref = np.interp(t, tt, np.unwrap(ref["heading"].to_numpy(float)))
    d = wrap_angle(tr["heading"].to_numpy(float) - h_ref)
    sd = tr["sd_att_d"].to_numpy(float)
    g = rec.gnss
    speed = np.interp(t, g.index.to_numpy(float), np.hypot(g["vel_n"].to_numpy(float), g["vel_e"].to_numpy(float)))
    moving = (speed > MOVING_MPS) & (t > t_nav + 30.0)

    def at(dt):
        i = min(int(np.searchsorted(t, t_nav + dt)), len(t) - 1)
        return {"t_s": float(t[i]), "heading_err_deg": float(np.degrees(d[i])), "sd_deg": float(np.degrees(sd[i]))}

    row = {"t_nav_start_s": t_nav, "alignment": {k: v for k, v in (res.info.get("alignment") or {}).items()
                                                   if isinstance(v, (int, float, str))},
           "wall_s": wall, "at_alignment": at(0.0), "after_10s": at(10.0), "after_60s": at(60.0),
           "moving_rms_deg": float(np.degrees(np.sqrt(np.mean(d[moving] ** 2)))),
           "moving_max_deg": float(np.degrees(np.max(np.abs(d[moving])))),
           "moving_within_3sd": float(np.mean(np.abs(d[moving]) < 3.0 * sd[moving])), **_counts(res)}
    print(f"onav {name}: alignment {row['alignment'].get('kind')} at {t_nav:.1f} s; heading error at it "
          f"{row['at_alignment']['heading_err_deg']:+.2f} deg (sd {row['at_alignment']['sd_deg']:.2f}), +10 s "
          f"{row['after_10s']['heading_err_deg']:+.2f} (sd {row['after_10s']['sd_deg']:.2f}), +60 s "
          f"{row['after_60s']['heading_err_deg']:+.2f} (sd {row['after_60s']['sd_deg']:.2f}); moving RMS "
          f"{row['moving_rms_deg']:.2f} deg, max {row['moving_max_deg']:.2f}, within 3 sd "
          f"{100 * row['moving_within_3sd']:.0f} %; rejected {row['rejected']}, reinit {row['reinit']}", flush=True)
    return {name: row}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--label", default="after")
    p.add_argument("--data", type=Path, default=Path("/work/shared/data/rtklib-drive-0708"))
    p.add_argument("--only", choices=("rtklib", "onav"))
    p.add_argument("--variant", action="append", help="rtklib variants to run (default: all)")
    args = p.parse_args()
    work = Path(os.environ.get("TMPDIR", "/tmp")) / f"bins500_bench_robust_{args.label}"
    work.mkdir(parents=True, exist_ok=True)
    OUT.mkdir(parents=True, exist_ok=True)
    result = {"label": args.label, "machine": machine(), "package": str(Path(sys.modules["bins500_graph"].__file__).parent)}
    if args.only in (None, "rtklib") and (args.data / "imu_1934.csv").exists():
        result["rtklib-drive-0708"] = rtklib(args.data, work, args.variant)
    if args.only in (None, "onav"):
        result["onav"] = onav_hill(work)
    tag = "" if not args.variant and not args.only else "_" + (args.only or "") + "_".join(
        v.replace(", ", "_").replace(" ", "_") for v in (args.variant or []))
    atomic_write_text(OUT / f"robust_{args.label}{tag}.json", json.dumps(result, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
