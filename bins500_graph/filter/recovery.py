"""Divergence protection of a forward run: the filter never hands back a NaN and never locks itself
out of its aiding.

Two watches run at every GNSS epoch of :func:`bins500_graph.filter.driver.navigate`
(:class:`Protection`):

Non-finite state
    After the propagation to the epoch and after its updates, the navigation state, the covariance
    and the sensor compensation must be finite.  When one is not, the model returns to the last
    finite epoch (:meth:`~bins500_graph.filter.protocol.ErrorModel.restore`: the output rows since
    are dropped), is moved to the first epoch from there with a usable fix and is reset from it
    (:meth:`Protection.reinitialise`); the span is flagged ``filter/nonfinite_reset`` (degraded).
    Without a fix left to reset from, or with ``robust.nonfinite_reset: false``, the run stops with a
    one-line :class:`~bins500_graph.base.errors.Bins500Error` naming the time and the cause (exit
    code 4).  :func:`check_finite` is the last line: no forward result with a non-finite trajectory
    leaves the driver.

Lock-out of the aiding
    The chi-square gate protects the filter from bad fixes; a filter whose own covariance has become
    optimistic (noise far below the unit's, a wrong heading beyond linearisation) rejects every good
    fix instead and drifts away for good (a real MEMS drive with FOG defaults: 748 m, every RTK fix
    rejected).  A run of ``robust.reinit_after_rejections`` GNSS epochs of one kind in a row beyond the
    reject gate (the forced inflated acceptance after ``max_consecutive_rejections`` counts as
    beyond it) is called inconsistent by the covariance when its normalised innovations keep one sign
    in one axis (a drift, not noise) or its median NIS exceeds the gate ``robust.reinit_nis_factor``
    times: the filter is then re-initialised from GNSS (the BINS-500 paper's divergence protection:
    the filter is restarted from the aiding rather than left to its own divergent covariance):

    - position from the fix (lever arm through the current attitude), velocity from the receiver (or
      the differenced positions), both with the fix's sigmas;
    - roll and pitch kept, their sigma at least ``reinit_att_sd_rad``; the heading from the course
      where the course is good enough (:func:`~bins500_graph.filter.initialise.course_epochs`, with its
      heading sigma, :func:`~bins500_graph.filter.initialise.course_heading_sd`), else kept with a sigma
      of at least ``reinit_heading_sd_rad``;
    - the sensor estimates kept (reset where not finite), their sigmas widened to
      ``max(current, prior * reinit_sensor_sd_factor ** k)`` for the ``k``-th re-initialisation (at
      most :data:`SENSOR_SD_MAX`, or the prior where that is wider): a filter that diverged again after
      a re-initialisation was told too little about its sensors;
    - correlations dropped; the updater's rejection counters cleared.

    Each one is flagged ``filter/reinit`` (degraded, until the GNSS updates recover) and listed in
    ``info["reinit"]``.  A GNSS jump that outlasts the run (a receiver off by tens of metres for many
    epochs) is also re-initialised to, and re-initialised back from when the fixes return: flagged
    both times.

References
----------
Chernodarov et al., the BINS-500 paper, section 1 ("Kalman filter tuning and divergence protection")
and its ref. [3] (robust Kalman filter with divergence protection).
Bar-Shalom, Y., Li, X. R., Kirubarajan, T. (2001). Estimation with Applications to Tracking and
Navigation, section 5.4 (consistency tests on the innovations).
Groves, P. D. (2013), sections 14.3.3 (initialisation) and 17.3 (integrity monitoring).
"""

from __future__ import annotations

import logging

