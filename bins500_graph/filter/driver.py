"""The forward driver: the cyclogram of a forward run, once, for every error model.

1. prologue: settings (:class:`~bins500_graph.config.filter.FilterSettings`), calibration, the clean
   IMU (:func:`~bins500_graph.prefilter.stage.clean_imu`), the GNSS inputs, the sensor prior;
2. initialisation (:func:`bins500_graph.filter.initialise.initialise`): from truth, static coarse and
   fine alignment (with the heading re-initialisation where the model has it), or in motion;
3. navigation: at each GNSS epoch the model runs to the last IMU sample before it, across the IMU
   gaps on the way (:class:`~bins500_graph.filter.gaps.GapCrossing`), and takes the position (lever
   arm) and velocity (lever arm x angular rate) updates (:func:`~bins500_graph.filter.update.update`),
   the clock diagnostic (:mod:`~bins500_graph.filter.clock`) following along; then on to the end;
4. the mode table and the result (:mod:`bins500_graph.filter.assemble`).

:class:`ForwardRun` holds one run between these steps: :meth:`~ForwardRun.navigate` stops after the
epochs up to a time, :meth:`~ForwardRun.snapshot` and :meth:`~ForwardRun.restore` return to that
point with another GNSS mask.  A masked run is the unmasked one up to its first masked epoch, so the
outage protocol (:func:`run_patterns`) runs each pattern from a snapshot of the aided run taken there,
not from ``t = 0`` (the result is the same as a run from the start: ``tests/test_forward_filter.py``).

The error models are plug-ins behind :mod:`bins500_graph.filter.protocol`, registered in
:data:`ERROR_MODELS` under the names of the ``filter.model`` key.

The state set, drift model, noise, gates and rates come from the ``filter`` configuration section
(``bins500_graph/data/config/filter.yaml``); the strapdown integration method from ``strapdown``.

References
----------
Groves, P. D. (2013), sections 14.2-14.4 (INS/GNSS integration, lever arm eqs. 14.119-14.124).
Titterton, D., Weston, J. (2004), ch. 12-13.
Chernodarov et al., the BINS-500 paper, observations (1)-(5) and the cyclogram.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import time
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from bins500_graph.base import progress
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import Recording
from bins500_graph.calibration.file import calibration_for
from bins500_graph.calibration.model import Calibration
from bins500_graph.config.filter import FilterSettings
from bins500_graph.filter.aiding import KIND_GNSS, LandAiding
from bins500_graph.filter.assemble import EpochLog, assemble, navigation_modes
from bins500_graph.filter.clock import ClockSensitivity
from bins500_graph.filter.ekf import ConsistencyMonitor, RobustUpdater
from bins500_graph.filter.gaps import GapCrossing
from bins500_graph.filter.initialise import initialise
from bins500_graph.filter.inputs import RunContext, gnss_inputs, imu_arrays, imu_for_run, velocity_at_epoch
from bins500_graph.filter.phi.model import PhiModel
from bins500_graph.filter.protocol import ErrorModel, GnssPosition, GnssVelocity
from bins500_graph.filter.recovery import Protection, check_finite
from bins500_graph.filter.result import ForwardResult
from bins500_graph.filter.sensors import sensor_prior_sd
from bins500_graph.filter.update import Recorder, update
from bins500_graph.filter.wander17.model import Wander17Model
from bins500_graph.prefilter.stage import CleanImu
from bins500_graph.prefilter.velocity_window import vel_window_s

log = logging.getLogger(__name__)

#: the error models by their ``filter.model`` name
ERROR_MODELS: dict[str, type] = {PhiModel.name: PhiModel, Wander17Model.name: Wander17Model}


def model_class(name: str) -> type:
    """The error-model class registered as ``name``."""
    if name not in ERROR_MODELS:
        raise Bins500Error(f"filter.model {name!r} unknown; known: {sorted(ERROR_MODELS)}")
    return ERROR_MODELS[name]


def run(rec: Recording, config: Mapping[str, Any] | None, calibration: Calibration | None = None, *,
        gnss_mask: np.ndarray | None = None, init: str | None = None, imu: CleanImu | None = None) -> ForwardResult:
    """The forward run of :func:`bins500_graph.filter.forward.run_forward` (same parameters)."""
    fr = ForwardRun(rec, config, calibration, gnss_mask=gnss_mask, init=init, imu=imu)
    span = float(fr.model.t[-1] - fr.model.t[0])
    with progress.task("forward filter [s]", total=span) as bar:  # in recording seconds
        fr.navigate(bar=bar)
        result = fr.finish()
        bar.advance(span - bar.done)
    return result


@dataclass
class NavState:
    """The collectors of the navigation step: epoch log, used epochs, clock diagnostic, the gap walk, the
    protection (non-finite state, lock-out of the aiding: ``filter.recovery``) and the position ``next`` in
    the epochs after ``t_updates_from`` still to process."""

    epochs: EpochLog
    used_times: list
    clock: ClockSensitivity
    gaps: GapCrossing
    protection: Protection
    next: int = 0
    #: the sample count an aiding epoch brought the model to (-1: the last epoch was a GNSS one); a GNSS epoch
    #: on that same IMU sample is still taken (an aiding epoch a fraction of a sample before a fix must not
    #: drop the fix: at 2 Hz constraint epochs and 1 Hz fixes a slow clock drift put every fix behind one)
    aiding_k: int = -1

    @classmethod
    def start(cls, model: ErrorModel, ctx: RunContext, updater: RobustUpdater, t_nav_start: float) -> "NavState":
        clock = ClockSensitivity(model.n, t_nav_start)
        return cls(EpochLog(), [], clock, GapCrossing(ctx.imu.gaps(), model.k, ctx.info),
                   Protection(model, ctx, updater, clock))


class ForwardRun:
    """One forward run between its steps (module docstring): made = prologue and initialisation done."""

    def __init__(self, rec: Recording, config: Mapping[str, Any] | None, calibration: Calibration | None = None, *,
                 gnss_mask: np.ndarray | None = None, init: str | None = None, imu: CleanImu | None = None):
        if init not in (None, "truth"):
            raise Bins500Error(f"init must be None or 'truth', got {init!r}")
        self.clock0 = time.perf_counter()
        st = FilterSettings.from_config(config)
        cls = model_class(st.error_model)
        cal = calibration_for(rec, calibration)
        imu, pre_info = imu_for_run(rec, cal, config, imu)
        self.clock_pre = time.perf_counter()
        t, dt, dth, dv = imu_arrays(imu)
        land = LandAiding(rec, st, imu)
        model: ErrorModel = cls.for_run(st, t, dt, dth, dv, land.blocks)
        info: dict[str, Any] = {"model": model.name, "state_set": model.layout.name, "n_states": model.n,
                                "state_labels": list(model.layout.labels), "strapdown_method": st.strapdown_method,
                                "calibration_serial": cal.unit_serial, **pre_info,
                                "covariance_step_samples": model.cov_every, "output_step_samples": model.out_every}
        installation = rec.meta.installation
        self.gnss_all = gnss_inputs(rec.gnss, None, st.gnss)  # a mask only narrows ``usable``
        ctx = RunContext(rec=rec, settings=st, gnss=self._masked_inputs(gnss_mask),
                         lever_b=np.asarray(installation.lever_imu_to_ant_b, float),
                         R_vb=np.asarray(installation.R_vb, float),
                         sensor_sd=sensor_prior_sd(model.ned_layout, st.prior, cal, st.nhc.mount_sd_rad,
                                                   st.odometer.scale_sd, st.nhc.unknown_ref_lever_m), t_start=float(t[0] - dt[0]),
                         recorder=Recorder(), info=info, imu=imu)
        robust = st.robust
        monitor = ConsistencyMonitor(robust.monitor_window, robust.monitor_threshold)

        def aligner_for(m: ErrorModel) -> ErrorModel:
            if m.in_motion_alignment_by is None:
                return m
            return model_class(m.in_motion_alignment_by).for_run(st, t, dt, dth, dv, land.blocks)

        self.t_nav_start, self.t_updates_from = initialise(model, ctx, init, aligner_for)
        self.updater = RobustUpdater(robust.gate_inflate_prob, robust.gate_reject_prob,
                                     (model.sd0 * robust.sd_min_fraction) ** 2, model.variance_bounds(robust),
                                     robust.max_consecutive_rejections)
        self.rec, self.imu, self.model, self.ctx, self.monitor, self.land = rec, imu, model, ctx, monitor, land
        self.config, self.calibration = config, cal
        self.state = NavState.start(model, ctx, self.updater, self.t_nav_start)

    def _masked_inputs(self, gnss_mask: np.ndarray | None):
        if gnss_mask is None:
            return self.gnss_all
        gnss_mask = np.asarray(gnss_mask, bool)
        if gnss_mask.shape != (len(self.gnss_all.t_s),):
            raise Bins500Error(f"gnss_mask has shape {gnss_mask.shape}, expected ({len(self.gnss_all.t_s)},)")
        return dataclasses.replace(self.gnss_all, usable=self.gnss_all.usable & gnss_mask)

    def navigate(self, until_s: float | None = None, bar: progress.Task | None = None) -> None:
        """Process the GNSS epochs up to ``until_s`` [s] (all when None); ``bar`` as in :func:`navigate`."""
        navigate(self.model, self.ctx, self.updater, self.monitor, self.t_nav_start, self.t_updates_from,
                 state=self.state, until_s=until_s, bar=bar, land=self.land)

    def snapshot(self) -> dict:
        """Where the run stands (model, updater, monitor, collectors, context); see :meth:`restore`."""
        st, ctx = self.state, self.ctx
        pr = st.protection
        return {"model": self.model.snapshot(), "small": copy.deepcopy(
                    (self.updater, self.monitor, st.clock.sig, st.clock.t_prev, st.gaps.p, st.next, st.aiding_k,
                     ctx.info, ctx.modes, self.model.F)),
                "protection": copy.deepcopy((pr.n_seen, pr.runs, pr.n_reinit, pr.good, pr.good_t)),
                "land": copy.deepcopy(self.land.mutable()),
                "n_clock": len(st.clock.rows), "n_used": len(st.used_times), "n_innov": len(ctx.recorder.innov),
                "n_epochs": len(st.epochs.t)}

    def restore(self, snap: dict, gnss_mask: np.ndarray | None = None) -> None:
        """Return to ``snap`` and go on with ``gnss_mask`` (which must keep every epoch processed so far)."""
        self.model.restore(snap["model"])
        st, ctx = self.state, self.ctx
        (self.updater, self.monitor, st.clock.sig, st.clock.t_prev, st.gaps.p, st.next, st.aiding_k, info,
         ctx.modes, self.model.F) = copy.deepcopy(snap["small"])
        ctx.info.clear()
        ctx.info.update(info)
        st.gaps.info = ctx.info
        pr = st.protection
        pr.n_seen, pr.runs, pr.n_reinit, pr.good, pr.good_t = copy.deepcopy(snap["protection"])
        self.land.restore(copy.deepcopy(snap["land"]))
        pr.updater = self.updater
        pr.events = ctx.info.setdefault("reinit", [])
        del st.clock.rows[snap["n_clock"]:]
        del st.used_times[snap["n_used"]:]
        del ctx.recorder.innov[snap["n_innov"]:]
        for name in ("t", "nav", "sd", "used", "cov"):
            del getattr(st.epochs, name)[snap["n_epochs"]:]
        ctx.gnss = self._masked_inputs(gnss_mask)

    def run_aided(self, snapshot_times_s,
                  bar: progress.Task | None = None) -> tuple[ForwardResult, dict[float, dict | None]]:
        """Navigate the whole drive with every fix, stopping at each of ``snapshot_times_s`` [s] for a
        :meth:`snapshot` (None for a time at or before the first GNSS update: nothing to skip there).

        Returns the aided result and ``{time: snapshot}``.
        """
        snaps: dict[float, dict | None] = {}
        for t_s in sorted(set(float(t) for t in snapshot_times_s)):
            if t_s <= self.t_updates_from:
                snaps[t_s] = None
                continue
            self.navigate(until_s=t_s, bar=bar)
            snaps[t_s] = self.snapshot()
        self.navigate(bar=bar)
        return self.finish(), snaps

    def run_pattern(self, snap: dict | None, gnss_mask: np.ndarray) -> ForwardResult:
        """The run with ``gnss_mask`` from ``snap`` of :meth:`run_aided` (every epoch up to the snapshot kept
        by the mask); the result is that of a run from the start with the mask.

        Restoring truncates the collectors and output rows to the snapshot, so the patterns of one
        ``ForwardRun`` must go in the order of *decreasing* snapshot time (no snapshot restored after an
        earlier one).  ``snap`` None: a run from the start.
        """
        if snap is None:
            return run(self.rec, self.config, self.calibration, gnss_mask=gnss_mask, imu=self.imu)
        self.restore(snap, gnss_mask)
        self.navigate()
        return self.finish()

    def finish(self) -> ForwardResult:
        """Propagate to the last sample and assemble the result (the run can be restored afterwards)."""
        model, ctx, st = self.model, self.ctx, self.ctx.settings
        t = model.t
        model.run_to(len(t))
        mode_df = navigation_modes(list(ctx.modes), self.t_nav_start, self.state.used_times, float(t[-1]),
                                   st.gnss.max_gap_s)
        clock_filter = time.perf_counter()
        ctx.info["land_aiding"] = self.land.info()
        if ctx.info.get("gnss_epochs_skipped"):
            log.warning("forward filter: %d GNSS fixes fell on the IMU sample of an earlier fix and were not used",
                        ctx.info["gnss_epochs_skipped"])
        result = assemble(model, self.rec, self.imu, mode_df, ctx.recorder, self.state.epochs, ctx.info,
                          self.t_nav_start, self.monitor, self.state.clock.rows, self.land.used_standstills())
        check_finite(result.trajectory, self.t_nav_start)
        if model.layout.labels != model.ned_layout.labels:
            result.info["state_labels_phi_equivalent"] = list(model.ned_layout.labels)
        result.info["timing_s"] = {"prefilter": self.clock_pre - self.clock0, "filter": clock_filter - self.clock_pre,
                                   "assemble": time.perf_counter() - clock_filter}
        return result


def run_patterns(rec: Recording, config: Mapping[str, Any] | None, calibration: Calibration | None,
                 patterns: list[tuple[np.ndarray, float]], *, imu: CleanImu | None = None) -> list[ForwardResult]:
    """The aided run and one run per GNSS mask ``(gnss_mask, t_first_s)``, each from a snapshot of the
    aided run (:meth:`ForwardRun.run_aided`, :meth:`ForwardRun.run_pattern`); returns ``[aided, *patterns]``
    with the results of ``run(..., gnss_mask=mask)``."""
    fr = ForwardRun(rec, config, calibration, imu=imu)
    span = float(fr.model.t[-1] - fr.model.t[0])
    with progress.task("forward filter [s]", total=span) as bar:  # the aided run, in recording seconds
        base, snaps = fr.run_aided([t for _, t in patterns], bar=bar)
        bar.advance(span - bar.done)
    out: dict[int, ForwardResult] = {}
    for j in sorted(range(len(patterns)), key=lambda j: -patterns[j][1]):
        out[j] = fr.run_pattern(snaps[float(patterns[j][1])], patterns[j][0])
    return [base] + [out[j] for j in range(len(patterns))]


def navigate(model: ErrorModel, ctx: RunContext, updater: RobustUpdater, monitor: ConsistencyMonitor,
             t_nav_start: float, t_updates_from: float, *, state: NavState | None = None,
             until_s: float | None = None, bar: progress.Task | None = None,
             land: LandAiding | None = None) -> NavState:
    """The GNSS epochs after ``t_updates_from``: IMU gaps, propagation, position and velocity updates.

    Goes on from ``state`` (a new one when None) and stops before the first epoch after ``until_s``;
    returns the state: the epoch log, the times of the epochs whose update was used, the clock
    diagnostic.  The epochs are the GNSS fixes and, with ``land``, the land-vehicle aiding epochs
    (:meth:`LandAiding.schedule`).  ``bar``: advanced in recording seconds, at most about 200 times a run (per epoch, never
    per sample)."""
    t, g, st = model.t, ctx.gnss, ctx.settings
    gs = st.gnss
    window_s = vel_window_s(gs.vel_window_s, ctx.rec.meta.installation)
    if state is None:
        state = NavState.start(model, ctx, updater, t_nav_start)
    epochs, used_times, clock, gaps = state.epochs, state.used_times, state.clock, state.gaps
    protection = state.protection
    nav_idx = np.flatnonzero(g.t_s > t_updates_from) if len(g) else np.zeros(0, int)
    use_robust = st.robust.enabled
    shown = progress.active() and bar is not None
    step_s = max((float(t[-1]) - float(t[0])) / 200.0, 1e-9) if shown else np.inf
    # the same schedule on every call (a GNSS mask only narrows ``usable``): ``state.next`` indexes it
    sched = land.schedule(g.t_s, nav_idx, t_updates_from, float(t[-1])) if land is not None else None
    kinds = sched.kind if sched is not None else np.zeros(len(nav_idx), np.int64)
    indices = sched.index if sched is not None else nav_idx
    times = sched.t_s if sched is not None else g.t_s[nav_idx]
    while state.next < len(indices):
        kind, gi, tg = kinds[state.next], indices[state.next], times[state.next]
        if until_s is not None and tg > until_s:
            return state
        state.next += 1
        if kind != KIND_GNSS:  # an aiding epoch at the sample a previous epoch reached is still taken
            i1 = int(np.searchsorted(t, tg, side="right"))
            if i1 < model.k or i1 == 0:
                continue
            if i1 > model.k:
                gaps.cross_before(model, i1)
                model.run_to(i1)
            if model.k >= len(t) and tg > t[-1]:
                break
            clock.propagate(model.F, float(tg))
            land.apply(int(kind), int(gi), model, updater, monitor, ctx.recorder, float(tg), use_robust, clock)
            state.aiding_k = model.k
            continue
        i1 = int(np.searchsorted(t, tg, side="right"))
        if i1 < model.k or (i1 == model.k and state.aiding_k != model.k):
            # behind the model, or a second fix on the sample of the last one: counted, never silent
            ctx.info["gnss_epochs_skipped"] = ctx.info.get("gnss_epochs_skipped", 0) + 1
            continue
        state.aiding_k = -1
        gaps.cross_before(model, i1)  # IMU gaps before this epoch: widen P across each
        model.run_to(i1)
        if model.k >= len(t) and tg > t[-1]:
            break
        if protection.after_propagation(gi):
            continue
        clock.propagate(model.F, float(tg))  # F: the continuous-time F of the last covariance chunk
        used = False
        if g.usable[gi]:
            if gs.use_position:
                sd_pos = np.maximum(g.sd_pos_n[gi] * gs.pos_sd_scale, gs.pos_sd_floor_m)
                fix = GnssPosition(g.lat[gi], g.lon[gi], g.h[gi], sd_pos, tg, ctx.lever_b)
                used |= update(model, updater, monitor, ctx.recorder, tg, fix, use_robust, clock)
            if gs.use_velocity and np.all(np.isfinite(g.vel_n[gi])):
                sd_vel = g.sd_vel_n[gi] * gs.vel_sd_scale  # finite: missing sigmas took the defaults (inputs)
                vel = velocity_at_epoch(model, tg, g.vel_n[gi], window_s)  # a window mean: at the epoch
                fix = GnssVelocity(vel, np.maximum(sd_vel, gs.vel_sd_floor_mps), g.acc_n[gi], ctx.lever_b)
                used |= update(model, updater, monitor, ctx.recorder, tg, fix, use_robust, clock)
        protection.after_updates(gi)
        if used:
            used_times.append(tg)
        epochs.record(t[model.k - 1], model, used)
        if shown and tg - (float(t[0]) + bar.done) >= step_s:
            bar.advance(float(tg) - float(t[0]) - bar.done)
    state.next = len(indices)
    return state
