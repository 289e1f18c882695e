"""The inputs of a forward run as named arrays: the clean IMU increments, the GNSS fixes, the
alignment point.

References
----------
Groves, P. D. (2013), section 9.4 (GNSS navigation solution: position, velocity and their sigmas).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import logging
from typing import Mapping

import numpy as np
import pandas as pd

from bins500_graph.base import earth
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import FIX_SINGLE, Recording
from bins500_graph.base.transform import quat_to_R
from bins500_graph.base.units import DEG_TO_RAD
from bins500_graph.calibration.model import Calibration
from bins500_graph.config.filter import FilterSettings, GnssSettings
from bins500_graph.filter.clock import gnss_acceleration
from bins500_graph.filter.update import Recorder
from bins500_graph.io.importers.gnss import GNSS_SIGMA_DEFAULTS
from bins500_graph.prefilter.stage import CleanImu, clean_imu
from bins500_graph.prefilter.velocity_window import velocity_window_offset
from bins500_graph.strapdown.ned import NAV_H, NAV_LAT, NAV_Q

log = logging.getLogger(__name__)


def imu_for_run(rec: Recording, calibration: Calibration, config: Mapping | None,
                imu: CleanImu | None) -> tuple[CleanImu, dict]:
    """The increments a forward run navigates on and their ``info`` entries: the caller's ``imu``
    (:func:`~bins500_graph.prefilter.stage.clean_imu` of this recording, calibration and configuration)
    or that of the recording."""
    if imu is not None:
        return imu, {"prefilter": "given by the caller", "imu_rate_hz": imu.rate_hz}
    imu = clean_imu(rec, calibration, config)
    return imu, {"prefilter": "bins500_graph.prefilter.robust", "imu_rate_hz": imu.rate_hz,
                 "prefilter_faults": imu.fault_counts}


def imu_arrays(imu: CleanImu) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``t`` (N,) [s], ``dt`` (N,) [s], ``dtheta`` (N, 3) [rad], ``dv`` (N, 3) [m/s] as contiguous float64."""
    t, dt, dth, dv = imu.arrays()
    if len(t) < 10:
        raise Bins500Error("recording has fewer than 10 IMU samples")
    return t, dt, dth, dv


@dataclass(frozen=True)
class GnssInput:
    """The GNSS fixes of a run, column by column (k fixes).

    Attributes
    ----------
    t_s : (k,) [s]
    usable : (k,) bool  the caller's mask, ``gnss.min_fix`` and a finite position combined
    lat, lon, h : (k,) [rad, rad, m]  antenna position
    sd_pos_n : (k, 3) [m]  receiver position sigma north, east, down (missing ones: the defaults by fix
        type, :func:`fill_sigmas`)
    vel_n : (k, 3) [m/s]  receiver velocity NED (NaN where the receiver gives none)
    sd_vel_n : (k, 3) [m/s]  its sigma (the defaults by fix type where the receiver gives a velocity but no
        sigma; NaN where there is no velocity)
    course_vel_n : (k, 3) [m/s]  the velocity with missing rows from differenced positions (alignment:
        speed and course over ground; not a measurement)
    sd_course_h : (k,) [m/s]  sigma of each horizontal component of ``course_vel_n``: the receiver's (scaled
        and floored as the velocity update uses it), or that of the position difference
    acc_n : (k, 3) [m/s^2]  antenna acceleration from ``course_vel_n`` (the clock diagnostic)
    fix : (k,) int  fix type codes (``base.tables.FIX_*``)
    sigma_defaults : dict  what :func:`fill_sigmas` filled: ``{"position": n, "velocity": m, "message": str}``
        (empty when nothing was missing)
    """

    t_s: np.ndarray
    usable: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    sd_pos_n: np.ndarray
    vel_n: np.ndarray
    sd_vel_n: np.ndarray
    course_vel_n: np.ndarray
    sd_course_h: np.ndarray
    acc_n: np.ndarray
    fix: np.ndarray
    sigma_defaults: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def ground_speed_mps(self) -> np.ndarray:
        """Horizontal speed (k,) [m/s] of ``course_vel_n``."""
        return np.hypot(self.course_vel_n[:, 0], self.course_vel_n[:, 1])

    def position(self, i: int) -> np.ndarray:
        """``[lat, lon, h]`` (3,) of fix ``i``."""
        return np.array([self.lat[i], self.lon[i], self.h[i]])


def default_sigmas(fix: np.ndarray, velocity: bool) -> np.ndarray:
    """The documented default sigmas (k, 3) [m or m/s] north, east, down of fixes of type ``fix`` (k,):
    :data:`bins500_graph.io.importers.gnss.GNSS_SIGMA_DEFAULTS` (the importers' table, ``docs/importers.md``;
    a code without an entry takes the single-point one)."""
    fix = np.asarray(fix)
    h_col, v_col = (2, 3) if velocity else (0, 1)
    single = GNSS_SIGMA_DEFAULTS[FIX_SINGLE]
    out = np.tile([single[h_col], single[h_col], single[v_col]], (len(fix), 1)).astype(float)
    for code, sig in GNSS_SIGMA_DEFAULTS.items():
        out[fix == code] = (sig[h_col], sig[h_col], sig[v_col])
    return out


