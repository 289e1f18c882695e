"""Flag tables: time segments of faulty data or degraded solutions, from every stage.

A flag table has the columns :data:`FLAG_COLUMNS`: ``t_start_s, t_end_s`` (seconds since the
recording's epoch; NaN for an untimed finding), ``source`` (:data:`FLAG_SOURCES`), ``kind``,
``severity`` (:data:`FLAG_SEVERITIES`: ``note``, ``repair`` (repaired, usable), ``degraded``), ``count``
and a one-line ``detail``.  Forward runs write ``forward_flags.parquet``, the smoother
``smoothed_flags.parquet`` (``docs/reliability.md``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd


FLAG_COLUMNS = ("t_start_s", "t_end_s", "source", "kind", "severity", "count", "detail")
FLAG_SOURCES = ("prefilter", "reader", "gnss", "monitor", "clock", "filter", "smoother")
FLAG_SEVERITIES = ("note", "repair", "degraded")
#: a prefilter fault kind -> severity when it was not repaired (a repaired one is ``repair``)
_PREFILTER_SEVERITY = {"spike": "degraded", "stuck": "degraded", "dropped": "degraded",
                       "noise_level": "note", "nonfinite": "degraded"}
INFLATION_DEGRADED = 4.0  # an inflated GNSS update with a larger factor is flagged ``degraded``
RECOVERY_UPDATES = 3  # a degraded segment lasts until this many accepted GNSS position updates in a row
MERGE_GAP_S = 1.0  # flags of one (source, kind, severity) closer than this are one segment


def empty_flags() -> pd.DataFrame:
    """A flag table without rows (the columns of :data:`FLAG_COLUMNS`)."""
    return flag_frame([], [], [], [], [], [], [])


def flag_frame(t0, t1, source, kind, severity, count, detail) -> pd.DataFrame:
    return pd.DataFrame({"t_start_s": np.asarray(t0, float), "t_end_s": np.asarray(t1, float),
                         "source": pd.Series(list(source), dtype=object),
                         "kind": pd.Series(list(kind), dtype=object),
                         "severity": pd.Series(list(severity), dtype=object),
                         "count": np.asarray(count, np.int64), "detail": pd.Series(list(detail), dtype=object)},
                        columns=list(FLAG_COLUMNS))


def _recovery_times(innovations: pd.DataFrame | None, n_accepted: int) -> tuple[np.ndarray, np.ndarray]:
    """(epoch times, time at which the run of ``n_accepted`` accepted position updates starting at or
    after each epoch ends; NaN when there is none) of the GNSS position innovations."""
    if innovations is None or len(innovations) == 0:
        return np.zeros(0), np.zeros(0)
    pos = innovations[innovations["kind"] == "gnss_pos"]
    t = pos["t_s"].to_numpy(float)
    good = (pos["status"] == "accepted").to_numpy()
    n = len(t)
    if n == 0:
        return t, np.zeros(0)
    c = np.concatenate([[0], np.cumsum(good)])
    idx = np.arange(n)
    hi = idx + n_accepted
    run_ok = (hi <= n) & ((c[np.minimum(hi, n)] - c[idx]) == n_accepted)
    cand = np.where(run_ok, idx, n)
    nxt = np.minimum.accumulate(cand[::-1])[::-1]  # first run start at or after each epoch
    t_ext = np.concatenate([t, [np.nan]])
    end = t_ext[np.minimum(nxt + n_accepted - 1, n)]
    end[nxt >= n] = np.nan
    return t, end


def _extend_to_recovery(t_end: np.ndarray, degraded: np.ndarray, rec_t: np.ndarray, rec_end: np.ndarray,
                        t_last: float) -> np.ndarray:
    """Push the end of degraded segments to the recovery of the GNSS updates (or the end of the run)."""
    out = t_end.copy()
    if not np.any(degraded):
        return out
    if len(rec_t) == 0:
        out[degraded] = np.maximum(out[degraded], t_last)
        return out
    k = np.searchsorted(rec_t, t_end[degraded], side="right")
    rec_end_ext = np.concatenate([rec_end, [np.nan]])
    r = rec_end_ext[k]
    out[degraded] = np.where(np.isfinite(r), np.maximum(t_end[degraded], r), max(t_last, float(np.nanmax(t_end))))
    return out


def merge_flags(flags: pd.DataFrame, gap_s: float = MERGE_GAP_S) -> pd.DataFrame:
    """Merge overlapping (or closer than ``gap_s``) segments of one (source, kind, severity);
    ``count`` adds up, ``detail`` is the first one's (with the number of events)."""
    if len(flags) == 0:
        return empty_flags()
    timed = flags[np.isfinite(flags["t_start_s"].to_numpy(float))]
    untimed = flags[~np.isfinite(flags["t_start_s"].to_numpy(float))]
    keys = ["source", "kind", "severity"]
    df = timed.sort_values(keys + ["t_start_s"], kind="stable").reset_index(drop=True)
    if len(df):
        same = np.ones(len(df), bool)
        for k in keys:
            v = df[k].to_numpy()
            same[1:] &= v[1:] == v[:-1]
        same[0] = False
        prev_end = df.groupby(keys, sort=False)["t_end_s"].cummax().shift(1).to_numpy(float)
        new = ~same | (df["t_start_s"].to_numpy(float) > prev_end + gap_s)
        seg = np.cumsum(new)
        g = df.groupby(seg, sort=False)
        out = g.agg(t_start_s=("t_start_s", "min"), t_end_s=("t_end_s", "max"), source=("source", "first"),
                    kind=("kind", "first"), severity=("severity", "first"), count=("count", "sum"),
                    detail=("detail", "first"), n=("count", "size"))
        many = out["n"].to_numpy() > 1
        out.loc[many, "detail"] = out.loc[many, "detail"] + "; " + out.loc[many, "n"].astype(str) + " events"
        df = out.drop(columns="n")
    res = pd.concat([df, untimed], ignore_index=True) if len(untimed) else df
    res = res[list(FLAG_COLUMNS)].sort_values(["t_start_s", "source", "kind"], kind="stable", na_position="last")
    return res.reset_index(drop=True).astype({"count": np.int64})


