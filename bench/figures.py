"""Figures of the benchmarks for ``docs/benchmarks.md``, drawn from what the benchmarks left in ``bench/out/``.

One function per benchmark with machine-readable output (``bench/out/<name>.json`` or the demo run folder
``bench/out/demo_run/``); each returns a matplotlib figure and a one-line caption, and :func:`make_all`
writes ``docs/figures/bench_<name>.svg`` atomically (temporary file in the same folder + ``os.replace``).
Nothing here runs a benchmark.  A benchmark whose input is missing or has an unexpected shape is skipped
with a logging warning, so that ``bench/run_all.py --collect`` never fails because of a figure.

The SVG files are reproducible: text is kept as text (``svg.fonttype = none``), element ids are derived from
a fixed salt (``svg.hashsalt``, then renumbered in document order) and the metadata carry no date, so unchanged data give byte-identical files.
Curves are decimated to a few thousand points and nothing is rasterised, so each file stays well below
300 kB.

Usage: ``.venv/bin/python bench/figures.py [name ...]`` (or through ``bench/run_all.py``).

References
----------
Matplotlib SVG backend, rcParams ``svg.hashsalt``, ``svg.fonttype`` and the ``metadata`` argument of
``Figure.savefig`` (https://matplotlib.org/stable/api/backend_svg_api.html).
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.ticker import FuncFormatter  # noqa: E402

log = logging.getLogger("bench.figures")

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OUT = HERE / "out"
FIG_DIR = ROOT / "docs" / "figures"
MAX_POINTS = 2000  # per time-series curve
RC = {"svg.hashsalt": "bins500-graph-bench", "svg.fonttype": "none", "font.size": 9.0, "axes.titlesize": 10.0,
      "axes.grid": True, "grid.alpha": 0.3, "legend.fontsize": 8.0, "legend.framealpha": 0.8,
      "path.simplify": True}
METADATA = {"Date": None, "Creator": "bins500-graph bench/figures.py"}  # no date: reproducible files
STAGE_COLORS = {"read": "#8c8c8c", "prefilter": "#1f77b4", "forward": "#2ca02c", "filter": "#2ca02c",
                "smoother": "#d62728", "assemble": "#9467bd", "build": "#1f77b4", "solve": "#d62728",
                "covariance": "#ff7f0e"}
FWD, SMO = "#1f77b4", "#d62728"  # forward / smoothed everywhere


class SkipFigure(Exception):
    """The benchmark's data are absent or not in the expected shape (the figure is skipped)."""


def _json(out_dir: Path, name: str) -> Any:
    path = out_dir / name
    if not path.exists():
        raise SkipFigure(f"{path} not found")
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise SkipFigure(f"{path}: cannot read JSON ({exc})") from None


def _need(cond: bool, what: str) -> None:
    if not cond:
        raise SkipFigure(what)


def _fig(ncols: int = 1, width: float = 6.4, height: float = 3.6, **kw) -> tuple[Figure, Any]:
    fig = Figure(figsize=(width, height), layout="constrained")
    axes = fig.subplots(1, ncols, **kw)
    return fig, axes


def _log_y(ax) -> None:
    """Logarithmic y axis with plain-number tick labels (0.3, 1, 10 rather than 3x10^-1)."""
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))

    def minor(v: float, _pos) -> str:  # label 2x and 5x only when the axis spans at most two decades
        lo, hi = ax.get_ylim()
        narrow = lo > 0 and np.log10(hi / lo) <= 2.0
        return f"{v:g}" if narrow and f"{v:.0e}"[0] in "25" else ""

    ax.yaxis.set_minor_formatter(FuncFormatter(minor))


def _label_bars(ax, bars, fmt: str = "{:.2f}") -> None:
    for b in bars:
        h = b.get_height()
        if np.isfinite(h) and h > 0:
            ax.annotate(fmt.format(h), (b.get_x() + b.get_width() / 2, h), ha="center", va="bottom",
                        fontsize=7, xytext=(0, 1), textcoords="offset points")


