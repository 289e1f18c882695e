"""GNSS repairs shared by every importer: fixes without a position, sample-and-hold logs, missing sigmas.

Every importer builds its GNSS table (SI, NED, ellipsoidal heights, ``fix`` codes) and hands it to
:func:`repair_gnss`, which applies, in this order:

1. **Rows without a fix** (non-finite latitude, longitude or height, or ``fix == FIX_NONE``) are
   dropped and counted (UAV and phone logs write an empty row for every epoch without a fix).
2. **Sample-and-hold logs** (an autopilot that logs the last fix at the IMU rate, the same fix
   repeated e.g. 50 times a second) are reduced to the epochs where the fix changes
   (:func:`reduce_sample_and_hold`): otherwise one fix counts as 50 independent measurements.
3. **Missing sigmas** (no sigma column, ROS covariance type UNKNOWN, a ULog without ``eph``, a
   non-finite or non-positive value) are filled from :data:`GNSS_SIGMA_DEFAULTS` by the row's fix
   type, so that a NaN sigma never reaches the filter.
4. **A velocity that lags its positions** (:func:`align_velocity`): the position differences of
   consecutive fixes give the mean velocity over each interval, independently of the receiver's
   velocity; where the receiver's velocity fits them clearly better shifted by a lag ``tau`` (it
   describes the vehicle ``tau`` before its time tag: a velocity computed over the preceding interval,
   or delayed by the receiver's or a converter's pipeline), the velocity columns are resampled at the
   position epochs (``v(t) = v_logged(t + tau)``, linear; the last rows, which would need a later
   epoch, lose their velocity).  The position time tags are the reference (the fix epoch, which the
   IMU time tags are matched to).  On the real rtklib drive (u-blox NAV-PVT at 4 Hz through RTKLIB)
   the velocity lags by 0.128 s: at 3 m/s^2 of braking or turning that is a 0.4 m/s velocity error
   against a stated sigma of 0.06 m/s, and the filter, pulled off by the velocity updates, rejected
   the consistent RTK positions that followed (docs/real-data.md).

Each step that changes something logs one warning naming the file and records a repair dict (the
shape of :meth:`bins500_graph.io.validate.Finding.to_dict`: ``severity, kind, table, message,
count, t_s``) for ``meta.source["repairs"]``, plus its message for ``meta.source["notes"]``.

Default sigmas (one place; ``docs/importers.md`` repeats the table)
-------------------------------------------------------------------
Per-axis 1-sigma [m, m/s], horizontal (north and east) and vertical, by fix type:

============  ==========  ========  ==============  ============
fix           pos. horiz  pos. up   vel. horiz      vel. up
============  ==========  ========  ==============  ============
single        2.5         5.0       0.3             0.5
dgnss / SBAS  0.7         1.5       0.2             0.3
rtk_float     0.3         0.6       0.1             0.2
rtk_fixed     0.02        0.04      0.1             0.2
============  ==========  ========  ==============  ============

Where the figures come from: receiver datasheets state accuracies as CEP or RMS under open sky;
the defaults are those figures rounded *up* (a default should not be optimistic, DESIGN pitfall 11):
u-blox NEO-M8 (GPS 2.5 m CEP autonomous, 2.0 m CEP SBAS, velocity 0.05 m/s), u-blox ZED-F9P (RTK
0.01 m + 1 ppm CEP horizontal, 0.01 m + 1 ppm vertical), NovAtel OEM7 (single point 1.5 m RMS,
SBAS 0.6 m, DGPS 0.4 m, RTK 0.01 m + 1 ppm RMS, velocity 0.03 m/s RMS).  Vertical is twice
horizontal (the usual VDOP/HDOP ratio, Groves 2013 section 9.4.3).  RTK float has no datasheet
figure; 0.3 m is the decimetre level that RTKLIB float solutions reach on short baselines.  The
velocity defaults are several times the datasheet figures because a logged velocity often comes
through an autopilot or a driver that smooths or delays it.

Sample-and-hold detection
-------------------------
Runs of consecutive rows with bit-identical latitude, longitude and height.  The log is taken as
held when there are at least :data:`HOLD_MIN_RUNS` runs, their median length is at least
:data:`HOLD_MIN_MEDIAN_RUN` rows and at least :data:`HOLD_MIN_REPEATED_FRACTION` of the runs repeat
(length >= 2).  A receiver that holds its position while the vehicle stands still (u-blox "static
hold") repeats only during stops, so most of its runs have length 1 and it is not reduced.  Each
run keeps its first row: the fix at the time it changed (the autopilot saw it then; its own latency
is not known and not removed).

References
----------
u-blox (2016). NEO-M8 data sheet, UBX-15031086, table 1.  u-blox (2022). ZED-F9P data sheet,
UBX-17051259, section 1.3.  NovAtel (2020). OEM719 product sheet, "Position accuracy".
Groves, P. D. (2013). *Principles of GNSS, Inertial, and Multisensor Integrated Navigation
Systems*, 2nd ed., section 9.4.3 (dilution of precision).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import pandas as pd

from bins500_graph.base.earth import radii
from bins500_graph.base.tables import (FIX_DGNSS, FIX_NAMES, FIX_NONE, FIX_RTK_FIXED, FIX_RTK_FLOAT,
                                       FIX_SINGLE, GNSS_POS_SD_COLUMNS, GNSS_VEL_COLUMNS, GNSS_VEL_SD_COLUMNS)

log = logging.getLogger(__name__)

#: fix code -> (position sd horizontal, position sd vertical [m], velocity sd horizontal, vertical [m/s])
GNSS_SIGMA_DEFAULTS: dict[int, tuple[float, float, float, float]] = {
    FIX_SINGLE: (2.5, 5.0, 0.3, 0.5),
    FIX_DGNSS: (0.7, 1.5, 0.2, 0.3),
    FIX_RTK_FLOAT: (0.3, 0.6, 0.1, 0.2),
    FIX_RTK_FIXED: (0.02, 0.04, 0.1, 0.2),
}
#: sigma of a down velocity set to 0 because the source gives only speed and course [m/s]
SPEED_COURSE_VEL_D_SD_MPS = 1.0
HOLD_MIN_RUNS = 5
HOLD_MIN_MEDIAN_RUN = 2
HOLD_MIN_REPEATED_FRACTION = 0.5
MAX_LISTED = 20  # times listed per repair (as io.validate)
#: velocity lag (step 4): at least this many consecutive triples of fixes, and a repair only when the lag
#: cuts the RMS velocity misfit by this factor (a lag the position noise cannot resolve leaves the ratio
#: near 1) and exceeds LAG_MIN_S
LAG_MIN_PAIRS = 50
LAG_MIN_RMS_RATIO = 1.25
LAG_MIN_S = 0.01
#: a position step beyond this chi-square(2) quantile of its stated sigmas is a jump (the filter's reject gate)
JUMP_PROB = 0.999999

SPEED_UNITS = {"m/s": 1.0, "km/h": 1.0 / 3.6, "knots": 1852.0 / 3600.0}


def repair(kind: str, message: str, count: int, t_s=(), *, severity: str = "repair",
           table: str = "gnss") -> dict[str, Any]:
    """A repair record in the shape of ``io.validate.Finding.to_dict``."""
    return {"severity": severity, "kind": kind, "table": table, "message": message, "count": int(count),
            "t_s": [float(t) for t in list(t_s)[:MAX_LISTED]]}


def _warn(path, message: str) -> None:
    log.warning("%s: %s", path, message) if path is not None else log.warning("%s", message)


def drop_no_fix(gnss: pd.DataFrame, *, path=None, what: str = "GNSS") -> tuple[pd.DataFrame, list[dict]]:
    """Drop rows with a non-finite position or ``fix == FIX_NONE``; returns the table and repairs."""
    pos = gnss[["lat", "lon", "h"]].to_numpy(float)
    bad = ~np.isfinite(pos).all(axis=1) | (gnss["fix"].to_numpy() == FIX_NONE)
    if not bad.any():
        return gnss, []
    n_empty = int((~np.isfinite(pos).all(axis=1)).sum())
    msg = (f"{int(bad.sum())} of {len(gnss)} {what} rows without a fix dropped ({n_empty} with an empty or "
           f"NaN position, {int(bad.sum()) - n_empty} with fix type none)")
    _warn(path, msg)
    out = gnss.loc[~bad].copy()
    out.attrs = dict(gnss.attrs)
    return out, [repair("gnss_no_fix_dropped", msg, int(bad.sum()), gnss.index.to_numpy()[bad])]


def hold_runs(gnss: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Start index and length of each run of rows with bit-identical ``lat, lon, h``."""
    pos = gnss[["lat", "lon", "h"]].to_numpy(float)
    if len(pos) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    changed = np.r_[True, np.any(pos[1:] != pos[:-1], axis=1)]
    starts = np.flatnonzero(changed)
    lengths = np.diff(np.r_[starts, len(pos)])
    return starts, lengths