import numpy as np

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.transform import R_to_quat, R_to_rpy, quat_to_R, rpy_to_quat
from bins500_graph.filter import alignment as al
from bins500_graph.filter.clock import ClockSensitivity
from bins500_graph.filter.ekf import RobustUpdater
from bins500_graph.filter.ekf_kernels import nonfinite_code
from bins500_graph.filter.initialise import course_epochs, course_heading_sd, imu_position_at_fix, initial_P
from bins500_graph.filter.inputs import RunContext
from bins500_graph.filter.protocol import ErrorModel
from bins500_graph.filter.sensors import Compensation
from bins500_graph.filter.state import ATT_DOWN
from bins500_graph.strapdown.ned import NAV_Q

log = logging.getLogger(__name__)

#: the sensor sigmas of a re-initialisation grow to at most these (SI; or the prior where that is wider): the
#: widest errors of a consumer MEMS unit (gyro bias 1 deg/s, accelerometer bias 50 mg, scale 2 %,
#: misalignment 1 deg)
SENSOR_SD_MAX = {"bg": np.radians(1.0), "ba": 50.0e-3 * 9.80665, "sg": 0.02, "sa": 0.02,
                 "mg": np.radians(1.0), "ma": np.radians(1.0),
                 # the land-vehicle blocks are not what diverged: at most their priors (the floor below)
                 "mount": 0.0, "odo": 0.0, "lever": 0.0}
#: kinds of the lock-out watch
WATCHED_KINDS = ("gnss_pos", "gnss_vel")
#: exit code of a run that cannot go on (numerical failure, base.errors)
EXIT_NUMERICAL = 4


def nonfinite_part(model: ErrorModel) -> str | None:
    """Which part of ``model`` is not finite (``"navigation state"``, ``"covariance"``, ``"sensor
    compensation"``), or None; every element tested, in one compiled call
    (:func:`bins500_graph.filter.ekf_kernels.nonfinite_code`)."""
    c = model.comp
    code = nonfinite_code(model.nav_ned(), model.P, c.b_g, c.b_a, c.E_g, c.E_a, c.mount, c.ref_lever,
                          float(c.odo_scale))
    return NONFINITE_PARTS[code]


#: :func:`nonfinite_part`'s answers by the kernel's code
NONFINITE_PARTS = (None, "navigation state", "covariance", "sensor compensation")


def check_finite(trajectory, t_nav_start: float) -> None:
    """Raise when the navigation columns of a forward trajectory are not finite after ``t_nav_start``
    (the last line of the protection: never a NaN trajectory with exit code 0)."""
    cols = ["lat", "lon", "h", "vel_n", "vel_e", "vel_d", "roll", "pitch", "heading"]
    nav = trajectory[cols].to_numpy(float)
    bad = ~np.all(np.isfinite(nav), axis=1) & (trajectory.index.to_numpy(float) >= t_nav_start)
    if np.any(bad):
        t_bad = float(trajectory.index.to_numpy(float)[bad][0])
        raise Bins500Error(f"forward filter: non-finite trajectory from t = {t_bad:.3f} s "
                           f"({int(bad.sum())} rows); refusing to write it", exit_code=EXIT_NUMERICAL)


