"""Checks and documented repairs of a recording, vectorised over the whole drive.

Every reader runs :func:`validate_recording` on what it decoded; the writer runs the same checks
(:func:`inspect_recording`, no repair) and stores their findings in the file, so that ``bins500
info`` reports them without decoding a sample.  A finding has a severity:

``error``
    The recording is refused with a one-line :class:`~bins500_graph.base.errors.Bins500Error`:
    IMU time going backwards (beyond exact duplicates), more than 1 % non-finite IMU samples or a
    run of more than 10 consecutive ones, non-positive ``dt``, a median ``dt`` more than 1.5 times
    off the median time-stamp interval (``dt`` in another unit), an accelerometer that looks like it
    reports g instead of m/s^2, a gyro that reports implausible rates (> 20 rad/s at the 99.9th
    percentile: deg/s written as rad/s), GNSS/temperature/truth time going backwards, non-finite
    truth.
``repair``
    Changed at load, logged as a warning and appended to ``meta.source["repairs"]``: duplicated
    IMU/GNSS/temperature timestamps (the later copy is dropped), isolated non-finite IMU values
    (replaced by linear interpolation of the neighbouring increments of the same column), GNSS fixes
    with non-finite position (dropped), non-finite temperatures (dropped).
``note``
    Kept as recorded, logged as a warning and appended to the repair log: IMU gaps (interval
    > 1.5 x nominal; ``dt`` carries the real interval), GNSS fixes implying a speed > 100 m/s from a
    neighbour (kept: the filter's chi-square gate handles outliers), a declared IMU rate that differs
    from the measured one by more than 5 %.
``info``
    Reported by ``bins500 info`` and logged at INFO level only: no GNSS at all (a free-inertial
    recording is allowed).

References
----------
Groves, P. D. (2013). *Principles of GNSS, Inertial, and Multisensor Integrated Navigation
Systems*, 2nd ed., section 4.4 (sensor outputs and their units) and 17.3 (outlier detection).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import (
    FIX_NAMES,
    FIX_NONE,
    GNSS_COLUMNS,
    IMU_COLUMNS,
    ODOMETER_COLUMNS,
    TEMPERATURE_COLUMNS,
    TRUTH_COLUMNS,
    Recording,
    check_columns,
)

log = logging.getLogger(__name__)

NONFINITE_MAX_FRACTION = 0.01  # more non-finite IMU samples than this fraction: refused
NONFINITE_MAX_RUN = 10  # longer runs of consecutive non-finite IMU samples: refused
GAP_FACTOR = 1.5  # IMU interval > GAP_FACTOR x nominal interval is a gap
DT_MISMATCH_FACTOR = 1.5  # median dt vs median time-stamp interval beyond this factor: refused
RATE_MISMATCH = 0.05  # declared vs measured IMU rate, relative
ACCEL_CHECK_S = 10.0  # the "first seconds" over which |specific force| is checked [s]
ACCEL_LOOKS_LIKE_G = (0.5, 1.5)  # median |f| [file unit] in this range: the file holds g
GYRO_MAX_RPS = 20.0  # 99.9th percentile of |omega| above this: not rad/s
GYRO_PERCENTILE = 99.9
GNSS_MAX_SPEED_MPS = 100.0  # implied speed between neighbouring fixes above this: flagged
EARTH_RADIUS_M = 6_371_000.0  # mean radius; enough for a 100 m/s plausibility gate
MAX_LISTED = 20  # times listed per finding
MAX_GAPS_STORED = 1000  # gaps listed in the write-time statistics


@dataclass(frozen=True)
class Finding:
    """One result of the checks.

    Parameters
    ----------
    severity : {"error", "repair", "note", "info"}
    kind : str
        Stable identifier, e.g. ``"imu_duplicate_time"``.
    table : {"imu", "gnss", "temperature", "odometer", "truth"}
    message : str
        One line for humans.
    count : int
        Number of samples concerned.
    t_s : tuple of float
        The first :data:`MAX_LISTED` sample times concerned [s since ``t0_ns``].
    """

    severity: str
    kind: str
    table: str
    message: str
    count: int = 1
    t_s: tuple[float, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form, as stored in the repair log and the file statistics."""
        return {"severity": self.severity, "kind": self.kind, "table": self.table,
                "message": self.message, "count": int(self.count),
                "t_s": [float(t) for t in self.t_s]}