def is_sample_and_hold(lengths: np.ndarray) -> bool:
    """The detection rule of the module docstring on the run lengths."""
    if len(lengths) < HOLD_MIN_RUNS:
        return False
    return bool(np.median(lengths) >= HOLD_MIN_MEDIAN_RUN
                and np.mean(lengths >= 2) >= HOLD_MIN_REPEATED_FRACTION)


def reduce_sample_and_hold(gnss: pd.DataFrame, *, path=None,
                           what: str = "GNSS") -> tuple[pd.DataFrame, list[dict]]:
    """Keep the first row of each run of identical fixes when the log is sample-and-hold."""
    starts, lengths = hold_runs(gnss)
    if not is_sample_and_hold(lengths):
        return gnss, []
    t = gnss.index.to_numpy()
    row_rate = (len(t) - 1) / (t[-1] - t[0]) if t[-1] > t[0] else float("nan")
    t_change = t[starts]
    fix_rate = 1.0 / float(np.median(np.diff(t_change))) if len(t_change) > 1 else float("nan")
    msg = (f"{what} is sample-and-hold: {len(t)} rows at {row_rate:.1f} Hz repeat {len(starts)} fixes "
           f"(median {int(np.median(lengths))} rows per fix); reduced to the {len(starts)} epochs where "
           f"the fix changes ({fix_rate:.2f} Hz), each at the time of its change")
    _warn(path, msg)
    out = gnss.iloc[starts].copy()
    out.attrs = dict(gnss.attrs)
    return out, [repair("gnss_sample_and_hold_reduced", msg, len(t) - len(starts))]


