"""The GNSS-IMU time-offset diagnostic (receiver clock drift): the response of the GNSS innovations to
a time-tag offset, carried through the filter, and the regression of the innovations on it.

A fix tagged ``t`` holds the antenna at ``t - dt_g`` (``dt_g`` = GNSS time minus IMU time): the
innovation (computed minus measured) gains ``u dt_g``, with ``u`` the velocity (position
observations) or the acceleration (velocity observations) in the observation's coordinates.  The
closed-loop filter absorbs part of it into its states, so the innovation is ``s_k dt_g`` with the
sensitivity ``s_k = u_k + H_k sigma_k``; the state sensitivity follows the filter,
``sigma+ = sigma- - K s`` at an update and ``sigma- = Phi sigma+`` between epochs.
:func:`clock_offset_diagnostic` fits a constant offset and a drift rate over the run, and a constant
offset per window (``info["clock"]``, the ``clock/gnss_time_offset`` flags).

Both error models use it unchanged: ``Phi`` comes from the model's continuous-time ``F`` of the last
covariance chunk, ``u`` from the measurement (:attr:`bins500_graph.filter.protocol.Rows.clock_u`).

References
----------
Groves, P. D. (2013), section 14.3.3 (time synchronisation of INS/GNSS) and 3.2.3 (transition matrix
by a power series).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
from numba import njit

CLOCK_WINDOW_S = 60.0  # windows of the time-offset estimate [s]
CLOCK_THRESHOLD_S = 0.005  # a window is flagged when |offset| exceeds this and CLOCK_SIGMA sigmas
CLOCK_SIGMA = 3.0
CLOCK_MIN_UPDATES = 5  # updates a window needs for an estimate


class ClockSensitivity:
    """Response of the innovations to a GNSS time-tag offset ``dt_g`` (module docstring).

    Two columns: a constant offset and an offset growing as ``t - t_ref`` (drift rate); ``Phi`` between
    epochs from the last continuous-time ``F`` by a 3rd-order series.
    """

    def __init__(self, n: int, t_ref: float):
        self.sig = np.zeros((n, 2))
        self.t_ref = float(t_ref)
        self.t_prev: float | None = None
        self.rows: list[tuple] = []

    def propagate(self, F: np.ndarray, t_s: float) -> None:
        """Carry the state sensitivity to epoch ``t_s`` [s] with the continuous-time ``F`` (n, n)."""
        if self.t_prev is not None and t_s > self.t_prev:
            # (I + A + A^2 / 2 + A^3 / 6) sig by products with the (n, 2) sensitivity only (Horner): three thin
            # products instead of two n x n ones
            A = F * (t_s - self.t_prev)
            sig = self.sig
            self.sig = sig + A @ (sig + 0.5 * (A @ (sig + (A @ sig) / 3.0)))
        self.t_prev = t_s

    def update(self, H, outcome, u, t_s, z, S_diag) -> None:
        """Record one update's innovation ``z`` and sensitivity and apply the filter's gain
        (``outcome.gain``) to it; a measurement that is not GNSS (``u`` None: no response to the GNSS time
        tags) is not recorded, but its gain still acts on the state sensitivity (``sigma+ = sigma- - K H
        sigma-``)."""
        if outcome.dx is None:
            return  # rejected: neither used here nor by the filter (nor recorded)
        H = np.ascontiguousarray(H, dtype=float)
        Kt = np.ascontiguousarray(outcome.gain.T)  # the gain's transpose (m, n), C-ordered as the updater makes it
        if u is None:
            m = len(H)
            self.sig = sensitivity_step(self.sig, H, Kt, np.zeros(m), 0.0, False, np.ones(m), 1.0)[1]
            return
        s, self.sig, w = sensitivity_step(self.sig, H, Kt, np.array(u, float), float(t_s - self.t_ref), True,
                                          np.asarray(S_diag, float), float(outcome.inflation))
        self.rows.append((float(t_s), np.array(z, float), s, w))

    def update_reference(self, H, outcome, u, t_s, z, S_diag) -> None:
        """:meth:`update` in numpy (the reference of :func:`sensitivity_step`)."""
        if u is None:
            if outcome.dx is not None:
                self.sig = self.sig - outcome.gain @ (H @ self.sig)
            return
        u = np.asarray(u, float)
        s = H @ self.sig + np.stack([u, u * (t_s - self.t_ref)], axis=1)  # (m, 2)
        if outcome.dx is None:
            return
        w = 1.0 / (np.maximum(S_diag, 1e-300) * outcome.inflation)
        self.rows.append((float(t_s), np.asarray(z, float).copy(), s, w))
        self.sig = self.sig - outcome.gain @ s


@njit(cache=True)
def sensitivity_step(sig, H, Kt, u, dt_ref, with_u, S_diag, inflation):
    """One used update of :class:`ClockSensitivity` compiled: ``s = H sig + [u, u dt_ref]`` (``with_u``; else
    ``H sig``), ``sig+ = sig - K s`` (``K = Kt^T``, F-ordered as numpy's gain: the same BLAS calls, the same
    bits), and the weights ``1 / (max(S_ii, 1e-300) inflation)``; returns ``(s, sig+, w)``."""
    m = H.shape[0]
    s = np.dot(H, sig)
    w = np.zeros(m)
    if with_u:
        for i in range(m):
            s[i, 0] = s[i, 0] + u[i]
            s[i, 1] = s[i, 1] + u[i] * dt_ref
            v = S_diag[i]
            if v < 1e-300:
                v = 1e-300
            w[i] = 1.0 / (v * inflation)
    return s, sig - np.dot(Kt.T, s), w


def gnss_acceleration(t_s: np.ndarray, vel_n: np.ndarray) -> np.ndarray:
    """Acceleration of the antenna (k, 3) [m/s^2] from the GNSS velocities ``vel_n`` (k, 3) at ``t_s``
    (k,) [s] (central differences; zero where undefined)."""
    if len(t_s) < 3:
        return np.zeros((len(t_s), 3))
    acc = np.stack([np.gradient(vel_n[:, i], t_s) for i in range(3)], axis=1)
    return np.where(np.isfinite(acc), acc, 0.0)


def clock_offset_diagnostic(rows, window_s: float = CLOCK_WINDOW_S, threshold_s: float = CLOCK_THRESHOLD_S,
                            n_sigma: float = CLOCK_SIGMA) -> tuple[dict[str, Any], pd.DataFrame]:
    """GNSS-IMU time offset from the GNSS innovations regressed on their sensitivity (``z = s dt_g``).

    Returns ``(info, significant_windows)``: ``info`` holds the offset at the navigation start and the
    drift rate (a two-parameter weighted least-squares fit over the run, sigmas scaled by
    ``sqrt(max(1, chi2/dof))``), and per window of ``window_s`` the offset [ms] and its sigma; a window
    is significant when ``|offset| > n_sigma sigma`` and ``> threshold_s``.  Positive: the GNSS time
    tags are late (the fix shows where the vehicle was ``offset`` earlier).
    """
    empty = pd.DataFrame(columns=["t_start_s", "t_end_s", "offset_ms", "sd_ms"])
    info: dict[str, Any] = {"window_s": window_s, "threshold_ms": threshold_s * 1e3, "n_sigma": n_sigma,
                            "offset_ms": None, "sd_offset_ms": None, "drift_ppm": None, "sd_drift_ppm": None,
                            "chi2_per_dof": None, "n_updates": 0, "windows": [], "n_significant": 0}
    if not rows:
        return info, empty
    t = np.concatenate([np.full(len(r[1]), r[0]) for r in rows])
    z = np.concatenate([r[1] for r in rows])
    s = np.concatenate([r[2] for r in rows])
    w = np.concatenate([r[3] for r in rows])
    uid = np.repeat(np.arange(len(rows)), [len(r[1]) for r in rows])  # the update each component belongs to
    ok = np.isfinite(z) & np.all(np.isfinite(s), axis=1) & np.isfinite(w)
    t, z, s, w, uid = t[ok], z[ok], s[ok], w[ok], uid[ok]
    info["n_updates"] = len(rows)
    if len(z) < 3:
        return info, empty
    N = (s * w[:, None]).T @ s
    b = (s * w[:, None]).T @ z
    try:
        x = np.linalg.solve(N, b)
        cov = np.linalg.inv(N)
    except np.linalg.LinAlgError:
        return info, empty
    r = z - s @ x
    dof = max(len(z) - 2, 1)
    chi2 = float(np.sum(w * r * r)) / dof
    scale = np.sqrt(max(1.0, chi2))
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0)) * scale
    info.update({"offset_ms": float(x[0] * 1e3), "sd_offset_ms": float(sd[0] * 1e3), "drift_ppm": float(x[1] * 1e6),
                 "sd_drift_ppm": float(sd[1] * 1e6), "chi2_per_dof": chi2})
    # windows: constant offset each
    t_ref = float(np.min(t))
    k = np.floor((t - t_ref) / window_s).astype(np.int64)
    n_w = int(k.max()) + 1
    sc = s[:, 0]
    num = np.bincount(k, w * sc * z, n_w)
    den = np.bincount(k, w * sc * sc, n_w)
    cnt = np.bincount(k, None, n_w)  # scalar residuals per window (the degrees of freedom)
    n_upd = np.bincount(k[np.unique(uid, return_index=True)[1]], None, n_w)  # updates per window
    good = (den > 0) & (n_upd >= CLOCK_MIN_UPDATES)
    off = np.where(good, num / np.where(den > 0, den, 1.0), np.nan)
    res2 = np.bincount(k, w * (z - sc * np.nan_to_num(off)[k]) ** 2, n_w)
    chi_w = np.where(cnt > 1, res2 / np.maximum(cnt - 1, 1), 1.0)
    sd_w = np.where(good, np.sqrt(np.maximum(chi_w, 1.0) / np.where(den > 0, den, 1.0)), np.nan)
    sig = good & (np.abs(off) > n_sigma * sd_w) & (np.abs(off) > threshold_s)
    t0 = t_ref + np.arange(n_w) * window_s
    t1 = np.minimum(t0 + window_s, float(np.max(t)))
    info["windows"] = [{"t_start_s": float(a), "t_end_s": float(b_), "offset_ms": float(o * 1e3),
                        "sd_ms": float(d * 1e3), "significant": bool(g)}
                       for a, b_, o, d, g, ok_ in zip(t0, t1, off, sd_w, sig, good) if ok_]
    info["n_significant"] = int(np.sum(sig))
    windows = pd.DataFrame({"t_start_s": t0[sig], "t_end_s": t1[sig], "offset_ms": off[sig] * 1e3,
                            "sd_ms": sd_w[sig] * 1e3})
    return info, windows
