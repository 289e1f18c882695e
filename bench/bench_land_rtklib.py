"""Land-vehicle aiding on the real rtklib-drive-0708 car drive: the forward 15 s outage metric with the
non-holonomic constraint on and off (issue 16 item 1).

Usage::

    .venv/bin/python bench/bench_land_rtklib.py [--data ../shared/data/rtklib-drive-0708] [--smoother]

1. ``bins500 import rtklib ... --installation calib/installations/rtklib-drive-0708.yaml`` (``vehicle: land``;
   the reference point, the rear-axle centre, is not given: the constraint takes the IMU origin with its
   sigma widened by ``|omega| filter.nhc.unknown_ref_lever_m``);
2. ``bins500 evaluate REC --config CFG --outage 15 --period 60 [--no-smoother]`` for two configurations:
   ``bench/rtklib_filter.yaml`` (the tuned noise of ``bench/bench_real_rtklib.py``) with ``filter.nhc.enabled``
   ``false`` and ``auto`` (on: the installation says land), everything else equal; the reference is the RTK
   fixes cut out (no truth).

Writes ``bench/out/land_rtklib.md`` and ``bench/out/land_rtklib.json``.  Skips (exit 0, no output) when the
data folder is absent.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import yaml

from bins500_graph.base.files import atomic_write_text
from _machine import machine  # noqa: E402 (bench/ is on sys.path)

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OUT = HERE / "out"
BINS500 = str(Path(sys.executable).with_name("bins500"))
CONFIG = HERE / "rtklib_filter.yaml"
INSTALLATION = ROOT / "calib" / "installations" / "rtklib-drive-0708.yaml"
VARIANTS = {"nhc off": {"enabled": False}, "nhc on": {"enabled": "auto"}}


def bins500(*args: str) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run([BINS500, *args], cwd=ROOT, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"bins500 {' '.join(args)} failed: {proc.stderr.strip()[-800:]}")
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "rtklib-drive-0708"))
    ap.add_argument("--smoother", action="store_true", help="also the smoothed half (slow)")
    ap.add_argument("--outage", type=float, default=15.0)
    ap.add_argument("--period", type=float, default=60.0)
    args = ap.parse_args(argv)
    d = Path(args.data)
    if not (d / "imu_1934.csv").exists():
        print(f"skip: {d} not found")
        return 0
    OUT.mkdir(exist_ok=True)
    rec_path = OUT / "land_rtklib.mcap"
    t_import = bins500("import", "rtklib", "--imu", str(d / "imu_1934.csv"), "--imu-tag", str(d / "imu_1934.csv.tag"),
                       "--gnss", str(d / "gnss_1934_sf.pos"), "--installation", str(INSTALLATION), "-o",
                       str(rec_path), "--force")
    base = yaml.safe_load(CONFIG.read_text())
    rows = {}
    for name, nhc in VARIANTS.items():
        cfg = json.loads(json.dumps(base))
        cfg.setdefault("filter", {})["nhc"] = dict(nhc)
        slug = name.replace(" ", "_")
        cfg_path = OUT / f"land_rtklib_{slug}.yaml"
        cfg_path.write_text(yaml.safe_dump(cfg, sort_keys=False))
        run = OUT / f"land_rtklib_{slug}"
        if run.exists():
            shutil.rmtree(run)
        wall = bins500("evaluate", str(rec_path), "--config", str(cfg_path), "--outage", f"{args.outage:g}",
                       "--period", f"{args.period:g}", "--out", str(run),
                       *(() if args.smoother else ("--no-smoother",)))
        summary = json.loads((run / "summary.json").read_text())
        rows[name] = {"config": str(cfg_path.relative_to(ROOT)), "wall_s": wall, "forward": summary["forward"],
                      "smoothed": summary["smoothed"], "flags": summary["flags"]["forward"]["by_kind"]}
        print(name, json.dumps(summary["forward"]), flush=True)
    result = {"machine": machine(), "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
              "import_s": t_import, "outage_s": args.outage, "period_s": args.period, "variants": rows}
    atomic_write_text(OUT / "land_rtklib.json", json.dumps(result, indent=2, default=str))
    key = f"{args.outage:g}"
    lines = ["# Land-vehicle aiding on the real rtklib drive (NHC on vs off)", "",
             f"`.venv/bin/python bench/bench_land_rtklib.py` ({result['date']}); forward {key} s outages every "
             f"{args.period:g} s against the cut-out RTK fixes; filter told bench/rtklib_filter.yaml (noise tuned "
             "on this drive), own in-motion alignment.", "",
             "| variant | forward outage metric [m] | forward GNSS-aided horizontal RMS [m] | wall [s] |",
             "| --- | --- | --- | --- |"]
    for name, r in rows.items():
        f = r["forward"] or {}
        out = (f.get("outage") or {}).get(key)
        lines.append(f"| {name} | {out if out is None else f'{out:.2f}'} | "
                     f"{f.get('pos_rms_h_m') if f.get('pos_rms_h_m') is None else format(f['pos_rms_h_m'], '.3f')} "
                     f"| {r['wall_s']:.0f} |")
    atomic_write_text(OUT / "land_rtklib.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
