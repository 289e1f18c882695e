"""A GNSS velocity that is a mean over a window: what the IMU says it should differ from the velocity at its epoch.

Many receivers give a velocity that is not the velocity at the epoch but a mean over an interval (a
Doppler or carrier-phase velocity over the epoch interval; a velocity resampled between two such log rows,
:func:`bins500_graph.io.importers.gnss.align_velocity`).  Such a velocity, tagged ``t``, is

    v_meas(t) = mean of v(t + tau) over tau in [-w/2, w/2],

and it differs from ``v(t)`` by the mean over the window of ``dv(tau) = integral from t to t + tau of
(R_nb f_b + g_n)``: the IMU's own velocity change around the epoch, which it measures far better than any
GNSS velocity noise over a fraction of a second (Coriolis and transport rate, below 1e-3 m/s^2, are left
out).  Under a constant acceleration the mean of ``dv`` over a centred window is 0; at a shock or a body
oscillation (a roof-mounted unit rolling at 2-3 Hz over a bump) it is the part of the velocity swing the
window averages away.  The filter and the smoother subtract it from the measurement
(``v_meas - mean dv = v(t)`` to the IMU's accuracy), so that both compare like with like
(``filter.gnss.vel_window_s``, ``smoother.gnss.vel_window_s``; default the installation's
``time.gnss_vel_window_s``, 0 where it has none: the velocity at the epoch).

On the real rtklib drive the velocity lags its positions by 0.128 s, half its 0.25 s interval (an
interval mean); resampled at the position epochs it is the mean of the two intervals about the epoch,
``w = 0.5 s``.  Over the drive's 2036 velocity updates the innovation RMS is 6.6 cm/s compared with the
velocity at the epoch and 4.6 cm/s compared with that mean; the 7 velocity updates rejected at the
drive's strongest shocks all fall inside the gate with the receiver's own sigmas (docs/real-data.md,
section 1, session 7).

The forward filter looks ``w/2`` ahead in the IMU for this, as the velocity itself looks ahead after the
velocity-lag repair.

References
----------
Groves, P. D. (2013). *Principles of GNSS, Inertial, and Multisensor Integrated Navigation Systems*, 2nd ed.,
chapters 9 (GNSS velocity from Doppler and carrier-phase measurements) and 14 (INS/GNSS integration:
measurement timing).
"""

from __future__ import annotations

import numpy as np

__all__ = ["SAMPLES_PER_WINDOW", "vel_window_s", "velocity_window_offset"]

#: points of the window mean (midpoint rule; the IMU velocity interpolated linearly between its samples)
SAMPLES_PER_WINDOW = 25


def vel_window_s(configured: float | None, installation) -> float:
    """The window [s] of a GNSS velocity: ``configured`` (``filter.gnss.vel_window_s``,
    ``smoother.gnss.vel_window_s``) where set, else the installation's ``gnss_vel_window_s``
    (:class:`~bins500_graph.base.tables.InstallationMeta`; 0 where it states none)."""
    if configured is not None:
        return float(configured)
    return float(getattr(installation, "gnss_vel_window_s", 0.0) or 0.0)


def velocity_window_offset(t: np.ndarray, dt: np.ndarray, dv_b: np.ndarray, t_epoch: np.ndarray,
                           R_nb: np.ndarray, g_down: np.ndarray, window_s: float) -> np.ndarray:
    """``mean over the window of v(t + tau) - v(t)`` (k, 3) [m/s], NED, at each epoch (module docstring).

    Parameters
    ----------
    t, dt : (N,) [s]  IMU sample times (end of each interval) and intervals
    dv_b : (N, 3) [m/s]  velocity increments (specific force x dt), IMU axes
    t_epoch : (k,) [s]  the epochs
    R_nb : (k, 3, 3) or (3, 3)  attitude at each epoch (held over its window)
    g_down : (k,) or float [m/s^2]  gravity (down) at each epoch
    window_s : float [s]  the window; 0 or less gives zeros
    """
    t_epoch = np.atleast_1d(np.asarray(t_epoch, float))
    k = len(t_epoch)
    out = np.zeros((k, 3))
    if window_s <= 0.0 or k == 0 or len(t) < 2:
        return out
    R_nb = np.broadcast_to(np.asarray(R_nb, float), (k, 3, 3))
    g_down = np.broadcast_to(np.asarray(g_down, float), (k,))
    half = 0.5 * window_s
    lo = np.maximum(np.searchsorted(t, t_epoch - half, side="left") - 1, 0)
    hi = np.minimum(np.searchsorted(t, t_epoch + half, side="right") + 1, len(t))
    taus = -half + (np.arange(SAMPLES_PER_WINDOW) + 0.5) * (window_s / SAMPLES_PER_WINDOW)
    for e in range(k):  # per epoch, its window of a few dozen samples (no per-sample loop)
        sl = slice(lo[e], hi[e])
        dv_n = dv_b[sl] @ R_nb[e].T
        dv_n[:, 2] += g_down[e] * dt[sl]
        # the IMU velocity (up to a constant) at the window's start and at each sample's end, linear between
        t_knots = np.r_[t[lo[e]] - dt[lo[e]], t[sl]]
        v_knots = np.vstack([np.zeros(3), np.cumsum(dv_n, axis=0)])
        tq = t_epoch[e] + np.r_[0.0, taus]
        v = np.column_stack([np.interp(tq, t_knots, v_knots[:, i]) for i in range(3)])
        out[e] = np.mean(v[1:], axis=0) - v[0]
    return out
