"""The trajectory an export writes: one solution of a run folder with its time base.

:func:`load_export` reads the run folder through :mod:`bins500_graph.io.run_folder` (the forward or
smoothed trajectory, ``t0_ns`` and the time system) and gives the columns every format shares:
degrees, GPS week and seconds of week, Unix/UTC time (:mod:`bins500_graph.base.gpstime`).  The
position is the IMU's (the body-frame origin the filter and smoother navigate), WGS-84 latitude and
longitude and the ellipsoidal height.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from bins500_graph.base import gpstime
from bins500_graph.base.tables import IMU_COLUMNS
from bins500_graph.base.units import RAD_TO_DEG
from bins500_graph.io import run_folder

log = logging.getLogger(__name__)

MATCH_TOL_S = 1e-6  # an IMU sample within 1 us of a row's time is that row's last sample


@dataclass(frozen=True)
class ExportTrajectory:
    """One solution of a run, ready to write.

    Attributes
    ----------
    solution : ``forward`` or ``smoothed``
    table : DataFrame  index ``t_s`` [s], ``NAV_COLUMNS`` (SI) and the sigma columns the run has
    t0_ns, time_system : the epoch of ``t_s`` and its time system (``gps``, ``utc``, ``relative``)
    run_dir : the run folder
    recording_path : the recording named in ``summary.json`` (None when it is not there)
    """

    solution: str
    table: pd.DataFrame
    t0_ns: int
    time_system: str
    run_dir: Path
    recording_path: Path | None

    @property
    def t_s(self) -> np.ndarray:
        return self.table.index.to_numpy(np.float64)

    @property
    def has_absolute_time(self) -> bool:
        """True when the run's times are GPS or UTC (so GPS week, seconds of week and UTC exist)."""
        return self.time_system in ("gps", "utc")

    def gps_ns(self) -> np.ndarray | None:
        """GPS ns of every row (None for a relative time base)."""
        if not self.has_absolute_time:
            return None
        return gpstime.to_gps_ns(gpstime.absolute_ns(self.t0_ns, self.t_s), self.time_system)

    def unix_ns(self) -> np.ndarray | None:
        """Unix ns (UTC) of every row (None for a relative time base)."""
        if not self.has_absolute_time:
            return None
        return gpstime.to_unix_ns(gpstime.absolute_ns(self.t0_ns, self.t_s), self.time_system)

    def utc_iso(self, digits: int = 9) -> list[str] | None:
        """ISO 8601 UTC of every row (None for a relative time base)."""
        unix = self.unix_ns()
        return None if unix is None else gpstime.iso_utc(unix, digits)

    def degrees(self, column: str) -> np.ndarray:
        return self.table[column].to_numpy(np.float64) * RAD_TO_DEG

    def column(self, name: str) -> np.ndarray:
        return self.table[name].to_numpy(np.float64)


def load_export(run_dir: str | os.PathLike, solution: str | None = None) -> ExportTrajectory:
    """The ``solution`` trajectory of a run folder (default: smoothed when the run has one, else forward)."""
    run = Path(run_dir)
    name, table = run_folder.load_trajectory(run, solution)
    t0_ns, system = run_folder.time_base(run)
    rec = (run_folder.read_summary(run).get("recording") or {}).get("path")
    rec_path = Path(rec) if rec and Path(rec).exists() else None
    return ExportTrajectory(solution=name, table=table, t0_ns=t0_ns, time_system=system, run_dir=run,
                            recording_path=rec_path)


def mean_imu_rates(traj: ExportTrajectory) -> tuple[np.ndarray, np.ndarray] | None:
    """Mean angular rate [rad/s] and specific force [m/s^2] in IMU axes over each row's interval (k, 3).

    Row k averages the recording's raw increments (as recorded: no calibration, no bias removed)
    between the previous row's time and its own (the first row: over the same length before it).
    None when the run's recording is not there.
    """
    if traj.recording_path is None:
        return None
    from bins500_graph.io.mcap.reader import read_recording  # the container reader, only for SBET

    imu = read_recording(traj.recording_path, truth=False).imu
    t_imu = imu.index.to_numpy(np.float64)
    block = imu[list(IMU_COLUMNS)].to_numpy(np.float64)
    cum = np.vstack([np.zeros((1, block.shape[1])), np.cumsum(block, axis=0)])
    t = traj.t_s
    # sample k of the IMU belongs to the row whose time it does not exceed (MATCH_TOL_S: float times)
    i1 = np.searchsorted(t_imu, t + MATCH_TOL_S, side="right")
    first_step = t[1] - t[0] if len(t) > 1 else 0.1
    i0 = np.concatenate([[np.searchsorted(t_imu, t[0] - first_step + MATCH_TOL_S, side="right")], i1[:-1]])
    i0 = np.minimum(i0, np.maximum(i1 - 1, 0))
    sums = cum[i1] - cum[i0]
    dt = sums[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        rates = np.where(dt[:, None] > 0, sums[:, 1:] / dt[:, None], np.nan)
    return rates[:, :3], rates[:, 3:]