def fill_sigmas(sd: np.ndarray, fix: np.ndarray, rows: np.ndarray, velocity: bool,
                default: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``sd`` (k, 3) with its missing (non-finite or non-positive) entries in ``rows`` (k,) bool filled:
    ``default`` where given (``gnss.vel_sd_default_mps``), else :func:`default_sigmas` by fix type.
    Returns the filled copy and the rows (k,) bool that had a missing entry."""
    sd = np.array(sd, dtype=float)
    missing = rows[:, None] & ~(np.isfinite(sd) & (sd > 0.0))
    if np.any(missing):
        fill = np.full(sd.shape, float(default)) if default is not None else default_sigmas(fix, velocity)
        sd[missing] = fill[missing]
    return sd, missing.any(axis=1)


def gnss_velocity(gnss: pd.DataFrame, sd_pos_n: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Antenna velocity (k, 3), its sigma and the horizontal sigma (k,) of the velocity: NaN rows filled by
    differencing positions (their sigma NaN; the horizontal sigma that of the difference, from the
    position sigmas ``sd_pos_n`` (k, 3) [m], NaN without them)."""
    vel = gnss[["vel_n", "vel_e", "vel_d"]].to_numpy().copy()
    sd = gnss[["sd_vel_n", "sd_vel_e", "sd_vel_d"]].to_numpy().copy()
    sd_h = np.sqrt(0.5 * (sd[:, 0] ** 2 + sd[:, 1] ** 2))
    missing = ~np.all(np.isfinite(vel), axis=1)
    if np.any(missing) and len(gnss) >= 3:
        t = gnss.index.to_numpy()
        lat, lon, h = (gnss[c].to_numpy() for c in ("lat", "lon", "h"))
        r_m, r_n = earth.radii(lat)
        north = (lat - lat[0]) * (r_m + h)
        east = np.unwrap(lon - lon[0]) * (r_n + h) * np.cos(lat)
        down = -(h - h[0])
        diff = np.stack([np.gradient(north, t), np.gradient(east, t), np.gradient(down, t)], axis=1)
        vel[missing] = diff[missing]
        sd[missing] = np.nan  # derived: not used as a measurement, only for alignment
        # np.gradient: central difference (p[k+1] - p[k-1]) / (t[k+1] - t[k-1]), one-sided at the ends
        sp = np.full(len(t), np.nan) if sd_pos_n is None else np.sqrt(0.5 * (sd_pos_n[:, 0] ** 2 + sd_pos_n[:, 1] ** 2))
        lo = np.r_[0, np.arange(len(t) - 2), len(t) - 2]
        hi = np.r_[1, np.arange(2, len(t)), len(t) - 1]
        sd_diff = np.hypot(sp[lo], sp[hi]) / (t[hi] - t[lo])
        sd_h[missing] = sd_diff[missing]
    return vel, sd, sd_h


def gnss_inputs(gnss: pd.DataFrame, gnss_mask: np.ndarray | None, settings: GnssSettings) -> GnssInput:
    """The :class:`GnssInput` of a GNSS table (``base.tables`` GNSS columns) and an optional mask.

    A missing (NaN or non-positive) position or velocity sigma never reaches the filter: it takes the
    documented default of its fix type (:func:`fill_sigmas`, the importers' table; the velocity's
    ``gnss.vel_sd_default_mps`` instead where that is set), with a warning and ``sigma_defaults``."""
    usable = np.ones(len(gnss), bool)
    if gnss_mask is not None:
        gnss_mask = np.asarray(gnss_mask, bool)
        if gnss_mask.shape != (len(gnss),):
            raise Bins500Error(f"gnss_mask has shape {gnss_mask.shape}, expected ({len(gnss)},)")
        usable &= gnss_mask
    t_s = gnss.index.to_numpy(dtype=np.float64)
    if not len(gnss):
        empty, empty3 = np.zeros(0), np.zeros((0, 3))
        return GnssInput(t_s, usable, empty, empty, empty, empty3, empty3, empty3, empty3, empty, empty3,
                         np.zeros(0, np.int64))
    fix = gnss["fix"].to_numpy().astype(np.int64)
    usable &= fix >= settings.min_fix
    usable &= np.all(np.isfinite(gnss[["lat", "lon", "h"]].to_numpy()), axis=1)
    sd_pos, pos_filled = fill_sigmas(gnss[["sd_n", "sd_e", "sd_d"]].to_numpy(float), fix, np.ones(len(gnss), bool),
                                     velocity=False)
    vel_n = gnss[["vel_n", "vel_e", "vel_d"]].to_numpy(float)
    sd_vel, vel_filled = fill_sigmas(gnss[["sd_vel_n", "sd_vel_e", "sd_vel_d"]].to_numpy(float), fix,
                                     np.all(np.isfinite(vel_n), axis=1), velocity=True,
                                     default=settings.vel_sd_default_mps)
    filled = {}
    if np.any(pos_filled | vel_filled):
        filled = {"position": int(pos_filled.sum()), "velocity": int(vel_filled.sum()),
                  "t_first_s": float(t_s[pos_filled | vel_filled][0]), "t_last_s": float(t_s[pos_filled | vel_filled][-1])}
        vel_src = (f"{settings.vel_sd_default_mps:g} m/s (gnss.vel_sd_default_mps)"
                   if settings.vel_sd_default_mps is not None else "the defaults by fix type")
        filled["message"] = (f"GNSS has no position sigma for {filled['position']} and no velocity sigma for "
                             f"{filled['velocity']} of {len(gnss)} fixes: position sigmas from the defaults by fix "
                             f"type, velocity sigmas from {vel_src} (docs/importers.md)")
        log.warning("%s", filled["message"])
    with_sd = gnss.assign(sd_vel_n=sd_vel[:, 0], sd_vel_e=sd_vel[:, 1], sd_vel_d=sd_vel[:, 2])
    course_vel, sd_course_vel, sd_h = gnss_velocity(with_sd, sd_pos)
    # the course sigma of a receiver velocity: the sigma its update uses (scaled and floored)
    receiver = np.all(np.isfinite(vel_n), axis=1)
    sd_h = np.where(receiver, np.maximum(sd_h * settings.vel_sd_scale, settings.vel_sd_floor_mps), sd_h)
    return GnssInput(t_s=t_s, usable=usable, lat=gnss["lat"].to_numpy(float), lon=gnss["lon"].to_numpy(float),
                     h=gnss["h"].to_numpy(float), sd_pos_n=sd_pos, vel_n=vel_n, sd_vel_n=sd_course_vel,
                     course_vel_n=course_vel, sd_course_h=sd_h, acc_n=gnss_acceleration(t_s, course_vel), fix=fix,
                     sigma_defaults=filled)


def alignment_point(rec: Recording, gnss: pd.DataFrame, t_end: float) -> tuple[tuple[float, float, float], str]:
    """``((lat, lon, h), source)`` of the IMU at the alignment point: the recording's metadata, else the
    first truth sample, else the median GNSS fix up to ``t_end`` [s]."""
    a = rec.meta.alignment or {}
    point = a.get("point", a)
    for keys, scale in ((("lat", "lon", "h"), 1.0), (("lat_deg", "lon_deg", "h_m"), DEG_TO_RAD)):
        if all(k in point for k in keys) and point[keys[0]] is not None:
            return (float(point[keys[0]]) * scale, float(point[keys[1]]) * scale, float(point[keys[2]])), "meta"
    if rec.truth is not None and len(rec.truth):
        row = rec.truth.iloc[0]
        return (float(row["lat"]), float(row["lon"]), float(row["h"])), "truth"
    sel = gnss[gnss.index <= t_end]
    if len(sel) == 0:
        raise Bins500Error("no alignment point: no metadata, truth or GNSS fix during the standstill")
    return (float(np.median(sel["lat"])), float(np.median(sel["lon"])), float(np.median(sel["h"]))), "gnss"


def velocity_at_epoch(model, t_s: float, vel_n: np.ndarray, window_s: float) -> np.ndarray:
    """A GNSS velocity ``vel_n`` (3,) [m/s] that is the mean over ``window_s`` about ``t_s``, brought to the
    velocity at ``t_s`` with the IMU's velocity change over the window
    (:func:`~bins500_graph.prefilter.velocity_window.velocity_window_offset`: the model's increments and attitude,
    normal gravity at its position); ``vel_n`` itself where ``window_s`` is 0."""
    if window_s <= 0.0:
        return vel_n
    nav = model.nav_ned()  # both models' NED state (the 17-state model's attitude is wander-azimuth)
    g_down = earth.gravity_normal(float(nav[NAV_LAT]), float(nav[NAV_H]))[1]
    off = velocity_window_offset(model.t, model.dt, model.dv, np.array([t_s]), quat_to_R(nav[NAV_Q]), g_down,
                                 window_s)[0]
    return vel_n - off


@dataclass
class RunContext:
    """What the steps of one forward run share: the recording, settings and inputs, and the collectors
    of the innovations (``recorder``), the ``info`` dict and the alignment ``modes`` ``(t_s, mode)``."""

    rec: Recording
    settings: FilterSettings
    gnss: GnssInput
    lever_b: np.ndarray  # (3,) IMU to antenna in b [m]
    R_vb: np.ndarray  # (3, 3) IMU to vehicle
    sensor_sd: np.ndarray  # (n_ned,) prior sigma of the sensor blocks in the NED (phi) coordinates
    t_start: float  # start of the first IMU interval [s]
    recorder: Recorder
    info: dict
    imu: CleanImu  # the increments the run navigates on (fault table, nominal interval, gaps)
    modes: list = field(default_factory=list)
