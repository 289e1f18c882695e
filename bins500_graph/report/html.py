"""Assemble the self-contained HTML accuracy report: figures as base64 PNG, tables as HTML.

The page has no external resource (no scripts, fonts or style sheets from the network): it opens
offline and can be mailed.  A tiny inline script marks ``<body data-images-ok="N/M">`` once every
image has loaded (the browser test reads it).  Figures are rendered with matplotlib's Agg canvas on
:class:`matplotlib.figure.Figure` objects (no pyplot state), each by one function of
:mod:`bins500_graph.report.figures`.

References
----------
WHATWG HTML Living Standard, section 4.8.3 (``img`` and ``data:`` URLs, RFC 2397).
"""

from __future__ import annotations

import base64
import html
import io
import logging
import time
from datetime import datetime, timezone
from typing import Any, Callable

import numpy as np
import pandas as pd

from bins500_graph._version import __version__
from bins500_graph.io import run_folder
from bins500_graph.report import accuracy as acc
from bins500_graph.report import availability as av
from bins500_graph.report import data as rd
from bins500_graph.report import sensors as sens
from bins500_graph.report import tables as tab
from bins500_graph.base.units import MPS2_TO_MG, RPS_TO_DPH

log = logging.getLogger(__name__)

DPI = 96

CSS = """
body { font-family: -apple-system, 'Segoe UI', 'DejaVu Sans', Helvetica, Arial, sans-serif; margin: 0;
       background: #f5f6f8; color: #1d2330; }
header { background: #1f2c44; color: #fff; padding: 18px 32px; }
header h1 { margin: 0 0 4px 0; font-size: 22px; font-weight: 600; }
header .sub { color: #c9d3e6; font-size: 13px; }
main { max-width: 1240px; margin: 0 auto; padding: 12px 24px 48px 24px; }
section { background: #fff; border: 1px solid #dde1e8; border-radius: 6px; margin: 16px 0; padding: 8px 20px 16px 20px; }
h2 { font-size: 17px; border-bottom: 1px solid #e3e6ec; padding-bottom: 6px; }
figure { margin: 12px 0 20px 0; }
figure img { max-width: 100%; height: auto; display: block; margin: 0 auto; }
figcaption { font-size: 12.5px; color: #4a5263; margin-top: 4px; }
table { border-collapse: collapse; font-size: 12.5px; margin: 8px 0; }
th, td { border: 1px solid #dde1e8; padding: 3px 8px; text-align: right; }
th { background: #eef1f6; text-align: center; }
td.l, th.l { text-align: left; }
.kpi { display: flex; flex-wrap: wrap; gap: 12px; margin: 8px 0; }
.kpi div { background: #eef3fb; border-radius: 6px; padding: 8px 14px; min-width: 150px; }
.kpi b { display: block; font-size: 20px; color: #1f5fa8; }
.kpi span { font-size: 11.5px; color: #4a5263; }
.na { color: #888; font-style: italic; }
.ok { color: #1b7a34; font-weight: 600; } .no { color: #a33; font-weight: 600; }
pre { background: #f4f5f7; padding: 8px; font-size: 11.5px; overflow-x: auto; max-height: 420px; }
nav a { margin-right: 12px; font-size: 13px; color: #1f5fa8; text-decoration: none; }
"""

SCRIPT = """
(function () {
  function check() {
    var imgs = document.getElementsByTagName('img'), ok = 0;
    for (var i = 0; i < imgs.length; i++) { if (imgs[i].complete && imgs[i].naturalWidth > 0) ok++; }
    document.body.setAttribute('data-images-ok', ok + '/' + imgs.length);
  }
  window.addEventListener('load', check);
  check();
})();
"""


