"""``bins500 demo``: the calibration loop on two simulated drives of one unit, and its report.

The job (``make demo``), on two cached drives of the same simulated unit
(:func:`bins500_graph.sim.simulate.ensure_demo_recording`, both at 1 kHz with the same true calibration,
``unit_seed`` 0; simulated once and reused): ``data/demo-calibration.mcap``, a 20 min figure-8 with 10 Hz
GNSS (the calibration drive), and ``data/demo.mcap``, the 30 min demo route (the next drive):

1. ``bins500 info`` of both recordings (``RUN/info.json``: the demo drive's, the one the run folder
   evaluates);
2. the calibration drive's factory-calibration snapshot is written to ``RUN/factory_calibration.yaml`` and
   ``bins500 calibrate`` refines it on that drive: ``RUN/refined_calibration.yaml`` and the calibration run
   folder ``RUN/calibrate/`` (``--force``: the demo overwrites its own outputs, so re-runs are safe);
3. ``bins500 evaluate`` of the demo drive with the factory file, forward only (30/60/120 s outages,
   period 3x): ``RUN/factory/``;
4. ``bins500 evaluate`` of the demo drive with the **refined** file, forward and smoothed: the run folder
   ``RUN/`` itself; the calibration block of step 2 is copied into ``RUN/summary.json``
   (``calibration``, with ``calibration_run`` naming where it came from and the wall time of each step in
   ``demo_timing_s``), and ``calibration_gain`` holds the demo drive's forward metrics with both files
   (:func:`calibration_gain`);
5. ``bins500 report RUN/``: ``RUN/report.html`` (opening with the factory-against-refined comparison) and
   ``RUN/trajectory.mcap`` (its time recorded in ``timing_s.report``).

Both evaluations of the demo drive run the same outage protocol
(:func:`bins500_graph.evaluation.protocol.evaluate`) with the same configuration,
``RUN/navigation_config.yaml`` (:data:`NAVIGATION_CONFIG`): the 15-state filter (navigation errors and
sensor biases, no scale-factor or misalignment states: a real-time filter, so what a calibration file gets
wrong stays wrong unless the file is refined), told the file's sigmas (``use_calibration_sd``: the refined
file's are the posterior sds of the calibration drive).  Only the calibration file differs, so the
difference is what the refined file buys on a drive it was not estimated on.  (The default 27-state filter
estimates the scale factors and misalignments online from the drive's own GNSS; it gains about 1 % from the
refined file: docs/benchmarks.md, bench:demo.)  The factory run is forward only (the smoother's half of the
protocol costs more than all forward runs together, and the gain is a forward-filter figure).  A short
human summary (factory against refined, the outage table forward/smoothed, the refined calibration
parameters) is printed.
"""

from __future__ import annotations

import importlib.util
import logging
import time
from pathlib import Path

import yaml

from bins500_graph.io import run_folder
from bins500_graph.base.files import atomic_write_text
from bins500_graph.calibration.file import calibration_from_dict, save_calibration
from bins500_graph.cli.commands import calibrate as calibrate_command, evaluate as evaluate_command, info as info_command
from bins500_graph.io.mcap import read_info, read_recording
from bins500_graph.sim.simulate import ensure_demo_recordings

GAIN_KEYS = ("pos_rms_h_m", "vel_rms_h_mps", "heading_rms_deg")
#: the configuration both evaluations of the demo drive run with (written to RUN/navigation_config.yaml)
NAVIGATION_CONFIG = {"filter": {"state_set": "nav15", "prior": {"use_calibration_sd": True}}}

log = logging.getLogger(__name__)


