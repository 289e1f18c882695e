"""The prefilter stage: a recording plus calibration and configuration in, clean increments out.

:func:`clean_imu` is the one entry every navigating stage goes through (the forward filter, the
smoother, the outage protocol, calibrate, identify, sweeps): the robust prefilter
(:func:`bins500_graph.prefilter.robust.prefilter`) at the recorded rate, which applies the
calibration, then the decimation to ``strapdown.imu_rate_hz`` when that is set (increments summed,
:func:`bins500_graph.prefilter.stage.decimate`).  Its value, :class:`CleanImu`, carries everything the
later stages need of it: the increments, the fault table (the flags of every stage come from it),
the calibration applied, the nominal interval and rates, and the standstills the detector found
(:mod:`bins500_graph.prefilter.standstill`: one detection for the forward filter and the smoother), so
that nothing is recomputed from ``median(dt)`` downstream and nothing travels in ``DataFrame.attrs``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Mapping

import numpy as np
import pandas as pd

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import DTHETA_COLUMNS, DV_COLUMNS, IMU_COLUMNS, Recording, check_columns
from bins500_graph.calibration.file import calibration_for
from bins500_graph.calibration.model import IDENTITY, Calibration
from bins500_graph.config.prefilter import PrefilterSettings, StandstillDetectorSettings
from bins500_graph.config.strapdown import StrapdownSettings
from bins500_graph.prefilter.gaps import imu_gaps
from bins500_graph.prefilter.faults import FAULT_COLUMNS
from bins500_graph.prefilter.robust import prefilter
from bins500_graph.prefilter.standstill import detect_standstills, empty_standstills

__all__ = ["CleanImu", "clean_imu", "decimate", "nominal_interval_s", "recording_standstills"]

log = logging.getLogger(__name__)


def nominal_interval_s(dt: np.ndarray) -> float:
    """Nominal sample interval [s] of increments with intervals ``dt``: their median (0 when empty)."""
    dt = np.asarray(dt, float)
    return float(np.median(dt)) if len(dt) else 0.0


def _empty_faults() -> pd.DataFrame:
    return pd.DataFrame({c: pd.Series(dtype=object) for c in FAULT_COLUMNS})


@dataclass(frozen=True)
class CleanImu:
    """The prefilter stage's output (:func:`clean_imu`).

    Attributes
    ----------
    imu : DataFrame
        Calibrated (and decimated) increments: index ``t_s`` [s], :data:`~bins500_graph.base.tables.IMU_COLUMNS`
        (SI, body axes), the recording's ``attrs["t0_ns"]``.
    faults : DataFrame
        The prefilter's fault table at the recorded rate (:data:`~bins500_graph.prefilter.faults.FAULT_COLUMNS`).
    calibration : Calibration
        The calibration the prefilter applied (the smoother's corrections are relative to it).
    recorded_interval_s : float
        Nominal interval of the recorded samples [s] (turns the fault table's sample counts into spans).
    stats : dict
        The prefilter's statistics (fault counts per kind, noise levels, quanta, smoothing; ``standstill``:
        what the standstill detector used).
    standstills : DataFrame
        The standstills found in :attr:`imu` (``start_s, end_s`` [s],
        :func:`~bins500_graph.prefilter.standstill.detect_standstills`); empty for increments given by hand
        (:meth:`from_increments`).
    """

    imu: pd.DataFrame
    faults: pd.DataFrame = field(default_factory=_empty_faults)
    calibration: Calibration = IDENTITY
    recorded_interval_s: float = 0.0
    stats: dict[str, Any] = field(default_factory=dict)
    standstills: pd.DataFrame = field(default_factory=empty_standstills)

    @classmethod
    def from_increments(cls, imu: pd.DataFrame, calibration: Calibration = IDENTITY) -> "CleanImu":
        """Increments that are already clean (no prefilter run, empty fault table), e.g. a test's
        ideal data or increments calibrated by hand with ``calibration``."""
        check_columns(imu, IMU_COLUMNS, "IMU")
        return cls(imu=imu, calibration=calibration, recorded_interval_s=nominal_interval_s(imu["dt"].to_numpy()))

    @cached_property
    def interval_s(self) -> float:
        """Nominal interval of :attr:`imu` [s] (after decimation; computed once)."""
        return nominal_interval_s(self.imu["dt"].to_numpy())

    @property
    def rate_hz(self) -> float:
        """Nominal rate of :attr:`imu` [Hz] (after decimation)."""
        dt = self.interval_s
        return 1.0 / dt if dt > 0 else float("nan")

    @property
    def t0_ns(self) -> int | None:
        return self.imu.attrs.get("t0_ns")

    @property
    def fault_counts(self) -> dict[str, int]:
        """Number of fault events per kind."""
        return {str(k): int(v) for k, v in dict(self.stats.get("faults", {})).items()}

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``t`` (N,) [s], ``dt`` (N,) [s], ``dtheta`` (N, 3) [rad], ``dv`` (N, 3) [m/s], contiguous float64."""
        imu = self.imu
        t = np.ascontiguousarray(imu.index.to_numpy(dtype=np.float64))
        dt = np.ascontiguousarray(imu["dt"].to_numpy(dtype=np.float64))
        dth = np.ascontiguousarray(imu[list(DTHETA_COLUMNS)].to_numpy(dtype=np.float64))
        dv = np.ascontiguousarray(imu[list(DV_COLUMNS)].to_numpy(dtype=np.float64))
        return t, dt, dth, dv

    def gaps(self) -> tuple[np.ndarray, np.ndarray]:
        """(index of the sample after each IMU gap, unmeasured time [s]) of :attr:`imu`
        (:func:`~bins500_graph.prefilter.gaps.imu_gaps`)."""
        t, dt = self.imu.index.to_numpy(float), self.imu["dt"].to_numpy(float)
        return imu_gaps(t, dt, interval_s=self.interval_s)


def clean_imu(rec: Recording, calibration: Calibration | None = None,
              config: Mapping[str, Any] | None = None) -> CleanImu:
    """Prefilter a recording's increments and decimate them (the prefilter stage).

    Parameters
    ----------
    rec : Recording
    calibration : Calibration, optional
        Applied by the prefilter (default: the recording's factory snapshot, else the identity).
    config : dict, optional
        Merged configuration: its ``prefilter`` section and ``strapdown.imu_rate_hz`` (decimation;
        null: the recorded rate).

    Returns
    -------
    CleanImu
    """
    cal = calibration_for(rec, calibration)
    result = prefilter(rec.imu, cal, PrefilterSettings.from_config(config), rec.temperature)
    imu = result.imu
    rate_hz = StrapdownSettings.from_config(config).imu_rate_hz
    if rate_hz is not None:
        imu = decimate(imu, rate_hz, interval_s=result.interval_s)
    still = recording_standstills(rec, imu, StandstillDetectorSettings.from_config(config))
    stats = dict(result.stats, standstill=still.info)
    return CleanImu(imu=imu, faults=result.faults, calibration=cal, recorded_interval_s=result.interval_s,
                    stats=stats, standstills=still.segments)


def recording_standstills(rec: Recording, imu: pd.DataFrame, settings: StandstillDetectorSettings):
    """The standstills of clean increments ``imu`` of ``rec``
    (:func:`~bins500_graph.prefilter.standstill.detect_standstills` with the recording's alignment standstill,
    start position and odometer)."""
    t = imu.index.to_numpy(float)
    if len(t) < 2:
        return detect_standstills(t, np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), settings)
    al = rec.meta.alignment or {}
    fine_s = al.get("fine_s")
    point = al.get("point", al)
    position = None
    if point.get("lat") is not None and point.get("h") is not None:
        position = (float(point["lat"]), float(point["h"]))
    elif point.get("lat_deg") is not None and point.get("h_m") is not None:
        position = (np.radians(float(point["lat_deg"])), float(point["h_m"]))
    elif len(rec.gnss) and np.isfinite(rec.gnss["lat"].iloc[0]):
        position = (float(rec.gnss["lat"].iloc[0]), float(rec.gnss["h"].iloc[0]))
    return detect_standstills(t, imu["dt"].to_numpy(float), imu[list(DTHETA_COLUMNS)].to_numpy(float),
                              imu[list(DV_COLUMNS)].to_numpy(float), settings,
                              initial_standstill_s=None if fine_s is None else float(fine_s), position=position,
                              odometer=rec.odometer)


