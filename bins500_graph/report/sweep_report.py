"""The comparison report of a variant sweep: ``SWEEP/report.html`` (self-contained, base64 PNGs).

Sections: the results table (one row per recording and variant), the best (and worst) variant per
metric, the outage metric and the cost per variant, and the paper's mis-tuning experiment: V_E and
V_N of the INS against GNSS for the correct drift-model coefficients against 10x mis-tuned ones
(the variants with ``drift_model_scale`` 1 and 10 that agree in every other axis, re-run with the
first outage pattern so that the difference shows where GNSS is withheld).

The sweep's results are read through :mod:`bins500_graph.sweep.store` (the folder layout stays there),
ranked by :mod:`bins500_graph.sweep.analysis`; the mis-tuning runs are re-run by
:func:`bins500_graph.sweep.worker.outage_run_trajectory`.

Plot functions draw on the Axes they are given and label every axis with its unit (as in
:mod:`bins500_graph.report.figures`); the page is assembled with the helpers of
:mod:`bins500_graph.report.html`.

References
----------
Chernodarov et al., Semi-natural testing of the BINS-500 software, section 3 (figures of the INS
velocity against GNSS with correct and mis-tuned filter coefficients).
WHATWG HTML Living Standard, section 4.8.3 (``data:`` URLs, RFC 2397).
"""

from __future__ import annotations

import base64
import html
import logging
import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

from bins500_graph._version import __version__
from bins500_graph.report.figures import FORWARD, GNSS, PROTOCOL, SMOOTHED, T_LABEL, placeholder, shade_spans
from bins500_graph.sweep.analysis import best_variants, metric_columns, mistuning_pair
from bins500_graph.sweep.store import read_trajectory
from bins500_graph.sweep.worker import outage_run_trajectory
from bins500_graph.base.files import atomic_write_text
from bins500_graph.report.html import CSS, SCRIPT, figure_png, fit_margins, html_table, new_figure

log = logging.getLogger(__name__)

MISTUNED = "#c23b22"  # the 10x mis-tuned variant
METRIC_UNITS = (("_nees_mean", "per degree of freedom"), ("nis_mean", "per degree of freedom"), ("_mps", "m/s"),
                ("_deg", "deg"), ("_m", "m"))


def metric_unit(metric: str) -> str:
    """Unit of a metric column from its name (``forward_outage_60_m`` -> ``m``)."""
    for suffix, unit in METRIC_UNITS:
        if metric.endswith(suffix):
            return unit
    return "-"


def metric_title(metric: str) -> str:
    """``forward_outage_60_m`` -> ``forward: 60 s outage, max horizontal error RMS``."""
    sol, _, rest = metric.partition("_")
    if rest.startswith("outage_"):
        length = rest[len("outage_"):].rsplit("_", 1)[0]
        return f"{sol}: {length} s outages, RMS of the max horizontal error"
    names = {"pos_rms_h_m": "horizontal position RMS", "vel_rms_h_mps": "horizontal velocity RMS",
             "heading_rms_deg": "heading RMS", "nees_mean": "mean NEES / dof"}
    if metric == "nis_mean":
        return "mean NIS / dof"
    return f"{sol}: {names.get(rest, rest)}"


# --------------------------------------------------------------------------------------------------
# plot functions (draw on given axes)

