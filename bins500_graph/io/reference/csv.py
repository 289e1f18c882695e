"""Reference trajectories from CSV: the export's own CSV, or a foreign CSV described by a YAML mapping.

The CSV of ``bins500 export --format csv`` is read by its column names (``lat_deg, lon_deg, h_m``,
``vel_n_mps ..``, ``roll_deg ..``, ``sd_pos_n_m ..``, ``sd_roll_deg ..``); its time is, in this order,
``gps_week`` + ``gps_sow_s``, ``utc`` (ISO 8601) or ``t_s`` (the recording's own time axis).

A foreign CSV needs a mapping (units required, unknown keys rejected)::

    schema_version: 1
    file: sbet_export.csv                  # relative to the mapping
    delimiter: ","                         # optional
    comment: "#"                           # optional
    skip_rows: 0                           # optional lines before the header
    time: {column: t, unit: s, epoch: gps} # epoch gps (since 1980-01-06), unix, gps_week (then
                                           # week_column: wk; t = seconds of week) or relative (= t_s)
    lat: {column: lat, unit: deg}          # deg|rad
    lon: {column: lon, unit: deg}
    height: {column: h, unit: m}           # ellipsoidal
    velocity: {columns: [vn, ve, vd], unit: m/s, frame: ned}   # optional; frame ned|enu
    attitude: {columns: [roll, pitch, heading], unit: deg}    # optional; deg|rad, R_nb of the IMU axes
    position_sd: {columns: [sn, se, sd], unit: m}             # optional, NED
    velocity_sd: {columns: [svn, sve, svd], unit: m/s}        # optional, NED
    attitude_sd: {columns: [sr, sp, sh], unit: deg}           # optional
"""

from __future__ import annotations

from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from bins500_graph.base import gpstime
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.units import DEG_TO_RAD

ANGLE_UNITS = {"deg": DEG_TO_RAD, "rad": 1.0}
TIME_UNITS_S = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
EPOCHS = ("gps", "unix", "gps_week", "relative")
MAPPING_KEYS = {"schema_version", "file", "delimiter", "comment", "skip_rows", "time", "lat", "lon", "height",
                "velocity", "attitude", "position_sd", "velocity_sd", "attitude_sd"}
_EXPORT_SI = {"h_m": "h", "vel_n_mps": "vel_n", "vel_e_mps": "vel_e", "vel_d_mps": "vel_d",
              "sd_pos_n_m": "sd_pos_n", "sd_pos_e_m": "sd_pos_e", "sd_pos_d_m": "sd_pos_d",
              "sd_vel_n_mps": "sd_vel_n", "sd_vel_e_mps": "sd_vel_e", "sd_vel_d_mps": "sd_vel_d"}
_EXPORT_DEG = {"lat_deg": "lat", "lon_deg": "lon", "roll_deg": "roll", "pitch_deg": "pitch",
               "heading_deg": "heading", "sd_roll_deg": "sd_roll", "sd_pitch_deg": "sd_pitch",
               "sd_heading_deg": "sd_heading"}


def _read(path: Path, **kwargs: Any) -> pd.DataFrame:
    try:
        df = pd.read_csv(path, **kwargs)
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        raise Bins500Error(f"cannot read the reference CSV ({' '.join(str(exc).split())})", path) from None
    if len(df) == 0:
        raise Bins500Error("the reference CSV has no rows", path)
    return df


def _numeric(df: pd.DataFrame, column: str, path: Path) -> np.ndarray:
    if column not in df.columns:
        raise Bins500Error(f"the reference CSV has no column {column!r}", path)
    values = pd.to_numeric(df[column], errors="coerce").to_numpy(np.float64)
    bad = np.isnan(values) & df[column].notna().to_numpy()
    if bad.any():
        raise Bins500Error(f"column {column!r} row {int(np.argmax(bad)) + 2} is not a number: "
                           f"{df[column].iloc[int(np.argmax(bad))]!r}", path)
    return values


def _utc_ns(text: pd.Series, path: Path) -> np.ndarray:
    out = np.empty(len(text), np.int64)
    for k, s in enumerate(text.astype(str)):
        s = s.strip().removesuffix("Z")
        whole, _, frac = s.partition(".")
        try:
            sec = int(datetime.fromisoformat(whole + "+00:00").timestamp())
        except ValueError:
            raise Bins500Error(f"utc row {k + 2} is not an ISO 8601 time: {s!r}", path) from None
        out[k] = sec * gpstime.NS_PER_S + (int((frac + "000000000")[:9]) if frac else 0)
    return out


def read_export_csv(path: Path, df: pd.DataFrame) -> dict[str, Any]:
    """The CSV of ``bins500 export --format csv``."""
    cols = {name: _numeric(df, c, path) * DEG_TO_RAD for c, name in _EXPORT_DEG.items() if c in df.columns}
    cols.update({name: _numeric(df, c, path) for c, name in _EXPORT_SI.items() if c in df.columns})
    if "h" not in cols:
        raise Bins500Error("the reference CSV has lat_deg and lon_deg but no h_m", path)
    if {"gps_week", "gps_sow_s"} <= set(df.columns) and df["gps_week"].notna().all():
        week, sow = _numeric(df, "gps_week", path), _numeric(df, "gps_sow_s", path)
        times = {"gps_ns": gpstime.gps_ns_from_week_seconds(week.astype(np.int64), sow)}
    elif "utc" in df.columns and df["utc"].notna().all():
        times = {"unix_ns": _utc_ns(df["utc"], path)}
    elif "t_s" in df.columns:
        times = {"t_s": _numeric(df, "t_s", path)}
    else:
        raise Bins500Error("the reference CSV has no time (gps_week + gps_sow_s, utc or t_s)", path)
    return {"times": times, "columns": cols, "what": "bins500 export CSV"}