def fill_default_sigmas(gnss: pd.DataFrame, *, path=None, what: str = "GNSS") -> tuple[pd.DataFrame, list[dict]]:
    """Fill missing (non-finite or non-positive) position and velocity sigmas from the fix type.

    Velocity sigmas are filled only where the velocity itself is finite.
    """
    out = gnss.copy()
    out.attrs = dict(gnss.attrs)
    fix = out["fix"].to_numpy()
    vel_ok = np.isfinite(out[list(GNSS_VEL_COLUMNS)].to_numpy(float)).all(axis=1)
    counts = {}
    fixes_filled: set[int] = set()
    rows_filled = np.zeros(len(out), bool)
    for kind, cols, horiz, vert, rows in (("position", GNSS_POS_SD_COLUMNS, 0, 1, np.ones(len(out), bool)),
                                          ("velocity", GNSS_VEL_SD_COLUMNS, 2, 3, vel_ok)):
        kind_rows = np.zeros(len(out), bool)
        for i, col in enumerate(cols):
            values = out[col].to_numpy(float).copy()
            missing = rows & ~(np.isfinite(values) & (values > 0))
            if not missing.any():
                continue
            axis = vert if i == 2 else horiz
            # a fix code without a default (none is dropped before) takes the single-point one
            default = np.full(len(values), GNSS_SIGMA_DEFAULTS[FIX_SINGLE][axis])
            for code, sig in GNSS_SIGMA_DEFAULTS.items():
                default[fix == code] = sig[axis]
            values[missing] = default[missing]
            out[col] = values
            kind_rows |= missing
            fixes_filled.update(int(c) for c in np.unique(fix[missing]))
        if kind_rows.any():
            counts[kind] = int(kind_rows.sum())
        rows_filled |= kind_rows
    if not rows_filled.any():
        return out, []
    table = "; ".join(
        f"{FIX_NAMES.get(code, code)} {sig[0]:g}/{sig[1]:g} m, {sig[2]:g}/{sig[3]:g} m/s"
        for code, sig in ((c, GNSS_SIGMA_DEFAULTS.get(c, GNSS_SIGMA_DEFAULTS[FIX_SINGLE]))
                          for c in sorted(fixes_filled)))
    missing_text = " and ".join(f"{kind} sigma for {n}" for kind, n in counts.items())
    msg = (f"{what} has no {missing_text} of {len(out)} fixes; documented defaults by fix type applied "
           f"(horizontal/vertical: {table}; docs/importers.md)")
    _warn(path, msg)
    return out, [repair("gnss_sigma_default", msg, int(rows_filled.sum()))]


