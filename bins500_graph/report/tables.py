"""The rows of the report's tables: calibration, outage protocol, flagged segments, innovations and
smoother residuals by measurement type."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from bins500_graph.calibration.file import flat_parameters
from bins500_graph.report.data import RunData
from bins500_graph.report.sensors import flat_truth

MAX_FLAG_ROWS = 200  # rows of the flag table in the report (the parquet file has them all)


def calibration_rows(data: RunData) -> tuple[str, list[dict[str, Any]]]:
    """Rows of the calibration table and where they come from.

    ``summary["calibration"]`` (a calibrate run: factory, refined, sd, truth, observable, reason)
    when present; otherwise the forward filter's final residual sensor-error estimates with the
    factory value, the truth where known and a posterior/prior sigma ratio (no verdict: that is the
    calibration command's job).
    """
    cal = data.summary.get("calibration")
    truth = flat_truth(data) or {}
    if isinstance(cal, dict) and cal:
        rows = []
        for name, entry in cal.items():
            entry = entry or {}
            rows.append({"parameter": name, "factory": entry.get("factory"), "refined": entry.get("refined"),
                         "sd": entry.get("sd"), "truth": entry.get("truth", truth.get(name)),
                         "observable": entry.get("observable"), "reason": entry.get("reason", ""),
                         "posterior_sd": entry.get("posterior_sd"), "predicted_sd": entry.get("predicted_sd"),
                         "predicted_observable": entry.get("predicted_observable"),
                         "sd_ratio": entry.get("sd_ratio")})
        return "calibrate", rows
    final = data.forward_info.get("final_sensor_errors") or data.summary.get("sensor_errors") or {}
    factory = {}
    prior_sd = {}
    if data.calibration_applied is not None:
        factory = flat_parameters(data.calibration_applied)
        prior_sd = {k: v for k, v in dict(getattr(data.calibration_applied, "sd", {}) or {}).items()}
    rows = []
    for name, entry in final.items():
        if not entry.get("estimated", True):
            continue
        sd = entry.get("sd")
        prior = prior_sd.get(name)
        rows.append({"parameter": name, "factory": factory.get(name), "estimate": entry.get("estimate"), "sd": sd,
                     "truth": truth.get(name),
                     "sd_ratio": (sd / prior) if (sd is not None and prior) else None})
    return "forward", rows


def outage_rows(data: RunData) -> list[dict[str, Any]]:
    """Outage-protocol table: length, period, count, forward and smoothed metric [m]."""
    fwd = (data.summary.get("forward") or {}).get("outage") or {}
    smo = (data.summary.get("smoothed") or {}).get("outage") or {} if data.summary.get("smoothed") else {}
    keys = sorted(set(fwd) | set(smo), key=lambda k: float(k))
    rows = []
    for key in keys:
        det = (data.outage_details or {}).get(key, {})
        maxima = [m for m in det.get("max_h_error_m", []) if m is not None]
        rows.append({"outage_s": float(key), "period_s": det.get("period_s"), "outages": len(det.get("windows", [])),
                     "skipped": len(det.get("skipped_windows", [])), "forward_m": fwd.get(key),
                     "smoothed_m": smo.get(key), "forward_worst_m": max(maxima) if maxima else None,
                     "reference": det.get("reference", data.summary.get("reference"))})
    return rows


def flag_spans(data: RunData, which: str = "forward", severities: tuple[str, ...] = ("degraded",)
               ) -> list[tuple[float, float]]:
    """(t_start_s, t_end_s) of the flagged segments of ``which`` ("forward"/"smoothed") with a severity
    in ``severities`` (``forward_flags.parquet`` / ``smoothed_flags.parquet``; empty when absent)."""
    tables = data.forward if which == "forward" else data.smoothed
    df = tables.get("flags")
    if df is None or len(df) == 0:
        return []
    df = df[df["severity"].isin(list(severities))]
    t0, t1 = df["t_start_s"].to_numpy(float), df["t_end_s"].to_numpy(float)
    ok = np.isfinite(t0) & np.isfinite(t1)
    return [(float(a), float(max(b, a))) for a, b in zip(t0[ok], t1[ok])]


def flag_rows(data: RunData, max_rows: int = MAX_FLAG_ROWS) -> list[dict[str, Any]]:
    """Rows of the report's flag table: forward and smoothed flags, time-ordered, ``solution`` added."""
    parts = []
    for which, tables in (("forward", data.forward), ("smoothed", data.smoothed)):
        df = tables.get("flags")
        if df is not None and len(df):
            df = df.copy()
            df.insert(0, "solution", which)
            parts.append(df)
    if not parts:
        return []
    df = pd.concat(parts, ignore_index=True).sort_values(["t_start_s", "solution"], kind="stable", na_position="last")
    return df.head(max_rows).to_dict("records")


def innovations_by_kind(data: RunData) -> dict[str, pd.DataFrame]:
    """Forward innovations split by measurement type (rows not rejected)."""
    inn = data.forward.get("innovations")
    if inn is None or len(inn) == 0:
        return {}
    return {str(k): g for k, g in inn.groupby("kind", sort=False)}


def smoothed_residuals_by_kind(data: RunData) -> dict[str, np.ndarray]:
    """Whitened smoother residuals per factor type, flattened (empty when the run has none).

    Accepts a long table (``kind`` column + numeric component columns) or a wide one whose numeric
    columns are named ``<kind>_<i>``.
    """
    res = data.smoothed.get("residuals")
    if res is None or len(res) == 0:
        return {}
    out: dict[str, np.ndarray] = {}
    num = [c for c in res.columns if c not in ("kind", "t_s") and pd.api.types.is_numeric_dtype(res[c])]
    if "kind" in res.columns:
        for kind, g in res.groupby("kind", sort=False):
            v = g[num].to_numpy(float).ravel()
            out[str(kind)] = v[np.isfinite(v)]
    else:
        for c in num:
            kind = c.rsplit("_", 1)[0] if c.rsplit("_", 1)[-1].isdigit() else c
            v = res[c].to_numpy(float)
            out[kind] = np.concatenate([out.get(kind, np.zeros(0)), v[np.isfinite(v)]])
    return out


def calibration_gain_rows(summary: dict) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The demo's factory-against-refined comparison on its second drive (``summary["calibration_gain"]``).

    Returns (metric rows: ``metric``, ``factory``, ``refined``, ``change_pct`` = 100 (refined / factory - 1);
    parameter rows of the refined (observable) parameters: ``parameter``, ``factory``, ``refined``, ``change``,
    ``sd``, ``truth``, ``factory_error`` and ``refined_error`` (value minus truth), from ``summary["calibration"]``).
    Both empty without a ``calibration_gain``.
    """
    gain = summary.get("calibration_gain")
    if not gain:
        return [], []
    f, r = gain.get("factory") or {}, gain.get("refined") or {}

    def change(a, b):
        return 100.0 * (b / a - 1.0) if a and b is not None else None

    rows = []
    for key in sorted(set(f.get("outage") or {}) | set(r.get("outage") or {}), key=float):
        a, b = (f.get("outage") or {}).get(key), (r.get("outage") or {}).get(key)
        rows.append({"metric": f"{key} s outages: RMS of the max horizontal error [m]", "factory": a, "refined": b,
                     "change_pct": change(a, b)})
    for key, label in (("pos_rms_h_m", "GNSS-aided horizontal RMS [m]"), ("vel_rms_h_mps", "GNSS-aided velocity RMS [m/s]"),
                       ("heading_rms_deg", "GNSS-aided heading RMS [deg]")):
        if f.get(key) is not None or r.get(key) is not None:
            rows.append({"metric": label, "factory": f.get(key), "refined": r.get(key),
                         "change_pct": change(f.get(key), r.get(key))})
    params = []
    for name, e in (summary.get("calibration") or {}).items():
        if not e or not e.get("observable"):
            continue
        truth = e.get("truth")
        params.append({"parameter": name, "factory": e.get("factory"), "refined": e.get("refined"),
                       "change": e["refined"] - e["factory"], "sd": e.get("sd"), "truth": truth,
                       "factory_error": None if truth is None else e["factory"] - truth,
                       "refined_error": None if truth is None else e["refined"] - truth})
    return rows, params