def figure_png(fig, dpi: int = DPI) -> bytes:
    """PNG bytes of a matplotlib Figure (Agg canvas, no pyplot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def new_figure(width_in: float, height_in: float):
    """A pyplot-free Figure (margins set by :func:`fit_margins` after drawing)."""
    from matplotlib.figure import Figure

    return Figure(figsize=(width_in, height_in))


def fit_margins(fig) -> None:
    """Fixed margins in inches (labels, titles, twin axes) instead of a layout engine.

    Constrained layout measures every text twice and doubled the rendering time of the report;
    the plots here have predictable decorations, so margins in inches are enough.
    """
    if not fig.axes:
        return
    w, h = fig.get_size_inches()
    gs = fig.axes[0].get_subplotspec().get_gridspec() if fig.axes[0].get_subplotspec() else None
    nrows, ncols = (gs.nrows, gs.ncols) if gs is not None else (1, 1)
    twin = any(ax.yaxis.get_label_position() == "right" and ax.get_ylabel() for ax in fig.axes)
    left, right, bottom, top = 0.85, 0.85 if twin else 0.2, 0.55, 0.4
    cell_h = (h - bottom - top) / nrows
    cell_w = (w - left - right) / ncols
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
                        hspace=min(0.9, 0.62 / max(cell_h - 0.62, 0.3)) if nrows > 1 else 0.2,
                        wspace=min(0.6, 0.95 / max(cell_w - 0.95, 0.3)) if ncols > 1 else 0.2)


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return '<span class="na">—</span>'
    if isinstance(value, bool):
        return '<span class="ok">yes</span>' if value else '<span class="no">no</span>'
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if v != 0 and (abs(v) >= 1e5 or abs(v) < 10 ** (-digits)):
            return f"{v:.{digits}e}"
        return f"{v:.{digits}f}"
    return html.escape(str(value))


def html_table(rows: list[dict[str, Any]], columns: list[tuple[str, str]], left: tuple[str, ...] = ()) -> str:
    """An HTML table: ``columns`` = [(key, header with unit)]."""
    head = "".join(f'<th class="{"l" if k in left else ""}">{html.escape(h)}</th>' for k, h in columns)
    body = []
    for r in rows:
        cells = "".join(f'<td class="{"l" if k in left else ""}">{_fmt(r.get(k))}</td>' for k, _ in columns)
        body.append(f"<tr>{cells}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


class _Page:
    def __init__(self):
        self.sections: list[tuple[str, str, list[str]]] = []
        self.n_figures = 0
        self.render_s: dict[str, float] = {}
        self.failed: dict[str, str] = {}  # figure (or its data) -> "ExceptionType: message"; never silent

    def fail(self, name: str, exc: BaseException) -> None:
        """Record that figure ``name`` (or the data it draws) raised: the page and the caller are told."""
        log.error("report: figure %s failed", name, exc_info=exc)
        self.failed[name] = " ".join(f"{type(exc).__name__}: {exc}".split())

    def section(self, anchor: str, title: str) -> list[str]:
        parts: list[str] = []
        self.sections.append((anchor, title, parts))
        return parts

    def figure(self, parts: list[str], name: str, size: tuple[float, float], draw: Callable, caption: str,
               available: bool = True) -> None:
        """Render ``draw(fig)`` as an embedded PNG; a missing-data placeholder gets a compact figure."""
        t0 = time.perf_counter()
        if not available:
            size = (min(size[0], 9.0), 1.6)
        fig = new_figure(*size)
        try:
            draw(fig)
        except Exception as exc:  # noqa: BLE001 - one broken plot must not lose the whole report
            self.fail(name, exc)
            from bins500_graph.report.figures import placeholder

            fig = new_figure(size[0], 2.0)
            placeholder(fig.add_subplot(1, 1, 1), name, f"could not be drawn: {self.failed[name]}")
        fit_margins(fig)
        png = figure_png(fig)
        self.render_s[name] = time.perf_counter() - t0
        self.n_figures += 1
        uri = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
        note = "" if available else ' <span class="na">(not in this run)</span>'
        if name in self.failed:
            note = f' <span class="no">(could not be drawn: {html.escape(self.failed[name])})</span>'
        mark = ' class="failed"' if name in self.failed else ""
        parts.append(f'<figure id="fig-{name}"{mark}><img alt="{html.escape(name)}" src="{uri}">'
                     f"<figcaption>Figure {self.n_figures}. {caption}{note}</figcaption></figure>")


def _sensor_frame(df: pd.DataFrame | None, triad: str, t_min: float | None = None) -> pd.DataFrame | None:
    """Bias columns of a sensor-error table converted to deg/h or mg (sigmas too), decimated."""
    if df is None or len(df) == 0:
        return None
    factor = RPS_TO_DPH if triad == "gyro" else MPS2_TO_MG
    cols = [c for c in df.columns if c.startswith(f"{triad}_bias_") or c.startswith(f"sd_{triad}_bias_")]
    if not cols:
        return None
    out = rd.decimate(df[cols]) * factor
    if t_min is not None:
        out = out[out.index >= t_min]
    return out


def _spans(modes: pd.DataFrame | None, names: tuple[str, ...]) -> list[tuple[float, float, str]]:
    if modes is None:
        return []
    return [(float(r.t_start_s), float(r.t_end_s), str(r.mode)) for r in modes.itertuples() if r.mode in names]


def _calibration_file_text(value) -> str:
    """``summary["calibration_file"]``: a path (forward/evaluate) or a calibrate run's {parent, refined, ...}."""
    if isinstance(value, dict):
        return f"{value.get('parent')} (refined file written: {value.get('refined')})"
    return str(value)


