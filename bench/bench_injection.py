"""Calibration recovery on real IMU streams with a known answer: inject, calibrate, compare (issue 17).

Usage::

    .venv/bin/python bench/bench_injection.py [--drives rtklib,onav] [--work DIR]

Nobody knows the true calibration of a real unit, but a known *change* of it can be made exactly:
``bins500 inject`` applies ``raw' = (I + E_c) raw + b_c h`` to the raw increments
(:mod:`bins500_graph.calibration.inject`), which is the sensor model of a unit whose calibration is the
composition (J2).  For each drive: calibrate the original recording and the injected one with the same
factory file and configuration (in-process: :func:`bins500_graph.calibration.pipeline.calibrate`), then
:func:`~bins500_graph.calibration.inject.recovery_table`: each parameter the gate passes must have moved by
what (J2) says within 3 sigma of its reported sd; the others must be reported not observable.

Drives (read in place, never copied): the real rtklib car drive (MEMS IMU, RTK at 4 Hz;
``../shared/data/rtklib-drive-0708``, imported with its installation file, calibrated with
``bench/rtklib_filter.yaml``) and the two HGuide n380 drives of PyPI ``onavdata`` 0.2.5 (extra ``onav``;
``bench/onav_filter.yaml``).  The injected change per drive is about one prior sigma of each injected
parameter (the priors the drive's configuration gives the smoother), against the sign of the drive's own
first-run estimate (the gate refuses a correction more than 3 sigma outside the prior as implausible).

Writes ``bench/out/injection.md`` and ``bench/out/injection.json``; drives whose data are absent are skipped.
"""

from __future__ import annotations

import argparse
import dataclasses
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
RTKLIB_DATA = ROOT.parent / "shared" / "data" / "rtklib-drive-0708"
#: parameters injected on every drive, as a fraction of the drive's prior sigma for each
INJECT = ("gyro_bias_x_dph", "gyro_bias_z_dph", "gyro_scale_z_ppm", "accel_bias_x_mg", "accel_scale_y_ppm",
          "gyro_misalign_xz_arcsec", "accel_misalign_xy_arcsec")
FRACTION_OF_PRIOR = 1.0
PRIOR_KEYS = {"gyro_bias": "gyro_bias_sd_dph", "accel_bias": "accel_bias_sd_mg", "gyro_scale": "gyro_scale_sd_ppm",
              "accel_scale": "accel_scale_sd_ppm", "gyro_misalign": "gyro_misalign_sd_arcsec",
              "accel_misalign": "accel_misalign_sd_arcsec"}


def bins500(*args: str) -> None:
    proc = subprocess.run([BINS500, *args], cwd=ROOT, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"bins500 {' '.join(args)} failed: {proc.stderr.strip()[-800:]}")


def factory_with_priors(rec, cfg):
    """The importer's identity snapshot with the config's smoother priors as its sigmas."""
    from bins500_graph.calibration.file import PARAMETER_NAMES, calibration_from_dict

    p = cfg["smoother"]["prior"]
    cal = calibration_from_dict(rec.meta.factory_calibration)
    sd = {n: float(p[PRIOR_KEYS["_".join(n.split("_")[:2])]]) for n in PARAMETER_NAMES if "_temp_" not in n}
    return dataclasses.replace(cal, sd=sd)


def drives(work: Path, which: set[str]) -> list[tuple[str, Path, Path]]:
    """(name, recording, config) of the drives present on this machine (imported into ``work``)."""
    out = []
    if "rtklib" in which and (RTKLIB_DATA / "imu_1934.csv").exists():
        path = work / "rtklib-drive-0708.mcap"
        if not path.exists():
            bins500("import", "rtklib", "--imu", str(RTKLIB_DATA / "imu_1934.csv"), "--imu-tag",
                    str(RTKLIB_DATA / "imu_1934.csv.tag"), "--gnss", str(RTKLIB_DATA / "gnss_1934_sf.pos"),
                    "--installation", str(ROOT / "calib" / "installations" / "rtklib-drive-0708.yaml"),
                    "-o", str(path))
        out.append(("rtklib-drive-0708", path, HERE / "rtklib_filter.yaml"))
    if "onav" in which:
        try:
            from bins500_graph.io.importers.onav import installed_drives
            names = installed_drives()
        except Exception as exc:  # noqa: BLE001 - the optional extra is absent
            print(f"onav drives skipped: {exc}")
            names = []
        for name in names:
            path = work / f"onav-{name}.mcap"
            if not path.exists():
                bins500("import", "onav", "--drive", name, "--installation",
                        str(ROOT / "calib" / "installations" / "onav-n380-car.yaml"), "-o", str(path))
            out.append((f"onav-{name}", path, HERE / "onav_filter.yaml"))
    return out