def _available(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def calibration_lines(calibration: dict | None, limit: int = 30) -> list[str]:
    """Text lines of the refined (observable) parameters: factory -> refined +- sd (truth)."""
    if not calibration:
        return []
    rows = [(name, e) for name, e in calibration.items() if e and e.get("observable")]
    lines = [f"calibration: {len(rows)} parameters refined (observable), "
             f"{sum(1 for e in calibration.values() if e and not e.get('observable'))} kept at the factory value:"]
    lines.append(f"  {'parameter':<28} {'factory':>11} {'refined':>11} {'sd':>9} {'truth':>11}")
    for name, e in rows[:limit]:
        sd = f"{e['sd']:.3g}" if e.get("sd") is not None else "-"
        truth = f"{e['truth']:.4g}" if e.get("truth") is not None else "-"
        lines.append(f"  {name:<28} {e['factory']:11.4g} {e['refined']:11.4g} {sd:>9} {truth:>11}")
    if len(rows) > limit:
        lines.append(f"  ... and {len(rows) - limit} more (see calibrate/summary.json)")
    return lines


def demo_summary(evaluate: dict, calibrate: dict, *, calib_dir: Path, refined: Path, factory: Path,
                 t_calibrate_s: float, t_evaluate_s: float) -> dict:
    """The demo's ``summary.json``: the evaluate run's, with the calibrate run's ``calibration`` block,
    ``calibration_run`` (where it came from: folder, files, solver, its ``timing_s``) and
    ``demo_timing_s`` (wall time of the calibrate and evaluate steps [s])."""
    summary = dict(evaluate)
    summary["calibration"] = calibrate.get("calibration")
    summary["calibration_run"] = {"run": str(calib_dir), "refined": str(refined), "parent": str(factory),
                                  "solver": calibrate.get("solver"), "timing_s": calibrate.get("timing_s")}
    summary["demo_timing_s"] = {"calibrate": t_calibrate_s, "evaluate": t_evaluate_s}
    return summary


def calibration_gain(factory: dict, refined: dict, *, calibrated_on: Path | str,
                     calibration: dict | None = None) -> dict:
    """The summary's ``calibration_gain``: the navigated drive's forward metrics with the factory and with the
    refined file.

    ``factory``, ``refined``: the ``summary.json`` of the two evaluate runs of the same recording.  Returns
    ``{recording, calibrated_on, reference, factory: {outage, pos_rms_h_m, vel_rms_h_mps, heading_rms_deg},
    refined: {same}, reduction: {"<len_s>": 1 - refined / factory}, refined_parameters: [names]}``
    (``reduction`` positive: the refined file navigates better; None where a metric is missing).
    """

    def block(summary: dict) -> dict:
        fwd = summary.get("forward") or {}
        return {"outage": dict(fwd.get("outage") or {}), **{k: fwd.get(k) for k in GAIN_KEYS}}

    f, r = block(factory), block(refined)
    reduction = {}
    for key in sorted(set(f["outage"]) | set(r["outage"]), key=float):
        a, b = f["outage"].get(key), r["outage"].get(key)
        reduction[key] = (1.0 - b / a) if a and b is not None else None
    names = [n for n, e in (calibration or {}).items() if e and e.get("observable")]
    return {"recording": refined.get("recording"), "calibrated_on": str(calibrated_on),
            "reference": refined.get("reference"), "state_set": refined.get("state_set"),
            "factory": f, "refined": r, "reduction": reduction, "refined_parameters": names}


def gain_lines(gain: dict | None) -> list[str]:
    """Text lines of ``calibration_gain``: the outage metric and the GNSS-aided errors, factory vs refined."""
    if not gain:
        return []
    rec = gain.get("recording") or {}
    name = Path(rec.get("path", "?")).name if isinstance(rec, dict) else Path(str(rec)).name
    lines = [f"calibration loop: calibrated on {Path(gain['calibrated_on']).name}, navigated {name} "
             f"(the same unit), forward filter vs {gain.get('reference')}:",
             f"  {'outage':>8} {'factory':>10} {'refined':>10} {'change':>8}"]
    f, r = gain["factory"], gain["refined"]
    for key, red in gain["reduction"].items():
        a, b = f["outage"].get(key), r["outage"].get(key)
        fs = f"{a:8.3f} m" if a is not None else f"{'-':>10}"
        rs = f"{b:8.3f} m" if b is not None else f"{'-':>10}"
        cs = f"{-100.0 * red:+7.0f}%" if red is not None else f"{'-':>8}"
        lines.append(f"  {key + ' s':>8} {fs} {rs} {cs}")
    for label, key, unit, digits in (("GNSS-aided horizontal RMS", "pos_rms_h_m", "m", 3),
                                     ("GNSS-aided heading RMS", "heading_rms_deg", "deg", 4)):
        if f.get(key) is not None and r.get(key) is not None:
            lines.append(f"  {label}: factory {f[key]:.{digits}f} {unit}, refined {r[key]:.{digits}f} {unit}")
    return lines


def _write_factory(meta, path: Path, name: str) -> None:
    if meta.factory_calibration:
        save_calibration(calibration_from_dict(meta.factory_calibration), path, overwrite=True,
                         header=f"Factory calibration snapshot of {name} (written by bins500 demo)")
    else:
        from bins500_graph.calibration.model import Calibration

        save_calibration(Calibration(), path, overwrite=True, header="identity (no factory snapshot)")


def run(out: Path, *, drives: tuple[Path, Path] | None = None, smoother: bool = True, report: bool = True) -> dict:
    """Run the demo job into ``out`` (created; the demo's own earlier outputs are overwritten); returns the
    summary.

    ``drives``: (calibration drive, navigated drive) recordings of one unit instead of the cached demo drives
    (tests run the loop at reduced size); ``smoother=False`` leaves the smoothed half of the navigated drive's
    protocol out, ``report=False`` the report.
    """

    clock = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if drives is None:
        drives = ensure_demo_recordings(("calibration", "demo"))  # simulated in parallel when absent
    cal_path, nav_path = (Path(p) for p in drives)
    print(f"demo recordings: calibration drive {cal_path}, navigated drive {nav_path} (the same unit)")
    info_command.run(recording=cal_path, json_out=False)
    info_command.run(recording=nav_path, json_out=False)
    run_folder.save_recording_info(out, read_info(nav_path))

    # the factory calibration the unit shipped with (the calibration drive's snapshot; the navigated drive's
    # is the same unit's file, written beside it for its factory evaluation)
    factory_path = out / "factory_calibration.yaml"
    _write_factory(read_recording(cal_path).meta, factory_path, cal_path.name)
    nav_factory_path = out / "factory" / "factory_calibration.yaml"
    nav_factory_path.parent.mkdir(parents=True, exist_ok=True)
    _write_factory(read_recording(nav_path).meta, nav_factory_path, nav_path.name)

    nav_config = out / "navigation_config.yaml"
    atomic_write_text(nav_config, "# bins500 demo: the filter both evaluations of the navigated drive run with\n"
                      + yaml.safe_dump(NAVIGATION_CONFIG, sort_keys=False))

    print(f"\n== calibrate on {cal_path.name} ==")
    refined_path = out / "refined_calibration.yaml"
    calib_dir = out / "calibrate"
    t0 = time.perf_counter()
    calibrate_command.run(recording=cal_path, calib=factory_path, output=refined_path, config=None, force=True,
                          out=calib_dir, json_out=False)
    t_calibrate = time.perf_counter() - t0
    cal_summary = run_folder.read_summary(calib_dir)

    print(f"\n== evaluate {nav_path.name} with the factory file (forward, 30/60/120 s outages) ==")
    t0 = time.perf_counter()
    factory_summary = evaluate_command.run(recording=nav_path, calib=nav_factory_path, config=nav_config, model="phi",
                                           outage=None, period=None, out=out / "factory", json_out=False,
                                           smoother=False, quiet=True)
    t_factory = time.perf_counter() - t0
    print(f"\n== evaluate {nav_path.name} with the refined file (forward{' and smoothed' if smoother else ''}, "
          "30/60/120 s outages) ==")
    t0 = time.perf_counter()
    evaluate_command.run(recording=nav_path, calib=refined_path, config=nav_config, model="phi", outage=None,
                         period=None, out=out, json_out=False, smoother=smoother, quiet=True)
    t_evaluate = time.perf_counter() - t0
    summary = demo_summary(run_folder.read_summary(out), cal_summary, calib_dir=calib_dir, refined=refined_path,
                           factory=factory_path, t_calibrate_s=t_calibrate, t_evaluate_s=t_evaluate)
    summary["demo_timing_s"]["evaluate_factory"] = t_factory
    summary["calibration_gain"] = calibration_gain(factory_summary, summary, calibrated_on=cal_path,
                                                   calibration=summary.get("calibration"))
    run_folder.write_summary(out, summary)

    report_path = out / "report.html"
    t_report = None
    if report and _available("matplotlib"):
        from bins500_graph.report import write_report

        print("\n== report ==")
        t0 = time.perf_counter()
        write_report(out, report_path)
        t_report = time.perf_counter() - t0

    print()
    for line in gain_lines(summary["calibration_gain"]):
        print(line)
    print()
    print(evaluate_command.outage_table(summary))
    print()
    for line in calibration_lines(summary.get("calibration")):
        print(line)
    print(f"\nrefined calibration: {refined_path.resolve()}")
    total = time.perf_counter() - clock
    print(f"demo wall time {total:.0f} s (calibrate {t_calibrate:.0f} s, evaluate with the factory file "
          f"{t_factory:.0f} s, with the refined file {t_evaluate:.0f} s"
          + (f", report {t_report:.0f} s)" if t_report is not None else ")"))
    if report_path.exists():
        print(f"report: {report_path.resolve()}")
    else:
        print(f"summary: {(out / 'summary.json').resolve()}")
    return summary