# the outage protocol's parts (evaluation.protocol.evaluate, docs/evaluation.md)
STAGE_NOTES = {"forward_aided": "GNSS-aided forward run, with the patterns' snapshots",
               "smoother_aided": "GNSS-aided smoother run",
               "forward_patterns": "masked forward runs from their snapshots, summed over the worker processes",
               "smoother_patterns": "masked smoother solves, summed over the worker processes",
               "patterns_wall": "wall time of all masked runs (worker processes in parallel)"}


def stage_timing_rows(timing_s: dict[str, Any] | None, report_s: float | None = None) -> list[dict[str, Any]]:
    """Rows ``{stage, seconds, note}`` of the stage-timing table: the run's ``timing_s`` in pipeline order
    (:data:`bins500_graph.io.run_folder.STAGES`, then the command's own stages, then ``total``), the
    ``report`` row with ``report_s`` (this page) when given."""
    timing = dict(timing_s or {})
    order = list(run_folder.STAGES) + [k for k in timing if k not in run_folder.STAGES and k != "total"]
    rows = []
    for stage in order:
        seconds, note = timing.get(stage), STAGE_NOTES.get(stage, "")
        if stage == "report" and report_s is not None:
            seconds, note = report_s, "this page, up to its provenance section"
        elif seconds is None:
            note = "did not run"
        rows.append({"stage": stage, "seconds": seconds, "note": note})
    rows.append({"stage": "total", "seconds": timing.get("total"), "note": "the command that wrote summary.json"})
    return rows


def build_html(data: rd.RunData, *, started_s: float | None = None) -> str:
    """The whole report page of one run (see the module docstring); :func:`build_page` without the failures."""
    return build_page(data, started_s=started_s)[0]


