"""Load a run folder for the report, and the generic helpers of the figures (cheap recomputations only).

A run folder (``bins500 forward``, ``evaluate`` or ``calibrate``) holds ``summary.json`` and the
result tables, read through :mod:`bins500_graph.io.run_folder` (which names the files).  The
recording named in ``summary.json["recording"]["path"]`` supplies raw IMU, GNSS and truth; when it
is missing the recording-based figures are replaced by labelled placeholders.

Everything in the report's data layer is numpy/pandas (no plotting): this module (loading,
decimation, map coordinates), :mod:`~bins500_graph.report.availability` (GNSS gaps and the outage
protocol's windows), :mod:`~bins500_graph.report.accuracy` (errors against GNSS and truth, the
forward-minus-smoothed separation), :mod:`~bins500_graph.report.sensors` (sensor-error truth, raw
against prefiltered signals) and :mod:`~bins500_graph.report.tables` (the rows of the report's
tables); :mod:`bins500_graph.report.figures` draws what they return.  Time series are decimated to a
few thousand points per curve (stride picking; min/max envelopes for the raw IMU overview) so that a
1 kHz hour renders in seconds.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bins500_graph.base import earth
from bins500_graph.base.errors import Bins500Error
from bins500_graph.calibration.file import calibration_from_dict, load_calibration
from bins500_graph.calibration.model import Calibration
from bins500_graph.config import load_config
from bins500_graph.io import run_folder

log = logging.getLogger(__name__)

MAX_POINTS = 4000  # per curve


@dataclass
class RunData:
    """Everything the report draws from one run folder.

    Attributes
    ----------
    run_dir : Path
    summary : dict  ``summary.json``
    forward : dict of str -> DataFrame  the forward tables that exist
        (:data:`bins500_graph.io.run_folder.FORWARD_TABLES`)
    forward_info : dict  ``forward_info.json`` (empty when absent)
    smoothed : dict of str -> DataFrame  the smoothed tables that exist
        (:data:`bins500_graph.io.run_folder.SMOOTHED_TABLES`: ``trajectory``, ``bias``, ``residuals``,
        ``flags`` ...); the sigma columns are the forward trajectory's
        (:data:`~bins500_graph.base.tables.TRAJECTORY_SD_COLUMNS`)
    smoothed_info : dict  ``smoothed_info.json`` (empty when absent)
    solver_log : DataFrame or None  ``solver_log.parquet`` or ``summary["solver_log"]``
    outage_details : dict or None  ``evaluate_outages.json``
    recording : Recording or None
    recording_note : str  why the recording is absent ("" when loaded)
    calibration_applied : Calibration or None  what the run's prefilter applied
    """

    run_dir: Path
    summary: dict[str, Any]
    forward: dict[str, pd.DataFrame] = field(default_factory=dict)
    forward_info: dict[str, Any] = field(default_factory=dict)
    smoothed: dict[str, pd.DataFrame] = field(default_factory=dict)
    smoothed_info: dict[str, Any] = field(default_factory=dict)
    solver_log: pd.DataFrame | None = None
    outage_details: dict[str, Any] | None = None
    recording: Any = None
    recording_note: str = ""
    calibration_applied: Any = None

    @property
    def has_smoothed(self) -> bool:
        """True when the run holds a smoothed trajectory."""
        return "trajectory" in self.smoothed and len(self.smoothed["trajectory"]) > 0

    @property
    def has_truth(self) -> bool:
        """True when the recording is loaded and has a truth table."""
        return self.recording is not None and self.recording.truth is not None and len(self.recording.truth) > 0

    @property
    def reference_name(self) -> str:
        """What the errors are against: ``truth``, ``reference`` (the recording's reference trajectory, or the
        one the run was given with ``--reference``) or ``gnss``."""
        if self.recording is None:
            return str(self.summary.get("reference") or "gnss")
        from bins500_graph.evaluation.metrics import reference_of

        return reference_of(self.recording)[0]

    @property
    def reference_table(self) -> pd.DataFrame | None:
        """The truth or reference trajectory the errors are computed against (None: against GNSS)."""
        if self.recording is None:
            return None
        from bins500_graph.evaluation.metrics import reference_of

        return reference_of(self.recording)[1]

    @property
    def t_nav_start_s(self) -> float:
        """Start of navigation (end of alignment) [s]; NaN when unknown."""
        value = self.forward_info.get("t_nav_start_s")
        if value is None and self.recording is not None:
            value = self.recording.meta.alignment.get("fine_s")
        return float(value) if value is not None else float("nan")

    @property
    def t0_ns(self) -> int:
        """Epoch of every ``t_s`` [ns] (see the package docstring for the time system)."""
        if self.recording is not None:
            return int(self.recording.meta.t0_ns)
        return int(self.forward_info.get("t0_ns", 0))

    @property
    def time_system(self) -> str:
        """``gps``, ``utc`` or ``relative`` (``relative`` when the recording is absent)."""
        if self.recording is not None:
            return str(self.recording.meta.time_system)
        return str(self.summary.get("time_system", "relative"))


def load_run(run_dir: str | os.PathLike, *, recording: Any = None, load_recording: bool = True) -> RunData:
    """Read a run folder.

    Parameters
    ----------
    run_dir : path  folder with ``summary.json``
    recording : Recording, optional
        Use this recording instead of reading ``summary.json["recording"]["path"]``.
    load_recording : bool
        False skips the recording (figures that need it become placeholders).

    Raises
    ------
    Bins500Error
        No folder, no ``summary.json``, or an unreadable table.
    """
    tables = run_folder.load_run_tables(run_dir)
    run = tables.run_dir
    smoothed = dict(tables.smoothed)
    log_df = smoothed.pop("solver_log", None)
    data = RunData(run_dir=run, summary=tables.summary, forward=tables.forward, forward_info=tables.forward_info,
                   smoothed=smoothed, smoothed_info=tables.smoothed_info, outage_details=tables.outage_details)
    if log_df is None and data.summary.get("solver_log"):
        log_df = pd.DataFrame(data.summary["solver_log"])
    data.solver_log = log_df
    if recording is not None:
        data.recording = recording
    elif load_recording:
        rec_path = (data.summary.get("recording") or {}).get("path")
        if rec_path is None:
            data.recording_note = "summary.json names no recording"
        else:
            p = Path(rec_path)
            if not p.is_absolute() and not p.exists():
                p = run / rec_path
            if p.exists():
                from bins500_graph.io.mcap import read_recording

                data.recording = _with_run_reference(read_recording(p), data.summary)
            else:
                data.recording_note = f"recording {rec_path} not found"
    else:
        data.recording_note = "recording not loaded"
    if data.recording is not None:
        data.calibration_applied = _applied_calibration(data)
    return data


def _with_run_reference(rec, summary: dict):
    """The recording with the reference trajectory the run was given (``evaluate --reference``), as the
    run's ``summary.json`` describes it (``reference_trajectory``), when the recording has none of its own."""
    src = summary.get("reference_trajectory")
    if not src or rec.reference is not None or (rec.truth is not None and len(rec.truth)):
        return rec
    path = Path(src.get("path", ""))
    if not path.exists():
        log.warning("the run's reference trajectory %s is not there; the report compares with GNSS", path)
        return rec
    from bins500_graph.io.reference import attach_reference

    return attach_reference(rec, path, fmt=src.get("format"), lever_imu_to_ref_b=src.get("lever_imu_to_ref_b_m"),
                            time_offset_s=float(src.get("time_offset_s", 0.0)), topic=src.get("topic"),
                            origin_lla=src.get("origin_lla"))