class Protection:
    """The two watches of the module docstring over one run of ``model`` (``ctx`` its context,
    ``updater`` the navigation updater whose rejection counters a re-initialisation clears, ``clock``
    the clock diagnostic whose state sensitivity it restarts)."""

    def __init__(self, model: ErrorModel, ctx: RunContext, updater: RobustUpdater, clock: ClockSensitivity | None = None):
        self.model, self.ctx, self.updater, self.clock = model, ctx, updater, clock
        self.robust = ctx.settings.robust
        self.n_seen = len(ctx.recorder.innov)
        self.runs: dict[str, list[dict]] = {k: [] for k in WATCHED_KINDS}
        self.n_reinit = 0
        self.good = model.snapshot()
        self.good_t = float(model.t[max(model.k - 1, 0)])
        self.events: list[dict] = []
        ctx.info["reinit"] = self.events
        lay = model.ned_layout
        self.sd_max = np.full(lay.size, np.inf)
        for block, sd in SENSOR_SD_MAX.items():
            if lay.has(block):
                self.sd_max[lay[block]] = sd
        self.sd_max = np.maximum(self.sd_max, ctx.sensor_sd)

    # ---- the watches
    def after_propagation(self, gi: int) -> bool:
        """Call after the model ran to GNSS epoch ``gi``; True when it was reset (skip the updates)."""
        part = nonfinite_part(self.model)
        if part is None:
            return False
        return self.recover(gi, f"the {part} after the propagation to t = {self.ctx.gnss.t_s[gi]:.3f} s")

    def after_updates(self, gi: int) -> bool:
        """Call after the updates of GNSS epoch ``gi``; True when the model was reset or re-initialised."""
        model, ctx = self.model, self.ctx
        part = nonfinite_part(model)
        if part is not None:
            kinds = sorted({r["kind"] for r in ctx.recorder.innov[self.n_seen:]})
            return self.recover(gi, f"the {part} after the {', '.join(kinds) or 'no'} update at "
                                    f"t = {ctx.gnss.t_s[gi]:.3f} s")
        rows = ctx.recorder.innov[self.n_seen:]
        self.n_seen = len(ctx.recorder.innov)
        for row in rows:
            if row["kind"] not in self.runs:
                continue
            g_rej = self.updater.gates(int(row["dof"]))[1]
            beyond = np.isfinite(row["nis"]) and row["nis"] > g_rej
            run = self.runs[row["kind"]]
            if not beyond:
                run.clear()
                continue
            run.append(row)
        for kind, run in self.runs.items():
            if len(run) >= self.robust.reinit_after_rejections:
                why = self.inconsistent(run)
                if why:
                    self.reinitialise(gi, "reinit", float(run[0]["t_s"]),
                                      f"{len(run)} {kind} updates in a row beyond the reject gate ({why})")
                    return True
        self.good = model.snapshot()
        self.good_t = float(ctx.gnss.t_s[gi])
        return False

    def inconsistent(self, run: list[dict]) -> str | None:
        """Why a run of rejections is the filter's fault, not the fixes' (None: it is not shown)."""
        g_rej = self.updater.gates(int(run[0]["dof"]))[1]
        nis = np.array([r["nis"] for r in run], float)
        med = float(np.median(nis))
        if med > self.robust.reinit_nis_factor * g_rej:
            return f"median NIS {med:.0f} > {self.robust.reinit_nis_factor:g} x gate {g_rej:.1f}"
        nu = np.array([[r[f"nu_{i}"] for i in range(3)] for r in run], float)
        for i, axis in enumerate(("north", "east", "down")):
            col = nu[:, i]
            if np.all(np.isfinite(col)) and (np.all(col > 0) or np.all(col < 0)):
                return f"innovations all of one sign in {axis}, median NIS {med:.0f}"
        return None

    # ---- the remedies
    def recover(self, gi: int, cause: str) -> bool:
        """A non-finite state: back to the last finite epoch, on to the next usable fix, reset there."""
        model, ctx, g = self.model, self.ctx, self.ctx.gnss
        if not self.robust.nonfinite_reset:
            raise Bins500Error(f"forward filter: {cause} is not finite (robust.nonfinite_reset is off)",
                               exit_code=EXIT_NUMERICAL)
        later = np.flatnonzero(g.usable & (np.arange(len(g)) >= gi) & (g.t_s > self.good_t))
        if len(later) == 0:
            raise Bins500Error(f"forward filter: {cause} is not finite and no GNSS fix follows to reset it from",
                               exit_code=EXIT_NUMERICAL)
        g_reset = int(later[0])
        model.restore(self.good)
        model.skip_to(int(np.searchsorted(model.t, g.t_s[g_reset], side="right")))
        if not np.all(np.isfinite(model.comp.vector())):
            model.comp = Compensation()
        log.warning("forward filter: %s is not finite; reset from the GNSS fix at t=%.3f s", cause, g.t_s[g_reset])
        self.reinitialise(g_reset, "nonfinite_reset", self.good_t, f"{cause} is not finite")
        self.n_seen = len(ctx.recorder.innov)
        return True

    def reinitialise(self, gi: int, kind: str, t_from: float, reason: str) -> None:
        """Position, velocity, widened attitude and sensor sigmas from GNSS epoch ``gi`` (module docstring)."""
        model, ctx, g, rb = self.model, self.ctx, self.ctx.gnss, self.robust
        nav = model.nav_ned()
        P_old = model.P_ned
        sd_old = np.sqrt(np.maximum(np.diag(P_old), 0.0))
        if not np.all(np.isfinite(sd_old)):
            sd_old = np.zeros_like(sd_old)
        q = nav[NAV_Q]
        roll, pitch, heading = R_to_rpy(quat_to_R(q)) if np.all(np.isfinite(q)) else (0.0, 0.0, 0.0)
        att = model.ned_layout["att"]
        tilt_sd = max(float(np.max(sd_old[att][:2])), rb.reinit_att_sd_rad)
        heading_src = "kept"
        heading_sd = max(float(sd_old[ATT_DOWN]), rb.reinit_heading_sd_rad)
        if gi in set(course_epochs(ctx, -np.inf).tolist()):
            heading = al.heading_from_course(g.course_vel_n[gi], roll, pitch, ctx.R_vb)
            heading_sd = course_heading_sd(ctx, gi)[0]
            heading_src = "from the course"
        R_nb = quat_to_R(rpy_to_quat(roll, pitch, heading))
        vel = g.vel_n[gi] if np.all(np.isfinite(g.vel_n[gi])) else g.course_vel_n[gi]
        sd_vel = g.sd_vel_n[gi] if np.all(np.isfinite(g.sd_vel_n[gi])) else np.full(3, g.sd_course_h[gi])
        sd_vel = np.maximum(np.where(np.isfinite(sd_vel), sd_vel, 1.0), 0.05)
        new_nav = nav.copy()
        new_nav[:3] = imu_position_at_fix(ctx, gi, R_nb)
        new_nav[3:6] = vel
        new_nav[NAV_Q] = R_to_quat(R_nb)
        self.n_reinit += 1
        factor = rb.reinit_sensor_sd_factor ** self.n_reinit
        sensor_sd = np.minimum(np.maximum(sd_old, ctx.sensor_sd * factor), self.sd_max)
        nav_sd = np.concatenate([np.maximum(g.sd_pos_n[gi], 0.01), sd_vel, [tilt_sd, tilt_sd, heading_sd]])
        if not np.all(np.isfinite(model.comp.vector())):
            model.comp = Compensation()
        model.set_from_ned(new_nav, initial_P(nav_sd, sensor_sd))
        self.updater.reset()
        if self.clock is not None:
            self.clock.sig[:] = 0.0  # the new state owes nothing to a time-tag offset before it
        for run in self.runs.values():
            run.clear()
        t_g = float(g.t_s[gi])
        detail = (f"{reason}: re-initialised from the GNSS fix at t = {t_g:.2f} s (position, velocity, heading "
                  f"{heading_src} +- {np.degrees(heading_sd):.1f} deg, tilt +- {np.degrees(tilt_sd):.1f} deg, "
                  f"sensor sigmas x{factor:g} of the prior, at most the MEMS-wide ones)")
        ctx.recorder.flag(t_from, t_g, "filter", kind, "degraded", detail)
        self.events.append({"t_s": t_g, "t_from_s": float(t_from), "kind": kind, "reason": reason,
                            "heading": heading_src, "sd_heading_rad": float(heading_sd),
                            "sensor_sd_factor": float(factor)})
        log.warning("forward filter (%s): %s", model.name, detail)
        self.good = model.snapshot()
        self.good_t = t_g