def build_page(data: rd.RunData, *, started_s: float | None = None) -> tuple[str, dict[str, str]]:
    """The whole report page of one run and the figures that could not be drawn.

    ``started_s``: ``time.perf_counter()`` when the report began (loading the run folder included);
    default the call of this function.  The provenance section states the report's time from it.

    Returns ``(html, failed)``: ``failed`` maps each figure that raised (drawn as a placeholder that says so,
    listed at the top of the page and counted in ``<body data-figures-failed>``) to the error.
    """
    from bins500_graph.report import figures as fg

    t_start = time.perf_counter()
    started_s = t_start if started_s is None else started_s
    page = _Page()
    s = data.summary
    fwd = data.forward.get("trajectory")
    if fwd is None:
        from bins500_graph.base.errors import Bins500Error

        raise Bins500Error("run folder holds no forward_trajectory.parquet", data.run_dir)
    smo = data.smoothed.get("trajectory") if data.has_smoothed else None
    fwd_d = rd.decimate(fwd)
    smo_d = rd.decimate(smo) if smo is not None else None
    truth = data.reference_table  # the simulator's truth, else the recording's (or the run's) reference trajectory
    truth_d = rd.decimate(truth) if truth is not None else None
    lat0, lon0, h0 = rd.origin_of(data)
    gnss = rd.valid_gnss(data)
    gaps = av.natural_gaps(data)
    windows = av.protocol_windows(data)
    shortest = min((w[2] for w in windows), key=float) if windows else None
    protocol = [(a, b) for a, b, k in windows if k == shortest]
    t_nav = data.t_nav_start_s
    ref = s.get("reference") or data.reference_name

    # ---------------------------------------------------------------- the calibration loop (bins500 demo)
    gain = s.get("calibration_gain")
    if gain:
        parts = page.section("calibration-gain", "Calibration loop: factory against refined on the next drive")
        grows, prows = tab.calibration_gain_rows(s)
        rec = gain.get("recording") or {}
        nav = rec.get("path", "?") if isinstance(rec, dict) else str(rec)
        parts.append(f"<p>Calibrated on <code>{html.escape(str(gain.get('calibrated_on')))}</code>; this run "
                     f"navigates <code>{html.escape(str(nav))}</code>, another drive of the same unit, with the "
                     f"refined file, and once more with the factory file (forward filter, state set "
                     f"{html.escape(str(gain.get('state_set')))}, same configuration, errors vs "
                     f"{html.escape(str(gain.get('reference')))}). Change: refined / factory - 1.</p>")
        parts.append(html_table(grows, [("metric", "metric (forward filter)"), ("factory", "factory file"),
                                        ("refined", "refined file"), ("change_pct", "change [%]")], left=("metric",)))
        parts.append(f"<p>{len(prows)} parameters refined (passed the observability gate on the calibration "
                     "drive); error = value - truth (the simulated unit's true parameter).</p>")
        parts.append(html_table(prows, [("parameter", "parameter [unit in name]"), ("factory", "factory"),
                                        ("refined", "refined"), ("change", "refined - factory"), ("sd", "σ"),
                                        ("truth", "truth"), ("factory_error", "factory error"),
                                        ("refined_error", "refined error")], left=("parameter",)))

    # ---------------------------------------------------------------- overview
    parts = overview = page.section("overview", "Summary")
    kpis = []
    for label, block in (("forward", s.get("forward")), ("smoothed", s.get("smoothed"))):
        block = block or {}
        kpis.append((f"{label}: horizontal RMS vs {ref}", block.get("pos_rms_h_m"), "m"))
        kpis.append((f"{label}: heading RMS", block.get("heading_rms_deg"), "deg"))
    cons = s.get("consistency") or {}
    kpis.append(("forward NEES / dof", cons.get("forward_nees_mean"), ""))
    kpis.append(("NIS / dof", cons.get("nis_mean"), ""))
    parts.append('<div class="kpi">' + "".join(
        f"<div><b>{_fmt(v)}{' ' + u if v is not None and u else ''}</b><span>{html.escape(k)}</span></div>"
        for k, v, u in kpis) + "</div>")
    if not data.has_smoothed:
        parts.append('<p class="na">This run has no smoothed solution: smoothed curves, tables and the separation '
                     'are marked "not in this run" (a calibrate run adds them).</p>')
    if data.recording is None:
        parts.append(f'<p class="na">Recording not available ({html.escape(data.recording_note)}): raw-signal, GNSS and '
                     "truth figures are placeholders.</p>")

    # ---------------------------------------------------------------- trajectory
    parts = page.section("trajectory", "Trajectory and attitude")

    def draw_map(fig):
        ax = fig.add_subplot(1, 1, 1)
        f_ne = rd.local_ne(fwd_d["lat"], fwd_d["lon"], lat0, lon0, h0)
        s_ne = rd.local_ne(smo_d["lat"], smo_d["lon"], lat0, lon0, h0) if smo_d is not None else None
        t_ne = rd.local_ne(truth_d["lat"], truth_d["lon"], lat0, lon0, h0) if truth_d is not None else None
        g_d = rd.decimate(gnss)
        g_ne = rd.local_ne(g_d["lat"], g_d["lon"], lat0, lon0, h0) if len(g_d) else None
        t = fwd.index.to_numpy(float)

        def cut(spans):
            out = []
            for a, b in spans:
                sel = (t >= a) & (t <= b)
                if sel.sum() > 1:
                    tr = rd.decimate(fwd.loc[sel], 500)
                    out.append(rd.local_ne(tr["lat"], tr["lon"], lat0, lon0, h0))
            return out

        fg.plot_trajectory_map(ax, f_ne, s_ne, g_ne, cut(gaps), cut(protocol), t_ne, truth_label=data.reference_name)

    page.figure(parts, "trajectory", (8.5, 7.0), draw_map,
                "Horizontal trajectory, north and east metres from the start point (WGS-84 radii), GNSS fixes "
                "overlaid; the forward solution inside the drive's own GNSS gaps (grey) and inside the "
                "outage-protocol windows of the shortest length (amber) is highlighted.")
    phases = _spans(data.forward.get("modes"), ("coarse", "fine", "in_motion_alignment"))
    page.figure(parts, "attitude", (11.5, 7.5),
                lambda fig: fg.plot_attitude(fig, fwd_d, smo_d, truth_d, phases, truth_label=data.reference_name),
                "True heading, pitch and roll of the IMU axes (paper figs. 5-7); alignment phases shaded.")

    # ---------------------------------------------------------------- sensors
    parts = page.section("sensors", "Sensor signals and sensor-error estimates")
    segment = None
    try:
        segment = sens.raw_and_prefiltered(data)
    except Exception as exc:  # noqa: BLE001
        page.fail("raw_prefiltered", exc)
    page.figure(parts, "raw_prefiltered", (11.5, 6.5), lambda fig: fg.plot_raw_vs_prefiltered(fig, segment),
                "Raw sensor output (grey) against the robust prefilter's output with the calibration applied "
                "(paper figs. 8-9): overview around the sharpest turn after alignment (raw as min-max envelope) "
                "and a zoomed segment with every sample.", available=segment is not None)
    se = data.forward.get("sensor_errors")
    sse = data.smoothed.get("bias")
    t_truth = fwd_d.index.to_numpy(float)
    if sse is not None and len(sse):
        t_truth = np.union1d(t_truth, rd.decimate(sse).index.to_numpy(float))
    sens_truth = sens.sensor_error_truth(data, t_truth)
    for triad, unit, title, paper in (("gyro", "dph", "Residual gyro drift", "figs. 10-12"),
                                      ("accel", "mg", "Accelerometer bias", "fig. 13")):
        f_df = _sensor_frame(se, triad)
        s_df = _sensor_frame(sse, triad)
        truth_note = ("truth = true minus applied calibration + temperature terms + Gauss-Markov history"
                      if sens_truth is not None else "no truth in this recording")
        smo_note = "" if s_df is not None else " Smoothed estimate: not in this run."
        page.figure(parts, f"{triad}_bias", (11.5, 7.0),
                    lambda fig, f_df=f_df, s_df=s_df, triad=triad, unit=unit:
                    fg.plot_sensor_estimates(fig, triad, unit, f_df, s_df, sens_truth, t_nav),
                    f"{title} estimates with ±3σ bands, forward and smoothed ({paper}); {truth_note}.{smo_note}")
    drift = None
    try:
        drift = sens.alignment_drift(data)
    except Exception as exc:  # noqa: BLE001
        page.fail("alignment_drift", exc)
    if drift is not None and len(drift):
        a, b = drift.index[0] - 5.0, drift.index[-1] + 5.0
        f_al = _sensor_frame(se, "gyro")
        f_al = f_al[(f_al.index >= a) & (f_al.index <= b)] if f_al is not None else None
        tr_al = sens_truth[(sens_truth.index >= a) & (sens_truth.index <= b)] if sens_truth is not None else None
    else:
        f_al = tr_al = None
    page.figure(parts, "alignment_drift", (11.5, 3.8), lambda fig: fg.plot_alignment_drift(fig, drift, f_al, tr_al),
                "Each gyro's real residual drift during fine alignment, measured as the mean of the prefiltered "
                "rate minus the Earth rate in body axes over 10 s intervals, against the filter's estimate "
                "(paper fig. 12).", available=drift is not None and len(drift) > 0)

    # ---------------------------------------------------------------- navigation accuracy
    parts = page.section("accuracy", "Navigation accuracy")
    g_dec = rd.decimate(gnss) if len(gnss) else None
    page.figure(parts, "velocity", (11.5, 6.0),
                lambda fig: fg.plot_velocity_vs_gnss(fig, fwd_d, g_dec, smo_d, gaps),
                "East and north velocity of the INS (dark) against GNSS (light), paper figs. 14-15.")
    avail = av.gnss_availability(data)
    page.figure(parts, "gnss_availability", (11.5, 2.8),
                lambda fig: fg.plot_gnss_availability(fig.add_subplot(1, 1, 1), avail, gaps, protocol),
                "GNSS availability (paper fig. 16): 1 = fix, 0 = none; the drive's natural gaps (grey) are "
                f"distinguished from the outage-protocol gaps (amber, {shortest or '—'} s pattern, unshifted).",
                available=len(avail) > 0)
    pe_f = acc.position_errors(data, fwd_d)
    pe_s = acc.position_errors(data, smo_d) if smo_d is not None else None
    flagged = tab.flag_spans(data, "forward") + tab.flag_spans(data, "smoothed")
    page.figure(parts, "position_error", (11.5, 6.0),
                lambda fig: fg.plot_position_errors(fig, pe_f, pe_s, gaps, flagged),
                "Circular position error dS with the Krasovsky-ellipsoid formula of the paper (fig. 19; against "
                "GNSS, solution carried to the antenna; the formula omits cos φ on the longitude term, so it "
                "overstates east errors) and the horizontal error on WGS-84 radii "
                f"(against {pe_f['reference']}).")
    err_f = acc.truth_errors(data, fwd_d[fwd_d.index >= t_nav] if np.isfinite(t_nav) else fwd_d)
    err_s = acc.truth_errors(data, smo_d) if smo_d is not None else None
    page.figure(parts, "truth_errors", (11.5, 6.0),
                lambda fig: fg.plot_truth_errors(fig, err_f, fwd_d, err_s, smo_d, flagged),
                f"Position, velocity and heading errors against {data.reference_name} with the filters' own ±3σ; segments "
                "flagged degraded (forward or smoothed; table below) shaded.", available=err_f is not None)
    frows = tab.flag_rows(data)
    if frows:
        parts.append(f'<p id="flags">Flagged segments ({len(frows)} shown; all of them in forward_flags.parquet / '
                     'smoothed_flags.parquet; docs/reliability.md): <b>degraded</b> = the solution inside the '
                     'span may lie outside its sigma, <b>repair</b> = data repaired, <b>note</b> = faulty data '
                     'ignored or a mild event.</p>')
        parts.append(html_table(frows, [("solution", "solution"), ("t_start_s", "start [s]"), ("t_end_s", "end [s]"),
                                        ("source", "source"), ("kind", "kind"), ("severity", "severity"),
                                        ("count", "events [-]"), ("detail", "detail")],
                                left=("solution", "source", "kind", "severity", "detail")))
    else:
        parts.append('<p class="na" id="flags">Flagged segments: none in this run (no forward_flags.parquet / '
                     'smoothed_flags.parquet rows).</p>')
    sep = acc.separation(data)
    page.figure(parts, "separation", (11.5, 6.0), lambda fig: fg.plot_separation(fig, sep),
                "Forward minus smoothed position with the ±3σ envelope of the difference, sqrt(P_forward − "
                "P_smoothed) (Rauch-Tung-Striebel).", available=sep is not None)
    orows = tab.outage_rows(data)
    page.figure(parts, "outage", (7.0, 3.6), lambda fig: fg.plot_outage_errors(fig.add_subplot(1, 1, 1), orows),
                "Outage protocol: RMS over all outages of the maximum horizontal error inside each outage.",
                available=any(r.get("forward_m") is not None or r.get("smoothed_m") is not None for r in orows))
    if orows:
        parts.append(html_table(orows, [("outage_s", "outage [s]"), ("period_s", "period [s]"),
                                        ("outages", "outages [-]"), ("skipped", "skipped [-]"),
                                        ("forward_m", "forward RMS max [m]"), ("forward_worst_m", "forward worst [m]"),
                                        ("smoothed_m", "smoothed RMS max [m]"), ("reference", "reference")],
                                left=("reference",)))
    else:
        parts.append('<p class="na">Outage-protocol table: not in this run (bins500 evaluate runs the 30/60/120 s '
                     "protocol).</p>")

    # ---------------------------------------------------------------- calibration
    parts = page.section("calibration", "Calibration")
    source, crows = tab.calibration_rows(data)
    if source == "calibrate":
        parts.append("<p>Refined calibration of this run with its observability verdict.</p>")
        cols = [("parameter", "parameter [unit in name]"), ("factory", "factory"), ("refined", "refined"),
                ("sd", "σ"), ("truth", "truth"), ("observable", "observable"), ("reason", "reason")]
        if any(r.get("predicted_sd") is not None for r in crows):
            # calibrate --plan: the planner's prediction beside the achieved posterior (docs/calibration-planning.md)
            parts.append("<p>Predicted (bins500 plan of this route) against achieved posterior σ.</p>")
            gate = float((data.summary.get("observability_rule") or {}).get("max_sd_ratio", 0.5))
            page.figure(parts, "predicted_vs_achieved", (6.0, 5.0),
                        lambda fig: fg.plot_predicted_vs_achieved(fig.add_subplot(1, 1, 1), crows, gate),
                        "The plan's predicted σ against the σ calibrate achieved on the drive, both over the prior "
                        "σ; dotted: the observability gate.")
            cols[4:4] = [("posterior_sd", "achieved posterior σ"), ("predicted_sd", "predicted σ (plan)"),
                         ("predicted_observable", "predicted observable")]
        parts.append(html_table(crows, cols, left=("parameter", "reason")))
    else:
        parts.append('<p class="na">Calibration table (factory, refined, σ, observability verdict): not in this run '
                     "(bins500 calibrate writes it). Shown instead: the forward filter's final residual sensor-error "
                     "estimates relative to the applied calibration, the truth where the simulator knows it, and "
                     "σ/prior σ (near 1: the drive did not inform the parameter).</p>")
        parts.append(html_table(crows, [("parameter", "parameter [unit in name]"), ("factory", "applied calibration"),
                                        ("estimate", "forward residual estimate"), ("sd", "σ"),
                                        ("truth", "truth (residual)"), ("sd_ratio", "σ / prior σ [-]")],
                                left=("parameter",)))

    # ---------------------------------------------------------------- consistency
    parts = page.section("consistency", "Consistency: innovations, residuals, solver")
    by_kind = tab.innovations_by_kind(data)
    n_kinds = max(1, len(by_kind))
    page.figure(parts, "innovations", (11.5, 1.6 + 1.5 * n_kinds), lambda fig: fg.plot_innovations(fig, by_kind),
                "Normalised innovations ν = z / sqrt(S_ii) of the forward filter per measurement type; dashed: ±3σ; "
                "red lines: rejected updates.")
    page.figure(parts, "innovation_hist", (min(3.2 * n_kinds + 1, 16), 5.0),
                lambda fig: fg.plot_innovation_histograms(fig, by_kind),
                "Histograms of the normalised innovations against N(0, 1) (top) and of the NIS against the "
                "χ² density with the measurement's degrees of freedom (bottom).")
    resid = tab.smoothed_residuals_by_kind(data)
    page.figure(parts, "residual_hist", (11.5, 3.4), lambda fig: fg.plot_residual_histograms(fig, resid),
                "Whitened smoother residuals per factor type against N(0, 1).", available=bool(resid))
    page.figure(parts, "solver_log", (7.5, 3.6), lambda fig: fg.plot_solver_log(fig.add_subplot(1, 1, 1), data.solver_log),
                "Smoother convergence: graph error per Levenberg-Marquardt iteration.",
                available=data.solver_log is not None and len(data.solver_log) > 0)
    if data.solver_log is not None and len(data.solver_log):
        cols = [(c, c) for c in data.solver_log.columns]
        parts.append(html_table(data.solver_log.head(60).to_dict("records"), cols))
    else:
        parts.append('<p class="na">Solver log: not in this run.</p>')

    # ---------------------------------------------------------------- provenance
    parts = page.section("provenance", "Run provenance")
    rec = s.get("recording") or {}
    prov = s.get("provenance") or {}
    rows = [("recording", rec.get("path")), ("recording sha256", rec.get("sha256")),
            ("duration [s]", rec.get("duration_s")), ("IMU rate [Hz]", rec.get("imu_rate_hz")),
            ("GNSS rate [Hz]", rec.get("gnss_rate_hz")), ("run command", s.get("command")),
            ("command line", " ".join(map(str, prov.get("argv", []))) or None),
            ("run created (UTC)", prov.get("created_utc")), ("run software", prov.get("software")),
            ("python / platform", f"{prov.get('python', '?')} / {prov.get('platform', '?')}"),
            ("calibration applied", _calibration_file_text(s.get("calibration_file", "factory snapshot"))),
            ("state set", s.get("state_set") or data.forward_info.get("state_set")),
            ("reference of the errors", ref),
            ("time system of t0", f"{data.time_system}, t0_ns = {data.t0_ns}"),
            ("peak RSS [MB]", s.get("peak_rss_mb")),
            ("report written (UTC)", datetime.now(timezone.utc).isoformat(timespec="seconds")),
            ("report software", f"bins500-graph {__version__}"), ("run folder", str(data.run_dir.resolve()))]
    parts.append(html_table([{"k": k, "v": v} for k, v in rows], [("k", "item"), ("v", "value")], left=("k", "v")))
    parts.append("<h3>Stage timings</h3>")
    parts.append(html_table(stage_timing_rows(s.get("timing_s"), time.perf_counter() - started_s),
                            [("stage", "stage"), ("seconds", "wall time [s]"), ("note", "note")],
                            left=("stage", "note")))
    cfg = s.get("config")
    if cfg:
        import yaml

        parts.append("<details><summary>Configuration of the run</summary><pre>"
                     + html.escape(yaml.safe_dump(cfg, sort_keys=False)) + "</pre></details>")
    else:
        parts.append('<p class="na">The run folder records no configuration (package defaults were used).</p>')
    if page.failed:
        overview.insert(0, f'<p class="no">{len(page.failed)} figure(s) could not be drawn: '
                        + html.escape("; ".join(f"{k} ({v})" for k, v in page.failed.items())) + "</p>")
    total = time.perf_counter() - t_start
    log.info("report: %d figures in %.1f s (%s)", page.n_figures, total,
             ", ".join(f"{k} {v:.2f}" for k, v in page.render_s.items()))

    title = f"bins500 {s.get('command', 'run')} report: {data.run_dir.name}"
    nav = "".join(f'<a href="#{a}">{html.escape(t)}</a>' for a, t, _ in page.sections)
    body = "".join(f'<section id="{a}"><h2>{html.escape(t)}</h2>{"".join(p)}</section>' for a, t, p in page.sections)
    subtitle = (f"recording {html.escape(str(rec.get('path', '?')))} · sha256 {html.escape(str(rec.get('sha256', '?'))[:16])}… · "
                f"{page.n_figures} figures · bins500-graph {__version__}")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"><title>{html.escape(title)}</title>"
            f"<style>{CSS}</style></head><body data-images-ok=\"pending\" data-figures=\"{page.n_figures}\" "
            f"data-figures-failed=\"{len(page.failed)}\">"
            f"<header><h1>{html.escape(title)}</h1><div class=\"sub\">{subtitle}</div></header>"
            f"<main><nav>{nav}</nav>{body}</main><script>{SCRIPT}</script></body></html>\n"), dict(page.failed)