def decimate(imu: pd.DataFrame, rate_hz: float, *, interval_s: float | None = None) -> pd.DataFrame:
    """Sum the increments of consecutive samples to a lower rate.

    Summing is exact: the increment of a longer interval is the sum of its parts (the increments are
    integrals of body-frame rate and specific force), so the result is what a sensor sampled at
    ``rate_hz`` would have output.  The intra-interval motion information is lost, which is what the
    coning/sculling corrections at the lower rate then have to make up for.

    Parameters
    ----------
    imu : pandas.DataFrame
        Index ``t_s``, columns :data:`bins500_graph.base.tables.IMU_COLUMNS`.
    rate_hz : float
        Output rate [Hz]; the input rate divided by it must be an integer (within 1e-6), else
        :class:`Bins500Error`.
    interval_s : float, optional
        Nominal interval of ``imu`` [s] when the caller knows it (the prefilter's); default the median
        ``dt``.

    Returns
    -------
    pandas.DataFrame
        Same columns; ``t_s`` of each output sample is that of the last input sample summed, ``dt``
        the sum.  Trailing samples that do not fill a group are dropped (logged).
    """
    check_columns(imu, IMU_COLUMNS, "IMU")
    if len(imu) == 0:
        raise Bins500Error("IMU table is empty")
    rate_in = 1.0 / (nominal_interval_s(imu["dt"].to_numpy()) if interval_s is None else float(interval_s))
    if not (rate_hz > 0.0):
        raise Bins500Error(f"decimation rate must be positive, got {rate_hz}")
    ratio_exact = rate_in / float(rate_hz)
    ratio = int(round(ratio_exact))
    if ratio < 1 or abs(ratio_exact - ratio) > 1e-6 * ratio:
        raise Bins500Error(f"cannot decimate {rate_in:.6g} Hz IMU to {rate_hz:.6g} Hz: the ratio "
                           f"{ratio_exact:.6g} is not an integer")
    if ratio == 1:
        return imu.copy()
    n_out = len(imu) // ratio
    if n_out == 0:
        raise Bins500Error(f"IMU table has {len(imu)} samples, fewer than one group of {ratio}")
    dropped = len(imu) - n_out * ratio
    if dropped:
        log.info("decimate: dropped %d trailing samples that do not fill a group of %d", dropped, ratio)
    n_used = n_out * ratio
    values = imu[list(IMU_COLUMNS)].to_numpy(dtype=np.float64)[:n_used]
    summed = values.reshape(n_out, ratio, len(IMU_COLUMNS)).sum(axis=1)
    t_s = imu.index.to_numpy(dtype=np.float64)[ratio - 1:n_used:ratio]
    df = pd.DataFrame(summed, columns=list(IMU_COLUMNS), index=pd.Index(t_s, name="t_s"))
    df.attrs.update(imu.attrs)
    return df
