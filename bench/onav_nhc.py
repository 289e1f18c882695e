"""The non-holonomic constraint on the HGuide n380 drives: forward filter with it off and on, against the unit's
own solution.

Usage::

    .venv/bin/python bench/bench_onav.py              # imports the drives into $TMPDIR/bins500_bench_onav once
    .venv/bin/python bench/onav_nhc.py [--config bench/onav_filter.yaml] [--tune auto]   # default: package defaults

For each drive (``NAME.mcap`` and ``NAME.reference.parquet`` from ``bench_onav.py``), :func:`run_forward` with
the configuration (with ``--tune auto``: the noise identified from the drive's standstills, as ``bins500 evaluate
--tune auto``) and ``filter.nhc.enabled`` false / auto (auto: on, the installation says ``vehicle: land``);
from 30 s after the navigation start (the first ``ins_gnss`` row): horizontal RMS against the unit's position,
heading RMS against the unit's heading over all rows and while moving (the unit's ground speed above 1 m/s),
the GNSS position updates taken (of the fixes after the navigation start) and the re-initialisations.
Prints a Markdown table; writes nothing.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

SETTLE_S = 30.0
MOVING_SPEED_MPS = 1.0


def measure(rec, ref, config) -> dict:
    from bins500_graph.base.earth import radii
    from bins500_graph.base.transform import wrap_angle
    from bins500_graph.filter.forward import run_forward

    c0 = time.process_time()
    res = run_forward(rec, config)
    cpu = time.process_time() - c0
    tr = res.trajectory
    nav = tr[tr["mode"] == "ins_gnss"]
    tr = tr[tr.index > float(nav.index[0]) + SETTLE_S]
    t, tt = tr.index.to_numpy(float), ref.index.to_numpy(float)
    lat = np.interp(t, tt, ref["lat"].to_numpy(float))
    lon = np.interp(t, tt, ref["lon"].to_numpy(float))
    r_n, r_e = radii(lat)
    dn = (tr["lat"].to_numpy(float) - lat) * r_n
    de = (tr["lon"].to_numpy(float) - lon) * r_e * np.cos(lat)
    dh = wrap_angle(tr["heading"].to_numpy(float) - np.interp(t, tt, np.unwrap(ref["heading"].to_numpy(float))))
    speed = np.hypot(np.interp(t, tt, ref["vel_n"].to_numpy(float)), np.interp(t, tt, ref["vel_e"].to_numpy(float)))
    moving = speed > MOVING_SPEED_MPS
    kinds = res.innovations["kind"].value_counts()
    fixes = int((rec.gnss.index.to_numpy(float) > res.t_nav_start_s).sum())
    return {"pos_h_rms_m": float(np.sqrt(np.mean(dn ** 2 + de ** 2))),
            "heading_rms_deg": float(np.degrees(np.sqrt(np.mean(dh ** 2)))),
            "heading_moving_rms_deg": float(np.degrees(np.sqrt(np.mean(dh[moving] ** 2)))),
            "gnss_pos": int(kinds.get("gnss_pos", 0)), "fixes": fixes, "nhc": int(kinds.get("nhc", 0)),
            "reinit": len(res.info.get("reinit", [])), "cpu_s": cpu}


def main() -> int:
    import logging

    import pandas as pd

    from bins500_graph.cli.commands.tuning import apply_tune
    from bins500_graph.config import load_config
    from bins500_graph.io.mcap import read_recording

    logging.disable(logging.WARNING)
    args = sys.argv[1:]
    cfg_path = args[args.index("--config") + 1] if "--config" in args else None
    tune = args[args.index("--tune") + 1] if "--tune" in args else None
    work = Path(os.environ.get("TMPDIR", "/tmp")) / "bins500_bench_onav"
    drives = sorted(p.name[:-len(".mcap")] for p in work.glob("*.mcap"))
    if not drives:
        print(f"skipped: no recordings in {work} (run bench/bench_onav.py first)")
        return 0
    print(f"configuration: {cfg_path or 'package defaults'}{' --tune ' + tune if tune else ''}; from the navigation start + {SETTLE_S:g} s; moving: the "
          f"unit's ground speed > {MOVING_SPEED_MPS:g} m/s\n")
    print("| drive | NHC | horizontal RMS [m] | heading RMS [deg] | heading RMS moving [deg] | GNSS position updates "
          "/ fixes | NHC updates | re-initialisations | CPU [s] |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name in drives:
        rec = read_recording(work / f"{name}.mcap")
        ref = pd.read_parquet(work / f"{name}.reference.parquet")
        for nhc in (False, "auto"):
            cfg = load_config(cfg_path, overrides={"filter": {"nhc": {"enabled": nhc}, "tune": tune}})
            if tune:
                cfg, _ = apply_tune(rec, cfg)
            m = measure(rec, ref, cfg)
            print(f"| {name[:10]} | {'on' if nhc else 'off'} | {m['pos_h_rms_m']:.2f} | {m['heading_rms_deg']:.2f} | "
                  f"{m['heading_moving_rms_deg']:.2f} | {m['gnss_pos']} / {m['fixes']} | {m['nhc']} | {m['reinit']} | "
                  f"{m['cpu_s']:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