def _stacked(ax, labels: list[str], stages: list[str], values: list[dict[str, float]], *,
             horizontal: bool = False) -> None:
    """Stacked bars of stage times [s]: one bar per label, one segment per stage."""
    pos = np.arange(len(labels))
    bottom = np.zeros(len(labels))
    for st in stages:
        v = np.array([float(d.get(st) or 0.0) for d in values])
        kw = {"label": st, "color": STAGE_COLORS.get(st)}
        if horizontal:
            ax.barh(pos, v, left=bottom, height=0.6, **kw)
        else:
            ax.bar(pos, v, bottom=bottom, width=0.6, **kw)
        bottom += v
    if horizontal:
        ax.set_yticks(pos, labels)
        ax.invert_yaxis()
    else:
        ax.set_xticks(pos, labels)


# --------------------------------------------------------------------------------------------------
# one function per benchmark: (out_dir) -> (figure, caption)

def fig_forward(out_dir: Path) -> tuple[Figure, str]:
    """Forward filter benchmark (``bench_forward.json``): stage times per run against the 10 s target."""
    d = _json(out_dir, "bench_forward.json")
    runs = d["runs"]
    _need(isinstance(runs, list) and len(runs) > 0, "bench_forward.json: no runs")
    fig, ax = _fig(width=6.4, height=2.6)
    _stacked(ax, [f"run {i + 1}" for i in range(len(runs))], ["prefilter", "filter", "assemble"], runs,
             horizontal=True)
    if d.get("target_s"):
        ax.axvline(float(d["target_s"]), color="k", ls="--", lw=1, label=f"filter target {d['target_s']:.0f} s")
    ax.set_xlabel("wall time [s]")
    ax.set_title(f"Forward filter: {d['duration_s'] / 3600:.1f} h at {d['imu_rate_hz']:.0f} Hz, "
                 f"{d['n_states']} states ({d['state_set']})")
    ax.legend(loc="lower right", ncols=2)
    return fig, "Forward filter stage times per run (wall clock, seconds) against the 10 s filter target."