def build_flags(*, t_end_s: float, dt_nom_s: float, prefilter_faults: Any = None, repairs: Any = None,
                innovations: pd.DataFrame | None = None, monitor_events: Any = None, monitor_span_s: float = 0.0,
                clock_windows: Any = None, events: Any = None, standstills: Any = None,
                recovery_updates: int = RECOVERY_UPDATES,
                merge_gap_s: float = MERGE_GAP_S, degraded_pad_s: float | None = None) -> pd.DataFrame:
    """The flag table of one run (vectorised; a few rows per fault event).

    Parameters
    ----------
    t_end_s : float  last time of the run [s]: a degraded segment without recovery lasts until here
    dt_nom_s : float  nominal IMU interval [s] (turns sample counts into spans)
    prefilter_faults : DataFrame or dict of lists, optional
        The prefilter's fault table (:data:`bins500_graph.prefilter.faults.FAULT_COLUMNS`).
    repairs : list of dict, optional  the reader's ``meta.source["repairs"]`` (``t_s`` lists)
    innovations : DataFrame, optional
        The forward filter's innovations (``t_s, kind, status, inflation, nis, dof``): rejected and
        inflated GNSS updates become ``gnss`` flags; degraded segments (prefilter stuck/dropped/
        unrepaired, rejected or strongly inflated GNSS) last until ``recovery_updates`` accepted GNSS
        position updates in a row have followed (or to ``t_end_s``).
    monitor_events : list of (t_s, kind, factor), optional  consistency-monitor events
    monitor_span_s : float  span before a monitor event that its running NIS mean covers [s]
    clock_windows : DataFrame, optional  significant GNSS time-offset windows (``t_start_s, t_end_s,
        offset_ms, sd_ms``)
    events : list of dict, optional
        Rows the run decided itself (keys :data:`FLAG_COLUMNS`: the forward filter's re-initialisations and
        input repairs, source ``filter``); a ``degraded`` one lasts at least until the GNSS updates recover.
    standstills : (k, 2) array, optional  standstills the run used (``start, end`` [s]): ``prefilter``
        ``standstill`` notes (the detector of :mod:`bins500_graph.prefilter.standstill`)
    degraded_pad_s : float, optional
        Instead of the recovery of the GNSS updates (a forward filter's), widen degraded prefilter
        segments by this much on both sides (a two-sided smoother spreads a fault both ways).

    Returns
    -------
    DataFrame  columns :data:`FLAG_COLUMNS`; ``severity`` one of :data:`FLAG_SEVERITIES`:
    ``repair`` (data repaired, result unaffected), ``note`` (faulty data ignored or a mild event),
    ``degraded`` (the solution inside the span may be outside its sigma).
    """
    parts = []
    rec_t, rec_end = _recovery_times(innovations, recovery_updates)
    if prefilter_faults is not None:
        pf = pd.DataFrame(prefilter_faults)
        if len(pf):
            t = pf["t_s"].to_numpy(float)
            n = np.maximum(pf["samples"].to_numpy(float), 1.0)
            kind = pf["kind"].astype(str).to_numpy()
            repaired = pf["repaired"].to_numpy(bool)
            dropped = kind == "dropped"
            t0 = np.where(dropped, t - (n + 1.0) * dt_nom_s, t - dt_nom_s)
            t1 = np.where(dropped, t, t + (n - 1.0) * dt_nom_s)
            sev = np.where(repaired, "repair", pd.Series(kind).map(_PREFILTER_SEVERITY).fillna("note").to_numpy())
            if degraded_pad_s is None:
                t1 = _extend_to_recovery(t1, sev == "degraded", rec_t, rec_end, t_end_s)
            else:
                deg = sev == "degraded"
                t0 = np.where(deg, t0 - degraded_pad_s, t0)
                t1 = np.where(deg, np.minimum(t1 + degraded_pad_s, t_end_s), t1)
            detail = (pf["sensor"].astype(str) + " " + pf["axis"].astype(str) + ": "
                      + pd.Series(n.astype(np.int64)).astype(str) + " samples"
                      + np.where(repaired, ", repaired", ""))
            parts.append(flag_frame(t0, t1, ["prefilter"] * len(pf), kind, sev, np.ones(len(pf)), detail))
    if repairs:
        rows = [(float(t), str(r.get("kind", "")), str(r.get("severity", "note")), str(r.get("message", "")))
                for r in repairs for t in (r.get("t_s") or [np.nan])]
        if rows:
            t, kind, sev, msg = (list(x) for x in zip(*rows))
            sev = [s if s in FLAG_SEVERITIES else "note" for s in sev]
            parts.append(flag_frame(t, t, ["reader"] * len(rows), kind, sev, np.ones(len(rows)), msg))
    if innovations is not None and len(innovations):
        inn = innovations
        sel = inn["kind"].isin(["gnss_pos", "gnss_vel"]).to_numpy() & inn["status"].isin(["rejected", "inflated"]).to_numpy()
        g = inn[sel]
        if len(g):
            t = g["t_s"].to_numpy(float)
            status = g["status"].to_numpy(str)
            infl = g["inflation"].to_numpy(float)
            sev = np.where((status == "rejected") | (infl >= INFLATION_DEGRADED), "degraded", "note")
            t1 = _extend_to_recovery(t, sev == "degraded", rec_t, rec_end, t_end_s)
            kind = g["kind"].astype(str) + "_" + g["status"].astype(str)
            detail = ("NIS " + g["nis"].map("{:.1f}".format) + " (" + g["dof"].astype(str) + " dof), inflation x"
                      + g["inflation"].map("{:.1f}".format))
            parts.append(flag_frame(t, t1, ["gnss"] * len(g), kind.to_numpy(), sev, np.ones(len(g)), detail))
    if monitor_events:
        ev = [tuple(e) for e in monitor_events]
        t = np.array([float(e[0]) for e in ev])
        parts.append(flag_frame(t - monitor_span_s, t, ["monitor"] * len(ev), ["nis_high"] * len(ev),
                                 ["degraded"] * len(ev), np.ones(len(ev)),
                                 [f"{e[1]} mean NIS/dof high: navigation covariance x{float(e[2]):.1f}" for e in ev]))
    if clock_windows is not None and len(clock_windows):
        cw = pd.DataFrame(clock_windows)
        detail = ("GNSS time offset " + cw["offset_ms"].map("{:.1f}".format) + " +- "
                  + cw["sd_ms"].map("{:.1f}".format) + " ms")
        parts.append(flag_frame(cw["t_start_s"], cw["t_end_s"], ["clock"] * len(cw),
                                 ["gnss_time_offset"] * len(cw), ["degraded"] * len(cw), np.ones(len(cw)), detail))
    if events:
        ev = pd.DataFrame(list(events), columns=list(FLAG_COLUMNS))
        t1 = ev["t_end_s"].to_numpy(float)
        if degraded_pad_s is None:
            t1 = _extend_to_recovery(t1, (ev["severity"] == "degraded").to_numpy(), rec_t, rec_end, t_end_s)
        parts.append(flag_frame(ev["t_start_s"], t1, ev["source"], ev["kind"], ev["severity"], ev["count"],
                                ev["detail"]))
    if standstills is not None and len(standstills):
        ss = np.asarray(standstills, float).reshape(-1, 2)
        detail = [f"standstill {b - a:.1f} s: zero-velocity and zero-angular-rate updates" for a, b in ss]
        parts.append(flag_frame(ss[:, 0], ss[:, 1], ["prefilter"] * len(ss), ["standstill"] * len(ss),
                                 ["note"] * len(ss), np.ones(len(ss)), detail))
    if not parts:
        return empty_flags()
    return merge_flags(pd.concat(parts, ignore_index=True), merge_gap_s)


