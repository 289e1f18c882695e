"""CSV export: one row per trajectory epoch, degrees, GPS week and seconds, UTC, sigmas.

Columns (units in the names; empty cells where a value does not exist)::

    t_s                       seconds since the recording's t0 (the run's own time axis)
    gps_week, gps_sow_s       GPS week (not rolled over) and seconds of week; empty for a relative time base
    utc                       ISO 8601 UTC with nanoseconds (leap seconds applied); empty for a relative time base
    lat_deg, lon_deg, h_m     IMU position, WGS-84, ellipsoidal height
    vel_n_mps, vel_e_mps, vel_d_mps       NED velocity
    roll_deg, pitch_deg, heading_deg      Euler angles of R_nb (IMU axes forward-right-down)
    sd_pos_n_m .. sd_pos_d_m, sd_vel_n_mps .. sd_vel_d_mps, sd_att_n_deg .. sd_att_d_deg   1-sigma
    sd_roll_deg, sd_pitch_deg, sd_heading_deg   1-sigma of the Euler angles (smoothed solution only)
    mode                      the forward filter's navigation mode (forward solution only)

Floats are written with Python's shortest round-trip representation (no digits lost).
"""

from __future__ import annotations

import os
from pathlib import Path

import pandas as pd

from bins500_graph.base import gpstime
from bins500_graph.base.files import atomic_path
from bins500_graph.base.units import RAD_TO_DEG
from bins500_graph.io.export.trajectory import ExportTrajectory

_SI_COLUMNS = {"h": "h_m", "vel_n": "vel_n_mps", "vel_e": "vel_e_mps", "vel_d": "vel_d_mps",
               "sd_pos_n": "sd_pos_n_m", "sd_pos_e": "sd_pos_e_m", "sd_pos_d": "sd_pos_d_m",
               "sd_vel_n": "sd_vel_n_mps", "sd_vel_e": "sd_vel_e_mps", "sd_vel_d": "sd_vel_d_mps"}
_DEG_COLUMNS = {"roll": "roll_deg", "pitch": "pitch_deg", "heading": "heading_deg",
                "sd_att_n": "sd_att_n_deg", "sd_att_e": "sd_att_e_deg", "sd_att_d": "sd_att_d_deg",
                "sd_roll": "sd_roll_deg", "sd_pitch": "sd_pitch_deg", "sd_heading": "sd_heading_deg"}
#: the file's column order
ORDER = ("t_s", "gps_week", "gps_sow_s", "utc", "lat_deg", "lon_deg", "h_m", "vel_n_mps", "vel_e_mps", "vel_d_mps",
         "roll_deg", "pitch_deg", "heading_deg", "sd_pos_n_m", "sd_pos_e_m", "sd_pos_d_m", "sd_vel_n_mps",
         "sd_vel_e_mps", "sd_vel_d_mps", "sd_att_n_deg", "sd_att_e_deg", "sd_att_d_deg", "sd_roll_deg",
         "sd_pitch_deg", "sd_heading_deg", "mode")


def csv_table(traj: ExportTrajectory) -> pd.DataFrame:
    """The export's columns as a DataFrame (the order of :data:`ORDER`, the columns the run has)."""
    src = traj.table
    out: dict[str, object] = {"t_s": traj.t_s}
    gps = traj.gps_ns()
    if gps is not None:
        week, sow = gpstime.week_seconds(gps)
        out.update(gps_week=week, gps_sow_s=sow, utc=traj.utc_iso())
    else:
        out.update(gps_week=pd.array([None] * len(src), dtype="Int64"), gps_sow_s=float("nan"), utc="")
    out["lat_deg"] = traj.degrees("lat")
    out["lon_deg"] = traj.degrees("lon")
    for col, name in _SI_COLUMNS.items():
        if col in src:
            out[name] = src[col].to_numpy(float)
    for col, name in _DEG_COLUMNS.items():
        if col in src:
            out[name] = src[col].to_numpy(float) * RAD_TO_DEG
    if "mode" in src:
        out["mode"] = src["mode"].astype(str).to_numpy()
    df = pd.DataFrame(out)
    return df[[c for c in ORDER if c in df.columns]]


def write_csv(path: str | os.PathLike, traj: ExportTrajectory) -> Path:
    """Write the CSV export atomically; returns its path."""
    with atomic_path(path) as tmp:
        csv_table(traj).to_csv(tmp, index=False)
    return Path(path)
