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
    drives without a long standstill: levelling on a short standstill, heading re-initialised from
    the GNSS course over ground once the speed exceeds ``in_motion_min_speed_mps``.  A model whose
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
from bins500_graph.base.units import DPH_TO_RPS
from bins500_graph.filter import alignment as al
from bins500_graph.filter.ekf import ConsistencyMonitor, RobustUpdater
from bins500_graph.filter.inputs import RunContext, alignment_point
from bins500_graph.filter.kernels import ACC_T
from bins500_graph.filter.protocol import EarthRate, ErrorModel, KnownPosition, ZeroVelocity
from bins500_graph.filter.state import ATT_DOWN, NAV_ERROR_SIZE
from bins500_graph.filter.update import update
from bins500_graph.strapdown.ned import NAV_LAT, NAV_Q

log = logging.getLogger(__name__)


def initial_P(nav_sd: np.ndarray, sensor_sd: np.ndarray) -> np.ndarray:
    """Diagonal covariance in the NED coordinates: navigation sigmas ``nav_sd`` (9,), sensor sigmas
    from ``sensor_sd`` (n_ned,)."""
    sd = sensor_sd.copy()
    sd[:NAV_ERROR_SIZE] = nav_sd
    return np.diag(sd ** 2)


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
    # level errors in phi (north/east) ~ the tilt sigmas; heading error phi_d ~ sd_heading
    att_sd = np.maximum(np.array([ca.sd_roll, ca.sd_pitch, ca.sd_heading]) * 1.5, a.coarse_att_sd_floor_rad)
    if model.bound_initial_attitude_sd:
        # the divergence guard's attitude bound: near the pole (gyrocompassing on Omega cos(lat)) the
        # initial heading sigma would otherwise start at radians
        att_sd = np.minimum(att_sd, robust.att_sd_max_rad)
    nav_sd = np.concatenate([np.full(3, a.alignment_point_sd_m), np.full(3, 0.01), att_sd])
    model.set_from_ned(nav, initial_P(nav_sd, ctx.sensor_sd))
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

def in_motion_alignment(model: ErrorModel, ctx: RunContext) -> float:
    """Level on a short standstill, then re-initialise heading from GNSS course; returns the nav start."""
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
    sensor_sd = ctx.sensor_sd
    if t_still_end - t_start >= a.min_levelling_s and i_s >= 2:
        T_still = float(np.sum(dt[:i_s]))
        roll, pitch = al.level(np.sum(model.dv[:i_s], axis=0) / T_still)
        level_sd = a.in_motion_level_sd_rad
        level_src = f"standstill {t_still_end - t_start:.1f} s"
        # a gyro far worse than the Earth rate (MEMS): its bias is the standstill mean rate
        bg = model.ned_layout["bg"]
        bg_prior = sensor_sd[bg]
        if a.standstill_gyro_bias and np.min(bg_prior) > 10.0 * earth.OMEGA_IE:
            model.comp.b_g = np.sum(model.dth[:i_s], axis=0) / T_still
            sd_bg = np.hypot(earth.OMEGA_IE, st.drift.gyro_arw_rad_rts / np.sqrt(T_still))
            sensor_sd = sensor_sd.copy()
            sensor_sd[bg] = np.minimum(bg_prior, sd_bg)
            level_src += "; gyro bias from the standstill mean rate"
    else:
        roll, pitch, _ = R_to_rpy(ctx.R_vb.T)  # vehicle assumed level
        level_sd = a.no_standstill_level_sd_rad
        level_src = "assumed level (no standstill)"
        i_s = 1
    first = int(np.flatnonzero(g.usable)[0])
    nav = np.concatenate([g.position(first), [0.0, 0.0, 0.0], rpy_to_quat(roll, pitch, 0.0)])
    model.set_from_ned(nav, initial_P(np.concatenate([np.full(3, 10.0), np.full(3, 1.0), np.full(3, 0.1)]),
                                      sensor_sd))
    model.skip_to(i_s)
    ctx.modes.append((t_start, "in_motion_alignment"))
    # provisional strapdown until a GNSS epoch with enough speed
    fast = np.flatnonzero(g.usable & (speed > a.in_motion_min_speed_mps) & (g.t_s > t[i_s - 1]))
    if len(fast) == 0:
        raise Bins500Error(f"in-motion alignment: the GNSS speed never exceeds {a.in_motion_min_speed_mps} m/s")
    gi = int(fast[0])
    model.run_to(int(np.searchsorted(t, g.t_s[gi], side="right")))
    roll_c, pitch_c, _ = R_to_rpy(quat_to_R(model.nav_ned()[NAV_Q]))
    heading = al.heading_from_course(g.course_vel_n[gi], roll_c, pitch_c, ctx.R_vb)
    R_new = quat_to_R(rpy_to_quat(roll_c, pitch_c, heading))
    lever_n = R_new @ ctx.lever_b
    r_m, r_n = earth.radii(g.lat[gi])
    lat = g.lat[gi] - lever_n[0] / (r_m + g.h[gi])
    lon = g.lon[gi] - lever_n[1] / ((r_n + g.h[gi]) * np.cos(g.lat[gi]))
    nav = np.concatenate([[lat, lon, g.h[gi] + lever_n[2]], g.course_vel_n[gi], R_to_quat(R_new)])
    sd_pos = np.maximum(g.sd_pos_n[gi], 0.05)
    vel_sd = np.full(3, 0.1)
    heading_sd = np.hypot(a.in_motion_heading_sd_rad, 0.1 / max(speed[gi], 1e-3))
    model.set_from_ned(nav, initial_P(np.concatenate([sd_pos, vel_sd, [level_sd, level_sd, heading_sd]]), sensor_sd))
    ctx.info["alignment"] = {"kind": "in_motion", "levelling": level_src, "t_heading_s": float(g.t_s[gi]),
                             "speed_mps": float(speed[gi]), "heading": float(heading),
                             "sd_heading": float(heading_sd), "roll": float(roll_c), "pitch": float(pitch_c),
                             "sd_level": float(level_sd)}
    return float(g.t_s[gi])


def reinit_heading_from_course(model: ErrorModel, ctx: RunContext, t_fine_end: float) -> tuple[float, float]:
    """Heading from the GNSS course when the static alignment could not gyrocompass.

    Near the poles gyrocompassing works on ``Omega cos(lat)`` (0.13 deg/h at 89.5 deg) against a drift
    of 0.1-0.3 deg/h: the heading after fine alignment can be wrong by radians, outside any
    linearisation.  When its sigma exceeds ``alignment.in_motion_heading_sd_rad``:

    1. the state at the end of fine alignment is kept and the strapdown runs on, without updates, to
       the first GNSS epoch faster than ``in_motion_min_speed_mps``; the heading from the course over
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
       the course sigma and its correlation with the drift, ``d b_g = -R_bn [e_down x] Omega_n d_psi``;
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
    fast = np.flatnonzero(g.usable & (speed > a.in_motion_min_speed_mps) & (g.t_s > t_fine_end))
    if len(fast) == 0:
        return t_fine_end, t_fine_end
    gi = int(fast[0])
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
    heading_sd = float(np.hypot(a.in_motion_heading_sd_rad, 0.1 / max(speed[gi], 1e-3)))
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