def _demo_errors(run: Path) -> tuple[Any, Any, float] | None:
    """Horizontal error vs truth [m] of the forward and smoothed trajectories of the demo run (or None)."""
    summary = json.loads((run / "summary.json").read_text())
    rec = summary.get("recording") or {}
    path = Path(rec.get("path") or "")
    if not path.is_file():
        log.warning("demo figure: recording %s not found; drawing the outage metric only", path)
        return None
    if rec.get("sha256"):
        h = hashlib.sha256()
        with path.open("rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 22), b""):
                h.update(chunk)
        if h.hexdigest() != rec["sha256"]:
            log.warning("demo figure: %s changed since the run (sha256 differs); drawing the outage metric only",
                        path)
            return None
    from bins500_graph.report.data import load_run, truth_errors

    data = load_run(run)
    if not data.has_truth or "trajectory" not in data.forward or not data.has_smoothed:
        return None
    f = truth_errors(data, data.forward["trajectory"])
    s = truth_errors(data, data.smoothed["trajectory"])
    if f is None or s is None:
        return None
    return f["pos_h"], s["pos_h"], data.t_nav_start_s


def _decimate(series) -> tuple[np.ndarray, np.ndarray]:
    step = max(1, int(np.ceil(len(series) / MAX_POINTS)))
    return series.index.to_numpy(float)[::step], series.to_numpy(float)[::step]


def fig_demo(out_dir: Path) -> tuple[Figure, str]:
    """Demo drive (``demo_run/evaluate_outages.json``): forward vs smoothed outage metric per outage length,
    and the GNSS-aided horizontal error vs time of both runs when the recording (truth) is available."""
    run = out_dir / "demo_run"
    d = _json(run, "evaluate_outages.json")
    _need(isinstance(d, dict) and len(d) > 0, "evaluate_outages.json: empty")
    keys = sorted(d, key=float)
    fwd = [float(d[k]["max_h_error_rms_m"]) for k in keys]
    smo = [float((d[k].get("smoothed") or {}).get("max_h_error_rms_m", np.nan)) for k in keys]
    errors = None
    try:
        errors = _demo_errors(run)
    except Exception as exc:  # noqa: BLE001 - the right panel is optional
        log.warning("demo figure: horizontal error vs time skipped (%s: %s)", type(exc).__name__, exc)
    fig, axes = _fig(2 if errors else 1, width=9.6 if errors else 5.0, height=3.6,
                     **({"width_ratios": [1, 1.6]} if errors else {}))
    ax = axes[0] if errors else axes
    x = np.arange(len(keys))
    _label_bars(ax, ax.bar(x - 0.2, fwd, 0.4, color=FWD, label="forward"))
    _label_bars(ax, ax.bar(x + 0.2, smo, 0.4, color=SMO, label="smoothed"))
    for i, k in enumerate(keys):  # every outage's maximum error
        for off, vals in ((-0.2, d[k].get("max_h_error_m") or []),
                          (0.2, (d[k].get("smoothed") or {}).get("max_h_error_m") or [])):
            v = np.asarray([np.nan if e is None else e for e in vals], float)
            ax.plot(np.full(v.size, i + off), v, ".", color="k", ms=2, alpha=0.4)
    ax.plot([], [], ".", color="k", ms=3, alpha=0.5, label="single outages")
    ax.set_xticks(x, [f"{float(k):.0f} s" for k in keys])
    ax.set_xlabel("outage length")
    ax.set_ylabel("max horizontal error in outage [m]")
    ax.set_title("Demo drive: outage protocol (RMS over outages)")
    ax.legend(loc="upper left")
    if errors:
        f, s, t_nav = errors
        ax2 = axes[1]
        tf, vf = _decimate(f)
        ts, vs = _decimate(s)
        ax2.plot(tf, vf, color=FWD, lw=0.7, label="forward (GNSS-aided)")
        ax2.plot(ts, vs, color=SMO, lw=0.9, label="smoothed")
        if np.isfinite(t_nav):
            ax2.axvspan(min(tf[0], ts[0]), t_nav, color="0.85", alpha=0.6, lw=0, label="alignment")
        ax2.set_xlabel("time since recording start [s]")
        ax2.set_ylabel("horizontal error vs truth [m]")
        ax2.set_title("Demo drive: horizontal error, no protocol outages")
        ax2.legend(loc="upper right")
    caption = ("Demo drive: RMS over outages of the maximum horizontal error per outage length, forward vs "
               "smoothed (dots: single outages)" + ("; right: GNSS-aided horizontal error vs truth over time."
                                                    if errors else "."))
    return fig, caption


def fig_pole(out_dir: Path) -> tuple[Figure, str]:
    """Pole benchmark (``pole.json``): 60 s outage metric per seed, both error models and both state sets."""
    d = _json(out_dir, "pole.json")
    runs = d["runs"]
    _need(isinstance(runs, list) and len(runs) > 0, "pole.json: no runs")
    fig, ax = _fig(width=6.4, height=3.8)
    combos = sorted({(r["model"], r["state_set"]) for r in runs})
    width = 0.8 / max(len(combos), 1)
    colors = {"bins500-17": ("#2ca02c", "#98df8a"), "phi": ("#d62728", "#ff9896")}
    seeds = sorted({int(r["seed"]) for r in runs})
    for j, (model, state_set) in enumerate(combos):
        rr = {int(r["seed"]): r for r in runs if r["model"] == model and r["state_set"] == state_set}
        x = np.array([seeds.index(s) for s in rr]) + (j - (len(combos) - 1) / 2) * width
        y = np.array([float(r["outage_60_m"]) for r in rr.values()])
        pair = colors.get(model, ("C%d" % j, "C%d" % j))
        c = pair[0] if j % 2 == 0 else pair[1]
        ax.bar(x, y, width, color=c, label=f"{model}, {state_set}")
        div = np.array([bool(r.get("diverged")) for r in rr.values()])
        if div.any():
            ax.plot(x[div], y[div] * 1.4, "v", color="k", ms=4)
    if any(r.get("diverged") for r in runs):
        ax.plot([], [], "v", color="k", ms=4, label="diverged")
    if d.get("target_m"):
        ax.axhline(float(d["target_m"]), color="k", ls="--", lw=1, label=f"target {d['target_m']:g} m")
    _log_y(ax)
    ax.set_xticks(np.arange(len(seeds)), [f"seed {s}" for s in seeds])
    ax.set_ylabel("60 s outage metric [m] (log)")
    ax.set_title(f"Near the pole (lat {d.get('lat_deg', float('nan')):g} deg): 60 s outages per seed")
    ax.legend(loc="upper right", ncols=2)
    return fig, ("Pole drive: RMS of the maximum horizontal error in 60 s outages per seed for both error "
                 "models and state sets (log scale; the phi model diverges to km on some seeds).")


QUANTITY_LABEL = {"white": "white noise", "bi": "bias instab.", "gm_sigma": "GM sigma", "gm_tau": "GM tau"}


def fig_identify_mc(out_dir: Path) -> tuple[Figure, str]:
    """Identification Monte Carlo (``identify_mc.json``): coverage per quantity and axis, and the
    identified / true ratios of white noise and bias instability per seed."""
    d = _json(out_dir, "identify_mc.json")
    summ, cases = d["summary"], d["cases"]
    _need(isinstance(summ, dict) and len(summ) > 0 and isinstance(cases, list), "identify_mc.json: bad shape")
    quantities = list(summ)
    axes_names = list(next(iter(summ.values()))["per_axis"])
    cov = np.array([[summ[q]["per_axis"][a][0] / max(summ[q]["per_axis"][a][1], 1) for a in axes_names]
                    for q in quantities], float)
    counts = [[summ[q]["per_axis"][a] for a in axes_names] for q in quantities]
    fig, axs = _fig(3, width=11.0, height=3.6, width_ratios=[1.3, 1, 1])
    ax = axs[0]
    ax.pcolormesh(np.arange(len(axes_names) + 1) - 0.5, np.arange(len(quantities) + 1) - 0.5, cov,
                       vmin=0.5, vmax=1.0, cmap="RdYlGn", edgecolors="w", linewidth=0.5)  # vector, not an image
    ax.invert_yaxis()
    ax.grid(False)
    for i in range(len(quantities)):
        for j in range(len(axes_names)):
            ax.text(j, i, f"{counts[i][j][0]}/{counts[i][j][1]}", ha="center", va="center", fontsize=7)
    ax.set_xticks(range(len(axes_names)), [a.replace("_", " ") for a in axes_names], rotation=30)
    ax.set_yticks(range(len(quantities)), [QUANTITY_LABEL.get(q, q) for q in quantities])
    ax.set_title(f"95 % interval covers truth: seeds / {len(d.get('timing') or [])}")  # colour: red 50 %, green 100 %
    keyed = {}
    for c in cases:
        keyed.setdefault(f"{c['sensor']}_{c['axis']}", []).append(c)
    for ax, num, den, title in ((axs[1], "white", "white_true", "white noise: identified / true"),
                                (axs[2], "bi", "bi_model", "bias instability: identified / model")):
        for j, a in enumerate(axes_names):
            r = np.array([c[num] / c[den] for c in keyed.get(a, []) if c.get(num) and c.get(den)], float)
            ax.plot(np.full(r.size, j) + np.linspace(-0.15, 0.15, r.size), r, "o", ms=3,
                    color="#1f77b4" if a.startswith("gyro") else "#ff7f0e")
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_xticks(range(len(axes_names)), [a.replace("_", " ") for a in axes_names], rotation=30)
        ax.set_ylabel("ratio [-]" + (" (log)" if num == "bi" else ""))
        ax.set_title(title)
        if num == "bi":
            _log_y(ax)
    return fig, ("Noise identification Monte Carlo: fraction of seeds whose 95 % interval covers the true value "
                 "per quantity and axis; identified / true ratios per seed (dots).")


def fig_identify_sweep(out_dir: Path) -> tuple[Figure, str]:
    """Identified drift model vs drift_model_scale sweep (``identify_sweep.json``): metric per configuration."""
    d = _json(out_dir, "identify_sweep.json")
    m = d["metrics_m"]
    _need(isinstance(m, dict) and len(m) > 0, "identify_sweep.json: no metrics_m")
    names = list(m)
    vals = np.array([float(m[n]) for n in names])
    fig, ax = _fig(width=6.4, height=2.8)
    colors = ["#2ca02c" if n.startswith("identified") else "#7f7f7f" for n in names]
    bars = ax.barh(np.arange(len(names)), vals, 0.6, color=colors)
    for b, v in zip(bars, vals):
        ax.annotate(f"{v:.3f}", (v, b.get_y() + b.get_height() / 2), va="center", fontsize=7, xytext=(2, 0),
                    textcoords="offset points")
    best = float(np.min(vals))
    ax.axvline(best, color="k", lw=0.8, ls=":", label="best scale")
    ax.axvline(best * 1.10, color="k", lw=0.8, ls="--", label="acceptance: best + 10 %")
    ax.set_yticks(np.arange(len(names)), names)
    ax.invert_yaxis()
    ax.set_xlabel("60 s outage metric [m]")
    ax.set_xlim(0, vals.max() * 1.15)
    ax.set_title("Identified drift model vs drift_model_scale sweep (demo drive)")
    ax.legend(loc="lower right")
    return fig, ("Identified drift model against the drift_model_scale sweep: 60 s outage metric per "
                 "configuration (acceptance: within 10 % of the best scale).")


def fig_pyins(out_dir: Path) -> tuple[Figure, str]:
    """Comparison with pyins (``pyins.json``): wall times and accuracy ratios ours / pyins."""
    d = _json(out_dir, "pyins.json")
    fig, (a1, a2) = _fig(2, width=9.6, height=3.4)
    labels = ["filter run", "outage protocol"]
    ours = [float(d["wall_ours_s"]), float(d["wall_ours_protocol_s"])]
    theirs = [float(d["wall_pyins_s"]), float(d["wall_pyins_protocol_s"])]
    x = np.arange(2)
    _label_bars(a1, a1.bar(x - 0.2, ours, 0.4, color="#2ca02c", label="bins500-graph"), "{:.1f}")
    _label_bars(a1, a1.bar(x + 0.2, theirs, 0.4, color="#7f7f7f", label=f"pyins {d.get('pyins_version', '')}"),
                "{:.0f}")
    _log_y(a1)
    a1.set_xticks(x, labels)
    a1.set_ylabel("wall time [s] (log)")
    a1.set_title(f"Wall time, {d.get('recording', '')}")
    a1.legend(loc="upper left")
    ratios = {"outage [m]": d["outage_ours_m"] / d["outage_pyins_m"],
              "aided pos RMS [m]": d["aided_pos_rms_ours_m"] / d["aided_pos_rms_pyins_m"],
              "aided heading RMS [deg]": d["aided_heading_rms_ours_deg"] / d["aided_heading_rms_pyins_deg"]}
    xr = np.arange(len(ratios))
    vals = np.array(list(ratios.values()), float)
    _label_bars(a2, a2.bar(xr, vals, 0.5, color=["#2ca02c" if v <= 1 else "#ff7f0e" for v in vals]))
    a2.axhline(1.0, color="k", lw=0.8)
    a2.set_xticks(xr, list(ratios), fontsize=8)
    a2.set_ylabel("bins500-graph / pyins [-]")
    a2.set_title(f"Accuracy ratio (< 1: ours better; {d.get('n_outages', '?')} outages of "
                 f"{d.get('outage_s', float('nan')):g} s)")
    return fig, "Comparison with pyins on the same drive: wall time (log) and accuracy ratios bins500-graph / pyins."


def fig_real_rtklib(out_dir: Path) -> tuple[Figure, str]:
    """Real drive with RTKLIB reference (``real_rtklib.json``): forward vs smoothed per outage length."""
    d = _json(out_dir, "real_rtklib.json")
    ev = d["evaluate"]
    _need(isinstance(ev, dict) and len(ev) > 0, "real_rtklib.json: no evaluate")
    keys = sorted(ev, key=float)
    x = np.arange(len(keys))
    fig, ax = _fig(width=5.0, height=3.4)
    _label_bars(ax, ax.bar(x - 0.2, [float(ev[k]["forward_m"]) for k in keys], 0.4, color=FWD, label="forward"),
                "{:.1f}")
    _label_bars(ax, ax.bar(x + 0.2, [float(ev[k]["smoothed_m"]) for k in keys], 0.4, color=SMO,
                           label="smoothed"), "{:.2f}")
    _log_y(ax)
    ax.set_xticks(x, [f"{float(k):.0f} s\n({ev[k].get('n_outages', '?')} outages)" for k in keys])
    ax.set_xlabel("outage length")
    ax.set_ylabel("max horizontal error in outage [m] (log)")
    ref = ev[keys[0]].get("reference", "")
    ax.set_title(f"Real drive: outage protocol (reference {ref})")
    ax.legend(loc="upper left")
    return fig, "Real drive (RTKLIB solution as GNSS): outage metric per outage length, forward vs smoothed (log scale)."


def fig_onav(out_dir: Path) -> tuple[Figure, str]:
    """Open navigation data drives (``onav.json``): forward vs smoothed horizontal and heading RMS per drive."""
    d = _json(out_dir, "onav.json")
    _need(isinstance(d, dict) and len(d) > 0, "onav.json: empty")
    names = list(d)
    fig, axes = _fig(2, width=9.6, height=3.4)
    x = np.arange(len(names))
    short = [n if len(n) <= 28 else n[:12] + "..." + n[-13:] for n in names]
    for ax, key, unit, fmt in ((axes[0], "pos_h_rms_m", "m", "{:.2f}"), (axes[1], "heading_rms_deg", "deg", "{:.2f}")):
        _label_bars(ax, ax.bar(x - 0.2, [float(d[n]["forward"][key]) for n in names], 0.4, color=FWD,
                               label="forward"), fmt)
        _label_bars(ax, ax.bar(x + 0.2, [float(d[n]["smoothed"][key]) for n in names], 0.4, color=SMO,
                               label="smoothed"), fmt)
        _log_y(ax)
        ax.set_xticks(x, short, fontsize=7)
        ax.set_ylabel(f"{'horizontal position' if unit == 'm' else 'heading'} RMS [{unit}] (log)")
        ax.legend(loc="upper left")
    axes[0].set_title("Horizontal position error vs reference")
    axes[1].set_title("Heading error vs reference")
    return fig, "Open navigation data drives: horizontal position and heading RMS error, forward vs smoothed (log)."


def fig_smoother(out_dir: Path) -> tuple[Figure, str]:
    """Batch smoother benchmark (``smoother.json``): build / solve / covariance times per run."""
    d = _json(out_dir, "smoother.json")
    runs = d["runs"]
    _need(isinstance(runs, list) and len(runs) > 0, "smoother.json: no runs")
    vals = [{k.removesuffix("_s"): v for k, v in r.items()} for r in runs]
    fig, ax = _fig(width=6.4, height=2.6)
    _stacked(ax, [f"run {i + 1}" for i in range(len(runs))], ["build", "solve", "covariance"], vals,
             horizontal=True)
    ax.axvline(30.0, color="k", ls="--", lw=1, label="target 30 s")
    ax.set_xlabel("wall time [s]")
    ax.set_title(f"Smoother: {d['duration_s'] / 3600:.1f} h at {d['imu_rate_hz']:.0f} Hz, {d['keyframes']} "
                 f"keyframes, {d['factors']} factors; peak RSS {d['peak_rss_mb'] / 1024:.2f} GB")
    ax.legend(loc="lower right", ncols=4)
    return fig, "Batch smoother stage times per run (seconds) against the 30 s target."


def fig_calibrate(out_dir: Path) -> tuple[Figure, str]:
    """``bins500 calibrate`` end to end (``calibrate.json``): stage times and peak RSS per drive length."""
    d = _json(out_dir, "calibrate.json")
    _need(isinstance(d, dict) and len(d) > 0, "calibrate.json: empty")
    hours = sorted(d, key=float)
    best = [min(d[h], key=lambda r: r["wall_s"]) for h in hours]
    fig, (a1, a2) = _fig(2, width=9.6, height=3.4)
    labels = [f"{float(h):g} h" for h in hours]
    _stacked(a1, labels, ["read", "prefilter", "forward", "smoother"], [r["timing_s"] for r in best])
    a1.plot(np.arange(len(best)), [r["wall_s"] for r in best], "k_", ms=30, mew=1.5, label="command wall time")
    a1.axhline(30.0, color="k", ls="--", lw=1, label="1 h target 30 s")
    a1.set_ylabel("time [s] (fastest run)")
    a1.set_xlabel("drive length (1 kHz IMU)")
    a1.set_title("bins500 calibrate: stage times")
    a1.set_ylim(0, max(r["wall_s"] for r in best) * 1.45)
    a1.legend(loc="upper left", fontsize=7, ncols=2)
    _label_bars(a2, a2.bar(np.arange(len(best)), [max(r["peak_rss_mb"] for r in d[h]) / 1024 for h in hours], 0.5,
                           color="#9467bd"))
    a2.axhline(3.0, color="k", ls="--", lw=1, label="target 3 GB")
    a2.set_xticks(np.arange(len(best)), labels)
    a2.set_ylabel("peak RSS [GB]")
    a2.set_xlabel("drive length (1 kHz IMU)")
    a2.set_title("bins500 calibrate: peak memory")
    a2.legend(loc="upper left")
    return fig, "bins500 calibrate end to end: stage times (fastest run) and peak RSS per drive length."


def _num(x) -> float:
    """A json number, NaN for a missing one (a command that did not complete: a gap in the line)."""
    return float("nan") if x is None else float(x)


def fig_scaling(out_dir: Path) -> tuple[Figure, str]:
    """Scaling with drive length (``scaling.json``): wall time per stage and peak RSS of calibrate and evaluate."""
    d = _json(out_dir, "scaling.json")
    _need(isinstance(d, list) and len(d) > 0, "scaling.json: not a list of drives")
    d = sorted(d, key=lambda e: float(e["duration_s"]))
    hours = np.array([float(e["duration_s"]) / 3600 for e in d])
    fig, (a1, a2) = _fig(2, width=9.6, height=3.6)
    for st in ("read", "prefilter", "forward", "smoother"):
        a1.plot(hours, [e["calibrate"]["timing_s"].get(st, np.nan) for e in d], "o-", color=STAGE_COLORS[st],
                label=f"calibrate: {st}")
    a1.plot(hours, [e["calibrate"]["wall_s"] for e in d], "s-", color="k", label="calibrate: command wall")
    a1.plot(hours, [_num(e["evaluate"].get("wall_s")) for e in d], "s--", color="0.5", label="evaluate: command wall")
    a1.set_xlabel("drive length [h] (1 kHz IMU, 1 Hz GNSS)")
    a1.set_ylabel("wall time [s]")
    a1.set_xticks(hours, [f"{h:g}" for h in hours])
    a1.set_title("Wall time per stage")
    a1.legend(loc="upper left", fontsize=7)
    for cmd, style in (("calibrate", "o-"), ("evaluate", "s--")):
        a2.plot(hours, [_num(e[cmd].get("peak_rss_mb")) / 1024 for e in d], style, label=cmd)
    a2.set_xlabel("drive length [h] (1 kHz IMU, 1 Hz GNSS)")
    a2.set_ylabel("peak RSS [GB]")
    a2.set_xticks(hours, [f"{h:g}" for h in hours])
    a2.set_ylim(bottom=0)
    a2.set_title("Peak memory")
    a2.legend(loc="upper left")
    return fig, "Scaling with drive length: wall time per stage of calibrate, command wall times, and peak RSS."


def fig_sweep(out_dir: Path) -> tuple[Figure, str]:
    """Parameter sweep (``sweep.json``): wall time per execution mode and CPU time per variant by state set."""
    d = _json(out_dir, "sweep.json")
    modes = d["modes"]
    _need(isinstance(modes, dict) and len(modes) > 0, "sweep.json: no modes")
    names = list(modes)
    fig, (a1, a2) = _fig(2, width=9.6, height=3.4)
    bars = a1.bar(np.arange(len(names)), [float(modes[n]["wall_s"]) for n in names], 0.5, color="#1f77b4")
    for b, n in zip(bars, names):
        a1.annotate(f"{modes[n]['wall_s']:.0f} s\nx{modes[n].get('speedup_vs_local1', float('nan')):.2f}",
                    (b.get_x() + b.get_width() / 2, b.get_height()), ha="center", va="bottom", fontsize=7,
                    xytext=(0, 1), textcoords="offset points")
    n_var = modes[names[0]].get("variants", "?")
    a1.set_xticks(np.arange(len(names)), [f"{n}\n({modes[n].get('workers', '?')} workers)" for n in names])
    a1.set_ylabel("wall time of the sweep [s]")
    a1.set_ylim(0, max(float(modes[n]["wall_s"]) for n in names) * 1.25)
    a1.set_title(f"Sweep of {n_var} variants (speed-up vs local1)")
    by = d.get("cpu_s_per_variant_by_state_set") or {}
    order = [s for s in (d.get("axes") or {}).get("state_set", []) if s in by] or list(by)
    _label_bars(a2, a2.bar(np.arange(len(order)), [float(by[s]) for s in order], 0.5, color="#2ca02c"))
    a2.set_xticks(np.arange(len(order)), order)
    a2.set_ylabel("CPU time per variant [s]")
    a2.set_title("CPU time per variant by state set")
    return fig, "Parameter sweep: wall time per execution mode (with speed-up) and CPU time per variant by state set."


FIGURES: dict[str, Callable[[Path], tuple[Figure, str]]] = {
    "forward": fig_forward, "demo": fig_demo, "pole": fig_pole, "smoother": fig_smoother,
    "calibrate": fig_calibrate, "scaling": fig_scaling, "sweep": fig_sweep, "identify_mc": fig_identify_mc,
    "identify_sweep": fig_identify_sweep, "pyins": fig_pyins, "real_rtklib": fig_real_rtklib, "onav": fig_onav,
}


_HASH_ID = re.compile(r'id="([a-z]+[0-9a-f]{10})"')


def _stable_ids(svg: str) -> str:
    """Replace matplotlib's hashed element ids (``p`` clip paths, ``m`` markers, ...) by sequential ones.

    The hashes are taken over the unrounded float geometry, whose last bits vary between otherwise identical
    layouts in one process; sequential ids in document order make the file depend on the printed values only.
    """
    ids = list(dict.fromkeys(_HASH_ID.findall(svg)))
    if not ids:
        return svg
    mapping = {old: f"{old[0]}{i}" for i, old in enumerate(ids)}
    pattern = re.compile(r'(id="|#)(' + "|".join(map(re.escape, ids)) + r')\b')
    return pattern.sub(lambda m: m.group(1) + mapping[m.group(2)], svg)


def save_svg(fig: Figure, path: Path) -> None:
    """Write ``fig`` to ``path`` as SVG atomically (temporary file in the same folder, then ``os.replace``)."""
    from bins500_graph.base.files import atomic_write_text

    buf = io.StringIO()
    fig.savefig(buf, format="svg", metadata=METADATA)
    atomic_write_text(path, _stable_ids(buf.getvalue()))


def make_all(out_dir: str | os.PathLike = OUT, fig_dir: str | os.PathLike = FIG_DIR,
             names: list[str] | None = None) -> dict[str, str]:
    """Draw every benchmark figure whose data exist.

    Parameters
    ----------
    out_dir : path  the benchmarks' output folder (``bench/out``)
    fig_dir : path  where ``bench_<name>.svg`` go (``docs/figures``)
    names : list of str, optional  only these benchmarks (default: all of :data:`FIGURES`)

    Returns
    -------
    dict of str -> str
        benchmark name -> one-line caption, for the figures written this call (skipped ones are absent).
    """
    out_dir, fig_dir = Path(out_dir), Path(fig_dir)
    written: dict[str, str] = {}
    with matplotlib.rc_context(RC):
        for name, func in FIGURES.items():
            if names and name not in names:
                continue
            try:
                fig, caption = func(out_dir)
                save_svg(fig, fig_dir / f"bench_{name}.svg")
            except SkipFigure as exc:
                log.warning("figure %s skipped: %s", name, exc)
                continue
            except Exception as exc:  # noqa: BLE001 - a figure must never break --collect
                log.warning("figure %s skipped: unexpected data shape (%s: %s)", name, type(exc).__name__, exc)
                continue
            written[name] = caption
            log.info("wrote %s", fig_dir / f"bench_{name}.svg")
    return written


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    done = make_all(names=sys.argv[1:] or None)
    print(f"wrote {len(done)} figures to {FIG_DIR}")
