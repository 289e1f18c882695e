"""Reference trajectories from an Applanix SBET (the record of :mod:`bins500_graph.io.export.sbet`).

Time is GPS seconds of week; the week is the recording's (the one of ``t0_ns``), moved by one where
that puts the record nearer the recording's start (a drive across a week boundary wraps its seconds).
Velocities are turned from the wander frame to NED and the heading is the platform heading minus the
wander angle (the convention of the module above).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from bins500_graph.base import gpstime
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import RecordingMeta
from bins500_graph.base.transform import wrap_angle
from bins500_graph.io.export.sbet import read_sbet


def read_sbet_reference(path: Path, meta: RecordingMeta) -> dict[str, Any]:
    rec = read_sbet(path)
    if meta.time_system not in ("gps", "utc"):
        raise Bins500Error("an SBET reference (GPS seconds of week) needs a recording with GPS or UTC time", path)
    start_gps = int(gpstime.to_gps_ns(np.array([meta.t0_ns]), meta.time_system)[0])
    week0, sow0 = gpstime.week_seconds(np.array([start_gps]))
    sow = rec["time_s"].astype(np.float64)
    # the week that puts each record nearest the recording's start (seconds of week wrap at 604800)
    week = week0[0] + np.round((sow0[0] - sow) / gpstime.SECONDS_PER_WEEK).astype(np.int64)
    a = rec["wander_angle_rad"]
    x, y = rec["vel_x_mps"], rec["vel_y_mps"]
    cols = {"lat": rec["lat_rad"], "lon": rec["lon_rad"], "h": rec["alt_m"],
            "vel_n": x * np.cos(a) - y * np.sin(a), "vel_e": -x * np.sin(a) - y * np.cos(a),
            "vel_d": rec["vel_z_mps"].copy(), "roll": rec["roll_rad"], "pitch": rec["pitch_rad"],
            "heading": np.where(a == 0, rec["platform_heading_rad"], wrap_angle(rec["platform_heading_rad"] - a))}
    return {"times": {"gps_ns": gpstime.gps_ns_from_week_seconds(week, sow)},
            "columns": {k: np.asarray(v, np.float64) for k, v in cols.items()}, "what": f"SBET {path.name}"}
