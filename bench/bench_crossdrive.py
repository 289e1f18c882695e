"""Cross-drive calibration on the two HGuide n380 car drives of PyPI ``onavdata`` 0.2.5 (issue 17, item 2).

Usage::

    .venv/bin/python bench/bench_crossdrive.py [--work DIR]   # needs: pip install onavdata==0.2.5

The product's promise is that the refined calibration of one drive makes the *next* drive of the same unit
navigate better.  Both n380 drives are the same unit, so: calibrate on drive A
(:func:`bins500_graph.calibration.pipeline.calibrate` with ``bench/onav_filter.yaml`` and the importer's
identity snapshot carrying the smoother priors as its sigmas, as ``bench/bench_onav.py``), then replay drive
B with the forward filter, once with that factory file and once with A's refined file; both directions.

The replay on B, per calibration file:

- the outage protocol of the forward filter (:func:`bins500_graph.evaluation.protocol.evaluate`, forward
  half; 10 s outages every 30 s and 30 s every 90 s, three shifted patterns each) judged **against GNSS** (the
  cut-out fixes; single-point, 0.5-1.2 m sigma) and **against the unit's own INS/GNSS solution** (attached
  as the recording's reference trajectory: ``bins500 import onav --reference``);
- the GNSS-aided forward run against the unit's solution (``bench_onav.compare``: horizontal and heading RMS
  from the navigation start + 30 s).

Two ways the filter is told about the file (``filter.prior.use_calibration_sd``): ``config`` keeps the
configuration's priors (150 deg/h gyro bias ...) whatever the file says, so the file moves only the starting
point; ``file`` takes the file's sigmas, i.e. the refined parameters' posterior sds from drive A (the
operational meaning of a refined calibration).  Nothing here was told the answer: there is no truth, the
noise values are the configuration's (datasheet class, inflated for the car mount), the alignment is our own.

Writes ``bench/out/crossdrive.md`` and ``bench/out/crossdrive.json``; skips (exit 0) without onavdata.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from bins500_graph.base.files import atomic_write_text  # noqa: E402
from _machine import machine  # noqa: E402 (bench/ is on sys.path)
from bench_onav import BINS500, CONFIG, INSTALLATION, OUT, ROOT, SETTLE_S, compare, factory_with_priors  # noqa: E402
OUTAGES_S = (5.0, 10.0, 30.0)  # the short drive navigates about 60 s: 30 s outages leave it no window
PERIOD_FACTOR = 3.0
SHORT = {"2021-03-29-automotive-stoplight-to-stoplight": "2021-03-29 (156 s)",
         "2021-04-27C-car-hill-drive": "2021-04-27 (691 s)"}


def import_drive(name: str, work: Path) -> tuple[Path, Path]:
    rec_path, ref_path = work / f"{name}.mcap", work / f"{name}.reference.parquet"
    if not (rec_path.exists() and ref_path.exists()):
        proc = subprocess.run([BINS500, "import", "onav", "--drive", name, "--installation", str(INSTALLATION),
                               "--reference", str(ref_path), "-o", str(rec_path), "--force"], cwd=ROOT,
                              capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(proc.stderr)
    return rec_path, ref_path


def replay(rec, rec_ref, ref, cfg, cal) -> dict:
    """The forward replay of one drive with one calibration file: outage protocol vs GNSS and vs the unit's
    solution, and the GNSS-aided run against the unit's solution."""
    from bins500_graph.evaluation.protocol import evaluate

    out = {"outage_vs_gnss": {}, "outage_vs_unit": {}}
    for length in OUTAGES_S:
        key = f"{length:g}"
        g = evaluate(rec, cfg, cal, outage_s=length, period_s=PERIOD_FACTOR * length)
        u = evaluate(rec_ref, cfg, cal, outage_s=length, period_s=PERIOD_FACTOR * length)
        assert g["reference"] == "gnss" and u["reference"] == "reference", (g["reference"], u["reference"])
        out["outage_vs_gnss"][key] = g["forward"]["outage"][key]
        out["outage_vs_unit"][key] = u["forward"]["outage"][key]
        out.setdefault("n_outages", {})[key] = len(g["details"][key]["max_h_error_m"])
        base = g["result"]
    out["aided_vs_gnss_pos_rms_h_m"] = g["forward"]["pos_rms_h_m"]
    out["aided_vs_unit"] = compare(base.trajectory, ref, base.t_nav_start_s + SETTLE_S)
    out["t_nav_start_s"] = base.t_nav_start_s
    return out


