"""Plot functions of the accuracy report: each draws on the Axes (or Figure) it is given.

Every function takes matplotlib ``Axes`` (or a ``Figure`` for multi-panel plots) and plain arrays or
DataFrames prepared by :mod:`bins500_graph.report.data`; it draws, labels every axis with its unit
and returns nothing.  No function creates a figure of its own, touches pyplot or saves a file, so
they can be reused in a notebook (``fig, ax = plt.subplots(); plot_trajectory_map(ax, ...)``).
Optional data (smoothed solution, truth, recording) may be None: the panel then shows a labelled
"not in this run" placeholder (:func:`placeholder`).

Figure numbers in the captions refer to Chernodarov et al. (figures 4-19 of the BINS-500 paper).

References
----------
Hunter, J. D. (2007). Matplotlib: a 2D graphics environment. Computing in Science & Engineering 9(3).
Chernodarov et al., Semi-natural testing of the BINS-500 software, section 3.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

FORWARD = "#1f5fa8"  # forward filter: dark blue
SMOOTHED = "#d0441c"  # smoother: red-orange
TRUTH = "#222222"  # truth: black, dashed
GNSS = "#8fb86a"  # GNSS: light green (the paper draws GNSS light, INS dark)
PROTOCOL = "#f2b134"  # outage-protocol gaps
NATURAL = "#9a9a9a"  # the drive's own GNSS gaps
FLAGGED = "#c03a8a"  # flagged (degraded) segments of the solution
T_LABEL = "time since start of recording [s]"


def placeholder(ax, title: str, reason: str = "not in this run") -> None:
    """A clearly labelled empty panel: the data of this plot is not in the run folder."""
    ax.set_facecolor("#f4f4f4")
    ax.text(0.5, 0.5, reason, ha="center", va="center", fontsize=11, color="#555555",
            transform=ax.transAxes, wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])
    for spine in ax.spines.values():
        spine.set_linestyle((0, (4, 3)))
        spine.set_color("#999999")
    ax.set_title(title)


def shade_spans(ax, spans: Sequence[tuple[float, float]], color: str, label: str | None = None, alpha: float = 0.25) -> None:
    """Shade time spans ``[(start_s, end_s)]`` on a time axis (one legend entry)."""
    for k, (a, b) in enumerate(spans):
        ax.axvspan(a, b, color=color, alpha=alpha, lw=0, label=label if k == 0 else None)


def _normal_pdf(x: np.ndarray) -> np.ndarray:
    """Standard normal density (scipy.stats costs a second to import)."""
    return np.exp(-0.5 * x * x) / np.sqrt(2.0 * np.pi)


def _chi2_pdf(x: np.ndarray, dof: int) -> np.ndarray:
    """Chi-square density with ``dof`` degrees of freedom, x > 0."""
    from scipy.special import gammaln

    k = 0.5 * dof
    return np.exp((k - 1.0) * np.log(x) - 0.5 * x - k * np.log(2.0) - gammaln(k))


def _legend(ax, **kw) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(fontsize=8, framealpha=0.85, **kw)


# --------------------------------------------------------------------------------------------------
# trajectory and attitude

def plot_trajectory_map(ax, forward_ne: tuple[np.ndarray, np.ndarray], smoothed_ne=None, gnss_ne=None,
                        gap_ne: Sequence[tuple[np.ndarray, np.ndarray]] = (), protocol_ne=(), truth_ne=None,
                        truth_label: str = "truth") -> None:
    """Horizontal trajectory (paper fig. 4): north against east [m] from the start point.

    Parameters
    ----------
    forward_ne, smoothed_ne, truth_ne : (north, east) arrays [m]
    gnss_ne : (north, east) of the GNSS fixes [m]
    gap_ne : list of (north, east) of the forward solution inside the drive's own GNSS gaps
    protocol_ne : the same inside outage-protocol windows
    """
    if gnss_ne is not None and len(gnss_ne[0]):
        ax.plot(gnss_ne[1], gnss_ne[0], "o", ms=3.5, mfc="none", mew=0.8, color="#4f9a2a", label="GNSS fixes", zorder=1)
    if truth_ne is not None:
        ax.plot(truth_ne[1], truth_ne[0], "--", lw=0.8, color=TRUTH, label=truth_label, zorder=2)
    ax.plot(forward_ne[1], forward_ne[0], "-", lw=1.2, color=FORWARD, label="forward filter", zorder=3)
    if smoothed_ne is not None:
        ax.plot(smoothed_ne[1], smoothed_ne[0], "-", lw=1.0, color=SMOOTHED, label="smoothed", zorder=4)
    for k, (n, e) in enumerate(gap_ne):
        ax.plot(e, n, "-", lw=4, color=NATURAL, alpha=0.6, label="GNSS gap (drive)" if k == 0 else None, zorder=2)
    for k, (n, e) in enumerate(protocol_ne):
        ax.plot(e, n, "-", lw=4, color=PROTOCOL, alpha=0.5, label="outage protocol (shortest)" if k == 0 else None,
                zorder=2)
    ax.plot(forward_ne[1][:1], forward_ne[0][:1], "k^", ms=8, label="start", zorder=5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east from start [m]")
    ax.set_ylabel("north from start [m]")
    ax.set_title("Horizontal trajectory (paper fig. 4)")
    ax.grid(alpha=0.3)
    _legend(ax, loc="best")


def _heading_deg(v: np.ndarray) -> np.ndarray:
    """Heading [rad] to [0, 360) deg with NaN at each wrap, so no vertical line joins 359 and 0 deg."""
    d = np.degrees(np.mod(np.asarray(v, float), 2 * np.pi))
    jump = np.nonzero(np.abs(np.diff(d)) > 180.0)[0]
    return np.insert(d, jump + 1, np.nan) if len(jump) else d


def _wrap_index(index, v: np.ndarray) -> np.ndarray:
    """The time index matching :func:`_heading_deg` (NaN rows inserted at the same places)."""
    d = np.degrees(np.mod(np.asarray(v, float), 2 * np.pi))
    jump = np.nonzero(np.abs(np.diff(d)) > 180.0)[0]
    t = np.asarray(index, float)
    return np.insert(t, jump + 1, np.nan) if len(jump) else t


def plot_attitude(fig, forward: pd.DataFrame, smoothed: pd.DataFrame | None = None,
                  truth: pd.DataFrame | None = None, phases: Sequence[tuple[float, float, str]] = (),
                  truth_label: str = "truth") -> None:
    """Heading, pitch and roll [deg] over time (paper figs. 5-7), forward, smoothed and truth.

    ``forward``/``smoothed``/``truth``: index ``t_s``, columns ``roll, pitch, heading`` [rad];
    ``phases``: ``(start, end, name)`` alignment phases to shade.
    """
    axes = fig.subplots(3, 1, sharex=True)
    for ax, col, title in zip(axes, ("heading", "pitch", "roll"),
                              ("true heading (fig. 5)", "pitch (fig. 6)", "roll (fig. 7)")):
        for k, (a, b, name) in enumerate(phases):
            ax.axvspan(a, b, color=["#e8eef8", "#dde6f3"][k % 2], lw=0)
            if col == "heading":
                ax.text(0.5 * (a + b), 0.04, name, transform=ax.get_xaxis_transform(), ha="center", va="bottom",
                        fontsize=7, color="#445")
        wrap = _heading_deg if col == "heading" else np.degrees
        tix = (lambda df: _wrap_index(df.index, df[col].to_numpy())) if col == "heading" else (lambda df: df.index)
        if truth is not None:
            ax.plot(tix(truth), wrap(truth[col].to_numpy()), "--", lw=0.8, color=TRUTH, label=truth_label)
        ax.plot(tix(forward), wrap(forward[col].to_numpy()), lw=1.0, color=FORWARD, label="forward")
        if smoothed is not None:
            ax.plot(tix(smoothed), wrap(smoothed[col].to_numpy()), lw=0.9, color=SMOOTHED, label="smoothed")
        ax.set_ylabel(f"{col} [deg]")
        ax.set_title(title, fontsize=9, loc="left")
        ax.grid(alpha=0.3)
    axes[0].set_ylim(0, 360)
    axes[-1].set_xlabel(T_LABEL)
    _legend(axes[0], loc="upper right")


def plot_raw_vs_prefiltered(fig, segment: Mapping[str, Any] | None) -> None:
    """Raw against prefiltered sensor output (paper figs. 8-9): overview envelope and zoom.

    ``segment``: :func:`bins500_graph.report.data.raw_and_prefiltered` output (None: placeholder).
    """
    if segment is None:
        placeholder(fig.add_subplot(1, 1, 1), "Raw against prefiltered IMU signal (figs. 8-9)",
                    "not in this run: the recording is not available")
        return
    axes = fig.subplots(2, 2, gridspec_kw={"width_ratios": [2.2, 1]}, sharex="col")
    rows = (("gyro_z_dps", "z-gyro angular rate [deg/s]", "fig. 8: gyro"),
            ("accel_x_mps2", "x-accelerometer specific force [m/s²]", "fig. 9: horizontal accelerometer"))
    for r, (key, ylabel, title) in enumerate(rows):
        s = segment[key]
        ax = axes[r, 0]
        ax.fill_between(s["env_t"], s["env_lo"], s["env_hi"], color="#c9c9c9", lw=0, label="raw (min-max envelope)")
        ax.plot(s["t"], s["filtered"], lw=0.8, color=FORWARD, label="prefiltered (robust filter + calibration)")
        ax.axvspan(*segment["zoom"], color=PROTOCOL, alpha=0.35, lw=0, label="zoomed segment")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title}, {segment['t1_s'] - segment['t0_s']:.0f} s overview", fontsize=9, loc="left")
        ax.grid(alpha=0.3)
        _legend(ax, loc="upper left")
        az = axes[r, 1]
        az.plot(s["zoom_t"], s["zoom_raw"], lw=0.6, color="#a8a8a8", label="raw")
        az.plot(s["zoom_t"], s["zoom_filtered"], lw=1.2, color=FORWARD, label="prefiltered")
        az.set_title(f"zoom, every sample at {segment['imu_rate_hz']:.0f} Hz", fontsize=9, loc="left")
        az.set_ylabel(ylabel)
        az.grid(alpha=0.3)
    axes[1, 0].set_xlabel(T_LABEL)
    axes[1, 1].set_xlabel(T_LABEL)


# --------------------------------------------------------------------------------------------------
# sensor errors

def plot_sensor_estimates(fig, triad: str, unit: str, forward: pd.DataFrame | None, smoothed: pd.DataFrame | None,
                          truth: pd.DataFrame | None, t_nav_start_s: float = np.nan) -> None:
    """Residual gyro drift or accelerometer bias estimates with 3-sigma bands (paper figs. 10-13).

    Each DataFrame: index ``t_s``, columns ``<triad>_bias_<axis>`` and ``sd_<triad>_bias_<axis>`` in
    ``unit`` (already converted); ``truth`` columns ``<triad>_bias_<axis>_<unit>``.
    """
    axes = fig.subplots(3, 1, sharex=True)
    what = "gyro drift" if triad == "gyro" else "accelerometer bias"
    for ax, axis in zip(axes, "xyz"):
        col = f"{triad}_bias_{axis}"
        for df, color, name in ((forward, FORWARD, "forward"), (smoothed, SMOOTHED, "smoothed")):
            if df is None or col not in df:
                continue
            v = df[col].to_numpy(float)
            ax.plot(df.index, v, lw=1.0, color=color, label=f"{name} estimate")
            if f"sd_{col}" in df:
                sd = df[f"sd_{col}"].to_numpy(float)
                ax.fill_between(df.index, v - 3 * sd, v + 3 * sd, color=color, alpha=0.15, lw=0,
                                label=f"{name} ±3σ")
        if truth is not None and f"{col}_{unit}" in truth:
            ax.plot(truth.index, truth[f"{col}_{unit}"], "--", lw=0.9, color=TRUTH, label="truth (residual)")
        if np.isfinite(t_nav_start_s):
            ax.axvline(t_nav_start_s, color="#777", lw=0.8, ls=":")
        ax.set_ylabel(f"{axis} {what} [{unit_label(unit)}]")
        ax.grid(alpha=0.3)
    if forward is not None and len(forward):
        # the estimate settles during alignment; keep the y-range on the settled part
        for ax, axis in zip(axes, "xyz"):
            col = f"{triad}_bias_{axis}"
            if col in forward and f"sd_{col}" in forward:
                settled = forward.index > (t_nav_start_s if np.isfinite(t_nav_start_s) else forward.index[0])
                if settled.sum() > 2:
                    v = forward.loc[settled, col].to_numpy(float)
                    sd = forward.loc[settled, f"sd_{col}"].to_numpy(float)
                    lo, hi = np.nanmin(v - 4 * sd), np.nanmax(v + 4 * sd)
                    if truth is not None and f"{col}_{unit}" in truth:
                        tv = truth[f"{col}_{unit}"].to_numpy(float)
                        lo, hi = min(lo, np.nanmin(tv)), max(hi, np.nanmax(tv))
                    if np.isfinite(lo) and np.isfinite(hi) and hi > lo:
                        pad = 0.1 * (hi - lo)
                        ax.set_ylim(lo - pad, hi + pad)
    axes[-1].set_xlabel(T_LABEL)
    _legend(axes[0], loc="upper right", ncol=3)


def unit_label(unit: str) -> str:
    """Display form of a unit suffix."""
    return {"dph": "deg/h", "mg": "mg", "ppm": "ppm", "arcsec": "arcsec", "ug": "µg"}.get(unit, unit)


def plot_alignment_drift(fig, measured: pd.DataFrame | None, forward: pd.DataFrame | None,
                         truth: pd.DataFrame | None = None) -> None:
    """Each gyro's real drift during fine alignment, the 10 s interval means, against its estimate
    (paper fig. 12).  ``measured``: columns ``gyro_<axis>_dph``; ``forward``: the estimate [deg/h]
    with ``sd_`` columns, restricted to the same span."""
    if measured is None or len(measured) == 0:
        placeholder(fig.add_subplot(1, 1, 1), "Real gyro drift during fine alignment (fig. 12)",
                    "not in this run: needs the recording and a fine-alignment standstill")
        return
    axes = fig.subplots(1, 3, sharex=True)
    for ax, axis in zip(axes, "xyz"):
        m = measured[f"gyro_{axis}_dph"]
        ax.step(m.index, m.to_numpy(), where="mid", color=GNSS, lw=1.4, label="measured: 10 s means")
        ax.plot(m.index, m.to_numpy(), "o", ms=2.5, color="#5a8a3a")
        col = f"gyro_bias_{axis}"
        if forward is not None and col in forward:
            v = forward[col].to_numpy(float)
            ax.plot(forward.index, v, color=FORWARD, lw=1.2, label="forward estimate")
            if f"sd_{col}" in forward:
                sd = forward[f"sd_{col}"].to_numpy(float)
                ax.fill_between(forward.index, v - 3 * sd, v + 3 * sd, color=FORWARD, alpha=0.12, lw=0, label="±3σ")
        if truth is not None and f"{col}_dph" in truth:
            ax.plot(truth.index, truth[f"{col}_dph"], "--", color=TRUTH, lw=0.9, label="truth")
        mean = float(np.nanmean(m.to_numpy()))
        ax.axhline(mean, color="#5a8a3a", lw=0.7, ls=":")
        ax.set_title(f"{axis}-gyro: mean of 10 s means {mean:+.3f} deg/h", fontsize=9)
        ax.set_xlabel(T_LABEL)
        ax.set_ylabel(f"{axis} residual drift [deg/h]")
        ax.grid(alpha=0.3)
        finite = m.to_numpy()[np.isfinite(m.to_numpy())]
        if len(finite) > 3:
            lo, hi = np.percentile(finite, [2, 98])
            pad = 0.5 * (hi - lo) + 0.05
            ax.set_ylim(lo - pad, hi + pad)
    _legend(axes[0], loc="lower right")


# --------------------------------------------------------------------------------------------------
# velocity, GNSS, errors

def plot_velocity_vs_gnss(fig, forward: pd.DataFrame, gnss: pd.DataFrame | None,
                          smoothed: pd.DataFrame | None = None, gaps: Sequence[tuple[float, float]] = ()) -> None:
    """V_E and V_N of the INS (dark) against GNSS (light) [m/s] (paper figs. 14-15)."""
    axes = fig.subplots(2, 1, sharex=True)
    for ax, col, name in zip(axes, ("vel_e", "vel_n"), ("V_E east (fig. 14)", "V_N north (fig. 15)")):
        shade_spans(ax, gaps, NATURAL, "no GNSS", alpha=0.2)
        if gnss is not None and len(gnss):
            ax.plot(gnss.index, gnss[col], ".", ms=3, color=GNSS, label="GNSS")
        ax.plot(forward.index, forward[col], lw=0.9, color=FORWARD, label="INS forward")
        if smoothed is not None:
            ax.plot(smoothed.index, smoothed[col], lw=0.8, color=SMOOTHED, label="smoothed")
        ax.set_ylabel(f"{col.replace('vel_', 'V_').upper()} [m/s]")
        ax.set_title(name, fontsize=9, loc="left")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel(T_LABEL)
    _legend(axes[0], loc="upper right", ncol=4)


def plot_gnss_availability(ax, availability: pd.DataFrame | None, natural: Sequence[tuple[float, float]] = (),
                           protocol: Sequence[tuple[float, float]] = ()) -> None:
    """GNSS availability (paper fig. 16): 1 = fix, 0 = none; protocol gaps distinguished from natural."""
    if availability is None or len(availability) == 0:
        placeholder(ax, "GNSS availability (fig. 16)", "not in this run: the recording is not available")
        return
    shade_spans(ax, natural, NATURAL, "natural gap (drive)", alpha=0.35)
    shade_spans(ax, protocol, PROTOCOL, "outage protocol (shortest length)", alpha=0.35)
    ax.step(availability.index, availability["available"], where="mid", color=FORWARD, lw=1.0, label="recording: 1 fix, 0 none")
    ax.set_ylim(-0.15, 1.3)
    ax.set_yticks([0, 1])
    ax.set_ylabel("GNSS signal [1 = fix, 0 = none]")
    ax.set_xlabel(T_LABEL)
    ax.set_title("GNSS availability (paper fig. 16)")
    ax.grid(alpha=0.3)
    _legend(ax, loc="lower right", ncol=3)


def plot_position_errors(fig, forward: Mapping[str, pd.Series], smoothed: Mapping[str, pd.Series] | None,
                         gaps: Sequence[tuple[float, float]] = (),
                         flagged: Sequence[tuple[float, float]] = ()) -> None:
    """Circular error dS (Krasovsky formula, vs GNSS; paper fig. 19) and WGS-84 horizontal error [m];
    ``flagged`` segments (forward or smoothed, severity degraded) shaded."""
    axes = fig.subplots(2, 1, sharex=True)
    ref = forward.get("reference", "gnss")
    panels = (("dS_krasovsky_m", "circular error dS, Krasovsky formula (paper fig. 19), vs GNSS",
               "dS (Krasovsky) [m]"),
              ("h_wgs84_m", f"horizontal error on WGS-84, vs {ref}", "horizontal error [m]"))
    for ax, (key, title, ylabel) in zip(axes, panels):
        shade_spans(ax, gaps, NATURAL, "no GNSS", alpha=0.2)
        shade_spans(ax, flagged, FLAGGED, "flagged", alpha=0.15)
        s = forward.get(key)
        if s is not None and len(s):
            ax.plot(s.index, s.to_numpy(), lw=0.9, color=FORWARD, label="forward")
        if smoothed is not None:
            s2 = smoothed.get(key)
            if s2 is not None and len(s2):
                ax.plot(s2.index, s2.to_numpy(), lw=0.9, color=SMOOTHED, label="smoothed")
        if (s is None or len(s) == 0):
            ax.text(0.5, 0.5, "not in this run: no reference (recording or GNSS) available", transform=ax.transAxes,
                    ha="center", color="#555")
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=9, loc="left")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        _legend(ax, loc="upper right")
    axes[-1].set_xlabel(T_LABEL)


def plot_truth_errors(fig, forward_err: pd.DataFrame | None, forward_traj: pd.DataFrame,
                      smoothed_err: pd.DataFrame | None = None, smoothed_traj: pd.DataFrame | None = None,
                      flagged: Sequence[tuple[float, float]] = ()) -> None:
    """North/east position, horizontal velocity and heading errors against truth with ±3σ;
    ``flagged`` segments (where the solution may lie outside its sigma) shaded."""
    if forward_err is None:
        placeholder(fig.add_subplot(1, 1, 1), "Navigation errors against truth",
                    "not in this run: the recording has no truth (a real drive)")
        return
    axes = fig.subplots(2, 2, sharex=True).ravel()
    spec = (("pos_n", "sd_pos_n", 1.0, "north position error [m]"),
            ("pos_e", "sd_pos_e", 1.0, "east position error [m]"),
            ("vel_n", "sd_vel_n", 1.0, "north velocity error [m/s]"),
            ("heading", "sd_att_d", np.degrees(1.0), "heading error [deg]"))
    for ax, (col, sd_col, factor, ylabel) in zip(axes, spec):
        shade_spans(ax, flagged, FLAGGED, "flagged", alpha=0.15)
        for err, traj, color, name in ((forward_err, forward_traj, FORWARD, "forward"),
                                       (smoothed_err, smoothed_traj, SMOOTHED, "smoothed")):
            if err is None or traj is None:
                continue
            ax.plot(err.index, err[col].to_numpy() * factor, lw=0.8, color=color, label=f"{name} error")
            if sd_col in traj:
                sd = np.interp(err.index.to_numpy(float), traj.index.to_numpy(float), traj[sd_col].to_numpy(float))
                ax.fill_between(err.index, -3 * sd * factor, 3 * sd * factor, color=color, alpha=0.12, lw=0,
                                label=f"{name} ±3σ")
        v = np.abs(forward_err[col].to_numpy(float) * factor)
        v = v[np.isfinite(v)]
        if len(v) > 10:
            # the first seconds of navigation (large sigma) would otherwise set the scale
            ax.set_ylim(-2.0 * np.percentile(v, 99.5), 2.0 * np.percentile(v, 99.5))
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[2].set_xlabel(T_LABEL)
    axes[3].set_xlabel(T_LABEL)
    _legend(axes[0], loc="upper right", ncol=2)


def plot_separation(fig, sep: pd.DataFrame | None) -> None:
    """Forward minus smoothed position [m] per axis with the ±3σ envelope of the difference."""
    if sep is None or len(sep) == 0:
        placeholder(fig.add_subplot(1, 1, 1), "Forward minus smoothed separation",
                    "not in this run: no smoothed solution (bins500 calibrate writes one)")
        return
    axes = fig.subplots(3, 1, sharex=True)
    for ax, axis, name in zip(axes, "ned", ("north", "east", "down")):
        v = sep[f"d_{axis}"].to_numpy(float)
        ax.plot(sep.index, v, lw=0.9, color=FORWARD, label="forward − smoothed")
        if f"sd_d_{axis}" in sep:
            sd = sep[f"sd_d_{axis}"].to_numpy(float)
            ax.fill_between(sep.index, -3 * sd, 3 * sd, color=SMOOTHED, alpha=0.15, lw=0,
                            label="±3 sqrt(P_forward − P_smoothed)")
        ax.set_ylabel(f"{name} separation [m]")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel(T_LABEL)
    _legend(axes[0], loc="upper right")


# --------------------------------------------------------------------------------------------------
# consistency

def plot_innovations(fig, by_kind: Mapping[str, pd.DataFrame]) -> None:
    """Normalised innovations nu_i = z_i / sqrt(S_ii) [-] over time, one panel per measurement type."""
    if not by_kind:
        placeholder(fig.add_subplot(1, 1, 1), "Normalised innovations", "not in this run: no forward innovations")
        return
    kinds = list(by_kind)
    axes = np.atleast_1d(fig.subplots(len(kinds), 1, sharex=True))
    for ax, kind in zip(axes, kinds):
        df = by_kind[kind]
        t = df["t_s"].to_numpy(float)
        for i, c in enumerate(("nu_0", "nu_1", "nu_2")):
            if c in df and np.isfinite(df[c].to_numpy(float)).any():
                ax.plot(t, df[c].to_numpy(float), ".", ms=2, color=f"C{i}", label=f"component {i}")
        rej = df["status"].to_numpy() == "rejected" if "status" in df else np.zeros(len(df), bool)
        if rej.any():
            for x in t[rej]:
                ax.axvline(x, color="#c00", lw=0.6, alpha=0.6)
            ax.plot([], [], color="#c00", lw=0.6, label="rejected")
        ax.axhline(3, color="#777", lw=0.7, ls="--")
        ax.axhline(-3, color="#777", lw=0.7, ls="--")
        ax.set_ylim(-6, 6)
        ax.set_ylabel(f"{kind} ν [σ]")
        ax.grid(alpha=0.3)
        _legend(ax, loc="upper right", ncol=4)
    axes[-1].set_xlabel(T_LABEL)


def plot_innovation_histograms(fig, by_kind: Mapping[str, pd.DataFrame]) -> None:
    """Histograms of normalised innovations with N(0, 1), and of NIS/dof with the chi-square density."""
    if not by_kind:
        placeholder(fig.add_subplot(1, 1, 1), "Innovation histograms", "not in this run: no forward innovations")
        return
    kinds = list(by_kind)
    axes = fig.subplots(2, len(kinds), squeeze=False)
    x = np.linspace(-5, 5, 201)
    for j, kind in enumerate(kinds):
        df = by_kind[kind]
        ok = df["status"].to_numpy() != "rejected" if "status" in df else np.ones(len(df), bool)
        nu = df.loc[ok, [c for c in ("nu_0", "nu_1", "nu_2") if c in df]].to_numpy(float).ravel()
        nu = nu[np.isfinite(nu)]
        ax = axes[0, j]
        if len(nu):
            ax.hist(np.clip(nu, -5, 5), bins=40, range=(-5, 5), density=True, color=FORWARD, alpha=0.6, label="forward")
        ax.plot(x, _normal_pdf(x), color=TRUTH, lw=1.0, label="N(0, 1)")
        ax.set_title(f"{kind}: ν, rms {np.sqrt(np.mean(nu ** 2)) if len(nu) else np.nan:.2f}", fontsize=9)
        ax.set_xlabel("normalised innovation [σ]")
        ax.set_ylabel("density [1/σ]")
        ax = axes[1, j]
        nis = df.loc[ok, "nis"].to_numpy(float)
        dof = int(np.nanmedian(df["dof"].to_numpy(float))) if "dof" in df and len(df) else 3
        nis = nis[np.isfinite(nis)]
        hi = max(3.0 * dof, float(np.percentile(nis, 99)) if len(nis) else 1.0)
        if len(nis):
            ax.hist(np.clip(nis, 0, hi), bins=40, range=(0, hi), density=True, color=FORWARD, alpha=0.6)
        xx = np.linspace(1e-3, hi, 200)
        ax.plot(xx, _chi2_pdf(xx, dof), color=TRUTH, lw=1.0, label=f"χ²({dof})")
        ax.set_title(f"{kind}: NIS, mean/dof {np.mean(nis) / dof if len(nis) else np.nan:.2f}", fontsize=9)
        ax.set_xlabel("NIS [-]")
        ax.set_ylabel("density [-]")
        _legend(ax, loc="upper right")
    _legend(axes[0, 0], loc="upper left")


def plot_residual_histograms(fig, residuals: Mapping[str, np.ndarray]) -> None:
    """Whitened smoother residuals per factor type [σ] against N(0, 1)."""
    if not residuals:
        placeholder(fig.add_subplot(1, 1, 1), "Smoother residual histograms",
                    "not in this run: no smoothed residuals (bins500 calibrate writes them)")
        return
    kinds = list(residuals)
    axes = np.atleast_1d(fig.subplots(1, len(kinds)))
    x = np.linspace(-5, 5, 201)
    for ax, kind in zip(axes, kinds):
        r = residuals[kind]
        ax.hist(np.clip(r, -5, 5), bins=40, range=(-5, 5), density=True, color=SMOOTHED, alpha=0.6, label="smoothed")
        ax.plot(x, _normal_pdf(x), color=TRUTH, lw=1.0, label="N(0, 1)")
        ax.set_title(f"{kind}: rms {np.sqrt(np.mean(r ** 2)) if len(r) else np.nan:.2f}", fontsize=9)
        ax.set_xlabel("whitened residual [σ]")
        ax.set_ylabel("density [1/σ]")
    _legend(axes[0], loc="upper left")


def plot_solver_log(ax, solver_log: pd.DataFrame | None) -> None:
    """Smoother cost (graph error) per Levenberg-Marquardt iteration, and the damping lambda."""
    if solver_log is None or len(solver_log) == 0 or "error" not in solver_log:
        placeholder(ax, "Smoother solver log", "not in this run: no smoother ran")
        return
    it = solver_log["iteration"].to_numpy() if "iteration" in solver_log else np.arange(len(solver_log))
    err = solver_log["error"].to_numpy(float)
    acc = solver_log["accepted"].to_numpy(bool) if "accepted" in solver_log else np.ones(len(err), bool)
    ax.semilogy(it, err, "-", color=SMOOTHED, lw=1.0)
    ax.semilogy(it[acc], err[acc], "o", color=SMOOTHED, ms=4, label="accepted step")
    if (~acc).any():
        ax.semilogy(it[~acc], err[~acc], "x", color="#333", ms=5, label="rejected step")
    ax.set_xlabel("iteration [-]")
    ax.set_ylabel("graph error 0.5 Σ‖r‖² [-]")
    ax.set_title("Smoother convergence")
    ax.grid(alpha=0.3, which="both")
    if "lambda" in solver_log:
        ax2 = ax.twinx()
        ax2.semilogy(it, solver_log["lambda"].to_numpy(float), ":", color="#666", lw=1.0, label="λ")
        ax2.set_ylabel("LM damping λ [-]")
    _legend(ax, loc="upper right")


def plot_outage_errors(ax, rows: Sequence[Mapping[str, Any]]) -> None:
    """Outage-protocol metric [m] per outage length, forward and smoothed side by side."""
    rows = [r for r in rows if r.get("forward_m") is not None or r.get("smoothed_m") is not None]
    if not rows:
        placeholder(ax, "Outage protocol", "not in this run: run bins500 evaluate for the 30/60/120 s protocol")
        return
    x = np.arange(len(rows))
    f = [r.get("forward_m") or np.nan for r in rows]
    s = [r.get("smoothed_m") or np.nan for r in rows]
    ax.bar(x - 0.2, f, 0.4, color=FORWARD, label="forward")
    ax.bar(x + 0.2, s, 0.4, color=SMOOTHED, label="smoothed")
    for xi, v in zip(x, f):
        if np.isfinite(v):
            ax.text(xi - 0.2, v, f"{v:.2f}", ha="center", va="bottom", fontsize=8)
    for xi, v in zip(x, s):
        if np.isfinite(v):
            ax.text(xi + 0.2, v, f"{v:.2f}", ha="center", va="bottom", fontsize=8)
        else:
            ax.text(xi + 0.2, 0, "n/a", ha="center", va="bottom", fontsize=8, color="#777")
    ax.set_xticks(x, [f"{r['outage_s']:g} s" for r in rows])
    ax.set_xlabel("outage length [s]")
    ax.set_ylabel("RMS of max horizontal error [m]")
    ax.set_title("Outage protocol")
    ax.grid(alpha=0.3, axis="y")
    _legend(ax, loc="upper left")


def plot_predicted_vs_achieved(ax, rows: Sequence[Mapping[str, Any]], gate: float = 0.5) -> None:
    """Each estimated parameter's planned (``bins500 plan``) against achieved (``calibrate``) posterior
    sigma, both over the prior sigma, with the gate's threshold: points off the diagonal are where the
    drive differed from the plan; crosses where the gate's verdicts differ."""
    pts = []
    for r in rows:
        post, pred, ratio = r.get("posterior_sd"), r.get("predicted_sd"), r.get("sd_ratio")
        if post and pred and ratio and np.isfinite([post, pred, ratio]).all():
            prior = post / ratio
            same = r.get("observable") == r.get("predicted_observable") if r.get("predicted_observable") is not None \
                else None
            pts.append((pred / prior, ratio, str(r.get("parameter", "")), same))
    if not pts:
        placeholder(ax, "Predicted against achieved σ", "not in this run: bins500 calibrate --plan PLAN_RUN/")
        return
    x, y = np.array([p[0] for p in pts]), np.array([p[1] for p in pts])
    # the gate's verdicts (the ratio and the correlation rules) where the run carries both, else the ratio rule
    agree = np.array([p[3] if p[3] is not None else (p[0] <= gate) == (p[1] <= gate) for p in pts], bool)
    ax.plot([0, 1.05], [0, 1.05], color="#999", lw=1.0, label="achieved = predicted")
    ax.axvline(gate, color="#c44", ls=":", lw=1.0)
    ax.axhline(gate, color="#c44", ls=":", lw=1.0, label=f"gate (σ/prior σ = {gate:g})")
    ax.scatter(x[agree], y[agree], s=18, color=FORWARD, label="verdicts agree")
    if (~agree).any():
        ax.scatter(x[~agree], y[~agree], s=28, marker="x", color="#c44", label="verdicts differ")
    for xi, yi, name, _ in pts:
        if xi <= gate or yi <= gate:
            ax.annotate(name, (xi, yi), fontsize=7, xytext=(3, 2), textcoords="offset points")
    ax.set_xlim(0, 1.05)
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("predicted σ / prior σ (bins500 plan) [-]")
    ax.set_ylabel("achieved posterior σ / prior σ [-]")
    ax.set_title(f"Predicted against achieved σ ({int(agree.sum())} of {len(pts)} verdicts agree)")
    ax.grid(alpha=0.3)
    _legend(ax, loc="lower right")