def one_drive(name: str, path: Path, config: Path) -> dict:
    from bins500_graph.calibration.file import flat_parameters
    from bins500_graph.calibration.inject import change_from_flat, inject, recovery_table
    from bins500_graph.calibration.pipeline import calibrate
    from bins500_graph.config import load_config
    from bins500_graph.io.mcap import read_recording

    rec = read_recording(path)
    cfg = load_config(config)
    factory = factory_with_priors(rec, cfg)
    t0, c0 = time.perf_counter(), time.process_time()
    run0 = calibrate(rec, factory, cfg)
    first = flat_parameters(run0.refined)
    base = flat_parameters(factory)
    values = {}
    for n in INJECT:
        sd = factory.sd[n]
        sign = -np.sign(first[n] - base[n]) if first[n] != base[n] else 1.0
        values[n] = float(sign * FRACTION_OF_PRIOR * sd)
    change = change_from_flat(values)
    run1 = calibrate(inject(rec, change), factory, cfg)
    table = recovery_table(run0.table, run1.table, change, run0.refined)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    obs_inj = table[(table["injected"] != 0.0) & table["observable_after"]]
    obs_all = table[table["observable_after"]]
    return {"drive": name, "recording": str(path), "config": str(config), "wall_s": wall, "cpu_s": cpu,
            "injected": values, "n_observable": int(len(obs_all)),
            "n_injected_observable": int(len(obs_inj)), "n_injected_recovered": int(obs_inj["recovered"].sum()),
            "n_observable_recovered": int(obs_all["recovered"].sum()),
            "table": json.loads(table.reset_index().to_json(orient="records"))}


def report(results: list[dict], command: str) -> str:
    lines = ["# Calibration recovery on real IMU streams: injected against recovered", "",
             f"- date: {datetime.now(timezone.utc).isoformat(timespec='seconds')}", f"- machine: {machine()}",
             f"- command: `{command}`",
             "- each drive calibrated twice with the same factory file and configuration: as recorded and with the "
             "change below injected into its raw increments (`bins500 inject`); `moved` = refined(injected) - "
             "refined(original), `expected` = what the injected calibration (J2) moves it by, z = (moved - "
             "expected) / sd; a parameter is recovered when the gate passes it and |z| <= 3",
             "- told: the drive's configuration file (`bench/rtklib_filter.yaml`, `bench/onav_filter.yaml`) over "
             "the package defaults of this commit, the factory file's sigmas from that configuration's smoother "
             "priors; own alignment (in-motion on these drives), no truth anywhere (real drives)", ""]
    total_inj = total_rec = 0
    for r in results:
        total_inj += r["n_injected_observable"]
        total_rec += r["n_injected_recovered"]
        lines += [f"## {r['drive']}", "",
                  f"{r['n_observable']} parameters observable; {r['n_injected_recovered']} of "
                  f"{r['n_injected_observable']} observable injected parameters recovered within 3 sigma "
                  f"({r['n_observable_recovered']} of {r['n_observable']} observable parameters agree with (J2)); "
                  f"two calibrate runs {r['wall_s']:.0f} s wall, {r.get('cpu_s', float('nan')):.0f} s CPU "
                  "(process time of this process; the machine was shared).", "",
                  "| parameter | injected | expected move | moved | sd | z | verdict |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]
        for row in r["table"]:
            if row["injected"] == 0.0 and not row["observable_after"]:
                continue
            z = "" if row["z"] is None else f"{row['z']:+.2f}"
            lines.append(f"| {row['parameter']} | {row['injected']:+.4g} | {row['expected_move']:+.4g} | "
                         f"{row['moved']:+.4g} | {row['sd'] if row['sd'] is not None else float('nan'):.3g} | "
                         f"{z} | {row['verdict']} |")
        lines.append("")
    share = total_rec / total_inj if total_inj else float("nan")
    lines.insert(6, f"- **over the drives: {total_rec} of {total_inj} observable injected parameters recovered "
                    f"({100 * share:.0f} %)**")
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drives", default="rtklib,onav")
    parser.add_argument("--work", type=Path, default=Path(os.environ.get("TMPDIR", "/tmp")) / "bins500_bench_injection")
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    found = drives(args.work, set(args.drives.split(",")))
    if not found:
        print("skipped: no drive data on this machine")
        return 0
    results = []
    for name, path, config in found:
        print(f"{name}: calibrate, inject, calibrate ...", flush=True)
        results.append(one_drive(name, path, config))
        print(f"  {results[-1]['n_injected_recovered']} of {results[-1]['n_injected_observable']} observable "
              f"injected parameters recovered", flush=True)
    OUT.mkdir(exist_ok=True)
    command = "python bench/bench_injection.py" + (f" --drives {args.drives}" if args.drives != "rtklib,onav" else "")
    atomic_write_text(OUT / "injection.json", json.dumps(results, indent=2, default=float) + "\n")
    atomic_write_text(OUT / "injection.md", report(results, command))
    print((OUT / "injection.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