def one_direction(a: str, b: str, recs: dict, cfgs: dict) -> dict:
    from bins500_graph.calibration.file import flat_parameters
    from bins500_graph.calibration.pipeline import calibrate

    rec_a = recs[a]["rec"]
    cfg = cfgs["config"]
    t0 = time.perf_counter()
    run = calibrate(rec_a, factory_with_priors(rec_a, cfg), cfg)
    t_cal = time.perf_counter() - t0
    tab = run.table
    refined_on_a = {n: {"correction": float(tab.loc[n, "correction"]), "sd": float(tab.loc[n, "posterior_sd"]),
                        "observable": bool(run.verdicts[n].observable), "reason": str(run.verdicts[n].reason)}
                    for n in tab.index if np.isfinite(tab.loc[n, "correction"])}
    rec_b = recs[b]["rec"]
    factory_b = factory_with_priors(rec_b, cfg)
    # the refined file of A, given to B: its values and sds (posterior for the refined parameters, the
    # factory's elsewhere); B's own factory snapshot is the identity like A's, so nothing else differs
    refined = dataclasses.replace(run.refined, unit_serial=factory_b.unit_serial)
    moved = {n: v - flat_parameters(factory_b).get(n, 0.0) for n, v in flat_parameters(refined).items()
             if abs(v - flat_parameters(factory_b).get(n, 0.0)) > 0}
    res = {"calibrated_on": a, "replayed": b, "calibrate_s": t_cal, "refined_on_a": refined_on_a,
           "moved": moved, "replays": {}}
    for told, c in cfgs.items():
        t0 = time.perf_counter()
        res["replays"][told] = {label: replay(rec_b, recs[b]["rec_ref"], recs[b]["ref"], c, cal)
                                for label, cal in (("factory", factory_b), ("refined", refined))}
        print(f"{a} -> {b} ({told}): {time.perf_counter() - t0:.0f} s "
              + json.dumps({k: v["outage_vs_gnss"] for k, v in res["replays"][told].items()}), flush=True)
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=Path(os.environ.get("TMPDIR", "/tmp")) / "bins500_bench_crossdrive")
    ap.add_argument("--markdown-only", action="store_true", help="rewrite crossdrive.md from crossdrive.json")
    args = ap.parse_args()
    if args.markdown_only:
        write_markdown(json.loads((OUT / "crossdrive.json").read_text()))
        return 0
    from bins500_graph.io.importers.onav import installed_drives

    names = list(installed_drives())
    if len(names) != 2:
        print(f"skipped: needs the two onavdata n380 drives (found {len(names)}; pip install onavdata==0.2.5)")
        return 0
    import pandas as pd

    from bins500_graph.config import load_config
    from bins500_graph.io.mcap import read_recording
    from bins500_graph.io.reference import attach_reference

    OUT.mkdir(parents=True, exist_ok=True)
    args.work.mkdir(parents=True, exist_ok=True)
    recs = {}
    for name in names:
        rec_path, ref_path = import_drive(name, args.work)
        rec = read_recording(rec_path)
        recs[name] = {"rec": rec, "rec_ref": attach_reference(rec, ref_path), "ref": pd.read_parquet(ref_path),
                      "duration_s": rec.duration_s}
    base = load_config(CONFIG)
    cfgs = {"config": base,
            "file": load_config(CONFIG, {"filter": {"prior": {"use_calibration_sd": True}}})}
    t0 = time.perf_counter()
    a, b = names
    results = {"date": f"{datetime.now(timezone.utc):%Y-%m-%dT%H:%M:%S}+00:00", "machine": machine(),
               "load_before": os.getloadavg(), "durations_s": {n: recs[n]["duration_s"] for n in names},
               "directions": [one_direction(a, b, recs, cfgs), one_direction(b, a, recs, cfgs)]}
    results["wall_s"] = time.perf_counter() - t0
    results["load_after"] = os.getloadavg()
    atomic_write_text(OUT / "crossdrive.json", json.dumps(results, indent=2, default=str) + "\n")
    write_markdown(results)
    return 0


def _m(value) -> str:
    return f"{value:.2f} m" if value is not None and np.isfinite(value) else "no window"


def _gain(f: float, r: float) -> str:
    if f is None or r is None or not np.isfinite(f) or not np.isfinite(r) or f == 0:
        return "-"
    return f"{100.0 * (1.0 - r / f):+.0f} %"


