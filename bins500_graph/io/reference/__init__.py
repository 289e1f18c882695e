"""Reference trajectories: another solution of the drive (a post-processor's output, a better INS) that
metrics, NEES and report figures use where there is no simulator truth.

:func:`load_reference` reads one file, puts it on the recording's time base and carries it to the IMU
point; :func:`attach_reference` returns the recording with it (``Recording.reference``, written by the
MCAP writer as the optional ``/reference`` channel; ``bins500 import reference``), and ``bins500
evaluate --reference FILE`` / ``forward --reference FILE`` attach it for one run.

Sources (``fmt``, told apart by the file when not given; ``docs/reference.md``):

``csv``
    The CSV of ``bins500 export --format csv`` (columns named with units: ``lat_deg, lon_deg, h_m``, times
    ``gps_week`` + ``gps_sow_s``, ``utc`` or ``t_s``), or a foreign CSV described by a YAML mapping
    (:mod:`.csv`).
``sbet``
    An Applanix SBET (:mod:`bins500_graph.io.export.sbet`): GPS seconds of week, the week taken from the
    recording's start.
``parquet``
    A table on the recording's own time axis (index ``t_s``, ``attrs["t0_ns"]``; SI columns of
    ``REFERENCE_COLUMNS``), e.g. the unit's own solution written by ``bins500 import onav --reference``.
``ros``
    A ROS 2 bag (``.db3``/folder/``.mcap``) or ROS 1 bag with ``nav_msgs/msg/Odometry``, or a
    ``sensor_msgs/msg/NavSatFix`` + ``sensor_msgs/msg/Imu`` (orientation) pair (:mod:`.ros`).

Lever arm and time offset: ``lever_imu_to_ref_b`` [m] is the reference point relative to the IMU in IMU
axes (as the GNSS lever arm); the position becomes ``r_imu = r_ref - R_en R_nb lever`` (exact, in ECEF)
and the velocity ``v_imu = v_ref - omega_nb_n x (R_nb lever)`` with the rotation rate from the
reference's own attitude (central differences).  A lever arm needs the reference's attitude.
``time_offset_s`` is added to the reference's time stamps.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bins500_graph.base import gpstime
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import NAV_COLUMNS, REFERENCE_COLUMNS, Recording, RecordingMeta, make_table
from bins500_graph.base.transform import R_en, R_to_quat, ecef_to_lla, lla_to_ecef, quat_to_rotvec, rpy_to_R

log = logging.getLogger(__name__)

FORMATS = ("csv", "sbet", "ros", "parquet")
_SUFFIX_FORMAT = {".csv": "csv", ".txt": "csv", ".yaml": "csv", ".yml": "csv", ".out": "sbet", ".sbet": "sbet",
                  ".db3": "ros", ".bag": "ros", ".mcap": "ros", ".parquet": "parquet"}
#: sigma column names of other tables (``bins500 import onav --reference``) -> ours
_SD_ALIASES = {"sd_n": "sd_pos_n", "sd_e": "sd_pos_e", "sd_d": "sd_pos_d"}


def reference_format(path: Path) -> str:
    """``csv``, ``sbet`` or ``ros`` by the file (a folder is a ROS 2 bag)."""
    if path.is_dir():
        return "ros"
    fmt = _SUFFIX_FORMAT.get(path.suffix.lower())
    if fmt is None:
        raise Bins500Error(f"cannot tell the reference format from the name (give --reference-format: "
                           f"{', '.join(FORMATS)})", path)
    return fmt


def raw_table(times: dict[str, np.ndarray], columns: dict[str, np.ndarray]) -> dict[str, Any]:
    """What a source reader returns: one of ``gps_ns``, ``unix_ns``, ``t_s`` and the NAV/sigma columns
    (at the reference point, SI; missing columns are NaN)."""
    return {"times": times, "columns": columns}


def _to_recording_t_s(times: dict[str, np.ndarray], meta: RecordingMeta, path: Path) -> np.ndarray:
    system = meta.time_system
    if "t_s" in times:
        return np.asarray(times["t_s"], np.float64)
    if system not in ("gps", "utc"):
        raise Bins500Error("the reference has absolute times but the recording's time base is relative "
                           "(give the reference a t_s column, or a relative time epoch in its mapping)", path)
    if "gps_ns" in times:
        abs_ns = gpstime.from_gps_ns(times["gps_ns"], system)
    else:
        abs_ns = gpstime.from_gps_ns(gpstime.to_gps_ns(times["unix_ns"], "utc"), system)
    return (np.asarray(abs_ns, np.int64) - np.int64(meta.t0_ns)).astype(np.float64) / 1e9


def _rotation_rate_n(t_s: np.ndarray, R_nb: np.ndarray) -> np.ndarray:
    """omega_nb in n [rad/s] by central differences of the attitude (one-sided at the ends)."""
    k = len(t_s)
    if k < 2:
        return np.zeros((k, 3))
    i0 = np.concatenate([[0], np.arange(k - 2), [k - 2]])
    i1 = np.concatenate([[1], np.arange(2, k), [k - 1]])
    dR = np.einsum("kij,klj->kil", R_nb[i1], R_nb[i0])  # R(t1) R(t0)^T: the rotation in n over the step
    return quat_to_rotvec(R_to_quat(dR)) / (t_s[i1] - t_s[i0])[:, None]


def _read_parquet(path: Path, meta: RecordingMeta) -> dict[str, Any]:
    try:
        df = pd.read_parquet(path)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for a bad file
        raise Bins500Error(f"cannot read the reference table ({type(exc).__name__}: {exc})", path) from None
    df = df.rename(columns=_SD_ALIASES)
    missing = [c for c in ("lat", "lon", "h") if c not in df.columns]
    if missing:
        raise Bins500Error(f"the reference table lacks columns {missing}", path)
    t_s = df.index.to_numpy(np.float64)
    t0 = df.attrs.get("t0_ns")
    if t0 is not None and int(t0) != int(meta.t0_ns):  # another epoch: move to the recording's
        t_s = t_s + (int(t0) - int(meta.t0_ns)) / 1e9
    cols = {c: df[c].to_numpy(np.float64) for c in REFERENCE_COLUMNS if c in df.columns}
    return {"times": {"t_s": t_s}, "columns": cols, "what": f"table {path.name}"}


def carry_to_imu(cols: dict[str, np.ndarray], t_s: np.ndarray, lever_b: np.ndarray, path: Path) -> dict[str, np.ndarray]:
    """Positions and velocities of the reference point carried to the IMU (see the module docstring)."""
    if not np.any(lever_b):
        return cols
    att = np.column_stack([cols[c] for c in ("roll", "pitch", "heading")])
    if not np.all(np.isfinite(att)):
        raise Bins500Error("a reference lever arm needs the reference's attitude (roll, pitch, heading), "
                           "which this reference lacks in some rows", path)
    R_nb = rpy_to_R(att[:, 0], att[:, 1], att[:, 2])
    lever_n = R_nb @ lever_b
    r_e = lla_to_ecef(cols["lat"], cols["lon"], cols["h"])
    r_e = r_e - np.einsum("kij,kj->ki", R_en(cols["lat"], cols["lon"]), lever_n)
    lat, lon, h = ecef_to_lla(r_e)
    out = dict(cols, lat=lat, lon=lon, h=h)
    omega_n = _rotation_rate_n(t_s, R_nb)
    dv = np.cross(omega_n, lever_n)
    for i, c in enumerate(("vel_n", "vel_e", "vel_d")):
        out[c] = cols[c] - dv[:, i]
    return out


def load_reference(path: str | os.PathLike, meta: RecordingMeta, *, fmt: str | None = None,
                   lever_imu_to_ref_b: np.ndarray | list | None = None, time_offset_s: float = 0.0,
                   topic: str | None = None, origin_lla: tuple[float, float, float] | None = None) -> pd.DataFrame:
    """A reference trajectory on the recording's time base at the IMU point.

    Parameters
    ----------
    path : the reference file (CSV, YAML mapping, SBET, ROS bag)
    meta : the recording's metadata (``t0_ns``, ``time_system``)
    fmt : ``csv``, ``sbet``, ``ros``; default from the file
    lever_imu_to_ref_b : (3,) [m]  reference point relative to the IMU, IMU axes (default 0)
    time_offset_s : added to the reference's time stamps [s]
    topic : ROS only: the Odometry or NavSatFix topic (default the only one)
    origin_lla : ROS Odometry only: the ENU origin of its frame (lat, lon [rad], h [m])

    Returns
    -------
    DataFrame  index ``t_s``, :data:`~bins500_graph.base.tables.REFERENCE_COLUMNS`; ``attrs``: ``t0_ns``
    and ``source`` (what :func:`attach_reference` records)

    Raises
    ------
    Bins500Error  one line naming the file and the problem (exit code 2)
    """
    path = Path(path)
    if not path.exists():
        raise Bins500Error("reference file not found", path)
    fmt = fmt or reference_format(path)
    lever = np.zeros(3) if lever_imu_to_ref_b is None else np.asarray(lever_imu_to_ref_b, float).reshape(3)
    if fmt == "csv":
        from bins500_graph.io.reference.csv import read_csv_reference

        raw = read_csv_reference(path)
    elif fmt == "sbet":
        from bins500_graph.io.reference.sbet import read_sbet_reference

        raw = read_sbet_reference(path, meta)
    elif fmt == "parquet":
        raw = _read_parquet(path, meta)
    elif fmt == "ros":
        from bins500_graph.io.reference.ros import read_ros_reference

        raw = read_ros_reference(path, topic, origin_lla)
    else:
        raise Bins500Error(f"unknown reference format {fmt!r} ({', '.join(FORMATS)})", path)
    t_s = _to_recording_t_s(raw["times"], meta, path) + float(time_offset_s)
    n = len(t_s)
    cols = {c: np.asarray(raw["columns"].get(c, np.full(n, np.nan)), np.float64) for c in REFERENCE_COLUMNS}
    ok = np.isfinite(t_s) & np.all(np.isfinite(np.column_stack([cols[c] for c in ("lat", "lon", "h")])), axis=1)
    if not ok.any():
        raise Bins500Error("the reference has no row with a finite time and position", path)
    if not ok.all():
        log.warning("%s: %d of %d reference rows without a finite time or position dropped", path, int((~ok).sum()), n)
    order = np.argsort(t_s[ok], kind="stable")
    t_s = t_s[ok][order]
    cols = {c: v[ok][order] for c, v in cols.items()}
    keep = np.concatenate([[True], np.diff(t_s) > 0])
    if not keep.all():
        log.warning("%s: %d reference rows with a repeated time dropped", path, int((~keep).sum()))
        t_s = t_s[keep]
        cols = {c: v[keep] for c, v in cols.items()}
    cols = carry_to_imu(cols, t_s, lever, path)
    df = make_table(t_s, {c: cols[c] for c in REFERENCE_COLUMNS}, meta.t0_ns)
    has = [c for c in NAV_COLUMNS if np.isfinite(df[c].to_numpy()).any()]
    df.attrs["source"] = {"path": str(path), "format": fmt, "rows": int(len(df)), "columns": has,
                          "lever_imu_to_ref_b_m": lever.tolist(), "time_offset_s": float(time_offset_s),
                          "t_first_s": float(t_s[0]), "t_last_s": float(t_s[-1]), "source": raw.get("what", fmt),
                          "topic": topic, "origin_lla": None if origin_lla is None else [float(v) for v in origin_lla]}
    return df


def attach_reference(rec: Recording, path: str | os.PathLike, **kwargs: Any) -> Recording:
    """``rec`` with the reference of :func:`load_reference` (``meta.source["reference"]`` says what it is)."""
    import dataclasses

    ref = load_reference(path, rec.meta, **kwargs)
    source = {**rec.meta.source, "reference": ref.attrs["source"]}
    log.info("reference %s: %d rows, %.1f-%.1f s", path, len(ref), ref.index[0], ref.index[-1])
    return rec.replace(reference=ref, meta=dataclasses.replace(rec.meta, source=source))


__all__ = ["FORMATS", "attach_reference", "load_reference", "reference_format"]