def plot_velocity_mistuning(axes: Sequence[Any], runs: Mapping[str, pd.DataFrame], gnss: pd.DataFrame | None,
                            windows: Sequence[tuple[float, float]] = ()) -> None:
    """V_E and V_N of the INS against GNSS for several variants, and INS minus GNSS [m/s].

    Parameters
    ----------
    axes : 4 Axes
        V_E, V_N, V_E - GNSS, V_N - GNSS (top to bottom).
    runs : mapping label -> trajectory (index ``t_s`` [s], ``vel_e``, ``vel_n`` [m/s])
        The first is drawn as the correct tuning, the second as the mis-tuned one.
    gnss : DataFrame or None
        GNSS fixes (index ``t_s``, ``vel_e``, ``vel_n`` [m/s]).
    windows : list of (start, end) [s]
        GNSS outages of the run (shaded).
    """
    colors = [FORWARD, MISTUNED, SMOOTHED, "#555555"]
    comps = (("vel_e", "V_E east"), ("vel_n", "V_N north"))
    for k, (col, name) in enumerate(comps):
        ax = axes[k]
        shade_spans(ax, windows, PROTOCOL, "GNSS outage", alpha=0.2)
        if gnss is not None and len(gnss):
            ax.plot(gnss.index, gnss[col], ".", ms=2.5, color=GNSS, label="GNSS")
        for (label, traj), color in zip(runs.items(), colors):
            ax.plot(traj.index, traj[col], lw=0.9, color=color, label=f"INS {label}")
        ax.set_ylabel(f"{name.split()[0]} [m/s]")
        ax.set_title(f"{name}: INS against GNSS", fontsize=9, loc="left")
        ax.grid(alpha=0.3)
        ax_d = axes[k + 2]
        shade_spans(ax_d, windows, PROTOCOL, "GNSS outage", alpha=0.2)
        if gnss is not None and len(gnss):
            t_g = gnss.index.to_numpy(float)
            for (label, traj), color in zip(runs.items(), colors):
                t = traj.index.to_numpy(float)
                sel = (t_g >= t[0]) & (t_g <= t[-1])
                diff = np.interp(t_g[sel], t, traj[col].to_numpy(float)) - gnss[col].to_numpy(float)[sel]
                ax_d.plot(t_g[sel], diff, lw=0.8, color=color, label=f"INS {label} - GNSS")
        ax_d.set_ylabel(f"d{name.split()[0]} [m/s]")
        ax_d.set_title(f"{name}: INS minus GNSS", fontsize=9, loc="left")
        ax_d.grid(alpha=0.3)
    for ax in axes:
        ax.set_xlabel(T_LABEL)
    for ax in (axes[0], axes[2]):
        handles, labels = ax.get_legend_handles_labels()
        if handles:
            ax.legend(fontsize=7.5, framealpha=0.85, loc="upper right", ncol=2)