def write_markdown(r: dict) -> None:
    lines = ["# Cross-drive calibration on the HGuide n380 pair (onavdata 0.2.5)", "",
             f"- date: {r['date']}", f"- machine: {r['machine']} (shared; load {r['load_before'][0]:.1f} before, "
             f"{r['load_after'][0]:.1f} after; wall {r['wall_s']:.0f} s)",
             "- command: `python bench/bench_crossdrive.py` (data read from the installed onavdata package)",
             "- calibrate on drive A (`calibrate()`, `bench/onav_filter.yaml`, identity factory file with the smoother "
             "priors as sigmas), replay drive B forward with B's factory file and with A's refined file",
             "- outage protocol of the forward filter: " + ", ".join(
                 f"{k} s every {PERIOD_FACTOR * float(k):g} s" for k in r["directions"][0]["replays"]["config"]["factory"]["outage_vs_gnss"]) +
             " (three shifted patterns each), RMS over the outages of the maximum horizontal error, against the cut-out "
             "GNSS fixes (single point) and against the unit's own INS/GNSS solution; aided = GNSS-aided run against "
             f"the unit's solution from the navigation start + {SETTLE_S:g} s",
             "- filter told: `config` = the configuration's priors whatever the file says "
             "(`use_calibration_sd: false`, the bench default); `file` = the file's sigmas (refined parameters: "
             "their posterior sd on drive A); own alignment (in motion, gyro bias from the first standstill), "
             "no truth anywhere", ""]
    for d in r["directions"]:
        a, b = SHORT.get(d["calibrated_on"], d["calibrated_on"]), SHORT.get(d["replayed"], d["replayed"])
        keys = list(d["replays"]["config"]["factory"]["outage_vs_gnss"])  # the outage lengths measured
        lines += [f"## Calibrated on {a}, replayed {b}", ""]
        obs = {n: e for n, e in d["refined_on_a"].items() if e["observable"]}
        lines.append(f"Refined on {a} (passed the gate), correction ± posterior sd: "
                     + (", ".join(f"{n} {e['correction']:+.4g} ± {e['sd']:.3g}" for n, e in obs.items()) or "none")
                     + f"; calibrate {d['calibrate_s']:.0f} s.")
        rejected = {n: e for n, e in d["refined_on_a"].items() if not e["observable"]}
        if rejected:
            lines.append("Kept at the factory value: " + "; ".join(
                f"{n} {e['correction']:+.4g} ± {e['sd']:.3g} ({e['reason']})" for n, e in rejected.items()) + ".")
        lines += ["", "| filter told | file | " + " | ".join(f"{k} s vs GNSS" for k in keys) + " | "
                  + " | ".join(f"{k} s vs unit" for k in keys)
                  + " | aided: horizontal RMS vs unit | aided: heading RMS vs unit |",
                  "| --- | --- | " + " | ".join(["---:"] * (2 * len(keys))) + " | ---: | ---: |"]
        for told, pair in d["replays"].items():
            for label in ("factory", "refined"):
                x = pair[label]
                cells = [_m(x["outage_vs_gnss"][k]) for k in keys] + [_m(x["outage_vs_unit"][k]) for k in keys]
                lines.append(f"| {told} | {label} | " + " | ".join(cells)
                             + f" | {x['aided_vs_unit']['pos_h_rms_m']:.2f} m | {x['aided_vs_unit']['heading_rms_deg']:.3f} deg |")
            f, g = pair["factory"], pair["refined"]
            cells = [_gain(f["outage_vs_gnss"][k], g["outage_vs_gnss"][k]) for k in keys]
            cells += [_gain(f["outage_vs_unit"][k], g["outage_vs_unit"][k]) for k in keys]
            lines.append(f"| {told} | gain | " + " | ".join(cells) + " | "
                         + _gain(f["aided_vs_unit"]["pos_h_rms_m"], g["aided_vs_unit"]["pos_h_rms_m"]) + " | "
                         + _gain(f["aided_vs_unit"]["heading_rms_deg"], g["aided_vs_unit"]["heading_rms_deg"]) + " |")
        n_out = d["replays"]["config"]["factory"]["n_outages"]
        lines += ["", "Outages per length: " + ", ".join(f"{k} s: {v}" for k, v in n_out.items())
                  + "; gain = 1 - refined / factory (positive: the refined file navigates better).", ""]
    atomic_write_text(OUT / "crossdrive.md", "\n".join(lines) + "\n")
    print(f"wrote {OUT / 'crossdrive.md'}")


if __name__ == "__main__":
    raise SystemExit(main())
