"""The start of a forward run, written once for every error model: from truth, static alignment
(coarse, then fine), in-motion alignment, and the heading re-initialisation from the GNSS course.

Cyclogram (the BINS-500 paper, section 2; the mathematics in :mod:`bins500_graph.filter.alignment`):

``coarse``
    analytic levelling and gyrocompassing over ``[t0, t0 + coarse_s]``;
``fine``
    ``[coarse_s, fine_s]``: the error-state filter at standstill with the zero-velocity (3),
    known-position (2) and Earth-rate (1) observations every ``fine_update_interval_s``; it estimates
    the attitude errors and residual drifts;
``in_motion_alignment``
    drives without a long standstill: levelling on a short standstill (where the sensor prior is
    also checked against it) or on the mean specific force while moving, heading initialised from
    the first GNSS course over ground known to ``in_motion_course_sd_max_rad`` (the minimum speed
    follows from the velocity sigma), with the course sigma plus the vehicle's heading-minus-course
    sigma (land: sideslip and mounting; pedestrian or unknown: wide).  A model whose
    ``in_motion_alignment_by`` names another model takes that model's alignment over
    (:meth:`~bins500_graph.filter.model_base.ModelBase.take_over`);
heading re-initialisation (capability ``reinit_heading_from_course``)
    after a static alignment whose heading sigma exceeds ``in_motion_heading_sd_rad`` (near the poles
    gyrocompassing works on ``Omega cos(lat)``), :func:`reinit_heading_from_course`.

Every step talks to the model through the protocol (:mod:`bins500_graph.filter.protocol`): the NED
state and covariance (``set_from_ned``, ``nav_ned``, ``P_ned``), the measurement kinds of
:func:`~bins500_graph.filter.update.update`, snapshots.

References
----------
Titterton, D., Weston, J. (2004), ch. 10 (initial alignment).
Groves, P. D. (2013), section 14.4 (initialisation and alignment).
Chernodarov et al., the BINS-500 paper, observations (1)-(3) and the cyclogram.
"""

from __future__ import annotations

import logging
from typing import Callable

import numpy as np

from bins500_graph.base import earth
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.transform import R_to_quat, R_to_rpy, quat_to_R, rpy_to_quat, wrap_angle
from bins500_graph.base.units import DPH_TO_RPS, MG_TO_MPS2
from bins500_graph.filter import alignment as al
from bins500_graph.filter.ekf import ConsistencyMonitor, RobustUpdater
from bins500_graph.filter.inputs import RunContext, alignment_point
from bins500_graph.filter.kernels import ACC_T
from bins500_graph.filter.protocol import EarthRate, ErrorModel, KnownPosition, ZeroVelocity
from bins500_graph.filter.state import ATT_DOWN, NAV_ERROR_SIZE
from bins500_graph.filter.update import update
from bins500_graph.strapdown.ned import NAV_LAT, NAV_Q

log = logging.getLogger(__name__)

#: a standstill's mean rate or |f| - g this many sigmas beyond the sensor prior says the prior is wrong
PRIOR_CHECK_SIGMA = 5.0


def initial_P(nav_sd: np.ndarray, sensor_sd: np.ndarray) -> np.ndarray:
    """Diagonal covariance in the NED coordinates: navigation sigmas ``nav_sd`` (9,), sensor sigmas
    from ``sensor_sd`` (n_ned,)."""
    sd = sensor_sd.copy()
    sd[:NAV_ERROR_SIZE] = nav_sd
    return np.diag(sd ** 2)