def plot_metric_by_variant(ax, values: pd.DataFrame, metric: str, *, smoothed: pd.Series | None = None) -> None:
    """Horizontal bars of one metric per variant (mean over the recordings).

    ``values``: index = variant label, column ``value`` (the metric in the unit of its name).
    ``smoothed``: the same metric of the smoothed solution per variant, drawn beside it.
    """
    if values is None or len(values) == 0:
        placeholder(ax, metric_title(metric), "no completed variant")
        return
    y = np.arange(len(values))
    h = 0.38 if smoothed is not None else 0.7
    ax.barh(y, values["value"].to_numpy(float), height=h, color=FORWARD, label=metric.split("_")[0])
    if smoothed is not None:
        sm = smoothed.reindex(values.index).to_numpy(float)
        ax.barh(y + h, sm, height=h, color=SMOOTHED, label="smoothed")
        ax.legend(fontsize=7.5, loc="lower right")
    ax.set_yticks(y + (h / 2 if smoothed is not None else 0.0))
    ax.set_yticklabels([str(v) for v in values.index], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel(f"{metric_title(metric)} [{metric_unit(metric)}]")
    ax.set_ylabel("variant [-]")
    ax.grid(alpha=0.3, axis="x")


def plot_cost_by_variant(ax, cost: pd.DataFrame) -> None:
    """CPU time per variant [s] (mean over recordings); ``cost``: index variant, ``cpu_s``, ``wall_s``."""
    if cost is None or len(cost) == 0:
        placeholder(ax, "cost per variant", "no completed variant")
        return
    y = np.arange(len(cost))
    ax.barh(y - 0.2, cost["cpu_s"].to_numpy(float), height=0.4, color=FORWARD, label="CPU")
    ax.barh(y + 0.2, cost["wall_s"].to_numpy(float), height=0.4, color=GNSS, label="wall")
    ax.set_yticks(y)
    ax.set_yticklabels([str(v) for v in cost.index], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("time per variant and recording [s]")
    ax.set_ylabel("variant [-]")
    ax.grid(alpha=0.3, axis="x")
    ax.legend(fontsize=7.5, loc="lower right")


# --------------------------------------------------------------------------------------------------
# the page

def _png_figure(draw, size: tuple[float, float], left_labels: Sequence[str] = (), *, name: str = "figure",
                failed: list[str] | None = None) -> str:
    """Render ``draw(fig)`` to a PNG data URI; ``left_labels``: tick labels the left margin must hold.

    A figure that raises becomes a "could not be drawn" panel and is appended to ``failed`` (the page lists
    those at the top and counts them in ``<body data-figures-failed>``): never a silent replacement."""

    fig = new_figure(*size)
    try:
        draw(fig)
    except Exception as exc:  # noqa: BLE001 - one broken plot must not lose the whole report
        log.exception("sweep report: figure %s failed", name)
        reason = " ".join(f"{type(exc).__name__}: {exc}".split())
        if failed is not None:
            failed.append(f"{name} ({reason})")
        fig = new_figure(size[0], 2.0)
        placeholder(fig.add_subplot(1, 1, 1), name, f"could not be drawn: {reason}")
        left_labels = ()
    fit_margins(fig)
    if left_labels:
        # about 0.055 in per character at 7 pt, plus the axis label
        left_in = min(0.6 * size[0], 0.45 + 0.055 * max(len(str(x)) for x in left_labels))
        fig.subplots_adjust(left=left_in / size[0])
    return "data:image/png;base64," + base64.b64encode(figure_png(fig)).decode("ascii")


def _figure_html(uri: str, n: int, caption: str, name: str) -> str:
    return (f'<figure id="fig-{name}"><img alt="{html.escape(name)}" src="{uri}">'
            f"<figcaption>Figure {n}. {caption}</figcaption></figure>")


def _per_variant(ok: pd.DataFrame, column: str) -> pd.DataFrame:
    g = ok.groupby("variant", sort=False)[column].mean()
    return pd.DataFrame({"value": g}).dropna()


def build_sweep_html(table: pd.DataFrame, best: list[dict[str, Any]], *, mistuning: dict[str, Any] | None = None,
                     title: str = "bins500 sweep") -> str:
    """The report page of a results table (see the module docstring)."""

    parts: list[str] = []
    failed: list[str] = []
    n_fig = 0
    ok = table[table["status"] == "ok"] if len(table) else table
    n_failed = int((table["status"] != "ok").sum()) if len(table) else 0
    recs = sorted(table["recording"].dropna().unique()) if len(table) else []
    created = datetime.now(timezone.utc).isoformat(timespec="seconds")
    kpi = (f'<div class="kpi"><div><b>{len(table)}</b><span>recording x variant pairs</span></div>'
           f'<div><b>{len(recs)}</b><span>recordings</span></div>'
           f'<div><b>{table["variant_hash"].nunique() if len(table) else 0}</b><span>variants</span></div>'
           f'<div><b>{n_failed}</b><span>failed</span></div></div>')
    parts.append(f'<section id="overview"><h2>Overview</h2>{kpi}<p>Recordings: '
                 + ", ".join(html.escape(Path(r).name) for r in recs) + "</p></section>")

    # best variant per metric
    rows = [{**r, "metric": metric_title(r["metric"]), "unit": metric_unit(r["metric"])} for r in best]
    parts.append('<section id="best"><h2>Best variant per metric</h2>'
                 + (html_table(rows, [("metric", "metric"), ("unit", "unit"), ("rule", "best is"),
                                      ("best_variant", "best variant"), ("best_value", "best value"),
                                      ("worst_variant", "worst variant"), ("worst_value", "worst value"),
                                      ("n_variants", "variants ranked")],
                               left=("metric", "unit", "rule", "best_variant", "worst_variant"))
                    if rows else '<p class="na">no completed variant</p>')
                 + "<p>Over several recordings each variant's mean over the recordings is ranked (variants that "
                   "failed on a recording are not ranked). NEES and NIS are ranked by |log(value)|.</p></section>")

    # mis-tuning figure
    mis_parts = ['<section id="mistuning"><h2>Correct against 10x mis-tuned drift-model coefficients</h2>']
    if mistuning is not None:
        n_fig += 1

        def draw(fig):
            axes = fig.subplots(4, 1, sharex=True)
            plot_velocity_mistuning(axes, mistuning["runs"], mistuning.get("gnss"), mistuning.get("windows", ()))

        uri = _png_figure(draw, (11.0, 10.0), name="mistuning", failed=failed)
        mis_parts.append(_figure_html(uri, n_fig, html.escape(mistuning["caption"]), "mistuning"))
    else:
        mis_parts.append('<p class="na">not in this sweep: it needs two completed variants of one recording that '
                         "differ only in drift_model_scale (1 and 10)</p>")
    mis_parts.append("</section>")
    parts.extend(mis_parts)

    # metric bars
    if len(ok):
        metric_parts = ['<section id="metrics"><h2>Metrics per variant</h2>']
        metrics = [m for m in metric_columns(ok) if m.startswith("forward_")]
        outage_metrics = [m for m in metrics if "_outage_" in m] or metrics[:1]
        n_var = ok["variant"].nunique()
        for m in outage_metrics + [m for m in ("forward_pos_rms_h_m",) if m in metrics]:
            sm_col = "smoothed" + m[len("forward"):]
            sm = _per_variant(ok, sm_col)["value"] if sm_col in ok.columns and ok[sm_col].notna().any() else None
            values = _per_variant(ok, m)
            n_fig += 1

            def draw(fig, values=values, m=m, sm=sm):
                plot_metric_by_variant(fig.add_subplot(1, 1, 1), values, m, smoothed=sm)

            uri = _png_figure(draw, (11.0, 1.2 + 0.28 * n_var * (2 if sm is not None else 1)),
                              left_labels=list(values.index), name=f"metric-{m}", failed=failed)
            metric_parts.append(_figure_html(uri, n_fig, html.escape(metric_title(m)) + " (mean over recordings).",
                                             f"metric-{m}"))
        cost = ok.groupby("variant", sort=False)[["cpu_s", "wall_s"]].mean()
        n_fig += 1
        uri = _png_figure(lambda fig: plot_cost_by_variant(fig.add_subplot(1, 1, 1), cost),
                          (11.0, 1.2 + 0.3 * n_var), left_labels=list(cost.index), name="cost", failed=failed)
        metric_parts.append(_figure_html(uri, n_fig, "Cost per variant: CPU and wall time of one recording's "
                                         "protocol runs in its worker (mean over recordings).", "cost"))
        metric_parts.append("</section>")
        parts.extend(metric_parts)

    # full table
    axis_cols = _table_axis_columns(table)
    metric_cols = [m for m in metric_columns(ok) if m in table.columns] if len(ok) else []
    shown = ["recording_name", "variant_hash_short", *axis_cols, "status", *metric_cols, "cpu_s", "wall_s", "error"]
    display = table.copy()
    display["recording_name"] = display["recording"].map(lambda p: Path(str(p)).name)
    display["variant_hash_short"] = display["variant_hash"].map(lambda h: str(h)[:12])
    cols = [(c, c if c not in ("recording_name", "variant_hash_short")
             else {"recording_name": "recording", "variant_hash_short": "variant hash"}[c])
            for c in shown if c in display.columns]
    records = display.replace({np.nan: None}).to_dict("records")
    parts.append('<section id="results"><h2>All results</h2>'
                 + html_table(records, cols, left=("recording_name", "variant_hash_short", "status", "error",
                                                   *axis_cols))
                 + "<p>The same table is in results.csv and results.parquet; each row's full configuration is "
                   "in variants/&lt;key&gt;.json.</p></section>")

    if failed:
        parts.insert(1, f'<p class="no">{len(failed)} figure(s) could not be drawn: '
                     + html.escape("; ".join(failed)) + "</p>")
    nav = "".join(f'<a href="#{a}">{t}</a>' for a, t in (("overview", "overview"), ("best", "best variants"),
                                                           ("mistuning", "mis-tuning"), ("metrics", "metrics"),
                                                           ("results", "all results")))
    return (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
            f'<style>{CSS}</style></head><body data-figures-failed="{len(failed)}">'
            f"<header><h1>{html.escape(title)}</h1>"
            f'<div class="sub">bins500-graph {html.escape(__version__)} · {created} · <nav>{nav}</nav></div></header>'
            f"<main>{''.join(parts)}</main><script>{SCRIPT}</script></body></html>")


def _table_axis_columns(table: pd.DataFrame) -> list[str]:
    cols = list(table.columns)
    if "variant" not in cols or "smoothed" not in cols:
        return []
    return cols[cols.index("variant") + 1:cols.index("smoothed") + 1]


def mistuning_data(out_dir: str | os.PathLike, table: pd.DataFrame, outage: tuple[float, float] | None) -> dict | None:
    """Trajectories of the drift_model_scale 1 and 10 pair re-run with the first outage pattern.

    Falls back to the stored GNSS-aided trajectories when no outage pattern is given.
    """
    pair = mistuning_pair(table)
    if pair is None:
        return None
    correct, wrong = pair
    runs, gnss, windows = {}, None, []
    try:
        for row, label in ((correct, "drift x1 (correct)"), (wrong, "drift x10 (mis-tuned)")):
            if outage is not None:
                traj, gnss, windows = outage_run_trajectory(out_dir, row["key"], *outage)
            else:
                traj = read_trajectory(out_dir, row["key"])
            t_nav = row.get("t_nav_start_s")
            runs[label] = traj[traj.index > t_nav] if t_nav is not None and np.isfinite(t_nav) else traj
    except Exception as exc:  # noqa: BLE001 - the figure is optional; the tables must still be written
        log.warning("sweep report: mis-tuning trajectories unavailable (%s: %s)", type(exc).__name__, exc)
        return None
    if gnss is not None and runs:
        t0 = min(float(t.index[0]) for t in runs.values())
        gnss = gnss[gnss.index >= t0]
    what = (f"first {outage[0]:g} s outage pattern (every {outage[1]:g} s, shaded)" if outage
            else "GNSS-aided runs")
    caption = (f"V_E and V_N of the INS (dark) against GNSS (light) for the correct drift-model coefficients "
               f"and 10x the nominal drift and diffusion coefficients; {what}; recording "
               f"{Path(str(correct['recording'])).name}; variants '{correct['variant']}' and '{wrong['variant']}'. "
               f"Bottom: INS minus GNSS.")
    return {"runs": runs, "gnss": gnss, "windows": windows, "caption": caption}


def write_sweep_report(out_dir: str | os.PathLike, table: pd.DataFrame, *, matrix: Any = None,
                       output: str | os.PathLike | None = None) -> Path:
    """Write ``SWEEP/report.html`` (atomically) from a results table; returns its path."""

    out_dir = Path(out_dir)
    outage = tuple(matrix.outages[0]) if matrix is not None and matrix.outages else None
    mis = mistuning_data(out_dir, table, outage) if len(table) else None
    title = f"bins500 sweep: {Path(matrix.path).name}" if matrix is not None else "bins500 sweep"
    page = build_sweep_html(table, best_variants(table) if len(table) else [], mistuning=mis, title=title)
    path = Path(output) if output is not None else out_dir / "report.html"
    atomic_write_text(path, page)
    return path