def _block(mapping: dict, key: str, path: Path) -> dict | None:
    block = mapping.get(key)
    if block is None:
        return None
    if not isinstance(block, dict):
        raise Bins500Error(f"mapping key {key!r} must be a mapping", path)
    return block


def read_mapped_csv(mapping_path: Path) -> dict[str, Any]:
    """A foreign CSV described by a YAML mapping (module docstring)."""
    try:
        mapping = yaml.safe_load(mapping_path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise Bins500Error(f"cannot read the reference mapping ({' '.join(str(exc).split())})", mapping_path) from None
    if not isinstance(mapping, dict):
        raise Bins500Error("the reference mapping must be a YAML mapping", mapping_path)
    unknown = set(mapping) - MAPPING_KEYS
    if unknown:
        raise Bins500Error(f"unknown mapping keys {sorted(unknown)}", mapping_path)
    for key in ("file", "time", "lat", "lon", "height"):
        if key not in mapping:
            raise Bins500Error(f"the reference mapping needs {key!r}", mapping_path)
    path = (mapping_path.parent / str(mapping["file"])).resolve()
    if not path.exists():
        raise Bins500Error("reference CSV named by the mapping not found", path)
    df = _read(path, sep=mapping.get("delimiter", ","), comment=mapping.get("comment"),
               skiprows=int(mapping.get("skip_rows", 0)), skipinitialspace=True)

    def unit(block: dict, table: dict, key: str) -> float:
        name = block.get("unit")
        if name not in table:
            raise Bins500Error(f"mapping {key}: unit must be one of {sorted(table)}, not {name!r}", mapping_path)
        return table[name]

    cols: dict[str, np.ndarray] = {}
    for key, name in (("lat", "lat"), ("lon", "lon")):
        block = _block(mapping, key, mapping_path)
        cols[name] = _numeric(df, block["column"], path) * unit(block, ANGLE_UNITS, key)
    height = _block(mapping, "height", mapping_path)
    cols["h"] = _numeric(df, height["column"], path) * unit(height, {"m": 1.0}, "height")
    for key, names, units in (("velocity", ("vel_n", "vel_e", "vel_d"), {"m/s": 1.0}),
                              ("attitude", ("roll", "pitch", "heading"), ANGLE_UNITS),
                              ("position_sd", ("sd_pos_n", "sd_pos_e", "sd_pos_d"), {"m": 1.0}),
                              ("velocity_sd", ("sd_vel_n", "sd_vel_e", "sd_vel_d"), {"m/s": 1.0}),
                              ("attitude_sd", ("sd_roll", "sd_pitch", "sd_heading"), ANGLE_UNITS)):
        block = _block(mapping, key, mapping_path)
        if block is None:
            continue
        columns = block.get("columns")
        if not isinstance(columns, list) or len(columns) != 3:
            raise Bins500Error(f"mapping {key}: columns must list three column names", mapping_path)
        values = [_numeric(df, c, path) * unit(block, units, key) for c in columns]
        if key == "velocity" and block.get("frame", "ned") == "enu":
            values = [values[1], values[0], -values[2]]
        elif key == "velocity" and block.get("frame", "ned") != "ned":
            raise Bins500Error("mapping velocity: frame must be ned or enu", mapping_path)
        cols.update(zip(names, values))
    time = _block(mapping, "time", mapping_path)
    epoch = time.get("epoch")
    if epoch not in EPOCHS:
        raise Bins500Error(f"mapping time: epoch must be one of {', '.join(EPOCHS)}, not {epoch!r}", mapping_path)
    t = _numeric(df, time["column"], path) * unit(time, TIME_UNITS_S, "time")
    if epoch == "gps":
        times = {"gps_ns": np.rint(t * 1e9).astype(np.int64)}
    elif epoch == "unix":
        times = {"unix_ns": np.rint(t * 1e9).astype(np.int64)}
    elif epoch == "gps_week":
        if "week_column" not in time:
            raise Bins500Error("mapping time: epoch gps_week needs week_column", mapping_path)
        times = {"gps_ns": gpstime.gps_ns_from_week_seconds(_numeric(df, time["week_column"], path).astype(np.int64), t)}
    else:
        times = {"t_s": t}
    return {"times": times, "columns": cols, "what": f"CSV {path.name} (mapping {mapping_path.name})"}


def read_csv_reference(path: Path) -> dict[str, Any]:
    """A YAML mapping (``.yaml``/``.yml``) or the export's CSV (by its header)."""
    if path.suffix.lower() in (".yaml", ".yml"):
        return read_mapped_csv(path)
    df = _read(path)
    if {"lat_deg", "lon_deg"} <= set(df.columns):
        return read_export_csv(path, df)
    raise Bins500Error("a reference CSV without the export's column names (lat_deg, lon_deg, h_m ...) needs a "
                       "YAML mapping (docs/reference.md)", path)