def _times(t_s: np.ndarray, idx: np.ndarray) -> tuple[float, ...]:
    return tuple(float(t) for t in t_s[idx[:MAX_LISTED]])


def _fmt_times(t_s: np.ndarray, idx: np.ndarray) -> str:
    shown = ", ".join(f"{t:.6f}" for t in t_s[idx[:3]])
    return shown + (", ..." if len(idx) > 3 else "")


def _time_order(table: str, t_s: np.ndarray, findings: list[Finding], *, repair_duplicates: bool
                ) -> np.ndarray:
    """Check a time column; return the boolean mask of rows to keep (duplicates dropped)."""
    keep = np.ones(len(t_s), dtype=bool)
    if len(t_s) == 0:
        return keep
    if not np.all(np.isfinite(t_s)):
        bad = np.flatnonzero(~np.isfinite(t_s))
        findings.append(Finding("error", f"{table}_time_nonfinite", table,
                                f"{table} has {len(bad)} non-finite sample times", len(bad)))
        return keep
    d = np.diff(t_s)
    back = np.flatnonzero(d < 0)
    if len(back):
        k = back[0]
        findings.append(Finding(
            "error", f"{table}_time_backwards", table,
            f"{table} time goes backwards at sample {k + 1}: t_s = {t_s[k + 1]:.9f} s after "
            f"{t_s[k]:.9f} s ({len(back)} such steps)", len(back), _times(t_s, back + 1)))
        return keep
    dup = np.flatnonzero(d == 0) + 1
    if len(dup):
        sev = "repair" if repair_duplicates else "error"
        action = "the later copy dropped" if repair_duplicates else "refused"
        findings.append(Finding(sev, f"{table}_duplicate_time", table,
                                f"{table}: {len(dup)} duplicated timestamps ({action}) at t_s = "
                                f"{_fmt_times(t_s, dup)} s", len(dup), _times(t_s, dup)))
        keep[dup] = False
    return keep


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start indices and lengths of the runs of True in a boolean array."""
    padded = np.concatenate(([False], mask, [False])).astype(np.int8)
    edges = np.diff(padded)
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)
    return starts, ends - starts


@dataclass
class _ImuAnalysis:
    findings: list[Finding]
    stats: dict[str, Any]
    keep: np.ndarray  # rows kept (duplicates dropped)
    nonfinite: np.ndarray | None  # rows (of the kept rows) to interpolate


def _analyse_imu(t_s: np.ndarray, values: np.ndarray, declared_rate_hz: float) -> _ImuAnalysis:
    """Checks of the IMU table; ``values`` (k, 7) holds :data:`IMU_COLUMNS` in order."""
    findings: list[Finding] = []
    n = len(t_s)
    stats: dict[str, Any] = {"count": int(n)}
    if n == 0:
        findings.append(Finding("error", "imu_empty", "imu", "the IMU table has no samples", 0))
        return _ImuAnalysis(findings, stats, np.ones(0, bool), None)
    keep = _time_order("imu", t_s, findings, repair_duplicates=True)
    if any(f.severity == "error" for f in findings):
        return _ImuAnalysis(findings, stats, keep, None)
    if not keep.all():
        t_s, values = t_s[keep], values[keep]
    stats.update(count_kept=int(len(t_s)), t_first_s=float(t_s[0]), t_last_s=float(t_s[-1]))

    finite = np.isfinite(values)
    bad_rows = ~finite.all(axis=1)
    n_bad = int(bad_rows.sum())
    stats["nonfinite_count"] = n_bad
    nonfinite = None
    if n_bad:
        bad_idx = np.flatnonzero(bad_rows)
        starts, lengths = _runs(bad_rows)
        if n_bad > NONFINITE_MAX_FRACTION * len(t_s):
            findings.append(Finding(
                "error", "imu_nonfinite_excess", "imu",
                f"{n_bad} of {len(t_s)} IMU samples ({100.0 * n_bad / len(t_s):.2f} %) are NaN/inf "
                f"(more than {100 * NONFINITE_MAX_FRACTION:g} % cannot be repaired)", n_bad,
                _times(t_s, bad_idx)))
        elif lengths.max() > NONFINITE_MAX_RUN:
            k = int(np.argmax(lengths))
            findings.append(Finding(
                "error", "imu_nonfinite_run", "imu",
                f"{int(lengths[k])} consecutive NaN/inf IMU samples from t_s = {t_s[starts[k]]:.6f} s "
                f"(at most {NONFINITE_MAX_RUN} can be interpolated)", n_bad, _times(t_s, bad_idx)))
        elif bad_rows.all():
            findings.append(Finding("error", "imu_nonfinite_excess", "imu",
                                    "every IMU sample is NaN/inf", n_bad))
        else:
            findings.append(Finding(
                "repair", "imu_nonfinite_interpolated", "imu",
                f"{n_bad} NaN/inf IMU samples replaced by linear interpolation of the neighbouring "
                f"increments at t_s = {_fmt_times(t_s, bad_idx)} s", n_bad, _times(t_s, bad_idx)))
            nonfinite = bad_rows

    dt = values[:, 0]
    usable = ~bad_rows
    nonpos = np.flatnonzero(usable & (dt <= 0.0))
    if len(nonpos):
        findings.append(Finding("error", "imu_dt_nonpositive", "imu",
                                f"{len(nonpos)} IMU samples have dt <= 0 (first at t_s = "
                                f"{t_s[nonpos[0]]:.6f} s)", len(nonpos), _times(t_s, nonpos)))
        return _ImuAnalysis(findings, stats, keep, nonfinite)
    dt_ok = dt[usable] if n_bad else dt
    median_dt = float(np.median(dt_ok)) if len(dt_ok) else float("nan")
    stats["rate_hz"] = 1.0 / median_dt if median_dt > 0 else float("nan")

    # gaps, from the timestamps (dt carries the interval the sensor integrated over)
    interval = np.diff(t_s)
    if len(interval) and np.isfinite(median_dt):
        median_interval = float(np.median(interval))
        if not (median_interval / DT_MISMATCH_FACTOR <= median_dt <= median_interval * DT_MISMATCH_FACTOR):
            findings.append(Finding(
                "error", "imu_dt_inconsistent", "imu",
                f"IMU dt (median {median_dt:.6g} s) disagrees with the time stamps (median interval "
                f"{median_interval:.6g} s): dt in another unit?", 0))
            return _ImuAnalysis(findings, stats, keep, nonfinite)
    if np.isfinite(declared_rate_hz) and declared_rate_hz > 0:
        nominal_dt = 1.0 / declared_rate_hz
    else:
        nominal_dt = median_dt
    stats["nominal_interval_s"] = nominal_dt
    gap_idx = np.flatnonzero(interval > GAP_FACTOR * nominal_dt)
    stats["gap_count"] = int(len(gap_idx))
    stats["gaps"] = [{"t_s": float(t_s[k]), "interval_s": float(interval[k])}
                     for k in gap_idx[:MAX_GAPS_STORED]]
    stats["gap_total_s"] = float(np.sum(interval[gap_idx] - nominal_dt)) if len(gap_idx) else 0.0
    if len(gap_idx):
        worst = float(interval[gap_idx].max())
        findings.append(Finding(
            "note", "imu_gap", "imu",
            f"{len(gap_idx)} IMU gaps (interval > {GAP_FACTOR:g} x {nominal_dt * 1e3:.4g} ms, longest "
            f"{worst:.4g} s) after t_s = {_fmt_times(t_s, gap_idx)} s; kept, dt carries the interval",
            len(gap_idx), _times(t_s, gap_idx)))
    if np.isfinite(declared_rate_hz) and declared_rate_hz > 0 and np.isfinite(stats["rate_hz"]):
        if abs(stats["rate_hz"] / declared_rate_hz - 1.0) > RATE_MISMATCH:
            findings.append(Finding(
                "note", "imu_rate_mismatch", "imu",
                f"declared IMU rate {declared_rate_hz:g} Hz but the samples come at "
                f"{stats['rate_hz']:.6g} Hz", 0))

    # units: specific force over the first seconds, angular rate over the whole drive
    ok = usable & (dt > 0.0)
    n_early = int(np.searchsorted(t_s, t_s[0] + ACCEL_CHECK_S, side="right"))
    early = ok[:n_early]
    if early.any():
        dv = values[:n_early, 4:7][early]
        sf = np.sqrt(np.einsum("ij,ij->i", dv, dv)) / dt[:n_early][early]
        med_sf = float(np.median(sf))
        stats["accel_median_sf_mps2"] = med_sf
        lo, hi = ACCEL_LOOKS_LIKE_G
        if lo < med_sf < hi:
            findings.append(Finding(
                "error", "accel_units_g", "imu",
                f"accelerometer looks like g, not m/s^2: median |specific force| over the first "
                f"{ACCEL_CHECK_S:g} s is {med_sf:.4g} (expected about 9.8 m/s^2)", 0))
    n_ok = int(ok.sum())
    if n_ok:
        # |omega| > GYRO_MAX_RPS at the 99.9th percentile <=> more than 0.1 % of the samples exceed
        # it; compared squared, without a sort or a copy of the columns
        sq = np.square(values[:, 1])
        sq += np.square(values[:, 2])
        sq += np.square(values[:, 3])
        limit = np.square(GYRO_MAX_RPS * dt)
        above = int(np.count_nonzero((sq > limit) & ok))
        stats["gyro_fraction_above_limit"] = above / n_ok
        if above > (1.0 - GYRO_PERCENTILE / 100.0) * n_ok:
            rate = np.sqrt(sq[ok]) / dt[ok]
            p = float(np.percentile(rate, GYRO_PERCENTILE))
            findings.append(Finding(
                "error", "gyro_units", "imu",
                f"gyro rates of {p:.4g} rad/s ({GYRO_PERCENTILE:g}th percentile) are implausible "
                f"(> {GYRO_MAX_RPS:g} rad/s): deg/s written as rad/s?", 0))
    return _ImuAnalysis(findings, stats, keep, nonfinite)


@dataclass
class _GnssAnalysis:
    findings: list[Finding]
    stats: dict[str, Any]
    keep: np.ndarray


def _analyse_gnss(t_s: np.ndarray, lat: np.ndarray, lon: np.ndarray, h: np.ndarray,
                  fix: np.ndarray) -> _GnssAnalysis:
    """Checks of the GNSS table (positions in rad, rad, m)."""
    findings: list[Finding] = []
    n = len(t_s)
    stats: dict[str, Any] = {"count": int(n)}
    if n == 0:
        findings.append(Finding("info", "gnss_missing", "gnss",
                                "no GNSS fixes: a free-inertial recording", 0))
        stats["fix_counts"] = {name: 0 for name in FIX_NAMES.values()}
        return _GnssAnalysis(findings, stats, np.ones(0, bool))
    keep = _time_order("gnss", t_s, findings, repair_duplicates=True)
    if any(f.severity == "error" for f in findings):
        return _GnssAnalysis(findings, stats, keep)
    pos_ok = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(h)
    bad = np.flatnonzero(keep & ~pos_ok)
    if len(bad):
        findings.append(Finding("repair", "gnss_nonfinite_position", "gnss",
                                f"{len(bad)} GNSS fixes with NaN/inf position dropped at t_s = "
                                f"{_fmt_times(t_s, bad)} s", len(bad), _times(t_s, bad)))
        keep = keep & pos_ok
    fix_k = np.asarray(fix)[keep]
    stats["count_kept"] = int(keep.sum())
    stats["fix_counts"] = {name: int(np.sum(fix_k == code)) for code, name in FIX_NAMES.items()}
    t_k = t_s[keep]
    if len(t_k) > 1:
        stats["rate_hz"] = float(1.0 / np.median(np.diff(t_k)))
    if len(t_k):
        stats.update(t_first_s=float(t_k[0]), t_last_s=float(t_k[-1]))
    # jumps: implied speed between neighbouring valid fixes
    valid = np.flatnonzero(keep & (np.asarray(fix) != FIX_NONE))
    if len(valid) > 1:
        la, lo_, hh, tt = lat[valid], lon[valid], h[valid], t_s[valid]
        d_n = np.diff(la) * (EARTH_RADIUS_M + hh[1:])
        d_e = np.diff(lo_) * (EARTH_RADIUS_M + hh[1:]) * np.cos(la[1:])
        d_d = np.diff(hh)
        speed = np.sqrt(d_n ** 2 + d_e ** 2 + d_d ** 2) / np.diff(tt)
        fast = speed > GNSS_MAX_SPEED_MPS
        flagged = np.zeros(len(valid), dtype=bool)
        flagged[1:] |= fast
        flagged[:-1] |= fast
        jump_idx = valid[flagged]
        if len(jump_idx):
            findings.append(Finding(
                "note", "gnss_jump", "gnss",
                f"{len(jump_idx)} GNSS fixes imply a speed > {GNSS_MAX_SPEED_MPS:g} m/s from a neighbour "
                f"(max {speed.max():.4g} m/s) at t_s = {_fmt_times(t_s, jump_idx)} s; kept and flagged",
                len(jump_idx), _times(t_s, jump_idx)))
        stats["jump_count"] = int(len(jump_idx))
    return _GnssAnalysis(findings, stats, keep)


def _analyse_simple(table: str, df: pd.DataFrame | None, columns: tuple[str, ...], *,
                    repair: bool) -> tuple[list[Finding], dict[str, Any], np.ndarray | None]:
    """Temperature (repairable) and truth (not repairable) tables."""
    if df is None:
        return [], {"count": 0}, None
    t_s = df.index.to_numpy(dtype=np.float64)
    findings: list[Finding] = []
    keep = _time_order(table, t_s, findings, repair_duplicates=repair)
    values = df[list(columns)].to_numpy(dtype=np.float64)
    bad_rows = ~np.isfinite(values).all(axis=1)
    bad = np.flatnonzero(keep & bad_rows)
    if len(bad):
        if repair:
            findings.append(Finding("repair", f"{table}_nonfinite", table,
                                    f"{len(bad)} NaN/inf {table} samples dropped at t_s = "
                                    f"{_fmt_times(t_s, bad)} s", len(bad), _times(t_s, bad)))
            keep = keep & ~bad_rows
        else:
            findings.append(Finding("error", f"{table}_nonfinite", table,
                                    f"{len(bad)} NaN/inf {table} samples (first at t_s = "
                                    f"{t_s[bad[0]]:.6f} s)", len(bad), _times(t_s, bad)))
    stats: dict[str, Any] = {"count": int(len(t_s))}
    if len(t_s):
        stats.update(t_first_s=float(t_s[0]), t_last_s=float(t_s[-1]))
    if len(t_s) > 1 and np.all(np.isfinite(t_s)):
        d = np.diff(t_s)
        d = d[d > 0]
        if len(d):
            stats["rate_hz"] = float(1.0 / np.median(d))
    return findings, stats, keep


def _imu_values(rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    return rec.imu.index.to_numpy(dtype=np.float64), rec.imu[list(IMU_COLUMNS)].to_numpy(dtype=np.float64)


def _analyse(rec: Recording, path=None):
    check_columns(rec.imu, IMU_COLUMNS, "IMU", path)
    t_imu, imu_values = _imu_values(rec)
    gnss_df = rec.gnss
    if len(gnss_df):
        check_columns(gnss_df, GNSS_COLUMNS, "GNSS", path)
    # absurd values (dt of 1e300, positions of 1e308) overflow to inf/NaN, which the checks compare
    # correctly; numpy's RuntimeWarnings would only add lines to the one-line CLI error
    with np.errstate(all="ignore"):
        imu = _analyse_imu(t_imu, imu_values, float(rec.meta.sensor.imu_rate_hz))
        if len(gnss_df):
            gnss = _analyse_gnss(gnss_df.index.to_numpy(dtype=np.float64),
                                 gnss_df["lat"].to_numpy(np.float64), gnss_df["lon"].to_numpy(np.float64),
                                 gnss_df["h"].to_numpy(np.float64), gnss_df["fix"].to_numpy())
        else:
            gnss = _analyse_gnss(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, np.int8))
    if rec.temperature is not None:
        check_columns(rec.temperature, TEMPERATURE_COLUMNS, "temperature", path)
    if rec.truth is not None:
        check_columns(rec.truth, TRUTH_COLUMNS, "truth", path)
    temp = _analyse_simple("temperature", rec.temperature, TEMPERATURE_COLUMNS, repair=True)
    truth = _analyse_simple("truth", rec.truth, TRUTH_COLUMNS, repair=False)
    if rec.odometer is not None:
        check_columns(rec.odometer, ODOMETER_COLUMNS, "odometer", path)
    # a NaN sigma is allowed (the filter's default); a NaN speed is dropped
    odo = _analyse_simple("odometer", rec.odometer, ("speed_mps",), repair=True)
    return imu, gnss, (temp, odo), truth, imu_values


def inspect_recording(rec: Recording) -> dict[str, Any]:
    """Run every check without repairing or raising (the writer stores this in the file).

    Returns
    -------
    dict
        ``{"imu": stats, "gnss": stats, "temperature": stats, "truth": stats,
        "findings": [Finding.to_dict(), ...]}``; stats hold counts, measured rates [Hz], first and
        last times [s], the IMU gap list and the values the unit checks looked at.
    """
    imu, gnss, (temp, odo), truth, _ = _analyse(rec)
    findings = imu.findings + gnss.findings + temp[0] + odo[0] + truth[0]
    return {"imu": imu.stats, "gnss": gnss.stats, "temperature": temp[1], "odometer": odo[1], "truth": truth[1],
            "findings": [f.to_dict() for f in findings]}


def _interpolate_rows(values: np.ndarray, bad_rows: np.ndarray) -> np.ndarray:
    """Replace non-finite entries column by column by linear interpolation over the sample index."""
    out = values.copy()
    idx = np.arange(len(values))
    for j in range(values.shape[1]):
        col = out[:, j]
        good = np.isfinite(col)
        if not good.all():
            col[~good] = np.interp(idx[~good], idx[good], col[good])
    return out


def validate_recording(rec: Recording, path=None) -> Recording:
    """Check a recording and apply the documented repairs.

    Parameters
    ----------
    rec : Recording
        As decoded (never modified).
    path : str or os.PathLike, optional
        The file it came from, named in errors.

    Returns
    -------
    Recording
        A new recording with duplicates dropped, isolated non-finite IMU samples interpolated,
        non-finite GNSS positions and temperatures dropped; every repair and note appended to
        ``meta.source["repairs"]`` (list of :meth:`Finding.to_dict`) and logged as a warning.

    Raises
    ------
    Bins500Error
        One line naming ``path`` and the first problem that cannot be repaired.
    """
    imu, gnss, (temp, odo), truth, imu_values = _analyse(rec, path)
    findings = imu.findings + gnss.findings + temp[0] + odo[0] + truth[0]
    for f in findings:
        if f.severity == "error":
            raise Bins500Error(f.message, path)

    changes: dict[str, Any] = {}
    if not imu.keep.all() or imu.nonfinite is not None:
        t_s = rec.imu.index.to_numpy(dtype=np.float64)[imu.keep]
        values = imu_values[imu.keep]
        if imu.nonfinite is not None:
            values = _interpolate_rows(values, imu.nonfinite)
        df = pd.DataFrame(values, columns=list(IMU_COLUMNS),
                          index=pd.Index(t_s, name=rec.imu.index.name or "t_s"))
        df.attrs = dict(rec.imu.attrs)
        changes["imu"] = df
    if len(gnss.keep) and not gnss.keep.all():
        df = rec.gnss[gnss.keep].copy()
        df.attrs = dict(rec.gnss.attrs)
        changes["gnss"] = df
    if temp[2] is not None and not temp[2].all():
        df = rec.temperature[temp[2]].copy()
        df.attrs = dict(rec.temperature.attrs)
        changes["temperature"] = df
    if odo[2] is not None and not odo[2].all():
        df = rec.odometer[odo[2]].copy()
        df.attrs = dict(rec.odometer.attrs)
        changes["odometer"] = df

    where = "" if path is None else f"{path}: "
    for f in findings:
        if f.severity == "info":
            log.info("%s%s", where, f.message)
    logged = [f for f in findings if f.severity in ("repair", "note")]
    if logged:
        repairs = [dict(r) for r in rec.meta.source.get("repairs", [])]
        added = False
        for f in logged:
            log.warning("%s%s", where, f.message)
            entry = f.to_dict()
            if entry not in repairs:
                repairs.append(entry)
                added = True
        if added:
            source = {**rec.meta.source, "repairs": repairs}
            changes["meta"] = dataclasses.replace(rec.meta, source=source)
    return rec.replace(**changes) if changes else rec