def sensor_jacobians(lay, omega_b: np.ndarray, f_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Derivatives (3, n) of the compensated rate and specific force by the error state of layout
    ``lay`` at the mean rate ``omega_b`` and specific force ``f_b`` (the model of
    :mod:`bins500_graph.filter.sensors`: bias, ``diag(u) s``, ``e_i u_j m_ij``)."""
    J_w, J_f = np.zeros((3, lay.size)), np.zeros((3, lay.size))
    for J, u, b, s, m, pairs in ((J_w, omega_b, "bg", "sg", "mg", lay.mg_pairs),
                                 (J_f, f_b, "ba", "sa", "ma", lay.ma_pairs)):
        J[:, lay[b]] = np.eye(3)
        if lay.has(s):
            J[:, lay[s]] = np.diag(u)
        if lay.has(m):
            for k, (i, j) in enumerate(pairs):
                J[i, lay.start(m) + k] = u[j]
    return J_w, J_f


def coarse_covariance(lay, ca, point: np.ndarray, nav_sd: np.ndarray, sensor_sd: np.ndarray) -> np.ndarray:
    """Initial covariance after a coarse alignment: the attitude error is ``A x + w``
    (:func:`~bins500_graph.filter.alignment.coarse_attitude_sensitivity`), correlated with the sensor
    errors ``x`` as the alignment makes it; ``w`` has the sigmas ``nav_sd[6:9]``, the rest of
    ``nav_sd`` and ``sensor_sd`` are independent sigmas."""
    J_w, J_f = sensor_jacobians(lay, ca.omega_b, ca.f_b)
    M = np.eye(lay.size)
    M[lay["att"], NAV_ERROR_SIZE:] = al.coarse_attitude_sensitivity(ca, point[0], point[2], J_w, J_f)[:, NAV_ERROR_SIZE:]
    P = M @ initial_P(nav_sd, sensor_sd) @ M.T
    return 0.5 * (P + P.T)


def initialise(model: ErrorModel, ctx: RunContext, init: str | None,
               aligner_for: Callable[[ErrorModel], ErrorModel]) -> tuple[float, float]:
    """Start ``model``: from truth (``init="truth"``), by static alignment (a fine standstill of at least
    ``min_static_fine_s``) or in motion (on the model ``aligner_for(model)`` returns, then taken over).

    Returns ``(t_nav_start, t_updates_from)`` [s]: navigation is declared from the first, GNSS updates
    are processed after the second.
    """
    note_input_repairs(ctx)
    if init == "truth":
        return start_from_truth(model, ctx)
    a = ctx.settings.alignment
    meta_al = ctx.rec.meta.alignment or {}
    coarse_s = a.coarse_s if a.coarse_s is not None else meta_al.get("coarse_s")
    fine_s = a.fine_s if a.fine_s is not None else meta_al.get("fine_s")
    if fine_s is not None and coarse_s is not None and fine_s - coarse_s >= a.min_static_fine_s:
        t_fine_end = static_alignment(model, ctx, float(coarse_s), float(fine_s))
        if model.reinit_heading_from_course:
            return reinit_heading_from_course(model, ctx, t_fine_end)
        return t_fine_end, t_fine_end
    aligner = aligner_for(model)
    t_nav_start = in_motion_alignment(aligner, ctx)
    if aligner is not model:
        model.take_over(aligner)
    return t_nav_start, t_nav_start


def note_input_repairs(ctx: RunContext) -> None:
    """Record the GNSS sigmas the inputs filled with the defaults by fix type (:func:`~bins500_graph.filter.
    inputs.gnss_inputs`): ``info["gnss_sigma_defaults"]`` and a ``gnss/gnss_sigma_default`` repair flag."""
    filled = ctx.gnss.sigma_defaults
    if filled:
        ctx.info["gnss_sigma_defaults"] = dict(filled)
        ctx.recorder.flag(filled["t_first_s"], filled["t_last_s"], "gnss", "gnss_sigma_default", "repair",
                          filled["message"], count=max(filled["position"], filled["velocity"]))


def start_from_truth(model: ErrorModel, ctx: RunContext) -> tuple[float, float]:
    """The true state at the first truth sample, with the ``init_truth`` sigmas (no alignment)."""
    rec, t = ctx.rec, model.t
    if rec.truth is None or len(rec.truth) == 0:
        raise Bins500Error("init='truth' needs a recording with truth")
    i0 = max(1, int(np.searchsorted(t, rec.truth.index[0], side="left")))
    t_nav = t[i0 - 1]
    tr = rec.truth
    tt = tr.index.to_numpy()
    vals = {c: np.interp(t_nav, tt, tr[c].to_numpy()) for c in ("lat", "lon", "h", "vel_n", "vel_e", "vel_d",
                                                                  "roll", "pitch")}
    heading = float(np.interp(t_nav, tt, np.unwrap(tr["heading"].to_numpy())))
    nav = np.concatenate([[vals["lat"], vals["lon"], vals["h"]], [vals["vel_n"], vals["vel_e"], vals["vel_d"]],
                          rpy_to_quat(vals["roll"], vals["pitch"], heading)])
    it = ctx.settings.init_truth
    nav_sd = np.concatenate([np.full(3, it.pos_sd_m), np.full(3, it.vel_sd_mps), np.full(3, it.att_sd_rad)])
    model.set_from_ned(nav, initial_P(nav_sd, ctx.sensor_sd))
    model.skip_to(i0)
    ctx.info["alignment"] = {"kind": "truth"}
    return float(t_nav), float(t_nav)


# --------------------------------------------------------------------------------------------------
# static alignment

def coarse_static(model: ErrorModel, ctx: RunContext, coarse_s: float, fine_s: float):
    """Alignment point and coarse alignment (levelling + gyrocompassing) on the samples ending in
    ``(t_start, t_start + coarse_s]``; records the ``coarse`` mode and ``info["alignment"]``.
    Returns ``(point (3,) [lat rad, lon rad, h m], CoarseAlignment, i_c)`` (``i_c``: samples used)."""
    t, dt, st = model.t, model.dt, ctx.settings
    t_start, lay, sensor_sd = ctx.t_start, model.ned_layout, ctx.sensor_sd
    point, point_src = alignment_point(ctx.rec, ctx.rec.gnss, t_start + fine_s)
    i_c = int(np.searchsorted(t, t_start + coarse_s, side="right"))
    sel = slice(0, i_c)
    bg_sd = float(np.sqrt(np.mean(sensor_sd[lay["bg"]] ** 2)))
    ba_sd = float(np.sqrt(np.mean(sensor_sd[lay["ba"]] ** 2)))
    ca = al.coarse_alignment(model.dth[sel], model.dv[sel], dt[sel], point[0], point[2], gyro_bias_sd=bg_sd,
                             accel_bias_sd=ba_sd, gyro_arw=st.drift.gyro_arw_rad_rts,
                             accel_vrw=st.drift.accel_vrw_mps_rts,
                             t_start_s=t_start, t_end_s=float(t[i_c - 1]))
    ctx.modes.append((t_start, "coarse"))
    ctx.info["alignment"] = {"kind": "static", "point": {"lat": point[0], "lon": point[1], "h": point[2],
                                                         "source": point_src},
                             "coarse": {"t_start_s": ca.t_start_s, "t_end_s": ca.t_end_s, "roll": ca.roll,
                                        "pitch": ca.pitch, "heading": ca.heading, "sd_roll": ca.sd_roll,
                                        "sd_pitch": ca.sd_pitch, "sd_heading": ca.sd_heading}}
    return point, ca, i_c


def static_alignment(model: ErrorModel, ctx: RunContext, coarse_s: float, fine_s: float) -> float:
    """Coarse then fine alignment at standstill (observations (1)-(3)); returns the end of fine alignment."""
    t, st = model.t, ctx.settings
    a, robust = st.alignment, st.robust
    point, ca, i_c = coarse_static(model, ctx, coarse_s, fine_s)
    nav = np.concatenate([point, [0.0, 0.0, 0.0], rpy_to_quat(ca.roll, ca.pitch, ca.heading)])
    # the attitude error is the sensor errors' image through levelling and gyrocompassing (correlated with
    # them, coarse_covariance) plus the noise of the means, inflated and floored as the independent part
    att_sd = np.maximum(ca.sd_noise_n * 1.5, a.coarse_att_sd_floor_rad)
    if model.bound_initial_attitude_sd:
        # the divergence guard's attitude bound: near the pole (gyrocompassing on Omega cos(lat)) the
        # initial heading sigma would otherwise start at radians
        att_sd = np.minimum(att_sd, robust.att_sd_max_rad)
    nav_sd = np.concatenate([np.full(3, a.alignment_point_sd_m), np.full(3, 0.01), att_sd])
    P0 = coarse_covariance(model.ned_layout, ca, point, nav_sd, ctx.sensor_sd)
    if model.bound_initial_attitude_sd:
        att = model.ned_layout["att"]
        scale = np.minimum(1.0, robust.att_sd_max_rad / np.sqrt(np.diag(P0)[att]))
        D = np.ones(len(P0))
        D[att] = scale
        P0 = P0 * np.outer(D, D)
    model.set_from_ned(nav, P0)
    model.skip_to(i_c)
    ctx.modes.append((float(t[i_c - 1]), "fine"))
    upd = RobustUpdater(robust.gate_inflate_prob, robust.gate_reject_prob,
                        (model.sd0 * robust.sd_min_fraction) ** 2, model.variance_bounds(robust))
    mon = ConsistencyMonitor(10 ** 9, 1e9)  # no monitor during alignment
    step = a.fine_update_interval_s
    t_fine_end = ctx.t_start + fine_s
    t_ep = float(t[i_c - 1]) + step
    zupt = ZeroVelocity(a.zupt_sd_mps)
    known = KnownPosition(point[0], point[1], point[2], a.alignment_point_sd_m)
    earth_rate = EarthRate(st.drift.gyro_arw_rad_rts, a.earth_rate_noise_scale)
    while t_ep <= t_fine_end + 1e-9:
        model.acc[:] = 0.0
        model.run_to(int(np.searchsorted(t, t_ep, side="right")))
        if model.k >= len(t):
            break
        te = float(t[model.k - 1])
        update(model, upd, mon, ctx.recorder, te, zupt)
        update(model, upd, mon, ctx.recorder, te, known)
        if a.earth_rate_observation and model.acc[ACC_T] > 0:
            update(model, upd, mon, ctx.recorder, te, earth_rate)
        t_ep += step
    roll, pitch, heading = R_to_rpy(quat_to_R(model.nav_ned()[NAV_Q]))
    sd = np.sqrt(np.maximum(np.diag(model.P_ned), 0.0))
    att = model.ned_layout["att"]
    ctx.info["alignment"]["fine"] = {"t_end_s": float(t[model.k - 1]), "roll": float(roll), "pitch": float(pitch),
                                     "heading": float(heading), "sd_att_n": float(sd[att][0]),
                                     "sd_att_e": float(sd[att][1]), "sd_att_d": float(sd[att][2])}
    return float(t[model.k - 1])


# --------------------------------------------------------------------------------------------------
# in motion

def imu_position_at_fix(ctx: RunContext, gi: int, R_nb: np.ndarray) -> np.ndarray:
    """``[lat, lon, h]`` (3,) of the IMU at GNSS epoch ``gi``: the antenna fix minus the lever arm
    ``R_nb lever_b`` (attitude ``R_nb`` (3, 3))."""
    g = ctx.gnss
    lever_n = R_nb @ ctx.lever_b
    r_m, r_n = earth.radii(g.lat[gi])
    return np.array([g.lat[gi] - lever_n[0] / (r_m + g.h[gi]),
                     g.lon[gi] - lever_n[1] / ((r_n + g.h[gi]) * np.cos(g.lat[gi])), g.h[gi] + lever_n[2]])


def vehicle_of(ctx: RunContext) -> str:
    """What carries the IMU (the recording's ``installation.vehicle``: ``land``, ``pedestrian``, ...)."""
    return ctx.rec.meta.installation.vehicle


def course_epochs(ctx: RunContext, t_after: float) -> np.ndarray:
    """Indices of the usable GNSS epochs after ``t_after`` [s] whose course over ground is known to
    ``alignment.in_motion_course_sd_max_rad`` (:func:`~bins500_graph.filter.alignment.course_sd` of the
    velocity sigma and the speed), faster than ``standstill_speed_mps`` (and than
    ``in_motion_min_speed_mps`` where that is set)."""
    a, g = ctx.settings.alignment, ctx.gnss
    speed = g.ground_speed_mps
    ok = g.usable & (g.t_s > t_after) & (speed > a.standstill_speed_mps)
    ok &= al.course_sd(g.sd_course_h, speed) <= a.in_motion_course_sd_max_rad
    if a.in_motion_min_speed_mps is not None:
        ok &= speed > a.in_motion_min_speed_mps
    return np.flatnonzero(ok)


def no_course_error(ctx: RunContext, t_after: float) -> Bins500Error:
    """The one-line error of a drive whose GNSS course never gets good enough for the heading."""
    a, g = ctx.settings.alignment, ctx.gnss
    sel = np.flatnonzero(g.usable & (g.t_s > t_after))
    limit = np.degrees(a.in_motion_course_sd_max_rad)
    if len(sel) == 0:
        return Bins500Error(f"in-motion alignment: no usable GNSS fix after t = {t_after:.1f} s")
    speed = g.ground_speed_mps[sel]
    i = int(sel[np.argmax(speed)])
    sd_h = float(g.sd_course_h[i])
    need = sd_h / a.in_motion_course_sd_max_rad
    if a.in_motion_min_speed_mps is not None:
        need = max(need, a.in_motion_min_speed_mps)
    return Bins500Error(f"in-motion alignment: the GNSS course is never known to {limit:g} deg "
                        f"(alignment.in_motion_course_sd_max_deg): the speed reaches {float(speed.max()):.2f} m/s, "
                        f"a velocity sigma of {sd_h:.3f} m/s needs {need:.2f} m/s; and the recording has no "
                        f"standstill of {a.min_static_fine_s:g} s for a static alignment")


def course_heading_sd(ctx: RunContext, gi: int) -> tuple[float, float, str]:
    """``(heading sigma, course sigma [rad], why)`` of a heading from the course at GNSS epoch ``gi``: the
    course sigma plus ``in_motion_heading_sd_rad`` for a land vehicle (sideslip, residual mounting yaw),
    else ``in_motion_heading_sd_free_rad`` (a pedestrian's unit, a crabbing aircraft or vessel, or an
    unknown vehicle: the heading need not follow the course)."""
    a, g = ctx.settings.alignment, ctx.gnss
    sd_c = float(al.course_sd(g.sd_course_h[gi], g.ground_speed_mps[gi]))
    vehicle = vehicle_of(ctx)
    if vehicle == "land":
        return float(np.hypot(sd_c, a.in_motion_heading_sd_rad)), sd_c, "land vehicle: heading follows the course"
    return (float(np.hypot(sd_c, a.in_motion_heading_sd_free_rad)), sd_c,
            f"vehicle {vehicle}: the heading need not follow the course (wide sigma, refined by the GNSS updates)")


def standstill_prior_check(model: ErrorModel, ctx: RunContext, i_s: int, lat: float, h: float,
                           sensor_sd: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Gyro bias and vertical accelerometer error from the standstill ``[0, i_s)`` where the prior calls
    for it (:func:`~bins500_graph.filter.alignment.standstill_gyro_bias`, ``standstill_accel_bias``):
    sets ``model.comp``; returns the sensor sigmas (n_ned,) and notes for ``info``.  A prior the data
    contradict is flagged ``filter/prior_inconsistent`` (note)."""
    a, st, t, dt = ctx.settings.alignment, ctx.settings, model.t, model.dt
    lay = model.ned_layout
    T = float(np.sum(dt[:i_s]))
    omega_b = np.sum(model.dth[:i_s], axis=0) / T
    f_b = np.sum(model.dv[:i_s], axis=0) / T
    sensor_sd = sensor_sd.copy()
    notes: list[str] = []
    t0, t1 = ctx.t_start, float(t[i_s - 1])
    bg, ba = lay["bg"], lay["ba"]
    if a.standstill_gyro_bias:
        bg_prior = sensor_sd[bg]
        prior_rms = float(np.sqrt(np.mean(bg_prior ** 2)))
        ok, b_g, sd_bg, excess = al.standstill_gyro_bias(omega_b, f_b, T, lat, prior_rms, st.drift.gyro_arw_rad_rts,
                                                         PRIOR_CHECK_SIGMA)
        mems = np.min(bg_prior) > 10.0 * earth.OMEGA_IE
        if mems or not ok:
            model.comp.b_g = b_g
            sensor_sd[bg] = np.minimum(bg_prior, sd_bg) if ok else np.maximum(bg_prior, sd_bg)
            notes.append("gyro bias from the standstill mean rate")
            if not ok:
                detail = (f"standstill mean rate {np.degrees(np.linalg.norm(omega_b)) * 3600:.1f} deg/h: the gyro "
                          f"bias is at least {np.degrees(excess) * 3600:.1f} deg/h against a prior sigma of "
                          f"{np.degrees(prior_rms) * 3600:.3g} deg/h; bias taken from the standstill, sigma "
                          f"{np.degrees(sd_bg) * 3600:.1f} deg/h")
                ctx.recorder.flag(t0, t1, "filter", "prior_inconsistent", "note", detail)
                notes.append("gyro prior inconsistent: " + detail)
    if a.standstill_accel_bias:
        ba_prior = sensor_sd[ba]
        prior_rms = float(np.sqrt(np.mean(ba_prior ** 2)))
        ok, b_a, excess = al.standstill_accel_bias(f_b, T, lat, h, prior_rms, st.drift.accel_vrw_mps_rts,
                                                   PRIOR_CHECK_SIGMA)
        if not ok:
            model.comp.b_a = b_a
            sensor_sd[ba] = np.maximum(ba_prior, excess)
            detail = (f"standstill |f| - g = {excess / MG_TO_MPS2:+.2f} mg (magnitude) against an accelerometer "
                      f"prior sigma of {prior_rms / MG_TO_MPS2:.3g} mg; the vertical error taken from the "
                      f"standstill, bias sigma widened to {excess / MG_TO_MPS2:.2f} mg")
            ctx.recorder.flag(t0, t1, "filter", "prior_inconsistent", "note", detail)
            notes.append("accelerometer prior inconsistent: " + detail)
    return sensor_sd, notes


def level_without_standstill(model: ErrorModel, ctx: RunContext) -> tuple[float, float, float, str]:
    """Roll, pitch and tilt sigma [rad] from the mean specific force over the first
    ``no_standstill_level_window_s``, its sigma from the mean horizontal GNSS acceleration over that
    window (:func:`~bins500_graph.filter.alignment.level_sd_in_motion`); returns also a description."""
    a, g, t, dt = ctx.settings.alignment, ctx.gnss, model.t, model.dt
    t0 = ctx.t_start
    i_w = max(int(np.searchsorted(t, t0 + a.no_standstill_level_window_s, side="right")), 2)
    T = float(np.sum(dt[:i_w]))
    f_b = np.sum(model.dv[:i_w], axis=0) / T
    roll, pitch = al.level(f_b)
    g_mag = float(np.linalg.norm(f_b))
    use = np.flatnonzero(g.usable)
    j0 = use[np.searchsorted(g.t_s[use], t0 - 1e-6)] if len(use) and g.t_s[use][-1] >= t0 - 1e-6 else None
    j1 = None
    if j0 is not None:
        later = use[g.t_s[use] >= max(float(t[i_w - 1]), g.t_s[j0] + 1e-3)]
        j1 = int(later[0]) if len(later) else None
    if j0 is None or j1 is None or g.t_s[j1] - g.t_s[j0] > 4.0 * a.no_standstill_level_window_s + 2.0:
        return roll, pitch, a.no_standstill_level_sd_rad, (f"mean specific force over the first {T:.1f} s "
                                                           "(no GNSS acceleration over it: configured sigma)")
    span = float(g.t_s[j1] - g.t_s[j0])
    dv_h = g.course_vel_n[j1, :2] - g.course_vel_n[j0, :2]
    accel_h = float(np.linalg.norm(dv_h)) / span
    sd_accel = float(np.hypot(g.sd_course_h[j0], g.sd_course_h[j1])) / span
    sd = al.level_sd_in_motion(accel_h, sd_accel, g_mag, a.in_motion_level_sd_rad)
    return roll, pitch, sd, (f"mean specific force over the first {T:.1f} s while moving (mean horizontal "
                             f"acceleration {accel_h:.2f} m/s^2 from GNSS: tilt sigma {np.degrees(sd):.1f} deg)")


def in_motion_alignment(model: ErrorModel, ctx: RunContext) -> float:
    """Level (short standstill or, without one, the mean specific force while moving), then initialise
    the heading from the first GNSS course known well enough; returns the navigation start.

    The steps, the minimum speed (from the velocity sigma) and the heading sigma (course sigma plus
    the vehicle's) are those of :mod:`bins500_graph.filter.alignment`; ``docs/reliability.md`` has the
    measured behaviour (a 1.4 m/s walk, no standstill, a drive that never gets fast enough)."""
    t, dt, st, g = model.t, model.dt, ctx.settings, ctx.gnss
    a, t_start = st.alignment, ctx.t_start
    if len(g) == 0 or not np.any(g.usable):
        raise Bins500Error("in-motion alignment needs GNSS fixes (the recording's standstill is too short "
                           "for a static alignment)")
    speed = g.ground_speed_mps
    moving = np.flatnonzero(g.usable & (speed > a.standstill_speed_mps))
    t_move = float(g.t_s[moving[0]]) if len(moving) else float(t[-1])
    meta_al = ctx.rec.meta.alignment or {}
    t_still_end = min(t_move, t_start + float(meta_al["fine_s"])) if meta_al.get("fine_s") else t_move
    i_s = int(np.searchsorted(t, t_still_end, side="right"))
    # the IMU says when the vehicle starts to move (a slowly creeping car looks still to GNSS)
    i_s = min(i_s, al.standstill_end(model.dth, model.dv, dt))
    t_still_end = float(t[i_s - 1]) if i_s > 0 else t_start
    first = int(np.flatnonzero(g.usable)[0])
    sensor_sd, notes = ctx.sensor_sd, []
    if t_still_end - t_start >= a.min_levelling_s and i_s >= 2:
        T_still = float(np.sum(dt[:i_s]))
        roll, pitch = al.level(np.sum(model.dv[:i_s], axis=0) / T_still)
        level_sd = a.in_motion_level_sd_rad
        level_src = f"standstill {t_still_end - t_start:.1f} s"
        sensor_sd, notes = standstill_prior_check(model, ctx, i_s, float(g.lat[first]), float(g.h[first]), sensor_sd)
        if notes:
            level_src += "; " + notes[0]
    else:
        roll, pitch, level_sd, level_src = level_without_standstill(model, ctx)
        i_s = 1
    nav = np.concatenate([g.position(first), [0.0, 0.0, 0.0], rpy_to_quat(roll, pitch, 0.0)])
    model.set_from_ned(nav, initial_P(np.concatenate([np.full(3, 10.0), np.full(3, 1.0), np.full(3, 0.1)]),
                                      sensor_sd))
    model.skip_to(i_s)
    ctx.modes.append((t_start, "in_motion_alignment"))
    # provisional strapdown until the first GNSS epoch whose course is known well enough
    fast = course_epochs(ctx, float(t[i_s - 1]))
    if len(fast) == 0:
        raise no_course_error(ctx, float(t[i_s - 1]))
    gi = int(fast[0])
    model.run_to(int(np.searchsorted(t, g.t_s[gi], side="right")))
    roll_c, pitch_c, _ = R_to_rpy(quat_to_R(model.nav_ned()[NAV_Q]))
    heading = al.heading_from_course(g.course_vel_n[gi], roll_c, pitch_c, ctx.R_vb)
    R_new = quat_to_R(rpy_to_quat(roll_c, pitch_c, heading))
    nav = np.concatenate([imu_position_at_fix(ctx, gi, R_new), g.course_vel_n[gi], R_to_quat(R_new)])
    sd_pos = np.maximum(g.sd_pos_n[gi], 0.05)
    vel_sd = np.full(3, max(0.1, float(g.sd_course_h[gi])))
    heading_sd, sd_c, why = course_heading_sd(ctx, gi)
    model.set_from_ned(nav, initial_P(np.concatenate([sd_pos, vel_sd, [level_sd, level_sd, heading_sd]]), sensor_sd))
    ctx.info["alignment"] = {"kind": "in_motion", "levelling": level_src, "t_heading_s": float(g.t_s[gi]),
                             "speed_mps": float(speed[gi]), "heading": float(heading),
                             "sd_heading": float(heading_sd), "sd_course": sd_c, "vehicle": vehicle_of(ctx),
                             "heading_sigma": why,
                             "min_speed_mps": float(g.sd_course_h[gi] / a.in_motion_course_sd_max_rad),
                             "roll": float(roll_c), "pitch": float(pitch_c), "sd_level": float(level_sd),
                             "sensor_prior": notes}
    return float(g.t_s[gi])


def reinit_heading_from_course(model: ErrorModel, ctx: RunContext, t_fine_end: float) -> tuple[float, float]:
    """Heading from the GNSS course when the static alignment could not gyrocompass.

    Near the poles gyrocompassing works on ``Omega cos(lat)`` (0.13 deg/h at 89.5 deg) against a drift
    of 0.1-0.3 deg/h: the heading after fine alignment can be wrong by radians, outside any
    linearisation.  When its sigma exceeds ``alignment.in_motion_heading_sd_rad``:

    1. the state at the end of fine alignment is kept and the strapdown runs on, without updates, to
       the first GNSS epoch whose course is known to ``in_motion_course_sd_max_rad`` (:func:`course_epochs`;
       not when its heading sigma, :func:`course_heading_sd`, is no better); the heading from the course over
       ground there minus the provisional heading is the heading correction ``d_psi`` (the gyros
       measure the heading change over these seconds to far better than the course);
    2. the model returns to the end of fine alignment (the vehicle still standing at the alignment
       point) and the attitude is rotated by ``d_psi`` about the local vertical, ``R_nb <- Rz(d_psi)
       R_nb``; position and velocity keep their alignment values and sigmas;
    3. what the fine alignment estimated *given* the wrong heading is corrected: it attributed the
       difference of the Earth rate resolved with the wrong and the true heading to the gyro drift,
       ``b_g <- b_g + (I + E_g)(R_bn,old - R_bn,new) Omega_n`` (up to 2 Omega cos(lat), i.e. 0.26
       deg/h at 89.5 deg: as large as the drift itself); the tilt errors and their correlations with
       the accelerometer biases belong to the body axes, so their NED form rotates with the heading
       (``phi <- Rz(d_psi) phi``); the heading is conditioned out of the covariance and re-enters with
       the course's heading sigma and its correlation with the drift, ``d b_g = -R_bn [e_down x] Omega_n d_psi``;
    4. the GNSS updates are processed from the end of fine alignment (a replay of the buffered seconds).

    Returns ``(t_nav_start, t_updates_from)``: navigation is declared at the course epoch (as in the
    in-motion alignment; the outputs before it are the replay), GNSS updates start after the fine
    alignment.
    """
    a, g = ctx.settings.alignment, ctx.gnss
    P = model.P_ned.copy()
    hd = ATT_DOWN
    sd_heading = float(np.sqrt(max(P[hd, hd], 0.0)))
    limit = a.in_motion_heading_sd_rad
    if sd_heading <= limit or len(g) == 0:
        return t_fine_end, t_fine_end
    speed = g.ground_speed_mps
    fast = course_epochs(ctx, t_fine_end)
    if len(fast) == 0:
        return t_fine_end, t_fine_end
    gi = int(fast[0])
    heading_sd, _, _ = course_heading_sd(ctx, gi)
    if sd_heading <= heading_sd:  # the course would not do better than the static alignment
        return t_fine_end, t_fine_end
    snap = model.snapshot()
    nav_fine = model.nav_ned()
    model.run_to(int(np.searchsorted(model.t, g.t_s[gi], side="right")))  # provisional: no updates
    roll, pitch, heading_prov = R_to_rpy(quat_to_R(model.nav_ned()[NAV_Q]))
    heading_course = al.heading_from_course(g.course_vel_n[gi], roll, pitch, ctx.R_vb)
    d_psi = float(wrap_angle(heading_course - heading_prov))
    model.restore(snap)

    c, s = np.cos(d_psi), np.sin(d_psi)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    C_old = quat_to_R(nav_fine[NAV_Q])
    C_new = Rz @ C_old
    nav_new = nav_fine.copy()
    nav_new[NAV_Q] = R_to_quat(C_new)
    lat = nav_fine[NAV_LAT]
    omega_n = earth.OMEGA_IE * np.array([np.cos(lat), 0.0, -np.sin(lat)])
    comp = model.comp
    b_g_before = comp.b_g.copy()
    comp.b_g = comp.b_g + (np.eye(3) + comp.E_g) @ ((C_old.T - C_new.T) @ omega_n)
    # the covariance: tilt rotated with the heading, heading conditioned out, then the course heading
    T = np.eye(P.shape[0])
    att = model.ned_layout["att"]
    T[att, att] = Rz
    P = T @ P @ T.T
    col = P[:, hd].copy()
    P = P - np.outer(col, col) / P[hd, hd]
    # residual drift x_bg (true minus compensated) = R_bn [e_down x] Omega_n phi_d  (phi_d = -d heading)
    J = C_new.T @ np.cross([0.0, 0.0, 1.0], omega_n)
    ibg = model.ned_layout["bg"]
    P[hd, :] = 0.0
    P[:, hd] = 0.0
    P[hd, hd] = heading_sd ** 2
    P[ibg, hd] = J * heading_sd ** 2
    P[hd, ibg] = J * heading_sd ** 2
    P[ibg, ibg] += np.outer(J, J) * heading_sd ** 2
    model.set_from_ned(nav_new, 0.5 * (P + P.T))
    ctx.info["alignment"]["heading_reinit"] = {
        "reason": (f"fine-alignment heading sigma {np.degrees(sd_heading):.1f} deg "
                   f"> {np.degrees(limit):.1f} deg"),
        "t_s": float(g.t_s[gi]), "t_applied_s": float(t_fine_end), "speed_mps": float(speed[gi]),
        "heading": float(R_to_rpy(C_new)[2]), "heading_before": float(R_to_rpy(C_old)[2]), "d_heading": d_psi,
        "sd_heading": heading_sd, "gyro_bias_change_dph": ((comp.b_g - b_g_before) / DPH_TO_RPS).tolist()}
    ctx.modes.append((float(t_fine_end), "in_motion_alignment"))
    log.info("%s: heading re-initialised from the GNSS course at t=%.1f s (alignment sigma %.1f deg, "
             "correction %.1f deg), applied at the end of fine alignment", model.name, g.t_s[gi],
             np.degrees(sd_heading), np.degrees(d_psi))
    return float(g.t_s[gi]), float(t_fine_end)
