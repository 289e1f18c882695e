"""SBET export: Applanix's "smoothed best estimate of trajectory" binary, read by lidar and
photogrammetry tools (POSPac, PDAL ``readers.sbet``, TerraScan, LAStools ...).

A headerless sequence of records of 17 little-endian float64 (136 bytes), in this order:

====  =====================  =======  ===============================================================
 #     field                  unit     what we write
====  =====================  =======  ===============================================================
 1     time                   s        GPS seconds of week (wraps at the week boundary); a run with a
                                       relative time base writes its ``t_s`` (and says so in a warning)
 2     latitude               rad      WGS-84 geodetic latitude of the IMU
 3     longitude              rad      WGS-84 longitude
 4     altitude               m        ellipsoidal height
 5-7   x, y, z velocity       m/s      in the wander-azimuth frame: x north-pointing rotated by the
                                       wander angle, y west-pointing, z down; with our wander angle
                                       0: ``(vel_n, -vel_e, vel_d)``
 8     roll                   rad      of the body (IMU) axes forward-right-down
 9     pitch                  rad
 10    platform heading       rad      heading in the wander frame: true heading + wander angle
 11    wander angle           rad      0 (the north-pointing frame)
 12-14 x, y, z body force     m/s^2    specific force in the body axes (x forward, y right, z down)
 15-17 x, y, z body rate      rad/s    angular rate of the body w.r.t. inertial space, body axes
====  =====================  =======  ===============================================================

Forces and rates are the recording's raw increments averaged over each record's interval
(:func:`~bins500_graph.io.export.trajectory.mean_imu_rates`: as recorded, not compensated); without
the recording they are NaN and a warning says so.  The wander-frame convention (true heading =
platform heading - wander angle; north = x cos a - y sin a, east = -x sin a - y cos a) is the one of
the published POSPac SBET decoders (J. Skaloud's ``possnv`` reader); tools that use only time,
position and attitude (georeferencing) do not depend on it.

References
----------
Applanix Corporation, POSPac MMS user guide: SBET (smoothed best estimate of trajectory) file format.
PDAL ``readers.sbet`` (https://pdal.io/stages/readers.sbet.html).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from bins500_graph.base import gpstime
from bins500_graph.base.files import atomic_write_bytes
from bins500_graph.io.export.trajectory import ExportTrajectory, mean_imu_rates

log = logging.getLogger(__name__)

#: the 17 fields of one record, in file order (names with units)
SBET_FIELDS = ("time_s", "lat_rad", "lon_rad", "alt_m", "vel_x_mps", "vel_y_mps", "vel_z_mps", "roll_rad",
               "pitch_rad", "platform_heading_rad", "wander_angle_rad", "force_x_mps2", "force_y_mps2",
               "force_z_mps2", "rate_x_rps", "rate_y_rps", "rate_z_rps")
SBET_DTYPE = np.dtype([(name, "<f8") for name in SBET_FIELDS])
RECORD_BYTES = SBET_DTYPE.itemsize  # 136


def sbet_records(traj: ExportTrajectory) -> np.ndarray:
    """The records as a structured array (dtype :data:`SBET_DTYPE`)."""
    out = np.zeros(len(traj.table), SBET_DTYPE)
    gps = traj.gps_ns()
    if gps is None:
        log.warning("%s: relative time base; SBET time holds t_s [s since the recording's start], not GPS "
                    "seconds of week", traj.run_dir)
        out["time_s"] = traj.t_s
    else:
        out["time_s"] = gpstime.week_seconds(gps)[1]
    out["lat_rad"], out["lon_rad"], out["alt_m"] = traj.column("lat"), traj.column("lon"), traj.column("h")
    wander = 0.0
    out["vel_x_mps"] = traj.column("vel_n")
    out["vel_y_mps"] = -traj.column("vel_e")
    out["vel_z_mps"] = traj.column("vel_d")
    out["roll_rad"], out["pitch_rad"] = traj.column("roll"), traj.column("pitch")
    out["platform_heading_rad"] = traj.column("heading")  # + wander, which is 0
    out["wander_angle_rad"] = wander
    imu = mean_imu_rates(traj)
    if imu is None:
        log.warning("%s: the run's recording is not there; SBET body forces and rates are NaN", traj.run_dir)
        rates = forces = np.full((len(traj.table), 3), np.nan)
    else:
        rates, forces = imu
    for k, axis in enumerate("xyz"):
        out[f"force_{axis}_mps2"] = forces[:, k]
        out[f"rate_{axis}_rps"] = rates[:, k]
    return out


def write_sbet(path: str | os.PathLike, traj: ExportTrajectory) -> Path:
    """Write the SBET export atomically; returns its path."""
    atomic_write_bytes(path, sbet_records(traj).tobytes())
    return Path(path)


def read_sbet(path: str | os.PathLike) -> np.ndarray:
    """An SBET file as a structured array (dtype :data:`SBET_DTYPE`); raises on a size that is not a
    whole number of records."""
    from bins500_graph.base.errors import Bins500Error

    data = Path(path).read_bytes()
    if len(data) == 0 or len(data) % RECORD_BYTES:
        raise Bins500Error(f"not an SBET file: {len(data)} bytes is not a whole number of {RECORD_BYTES}-byte "
                           "records", path)
    return np.frombuffer(data, SBET_DTYPE)