def flag_counts(flags: pd.DataFrame | None) -> dict[str, Any]:
    """``{"total", "degraded", "by_source", "by_kind", "by_severity"}`` for forward_info.json and the summary."""
    if flags is None or len(flags) == 0:
        return {"total": 0, "degraded": 0, "by_source": {}, "by_kind": {}, "by_severity": {}}
    return {"total": int(len(flags)), "degraded": int(np.sum(flags["severity"] == "degraded")),
            "by_source": {str(k): int(v) for k, v in flags["source"].value_counts().items()},
            "by_kind": {str(k): int(v) for k, v in flags["kind"].value_counts().items()},
            "by_severity": {str(k): int(v) for k, v in flags["severity"].value_counts().items()}}


def flagged_mask(flags: pd.DataFrame | None, t_s: np.ndarray, severities=None, pad_s: float = 0.0) -> np.ndarray:
    """Boolean (len(t_s),): True where a time lies inside a flagged segment (``+- pad_s``) of the given
    severities (default all); vectorised over sorted segments."""
    t_s = np.asarray(t_s, float)
    out = np.zeros(len(t_s), bool)
    if flags is None or len(flags) == 0:
        return out
    f = flags if severities is None else flags[flags["severity"].isin(list(severities))]
    t0 = f["t_start_s"].to_numpy(float)
    t1 = f["t_end_s"].to_numpy(float)
    ok = np.isfinite(t0) & np.isfinite(t1)
    t0, t1 = t0[ok] - pad_s, t1[ok] + pad_s
    if len(t0) == 0:
        return out
    order = np.argsort(t0, kind="stable")
    t0, t1 = t0[order], np.maximum.accumulate(t1[order])
    k = np.searchsorted(t0, t_s, side="right") - 1
    valid = k >= 0
    out[valid] = t_s[valid] <= t1[k[valid]]
    return out


def clock_flags(forward_result) -> pd.DataFrame | None:
    """The forward run's GNSS time-offset flags (``source == "clock"``): the smoother has no clock
    diagnostic of its own, and a time-tag offset biases both solutions alike."""
    ff = getattr(forward_result, "flags", None)
    return None if ff is None or len(ff) == 0 else ff[ff["source"] == "clock"]