def _local_ne(gnss: pd.DataFrame) -> np.ndarray:
    """North/east [m] of each fix about the first along the ellipsoid (radii at the mean latitude): curvilinear,
    so that differences between nearby fixes are in each fix's own local level frame, the frame of the logged
    velocities (``base.transform.lla_to_ned`` projects onto the first fix's tangent plane instead)."""
    lat = gnss["lat"].to_numpy(float)
    lon = gnss["lon"].to_numpy(float)
    h = gnss["h"].to_numpy(float)
    r_n, r_e = radii(float(np.mean(lat)))
    return np.column_stack([(lat - lat[0]) * (r_n + h), (lon - lon[0]) * (r_e + h) * np.cos(lat)])


def velocity_lag(gnss: pd.DataFrame) -> dict[str, float] | None:
    """The lag of the velocity columns behind the positions (step 4 of the module docstring).

    Returns None without enough usable triples of fixes (finite velocities, intervals within 1.5 x the
    median), else ``{"lag_s", "rms_mps", "rms_unshifted_mps", "pairs", "interval_s", "at_scan_edge"}``:
    the least-squares lag of ``v_logged(t_i) = v(t_i - lag)`` with ``v(t_i)`` the central position
    difference and the acceleration from the neighbours' logged velocities (horizontal), the RMS
    horizontal misfit between the position-difference velocity at each interval's midpoint and the
    logged velocity interpolated at ``midpoint + lag``, the same at lag 0, and whether the lag exceeds
    one median interval (then it is not a latency this model describes).
    """
    if len(gnss) < LAG_MIN_PAIRS + 2 or not set(GNSS_VEL_COLUMNS) <= set(gnss.columns):
        return None
    t = gnss.index.to_numpy(float)
    vel = gnss[list(GNSS_VEL_COLUMNS[:2])].to_numpy(float)
    ne = _local_ne(gnss)
    ok = np.isfinite(vel).all(axis=1) & np.isfinite(ne).all(axis=1)
    dt = np.diff(t)
    step = float(np.median(dt))
    good = (dt > 0) & (dt <= 1.5 * step)
    # triples i-1, i, i+1 over regular intervals: the central position difference is the velocity at t_i
    # (no interpolation), the logged velocity there is v(t_i - lag) ~ v(t_i) - lag a(t_i), and a(t_i) comes
    # from the logged velocities of the neighbours (their noise independent of both sides)
    tri = good[1:] & good[:-1] & ok[2:] & ok[1:-1] & ok[:-2]
    if tri.sum() < LAG_MIN_PAIRS:
        return None
    span = (t[2:] - t[:-2])[tri][:, None]
    v_c = (ne[2:] - ne[:-2])[tri] / span
    a_c = (vel[2:] - vel[:-2])[tri] / span
    y = v_c - vel[1:-1][tri]
    den = float(np.sum(a_c * a_c))
    if not den > 0:
        return None
    lag = float(np.sum(y * a_c) / den)
    pair = good & ok[1:] & ok[:-1]
    v_pos = (np.diff(ne, axis=0) / np.where(good, dt, np.inf)[:, None])[pair]
    t_mid = (0.5 * (t[1:] + t[:-1]))[pair]
    tv, vv = t[ok], vel[ok]

    def rms(shift: float) -> float:
        v = np.column_stack([np.interp(t_mid + shift, tv, vv[:, k]) for k in range(2)])
        return float(np.sqrt(np.mean(np.sum((v_pos - v) ** 2, axis=1))))

    return {"lag_s": lag, "rms_mps": rms(lag), "rms_unshifted_mps": rms(0.0), "pairs": int(tri.sum()),
            "interval_s": step, "at_scan_edge": bool(abs(lag) > step)}


