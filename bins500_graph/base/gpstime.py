"""GPS time, GPS week and seconds of week, and UTC: the conversions the exports and references need.

A recording's absolute times are int64 ns in its ``time_system`` (the package docstring): ``gps``
counts ns since the GPS epoch 1980-01-06T00:00:00 GPST (no leap seconds), ``utc`` counts Unix ns,
``relative`` has no absolute zero.  GPS runs ahead of UTC by the leap seconds inserted since 1980
(:data:`LEAP_SECONDS`: 18 s since 2017-01-01); ``GPS = Unix - GPS_EPOCH_UNIX_S + leap``.

References
----------
IS-GPS-200 (GPS time, week number and time of week, section 20.3.3.5.2.4: UTC parameters).
IERS Bulletin C (the leap seconds inserted into UTC since 1980).
"""

from __future__ import annotations

from datetime import datetime, timezone

import numpy as np

from bins500_graph.base.errors import Bins500Error

GPS_EPOCH_UNIX_S = 315964800  # 1980-01-06T00:00:00 UTC as Unix seconds
SECONDS_PER_WEEK = 604800
NS_PER_S = 1_000_000_000
NS_PER_WEEK = SECONDS_PER_WEEK * NS_PER_S

#: (UTC date from which it applies, GPS - UTC [s]): the leap seconds inserted since the GPS epoch
LEAP_SECONDS = (("1981-07-01", 1), ("1982-07-01", 2), ("1983-07-01", 3), ("1985-07-01", 4), ("1988-01-01", 5),
                ("1990-01-01", 6), ("1991-01-01", 7), ("1992-07-01", 8), ("1993-07-01", 9), ("1994-07-01", 10),
                ("1996-01-01", 11), ("1997-07-01", 12), ("1999-01-01", 13), ("2006-01-01", 14), ("2009-01-01", 15),
                ("2012-07-01", 16), ("2015-07-01", 17), ("2017-01-01", 18))
_LEAP_UNIX_NS = np.array([int(datetime.fromisoformat(d).replace(tzinfo=timezone.utc).timestamp()) * NS_PER_S
                          for d, _ in LEAP_SECONDS], np.int64)
_LEAP_S = np.array([n for _, n in LEAP_SECONDS], np.int64)
#: the same instants in GPS ns (the new offset already in force)
_LEAP_GPS_NS = _LEAP_UNIX_NS - GPS_EPOCH_UNIX_S * NS_PER_S + _LEAP_S * NS_PER_S
TIME_SYSTEMS = ("gps", "utc", "relative")


def _leap_s(t_ns: np.ndarray, table: np.ndarray) -> np.ndarray:
    k = np.searchsorted(table, t_ns, side="right")
    return np.where(k > 0, _LEAP_S[np.maximum(k - 1, 0)], 0)


def gps_minus_utc_s(gps_ns: np.ndarray) -> np.ndarray:
    """Leap seconds GPS - UTC [s] in force at GPS times ``gps_ns`` (int64 ns since the GPS epoch)."""
    return _leap_s(np.asarray(gps_ns, np.int64), _LEAP_GPS_NS)


def absolute_ns(t0_ns: int, t_s: np.ndarray) -> np.ndarray:
    """``t0_ns + round(t_s * 1e9)`` (int64, the writer's rule for a table's absolute times)."""
    return np.int64(t0_ns) + np.rint(np.asarray(t_s, np.float64) * 1e9).astype(np.int64)


def to_gps_ns(t_ns: np.ndarray, time_system: str) -> np.ndarray:
    """GPS ns of absolute times in ``time_system`` (``gps`` or ``utc``; ``relative`` has none)."""
    t_ns = np.asarray(t_ns, np.int64)
    if time_system == "gps":
        return t_ns
    if time_system == "utc":
        return t_ns - GPS_EPOCH_UNIX_S * NS_PER_S + _leap_s(t_ns, _LEAP_UNIX_NS) * NS_PER_S
    raise Bins500Error(f"time system {time_system!r} has no absolute time (gps or utc needed)")


def to_unix_ns(t_ns: np.ndarray, time_system: str) -> np.ndarray:
    """Unix ns (UTC) of absolute times in ``time_system`` (``gps`` or ``utc``)."""
    t_ns = np.asarray(t_ns, np.int64)
    if time_system == "utc":
        return t_ns
    gps = to_gps_ns(t_ns, time_system)
    return gps + GPS_EPOCH_UNIX_S * NS_PER_S - gps_minus_utc_s(gps) * NS_PER_S


def from_gps_ns(gps_ns: np.ndarray, time_system: str) -> np.ndarray:
    """Absolute ns in ``time_system`` (``gps`` or ``utc``) of GPS times ``gps_ns``."""
    gps_ns = np.asarray(gps_ns, np.int64)
    if time_system == "gps":
        return gps_ns
    if time_system == "utc":
        return gps_ns + GPS_EPOCH_UNIX_S * NS_PER_S - gps_minus_utc_s(gps_ns) * NS_PER_S
    raise Bins500Error(f"time system {time_system!r} has no absolute time (gps or utc needed)")


def week_seconds(gps_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """GPS week number (int64, not rolled over at 1024) and seconds of week [s] of GPS ns."""
    gps_ns = np.asarray(gps_ns, np.int64)
    week = gps_ns // NS_PER_WEEK
    return week, (gps_ns - week * NS_PER_WEEK).astype(np.float64) / NS_PER_S


def gps_ns_from_week_seconds(week: np.ndarray, sow_s: np.ndarray) -> np.ndarray:
    """Inverse of :func:`week_seconds` (to the nearest ns)."""
    return (np.asarray(week, np.int64) * NS_PER_WEEK
            + np.rint(np.asarray(sow_s, np.float64) * NS_PER_S).astype(np.int64))


def iso_utc(unix_ns: np.ndarray, digits: int = 9) -> list[str]:
    """ISO 8601 UTC strings ``YYYY-MM-DDTHH:MM:SS.fffffffffZ`` of Unix ns (``digits`` decimals, truncated)."""
    unix_ns = np.asarray(unix_ns, np.int64)
    whole = unix_ns // NS_PER_S
    frac = unix_ns - whole * NS_PER_S
    base = np.datetime_as_string(whole.astype("datetime64[s]"), unit="s")
    if digits <= 0:
        return [f"{b}Z" for b in base]
    scale = 10 ** (9 - digits)
    return [f"{b}.{int(f) // scale:0{digits}d}Z" for b, f in zip(base, frac)]
