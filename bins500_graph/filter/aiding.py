"""Aiding epochs between the GNSS epochs, and the land-vehicle aiding they carry.

The driver's navigation loop (:func:`bins500_graph.filter.driver.navigate`) walks one time-ordered
schedule (:class:`Epochs`, :meth:`LandAiding.schedule`): the GNSS epochs and, between and through GNSS
outages, the aiding epochs of the measurement kinds that are not GNSS.  At each the model runs to the
last IMU sample at or before the epoch (across the IMU gaps) and takes the epoch's updates through
:func:`~bins500_graph.filter.update.update` (gates, Joseph form, innovation record, monitor, clock
sensitivity).  A new measurement kind gets epochs by adding a kind code and its times here.

:class:`LandAiding` decides which land-vehicle aiding a run uses (``filter.nhc``, ``filter.odometer``,
``filter.standstill``; ``docs/land-vehicle-aiding.md``) and carries it out:

``nhc`` (``rate_hz``)
    the non-holonomic constraint, where the recording's ``installation.vehicle`` is ``land`` (``auto``):
    zero lateral and vertical velocity of the vehicle reference point, through the mounting estimate and
    the lever arm ``lever_imu_to_vehicle_ref_b`` (unknown: estimated as the ``lever`` states, prior sigma
    ``unknown_ref_lever_m``; with ``reference_point_states`` off the IMU origin with the sigma widened by
    ``|omega| unknown_ref_lever_m``; both sigmas widened by ``sqrt(max(1, 2 correlation_time_s rate_hz))``,
    :meth:`~bins500_graph.config.filter.NhcSettings.sd_scale`); physical gates before the robust gate: slower than
    ``min_speed_mps``, the first ``min_distance_m``, reversing, a yaw rate or centripetal acceleration
    beyond a skid's;
``odometer`` (the table's samples, at most ``rate_hz``)
    the wheel speed of the reference point with the odometer scale-factor state, where the recording
    has an odometer table (``auto``);
``standstill`` (``rate_hz`` inside each detected standstill, :attr:`CleanImu.standstills`)
    zero velocity (``zupt``) and zero angular rate (``zaru``: the mean compensated rate over the epoch's
    interval against the Earth rate), unless the filter is moving faster than ``max_speed_mps`` plus 3
    sigma (an IMU cannot tell a stop from a vibration-free cruise).

Counts of the updates and of the gated epochs go to ``info["land_aiding"]``; the standstills that gave
an accepted zero-velocity update become ``standstill`` notes in the flag table.

References
----------
Dissanayake, G., Sukkarieh, S., Nebot, E., Durrant-Whyte, H. (2001). The aiding of a low-cost strapdown
inertial measurement unit using vehicle model constraints for land vehicle applications. IEEE Trans.
Robotics and Automation 17(5), 731-747.
Shin, E.-H. (2001). Accuracy improvement of low cost INS/GPS for land applications. MSc thesis, University
of Calgary, UCGE report 20156 (non-holonomic constraints, odometer, ZUPT).
Skog, I. et al. (2010). Zero-velocity detection - an algorithm evaluation. IEEE TBME 57(11).
Groves, P. D. (2013), sections 6.3 (odometers), 15.3 (context: ZUPT, ZARU, non-holonomic constraints).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bins500_graph.base.tables import Recording
from bins500_graph.base.transform import quat_to_R
from bins500_graph.config.filter import FilterSettings
from bins500_graph.filter.clock import ClockSensitivity
from bins500_graph.filter.ekf import ConsistencyMonitor, RobustUpdater
from bins500_graph.filter.protocol import ErrorModel, NonHolonomic, OdometerSpeed, ZeroAngularRate, ZeroVelocity
from bins500_graph.filter.update import Recorder, update
from bins500_graph.prefilter.stage import CleanImu
from bins500_graph.strapdown.ned import NAV_Q, NAV_VEL

#: the epoch kinds of a schedule, in the order they are processed at equal times
KIND_GNSS, KIND_NHC, KIND_ODOMETER, KIND_STANDSTILL = 0, 1, 2, 3
KIND_NAMES = {KIND_GNSS: "gnss", KIND_NHC: "nhc", KIND_ODOMETER: "odometer", KIND_STANDSTILL: "standstill"}
#: the angular rate of a land-vehicle update: the mean over the last span [s].  Its lag (half the span) times the
#: yaw acceleration times the lever arm is an error of the constraint: 0.1 s gave 4.3 mm of position error on an
#: ideal figure-eight from truth (0.6 mm at 0.02 s; 0.4 mm without the NHC); over 0.02 s the rate noise of a
#: MEMS unit stays below 1 mm/s at a 1.3 m lever
RATE_WINDOW_S = 0.02


@dataclass(frozen=True)
class Epochs:
    """A time-ordered schedule: ``t_s`` (m,) [s], ``kind`` (m,) (``KIND_*``), ``index`` (m,) (the GNSS fix, the
    odometer sample or the standstill segment of each epoch; -1 for the constraint)."""

    t_s: np.ndarray
    kind: np.ndarray
    index: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)


def merge_epochs(parts: list[tuple[np.ndarray, int, np.ndarray]]) -> Epochs:
    """One schedule from ``(times, kind, index)`` parts, sorted by time, then kind (stable)."""
    if not parts:
        return Epochs(np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64))
    t = np.concatenate([np.asarray(p[0], float) for p in parts])
    kind = np.concatenate([np.full(len(p[0]), p[1], np.int64) for p in parts])
    index = np.concatenate([np.asarray(p[2], np.int64) for p in parts])
    order = np.lexsort((kind, t))
    return Epochs(t[order], kind[order], index[order])


def regular_times(t0: float, t1: float, rate_hz: float) -> np.ndarray:
    """``t0 + k / rate_hz`` in ``(t0, t1]`` (empty for a non-positive rate)."""
    if rate_hz <= 0.0 or t1 <= t0:
        return np.zeros(0)
    n = int(np.floor((t1 - t0) * rate_hz + 1e-9))
    return t0 + np.arange(1, n + 1) / rate_hz


def _use(switch: str, available: bool) -> bool:
    return available if switch == "auto" else switch == "on"


class LandAiding:
    """The land-vehicle aiding of one forward run (module docstring).

    Parameters
    ----------
    rec : Recording  (installation: vehicle, mounting, reference point; the odometer table)
    st : FilterSettings
    imu : CleanImu  (the standstills)
    """

    def __init__(self, rec: Recording, st: FilterSettings, imu: CleanImu):
        self.st = st
        inst = rec.meta.installation
        self.R_vb = np.asarray(inst.R_vb, float)
        self.ref_known = inst.lever_imu_to_vehicle_ref_b is not None
        self.lever_b = np.asarray(inst.lever_imu_to_vehicle_ref_b, float) if self.ref_known else np.zeros(3)
        self.vehicle = inst.vehicle
        odo = rec.odometer
        self.nhc_on = _use(st.nhc.enabled, inst.vehicle == "land")
        has_odo = odo is not None and len(odo) > 0
        self.odo_on = _use(st.odometer.enabled, has_odo) and has_odo  # "on" without a table: nothing to use
        self.still_on = bool(st.standstill.enabled) and len(imu.standstills) > 0
        # the reference point unknown: its lever arm estimated (the constraint and the odometer both use it)
        self.lever_states = (self.nhc_on or self.odo_on) and not self.ref_known and st.nhc.reference_point_states
        self.odo_t = odo.index.to_numpy(float) if self.odo_on else np.zeros(0)
        self.odo_speed = odo["speed_mps"].to_numpy(float) if self.odo_on else np.zeros(0)
        if self.odo_on:
            sd = odo["sd_mps"].to_numpy(float)
            sd = np.where(np.isfinite(sd) & (sd > 0), sd, st.odometer.sd_mps)
            self.odo_sd = np.maximum(sd, st.odometer.sd_floor_mps)
        else:
            self.odo_sd = np.zeros(0)
        self.segments = imu.standstills[["start_s", "end_s"]].to_numpy(float) if self.still_on else np.zeros((0, 2))
        self.interval_s = float(imu.interval_s) if imu.interval_s > 0 else 0.01
        self.counts: dict[str, int] = {}
        self.used_segments: set[int] = set()
        self.distance_m = 0.0
        self._t_prev: float | None = None
        self._still_prev: dict[int, float] = {}

    # ---- the state augmentation and the schedule
    @property
    def blocks(self) -> tuple[str, ...]:
        """The land-vehicle state blocks of the run (:data:`bins500_graph.filter.state.AIDING_BLOCKS`)."""
        out = []
        if self.nhc_on and self.st.nhc.mount_states:
            out.append("mount")
        if self.odo_on and self.st.odometer.scale_state:
            out.append("odo")
        if self.lever_states:
            out.append("lever")
        return tuple(out)

    def schedule(self, gnss_t: np.ndarray, gnss_idx: np.ndarray, t_from: float, t_end: float) -> Epochs:
        """The run's epochs after ``t_from`` [s]: the GNSS fixes ``gnss_idx`` (their times ``gnss_t[gnss_idx]``)
        and the land-vehicle aiding epochs up to ``t_end``."""
        parts = [(np.asarray(gnss_t, float)[gnss_idx], KIND_GNSS, gnss_idx)]
        if self.nhc_on:
            t_nhc = regular_times(t_from, t_end, self.st.nhc.rate_hz)
            parts.append((t_nhc, KIND_NHC, np.full(len(t_nhc), -1)))
        if self.odo_on:
            sel = np.flatnonzero((self.odo_t > t_from) & (self.odo_t <= t_end) & np.isfinite(self.odo_speed))
            if len(sel) > 1 and self.st.odometer.rate_hz > 0:
                step = max(1, int(round(1.0 / (self.st.odometer.rate_hz * float(np.median(np.diff(self.odo_t[sel])))))))
                sel = sel[::step]
            parts.append((self.odo_t[sel], KIND_ODOMETER, sel))
        if self.still_on:
            for j, (a, b) in enumerate(self.segments):
                t_s = regular_times(max(a, t_from), min(b, t_end), self.st.standstill.rate_hz)
                parts.append((t_s, KIND_STANDSTILL, np.full(len(t_s), j)))
        return merge_epochs(parts)

    # ---- helpers
    def _count(self, key: str) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1

    def _vehicle_velocity(self, model: ErrorModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The model's IMU velocity in vehicle axes (3,), ``R_vb`` in force and ``R_nb``."""
        nav = model.nav_ned()
        R_nb = quat_to_R(nav[NAV_Q])
        R_vb = model.comp.R_vb(self.R_vb)
        return R_vb @ (R_nb.T @ nav[NAV_VEL]), R_vb, R_nb

    def _rate(self, model: ErrorModel, span_s: float) -> tuple[np.ndarray, float]:
        return model.mean_rate_ib_b(max(int(round(span_s / self.interval_s)), 1))

    def _advance_distance(self, model: ErrorModel, t_s: float) -> None:
        if self._t_prev is not None:
            self.distance_m += model.speed_mps * max(t_s - self._t_prev, 0.0)
        self._t_prev = t_s

    # ---- the measurements
    def apply(self, kind: int, index: int, model: ErrorModel, updater: RobustUpdater, monitor: ConsistencyMonitor,
              recorder: Recorder, t_s: float, use_robust: bool, clock: ClockSensitivity | None) -> None:
        """The updates of one aiding epoch of ``kind`` (``KIND_NHC``, ``KIND_ODOMETER``, ``KIND_STANDSTILL``)."""
        self._advance_distance(model, t_s)
        if kind == KIND_NHC:
            self.nhc(model, updater, monitor, recorder, t_s, use_robust, clock)
        elif kind == KIND_ODOMETER:
            self.odometer(index, model, updater, monitor, recorder, t_s, use_robust, clock)
        elif kind == KIND_STANDSTILL:
            self.standstill(index, model, updater, monitor, recorder, t_s, use_robust, clock)

    def nhc(self, model, updater, monitor, recorder, t_s, use_robust, clock) -> bool:
        """The non-holonomic constraint at ``t_s`` after the physical gates; returns whether it was used."""
        n = self.st.nhc
        v_v, R_vb, _ = self._vehicle_velocity(model)
        omega_b, _ = self._rate(model, RATE_WINDOW_S)
        omega_v = R_vb @ omega_b
        v_fwd = float(v_v[0])
        gate = None
        if abs(v_fwd) < n.min_speed_mps:
            gate = "slow"
        elif v_fwd < 0.0 and n.reject_reversing:
            gate = "reversing"
        elif self.distance_m < n.min_distance_m:
            gate = "first_metres"
        elif abs(omega_v[2]) > n.max_yaw_rate_rps:
            gate = "yaw_rate"
        elif abs(v_fwd * omega_v[2]) > n.max_lateral_accel_mps2:
            gate = "lateral_accel"
        if gate is not None:
            self._count(f"nhc_gated_{gate}")
            return False
        sd = np.array([n.sd_lateral_mps, n.sd_vertical_mps]) * n.sd_scale(1.0 / n.rate_hz)
        if not self.ref_known and not self.lever_states:
            sd = np.hypot(sd, float(np.linalg.norm(omega_b)) * n.unknown_ref_lever_m)
        used = update(model, updater, monitor, recorder, t_s, NonHolonomic(self.R_vb, self.lever_b, omega_b, sd),
                      use_robust, clock)
        self._count("nhc_used" if used else "nhc_rejected")
        return used

    def odometer(self, i: int, model, updater, monitor, recorder, t_s, use_robust, clock) -> bool:
        """The wheel speed of odometer sample ``i``."""
        omega_b, _ = self._rate(model, RATE_WINDOW_S)
        obs = OdometerSpeed(float(self.odo_speed[i]), float(self.odo_sd[i]), self.R_vb, self.lever_b, omega_b)
        used = update(model, updater, monitor, recorder, t_s, obs, use_robust, clock)
        self._count("odometer_used" if used else "odometer_rejected")
        return used

    def standstill(self, j: int, model, updater, monitor, recorder, t_s, use_robust, clock) -> bool:
        """Zero velocity and zero angular rate in standstill segment ``j``."""
        z = self.st.standstill
        sd_speed = float(np.sqrt(max(np.trace(model.P_ned[3:6, 3:6]), 0.0)))
        if model.speed_mps > z.max_speed_mps + 3.0 * sd_speed:
            self._count("standstill_gated_moving")
            return False
        used = update(model, updater, monitor, recorder, t_s, ZeroVelocity(z.zupt_sd_mps), use_robust, clock)
        self._count("zupt_used" if used else "zupt_rejected")
        if used:
            self.used_segments.add(int(j))
        if z.zaru:
            a, _ = self.segments[j]
            span = t_s - max(self._still_prev.get(j, a), a)
            omega_b, T = self._rate(model, max(span, self.interval_s))
            if T > 0:
                sd = float(np.hypot(self.st.drift.gyro_arw_rad_rts / np.sqrt(T), z.zaru_sd_floor_rps))
                ok = update(model, updater, monitor, recorder, t_s, ZeroAngularRate(omega_b, sd), use_robust, clock)
                self._count("zaru_used" if ok else "zaru_rejected")
        self._still_prev[j] = t_s
        return used

    # ---- the protocol's snapshots (filter.driver.ForwardRun)
    def mutable(self) -> tuple:
        """What the updates change (counts, used standstills, distance travelled, last epoch times)."""
        return self.counts, self.used_segments, self.distance_m, self._t_prev, self._still_prev

    def restore(self, values: tuple) -> None:
        """Return to :meth:`mutable`'s ``values``."""
        self.counts, self.used_segments, self.distance_m, self._t_prev, self._still_prev = values

    # ---- what the run reports
    def used_standstills(self) -> np.ndarray:
        """(k, 2) [s]: the standstill segments that gave an accepted zero-velocity update."""
        idx = sorted(self.used_segments)
        return self.segments[idx] if idx else np.zeros((0, 2))

    def info(self) -> dict:
        """``info["land_aiding"]``: what was on and the update counts."""
        return {"vehicle": self.vehicle, "nhc": self.nhc_on, "odometer": self.odo_on, "standstill": self.still_on,
                "reference_point_known": self.ref_known, "reference_point_estimated": bool(self.lever_states),
                "lever_imu_to_vehicle_ref_b_m": self.lever_b.tolist(),
                "state_blocks": list(self.blocks), "standstills_detected": int(len(self.segments)),
                "standstills_used": int(len(self.used_segments)), "counts": dict(sorted(self.counts.items()))}