def position_jumps(gnss: pd.DataFrame, *, reject_prob: float = JUMP_PROB) -> np.ndarray:
    """Times [s] of the fixes whose horizontal step from the previous fix disagrees with the logged
    velocities (trapezoid over the interval) beyond the ``reject_prob`` quantile of chi-square(2) under
    the stated sigmas: a jump of the solution itself (an RTK ambiguity fixed anew, a float/fixed
    change), which no filter should follow silently.  Intervals over 1.5 x the median, rows without a
    velocity or sigmas: not tested.  Independent of any filter: the GNSS table alone.  A velocity that
    lags its positions (a recording imported before step 4) is aligned first, in memory, so that its
    lag is not taken for jumps.
    """
    if len(gnss) < 3 or not set(GNSS_VEL_COLUMNS) <= set(gnss.columns):
        return np.zeros(0)
    gnss = align_velocity(gnss, quiet=True)[0]
    t = gnss.index.to_numpy(float)
    ne = _local_ne(gnss)
    vel = gnss[list(GNSS_VEL_COLUMNS[:2])].to_numpy(float)
    sd_p = gnss[list(GNSS_POS_SD_COLUMNS[:2])].to_numpy(float)
    sd_v = gnss[list(GNSS_VEL_SD_COLUMNS[:2])].to_numpy(float)
    dt = np.diff(t)
    step = float(np.median(dt))
    d = np.diff(ne, axis=0) - 0.5 * (vel[1:] + vel[:-1]) * dt[:, None]
    var = sd_p[1:] ** 2 + sd_p[:-1] ** 2 + (0.5 * dt[:, None]) ** 2 * (sd_v[1:] ** 2 + sd_v[:-1] ** 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        nis = np.sum(d ** 2 / var, axis=1)
    tested = (dt > 0) & (dt <= 1.5 * step) & np.isfinite(nis)
    return t[1:][tested & (nis > -2.0 * np.log1p(-reject_prob))]  # chi-square(2): P(> x) = exp(-x / 2)


def doppler_track_check(gnss: pd.DataFrame, t_s, *, exclude_epochs: int = 3, reference_epochs: int = 8) -> list[dict]:
    """How each fix at ``t_s`` agrees with the track its own velocities integrate, from the GNSS table alone
    (the evidence listed for a rejected fix that is not after a jump, :func:`position_jumps`).

    The track ``D`` is the trapezoid integral of the logged velocities (NED, the table's own start); the
    fix's offset ``p - D`` is compared with the median offset of the fixes more than ``exclude_epochs`` and
    at most ``reference_epochs`` median intervals away on either side (0.75-2 s at 4 Hz: an excursion of
    the solution of up to ``exclude_epochs`` fixes about the fix does not move that reference).  Its variance: the fix's stated sigma, the reference median's (1.2533^2 sd^2 / n), and the
    integrated velocity noise over the mean distance to the references (``sd_v^2 dt |dt_ref|``, the stated
    velocity sigmas).  Returns per fix ``{"t_s", "dev_ned_m", "nis", "dof", "sd_ratio"}`` (``sd_ratio``: the
    fix's stated position sigma over the drive's median, the receiver's own view of the fix); an empty dict
    of values (NaN) where the fix has no velocity or references.  A velocity that lags its positions is
    aligned first, as in :func:`position_jumps`.
    """
    t_q = np.atleast_1d(np.asarray(t_s, float))
    if len(gnss) < 3 or not set(GNSS_VEL_COLUMNS) <= set(gnss.columns) or not len(t_q):
        return []
    gnss = align_velocity(gnss, quiet=True)[0]
    t = gnss.index.to_numpy(float)
    h = gnss["h"].to_numpy(float)
    pos = np.column_stack([_local_ne(gnss), -(h - h[0])])
    vel = gnss[list(GNSS_VEL_COLUMNS)].to_numpy(float)
    sd_p = gnss[list(GNSS_POS_SD_COLUMNS)].to_numpy(float)
    sd_v = gnss[list(GNSS_VEL_SD_COLUMNS)].to_numpy(float)
    dt = np.diff(t)
    track = np.vstack([np.zeros(3), np.cumsum(0.5 * (vel[1:] + vel[:-1]) * dt[:, None], axis=0)])
    off = pos - track  # NaN from the first row without a velocity on: those fixes have no track
    step = float(np.median(dt))
    sd_med = np.nanmedian(sd_p, axis=0)
    out = []
    near, far = (exclude_epochs + 0.5) * step, (reference_epochs + 0.5) * step
    for tq in t_q:  # a few rejected fixes, each over its own window
        k = int(np.argmin(np.abs(t - tq)))
        lo, hi = np.searchsorted(t, t[k] - far, "left"), np.searchsorted(t, t[k] + far, "right")
        j = np.arange(lo, hi)
        j = j[(np.abs(t[j] - t[k]) > near) & np.isfinite(off[j]).all(axis=1)]
        row = {"t_s": round(float(t[k]), 3), "dev_ned_m": [float("nan")] * 3, "nis": float("nan"), "dof": 3,
               "sd_ratio": round(float(np.nanmax(sd_p[k] / sd_med)), 3)}
        if len(j) >= 2 and np.isfinite(off[k]).all():
            dev = off[k] - np.median(off[j], axis=0)
            var = (sd_p[k] ** 2 + 1.2533 ** 2 * np.median(sd_p[j], axis=0) ** 2 / len(j)
                   + np.nanmedian(sd_v[j], axis=0) ** 2 * step * float(np.mean(np.abs(t[j] - t[k]))))
            row.update(dev_ned_m=[round(float(x), 4) for x in dev], nis=round(float(np.sum(dev ** 2 / var)), 2))
        out.append(row)
    return out


def align_velocity(gnss: pd.DataFrame, *, path=None, what: str = "GNSS",
                   quiet: bool = False) -> tuple[pd.DataFrame, list[dict]]:
    """Resample a lagging velocity at the position epochs (step 4 of the module docstring); ``quiet``:
    without the warning."""
    found = velocity_lag(gnss)
    if found is None or found["at_scan_edge"] or abs(found["lag_s"]) < LAG_MIN_S \
            or found["rms_unshifted_mps"] < LAG_MIN_RMS_RATIO * found["rms_mps"]:
        return gnss, []
    lag = found["lag_s"]
    t = gnss.index.to_numpy(float)
    out = gnss.copy()
    out.attrs = dict(gnss.attrs)
    cols = [c for c in list(GNSS_VEL_COLUMNS) + list(GNSS_VEL_SD_COLUMNS) if c in out.columns]
    values = gnss[cols].to_numpy(float)
    ok = np.isfinite(values).all(axis=1)
    t_new = t + lag
    t_ok = t[ok]
    # between two logged velocities at most 1.5 intervals apart (a gap is not bridged, nothing extrapolated)
    j = np.clip(np.searchsorted(t_ok, t_new, side="right"), 1, len(t_ok) - 1)
    inside = (t_new >= t_ok[0]) & (t_new <= t_ok[-1]) & (t_ok[j] - t_ok[j - 1] <= 1.5 * found["interval_s"])
    new = np.full_like(values, np.nan)
    for k in range(len(cols)):
        new[inside, k] = np.interp(t_new[inside], t_ok, values[ok, k])
    out[cols] = new
    lost = int((ok & ~np.isfinite(new).all(axis=1)).sum())
    msg = (f"{what} velocity lags its positions by {lag:.3f} s (the position differences of {found['pairs']} "
           f"consecutive fixes fit it with an RMS of {found['rms_mps']:.3f} m/s shifted, "
           f"{found['rms_unshifted_mps']:.3f} m/s as logged); velocity resampled at the position epochs "
           f"(v(t) = v_logged(t + {lag:.3f} s)), {lost} rows without a later epoch lose their velocity")
    if not quiet:
        _warn(path, msg)
    return out, [repair("gnss_velocity_lag", msg, int(ok.sum()))]


def repair_gnss(gnss: pd.DataFrame, *, path=None, what: str = "GNSS",
                hold: bool = True) -> tuple[pd.DataFrame, list[dict]]:
    """Apply the four repairs of the module docstring; returns the new table and the repair records.

    Parameters
    ----------
    gnss : DataFrame
        GNSS table (columns :data:`bins500_graph.base.tables.GNSS_COLUMNS`, index ``t_s``).
    path : path-like, optional
        The source file, named in the warnings.
    what : str
        How the warnings name the GNSS source (e.g. ``"GNSS CSV"``).
    hold : bool
        Detect and reduce sample-and-hold logs.
    """
    repairs: list[dict] = []
    if len(gnss) == 0:
        return gnss, repairs
    gnss, found = drop_no_fix(gnss, path=path, what=what)
    repairs += found
    if hold and len(gnss):
        gnss, found = reduce_sample_and_hold(gnss, path=path, what=what)
        repairs += found
    if len(gnss):
        gnss, found = align_velocity(gnss, path=path, what=what)
        repairs += found
    if len(gnss):
        gnss, found = fill_default_sigmas(gnss, path=path, what=what)
        repairs += found
    return gnss, repairs


def velocity_from_speed_course(speed_mps: np.ndarray, course_rad: np.ndarray,
                               vel_d: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """NED velocity from horizontal speed and course over ground (clockwise from north).

    Parameters
    ----------
    speed_mps : (k,) ndarray [m/s]
    course_rad : (k,) ndarray [rad], clockwise from (true) north
    vel_d : (k,) ndarray [m/s], optional
        Down velocity where the source has one; else 0 with sigma :data:`SPEED_COURSE_VEL_D_SD_MPS`.

    Returns
    -------
    vel_ned : (k, 3) ndarray [m/s]
    sd_vel_d : (k,) ndarray [m/s]
        :data:`SPEED_COURSE_VEL_D_SD_MPS` where the down velocity was set to 0, NaN elsewhere (then the
        default by fix type applies).
    """
    speed_mps = np.asarray(speed_mps, float)
    course_rad = np.asarray(course_rad, float)
    vel = np.column_stack([speed_mps * np.cos(course_rad), speed_mps * np.sin(course_rad),
                           np.zeros(len(speed_mps)) if vel_d is None else np.asarray(vel_d, float)])
    sd_d = np.full(len(speed_mps), SPEED_COURSE_VEL_D_SD_MPS if vel_d is None else np.nan)
    return vel, sd_d


__all__ = ["GNSS_SIGMA_DEFAULTS", "SPEED_COURSE_VEL_D_SD_MPS", "SPEED_UNITS", "repair_gnss", "drop_no_fix",
           "reduce_sample_and_hold", "fill_default_sigmas", "velocity_lag", "align_velocity", "position_jumps",
           "doppler_track_check",
           "velocity_from_speed_course", "hold_runs", "is_sample_and_hold", "repair"]
