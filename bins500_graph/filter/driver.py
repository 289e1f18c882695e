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

import time
from typing import Any, Mapping

import numpy as np

from bins500_graph.base import progress
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import Recording
from bins500_graph.calibration.file import calibration_for
from bins500_graph.calibration.model import Calibration
from bins500_graph.config.filter import FilterSettings
from bins500_graph.filter.assemble import EpochLog, assemble, navigation_modes
from bins500_graph.filter.clock import ClockSensitivity
from bins500_graph.filter.ekf import ConsistencyMonitor, RobustUpdater
from bins500_graph.filter.gaps import GapCrossing
from bins500_graph.filter.initialise import initialise
from bins500_graph.filter.inputs import RunContext, gnss_inputs, imu_arrays, imu_for_run
from bins500_graph.filter.phi.model import PhiModel
from bins500_graph.filter.protocol import ErrorModel, GnssPosition, GnssVelocity
from bins500_graph.filter.recovery import Protection, check_finite
from bins500_graph.filter.result import ForwardResult
from bins500_graph.filter.sensors import sensor_prior_sd
from bins500_graph.filter.update import Recorder, update
from bins500_graph.filter.wander17.model import Wander17Model
from bins500_graph.prefilter.stage import CleanImu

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
    if init not in (None, "truth"):
        raise Bins500Error(f"init must be None or 'truth', got {init!r}")
    clock0 = time.perf_counter()
    st = FilterSettings.from_config(config)
    cls = model_class(st.error_model)
    cal = calibration_for(rec, calibration)
    imu, pre_info = imu_for_run(rec, cal, config, imu)
    clock_pre = time.perf_counter()
    t, dt, dth, dv = imu_arrays(imu)
    model: ErrorModel = cls.for_run(st, t, dt, dth, dv)
    info: dict[str, Any] = {"model": model.name, "state_set": model.layout.name, "n_states": model.n,
                            "state_labels": list(model.layout.labels), "strapdown_method": st.strapdown_method,
                            "calibration_serial": cal.unit_serial, **pre_info,
                            "covariance_step_samples": model.cov_every, "output_step_samples": model.out_every}
    installation = rec.meta.installation
    ctx = RunContext(rec=rec, settings=st, gnss=gnss_inputs(rec.gnss, gnss_mask, st.gnss),
                     lever_b=np.asarray(installation.lever_imu_to_ant_b, float),
                     R_vb=np.asarray(installation.R_vb, float),
                     sensor_sd=sensor_prior_sd(model.ned_layout, st.prior, cal), t_start=float(t[0] - dt[0]),
                     recorder=Recorder(), info=info, imu=imu)
    robust = st.robust
    monitor = ConsistencyMonitor(robust.monitor_window, robust.monitor_threshold)

    def aligner_for(m: ErrorModel) -> ErrorModel:
        if m.in_motion_alignment_by is None:
            return m
        return model_class(m.in_motion_alignment_by).for_run(st, t, dt, dth, dv)

    t_nav_start, t_updates_from = initialise(model, ctx, init, aligner_for)
    updater = RobustUpdater(robust.gate_inflate_prob, robust.gate_reject_prob,
                            (model.sd0 * robust.sd_min_fraction) ** 2, model.variance_bounds(robust),
                            robust.max_consecutive_rejections)
    with progress.task("forward filter [s]", total=float(t[-1] - t[0])) as bar:  # in recording seconds
        epochs, used_times, clock = navigate(model, ctx, updater, monitor, t_nav_start, t_updates_from, bar)
        model.run_to(len(t))
        bar.advance(float(t[-1] - t[0]) - bar.done)
    mode_df = navigation_modes(ctx.modes, t_nav_start, used_times, float(t[-1]), st.gnss.max_gap_s)
    clock_filter = time.perf_counter()
    result = assemble(model, rec, imu, mode_df, ctx.recorder, epochs, info, t_nav_start, monitor, clock.rows)
    check_finite(result.trajectory, t_nav_start)
    if model.layout.labels != model.ned_layout.labels:
        result.info["state_labels_phi_equivalent"] = list(model.ned_layout.labels)
    result.info["timing_s"] = {"prefilter": clock_pre - clock0, "filter": clock_filter - clock_pre,
                               "assemble": time.perf_counter() - clock_filter}
    return result


def navigate(model: ErrorModel, ctx: RunContext, updater: RobustUpdater, monitor: ConsistencyMonitor,
             t_nav_start: float, t_updates_from: float,
             bar: progress.Task | None = None) -> tuple[EpochLog, list[float], ClockSensitivity]:
    """The GNSS epochs after ``t_updates_from``: IMU gaps, propagation, position and velocity updates.

    ``bar``: advanced in recording seconds, at most about 200 times a run (per epoch, never per sample).
    Returns the epoch log, the times of the epochs whose update was used and the clock diagnostic."""
    t, g, st = model.t, ctx.gnss, ctx.settings
    gs = st.gnss
    epochs, used_times = EpochLog(), []
    nav_idx = np.flatnonzero(g.t_s > t_updates_from) if len(g) else np.zeros(0, int)
    use_robust = st.robust.enabled
    clock = ClockSensitivity(model.n, t_nav_start)
    gaps = GapCrossing(ctx.imu.gaps(), model.k, ctx.info)
    protection = Protection(model, ctx, updater, clock)  # non-finite state, lock-out of the aiding
    shown = progress.active() and bar is not None
    step_s = max((float(t[-1]) - float(t[0])) / 200.0, 1e-9) if shown else np.inf
    t_shown = float(t[0])
    for gi in nav_idx:
        tg = g.t_s[gi]
        i1 = int(np.searchsorted(t, tg, side="right"))
        if i1 <= model.k:
            continue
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
                fix = GnssVelocity(g.vel_n[gi], np.maximum(sd_vel, gs.vel_sd_floor_mps), g.acc_n[gi], ctx.lever_b)
                used |= update(model, updater, monitor, ctx.recorder, tg, fix, use_robust, clock)
        protection.after_updates(gi)
        if used:
            used_times.append(tg)
        epochs.record(t[model.k - 1], model, used)
        if tg - t_shown >= step_s:
            bar.advance(float(tg) - t_shown)
            t_shown = float(tg)
    return epochs, used_times, clock