def _applied_calibration(data: RunData):
    """The calibration the run's prefilter applied: the named file (a calibrate run's parent), else the
    factory snapshot."""
    named = data.summary.get("calibration_file")
    if isinstance(named, dict):  # a calibrate run: {parent, parent_sha256, refined, refined_sha256}
        named = named.get("parent")
    if named and named != "factory snapshot" and Path(named).exists():
        try:
            return load_calibration(named)
        except Bins500Error as exc:
            log.warning("report: %s; using the recording's factory snapshot", exc)
    if data.recording.meta.factory_calibration:
        return calibration_from_dict(data.recording.meta.factory_calibration)
    return Calibration()


def config_of(data: RunData) -> dict[str, Any]:
    """The run's configuration (``summary["config"]``), else the package defaults."""
    cfg = data.summary.get("config")
    if isinstance(cfg, dict) and cfg:
        return cfg
    return load_config(None)


# --------------------------------------------------------------------------------------------------
# generic helpers

def stride(n: int, max_points: int = MAX_POINTS) -> int:
    """Step that leaves at most about ``max_points`` of ``n`` samples."""
    return max(1, int(np.ceil(n / max(1, max_points))))


def decimate(df: pd.DataFrame, max_points: int = MAX_POINTS) -> pd.DataFrame:
    """Every k-th row (k from :func:`stride`), the last row kept."""
    k = stride(len(df), max_points)
    if k == 1:
        return df
    idx = np.arange(0, len(df), k)
    if idx[-1] != len(df) - 1:
        idx = np.append(idx, len(df) - 1)
    return df.iloc[idx]


def envelope(t_s: np.ndarray, values: np.ndarray, bins: int = 2000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Min/max envelope of a dense series over ``bins`` equal blocks: ``(t_mid, lo, hi)``."""
    n = len(values)
    k = max(1, n // bins)
    m = (n // k) * k
    if m == 0:
        return t_s, values, values
    v = values[:m].reshape(-1, k)
    t = t_s[:m].reshape(-1, k).mean(axis=1)
    return t, v.min(axis=1), v.max(axis=1)


def local_ne(lat: np.ndarray, lon: np.ndarray, lat0: float, lon0: float, h0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """North and east [m] from the point (lat0, lon0) [rad] on WGS-84 radii (small-area map)."""
    return earth.horizontal_error_wgs84(np.asarray(lat, float), np.asarray(lon, float), lat0, lon0, h0)


def origin_of(data: RunData) -> tuple[float, float, float]:
    """Map origin: the first forward trajectory point (lat, lon [rad], h [m])."""
    tr = data.forward.get("trajectory")
    if tr is not None and len(tr):
        return float(tr["lat"].iloc[0]), float(tr["lon"].iloc[0]), float(tr["h"].iloc[0])
    if data.has_smoothed:
        tr = data.smoothed["trajectory"]
        return float(tr["lat"].iloc[0]), float(tr["lon"].iloc[0]), float(tr["h"].iloc[0])
    raise Bins500Error("run folder holds no trajectory (forward_trajectory.parquet)", data.run_dir)


def valid_gnss(data: RunData) -> pd.DataFrame:
    """GNSS rows with a fix and finite position (empty without the recording)."""
    if data.recording is None or len(data.recording.gnss) == 0:
        return pd.DataFrame(columns=["lat", "lon", "h", "vel_n", "vel_e", "vel_d", "fix"])
    g = data.recording.gnss
    ok = (g["fix"].to_numpy() > 0) & np.all(np.isfinite(g[["lat", "lon", "h"]].to_numpy(float)), axis=1)
    return g.loc[ok]
