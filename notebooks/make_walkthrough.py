"""Regenerate ``walkthrough.ipynb`` (run: ``.venv/bin/python notebooks/make_walkthrough.py``)."""

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

CELLS = [
    new_markdown_cell(
        "# bins500-graph walk-through\n\n"
        "The replay chain from the Python API on a short simulated drive: simulate → write → read → prefilter → "
        "forward filter → smoother → report.  The same steps as `bins500 simulate`, "
        "`bins500 forward` and `bins500 report`."),
    new_code_cell(
        "import tempfile\nfrom pathlib import Path\n\nimport numpy as np\n\n"
        "from bins500_graph.sim.simulate import simulate\n"
        "from bins500_graph.io.mcap import read_recording, write_recording\n\n"
        "work = Path(tempfile.mkdtemp(prefix='bins500-walkthrough-'))\n"
        "rec = simulate('demo', duration_s=420.0, align_s=120.0, imu_rate_hz=100.0, seed=3)\n"
        "rec_path = write_recording(work / 'drive.mcap', rec)\n"
        "rec = read_recording(rec_path)\n"
        "print(f'{rec.duration_s:.0f} s, {len(rec.imu)} IMU samples, {len(rec.gnss)} GNSS fixes, '\n"
        "      f'alignment {rec.meta.alignment[\"coarse_s\"]:g} s coarse, to {rec.meta.alignment[\"fine_s\"]:g} s fine')"),
    new_markdown_cell("## Prefilter\nRobust cleaning of the raw increments and the factory calibration applied."),
    new_code_cell(
        "from bins500_graph.calibration.file import calibration_from_dict\n"
        "from bins500_graph.config import load_config\n"
        "from bins500_graph.prefilter.robust import prefilter\n\n"
        "cfg = load_config(None)\n"
        "cal = calibration_from_dict(rec.meta.factory_calibration)\n"
        "pre = prefilter(rec.imu, cal, cfg.get('prefilter'), rec.temperature)\n"
        "print('faults found:', dict(pre.stats.get('faults', {})))"),
    new_markdown_cell("## Forward filter\nAlignment, robust Kalman filter with GNSS updates, autonomous navigation in gaps."),
    new_code_cell(
        "from bins500_graph.evaluation.metrics import forward_metrics\n"
        "from bins500_graph.filter.forward import run_forward\n"
        "from bins500_graph.io import run_folder\n\n"
        "timer = run_folder.StageTimer()\n"
        "with timer('forward'):\n"
        "    result = run_forward(rec, cfg, cal)\n"
        "run_dir = work / 'run'\n"
        "result.save(run_dir)\n"
        "metrics = forward_metrics(result, rec)\n"
        "print(f\"forward: horizontal RMS {metrics['pos_rms_h_m']:.3f} m vs {metrics['reference']}\")"),
    new_markdown_cell(
        "## Smoother\nThe batch smoother refines the trajectory from the forward filter's start; the report draws "
        "its run-folder files.  Its trajectory carries the forward filter's sigma columns (`sd_pos_*`, "
        "`sd_vel_*`, `sd_att_*`) plus the Euler-angle sigmas."),
    new_code_cell(
        "from bins500_graph.prefilter.stage import CleanImu\n"
        "from bins500_graph.smoother import smooth\n"
        "from bins500_graph.smoother.initial import forward_initial\n\n"
        "with timer('smoother'):\n"
        "    smoothed = smooth(rec, CleanImu.from_increments(pre.imu, cal), forward_initial(result), cfg)\n"
        "smoothed.save(run_dir)\n"
        "print('smoothed:', smoothed.info.get('solver'))"),
    new_markdown_cell("## Summary\n`summary.json`, built by the same function every command uses "
                      "(`bins500_graph.io.run_folder.build_summary`; its JSON Schema ships with the package)."),
    new_code_cell(
        "from bins500_graph.evaluation.metrics import smoothed_metrics\n\n"
        "sm = smoothed_metrics(smoothed, rec, result.t_nav_start_s)\n"
        "summary = run_folder.build_summary(\n"
        "    'walkthrough', recording=run_folder.recording_block(rec_path, rec), timing=timer,\n"
        "    reference=metrics['reference'], forward=run_folder.accuracy_block(metrics),\n"
        "    smoothed=run_folder.accuracy_block(sm),\n"
        "    consistency=run_folder.consistency_block(forward_nees_mean=metrics['forward_nees_mean'],\n"
        "                                             smoothed_nees_mean=sm['smoothed_nees_mean'],\n"
        "                                             nis_mean=metrics['nis_mean']),\n"
        "    config=cfg)\n"
        "run_folder.write_summary(run_dir, summary)\n"
        "print({k: round(v, 2) if v is not None else None for k, v in summary['timing_s'].items()})"),
    new_markdown_cell("## Report\n`report.html` (self-contained) and `trajectory.mcap` (Foxglove) in the run folder."),
    new_code_cell(
        "from bins500_graph.report import write_report\n\n"
        "paths = write_report(run_dir, recording=rec)\n"
        "print(paths.html, paths.html.stat().st_size // 1024, 'KiB')\n"
        "print(paths.mcap)"),
    new_markdown_cell("Each figure function draws on axes it is given, so single plots work in a notebook too:"),
    new_code_cell(
        "from matplotlib.figure import Figure\n"
        "from bins500_graph.report import availability, data as rd, figures as fg\n\n"
        "data = rd.load_run(run_dir, recording=rec)\n"
        "fig = Figure(figsize=(9, 2.6))\n"
        "fg.plot_gnss_availability(fig.add_subplot(1, 1, 1), availability.gnss_availability(data),\n"
        "                          availability.natural_gaps(data))\n"
        "fig"),
]


def main() -> None:
    nb = new_notebook(cells=CELLS, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3",
                                                            "language": "python"}})
    nbformat.validate(nb)
    path = Path(__file__).with_name("walkthrough.ipynb")
    nbformat.write(nb, path)
    print(path)


if __name__ == "__main__":
    main()
