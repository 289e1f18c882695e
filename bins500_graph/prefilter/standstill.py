"""Standstills anywhere in a drive, from the IMU: the GLRT (SHOE) detector of Skog et al. (2010).

The prefilter stage runs the detector once on the clean increments (:func:`detect_standstills`); its
segments travel on :attr:`bins500_graph.prefilter.stage.CleanImu.standstills`, so that the forward filter
(zero-velocity and zero-angular-rate updates) and the smoother (zero-velocity and zero-rotation factors)
use one detection, and each segment is a ``standstill`` note in the flag tables.

The statistic
-------------
For a window of ``W`` samples of specific force ``y_a`` [m/s^2] and angular rate ``y_w`` [rad/s], the
stance-hypothesis optimal detector (SHOE, Skog et al. 2010, eq. 15) is::

    T = 1/W sum_k ( |y_a,k - g ybar_a / |ybar_a||^2 / sigma_a^2 + |y_w,k|^2 / sigma_w^2 )

with the per-sample white-noise sigmas ``sigma_a``, ``sigma_w`` and the local gravity ``g``; at rest it is a
chi-square variable over ``W``.  It splits exactly into the spread about the window means and the means'
distance from the references (``sum |y - g u|^2 = sum |y - ybar|^2 + W (|ybar| - g)^2`` for ``u`` along
``ybar``).  A car's IMU knows its references only so well (a MEMS gyro bias of 0.1 deg/s, a 1 %
accelerometer scale error, the Earth rate that turns with the heading), so the mean terms are weighted
with the references' uncertainty ``sigma_g``, ``sigma_b`` added::

    W T = S_a / sigma_a^2 + S_w / sigma_w^2 + (|ybar_a| - g)^2 / (sigma_a^2 / W + sigma_g^2)
          + |ybar_w - b|^2 / (sigma_w^2 / W + sigma_b^2)

(``S`` the sums of squares about the window means), a chi-square variable with ``6 W - 2`` degrees of
freedom at rest; with ``sigma_g = sigma_b = 0`` and ``b = 0`` this is SHOE itself.  A window is at rest
when ``W T`` stays below the ``stationary_quantile`` of that distribution: the threshold follows from the
noise model, not from a hand constant.  At rest a window still fails with probability ``1 - quantile``
(a few times in a minute's stop at 100 Hz): gaps of at most ``bridge_s`` between still samples are closed.

Thresholds and references
-------------------------
``sigma_a = VRW / sqrt(dt)`` and ``sigma_w = ARW / sqrt(dt)`` from the filter's noise model (times
``noise_scale``), raised to the noise measured at the initial standstill when the drive starts with one
(the alignment standstill of the cyclogram, ``meta.alignment.fine_s``, or the first run of windows whose
spread alone passes, at least ``reference_min_s``).  That standstill also gives the references ``g =
|mean f|`` and ``b = mean omega`` (``sigma_g``, ``sigma_b`` their standard errors, ``sigma_b`` plus the
Earth rate); without it ``g`` is the normal gravity at the start (metadata alignment point or first GNSS
fix) with ``sigma_g`` from the accelerometer bias and scale priors, and ``b = 0`` with ``sigma_b`` from the
gyro bias prior and the Earth rate.  Where the recording has an odometer, a sample whose wheel speed
exceeds ``odometer_max_speed_mps`` is moving.

An IMU cannot tell a stop from a vibration-free cruise at constant velocity (a simulated drive has no
vibration): the users of the segments gate them with their own speed estimate (``filter.standstill.
max_speed_mps``).  No GNSS enters the detection: the outage protocol masks GNSS fixes after the prefilter.

References
----------
Skog, I., Handel, P., Nilsson, J.-O., Rantakokko, J. (2010). Zero-velocity detection - an algorithm
evaluation. IEEE Trans. Biomedical Engineering 57(11), 2657-2666 (the GLRT/SHOE statistic, eq. 15; the
moving-variance and angular-rate-energy detectors it compares).
Groves, P. D. (2013), section 15.3 (zero-velocity and zero-angular-rate updates).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from numba import njit

from bins500_graph.base.earth import OMEGA_IE, gravity_normal
from bins500_graph.config.prefilter import StandstillDetectorSettings

__all__ = ["StandstillResult", "detect_standstills", "empty_standstills", "STANDSTILL_COLUMNS"]

STANDSTILL_COLUMNS = ("start_s", "end_s")  # one row per standstill [s]
G0_MPS2 = 9.80665  # the gravity reference when the drive says nothing about where it is


def empty_standstills() -> pd.DataFrame:
    """A standstill table without rows."""
    return pd.DataFrame({c: np.zeros(0) for c in STANDSTILL_COLUMNS})


@dataclass(frozen=True)
class StandstillResult:
    """The detector's segments (``start_s, end_s`` [s]) and what it used (``info``: sigmas, references,
    threshold, counts; SI)."""

    segments: pd.DataFrame = field(default_factory=empty_standstills)
    info: dict[str, Any] = field(default_factory=dict)


@njit(cache=True)
def window_statistics(dt, dtheta, dv, W):
    """Per window of ``W`` samples (``k = n - W + 1`` windows): the spreads ``S_a``, ``S_w`` (k,) of the
    specific force ``dv / dt`` and the rate ``dtheta / dt`` about their window means, the mean's magnitude
    ``|a_mean|`` (k,) and the mean rate ``w_mean`` (k, 3); one pass, no (n, 3) temporaries.  ``dtheta``, ``dv``
    are (3, n): axis by axis, the layout of the increments' DataFrame block.

    The sums are the differences of running sums, ``c[i + W] - c[i]`` with ``c[j] = c[j - 1] + x[j - 1]``
    (a ring of the last ``W + 1`` values), the spread is ``max(sum |x|^2 - |sum x|^2 / W, 0)``: the
    operations of the numpy formulation (``np.cumsum``, ``np.sum(x * x, axis=1)``) in its order, so the same
    bits (``tests/test_standstill.py`` compares them)."""
    n = dt.shape[0]
    k = n - W + 1
    S_a, S_w = np.empty(k), np.empty(k)
    a_mag, w_mean = np.empty(k), np.empty((k, 3))
    ring_a, ring_w = np.zeros((W + 1, 3)), np.zeros((W + 1, 3))  # running sums c[j], slot j % (W + 1)
    ring_a2, ring_w2 = np.zeros(W + 1), np.zeros(W + 1)
    ca, cw = np.zeros(3), np.zeros(3)
    ca2, cw2 = 0.0, 0.0
    for j in range(1, n + 1):
        i = j - 1
        ya0, ya1, ya2 = dv[0, i] / dt[i], dv[1, i] / dt[i], dv[2, i] / dt[i]
        yw0, yw1, yw2 = dtheta[0, i] / dt[i], dtheta[1, i] / dt[i], dtheta[2, i] / dt[i]
        ca[0] += ya0
        ca[1] += ya1
        ca[2] += ya2
        cw[0] += yw0
        cw[1] += yw1
        cw[2] += yw2
        ca2 += (ya0 * ya0 + ya1 * ya1) + ya2 * ya2
        cw2 += (yw0 * yw0 + yw1 * yw1) + yw2 * yw2
        slot = j % (W + 1)
        for a in range(3):
            ring_a[slot, a] = ca[a]
            ring_w[slot, a] = cw[a]
        ring_a2[slot] = ca2
        ring_w2[slot] = cw2
        if j >= W:
            w0 = j - W  # the window of samples j - W .. j - 1
            old = w0 % (W + 1)
            sa0, sa1, sa2 = ca[0] - ring_a[old, 0], ca[1] - ring_a[old, 1], ca[2] - ring_a[old, 2]
            sw0, sw1, sw2 = cw[0] - ring_w[old, 0], cw[1] - ring_w[old, 1], cw[2] - ring_w[old, 2]
            S_a[w0] = max((ca2 - ring_a2[old]) - ((sa0 * sa0 + sa1 * sa1) + sa2 * sa2) / W, 0.0)
            S_w[w0] = max((cw2 - ring_w2[old]) - ((sw0 * sw0 + sw1 * sw1) + sw2 * sw2) / W, 0.0)
            m0, m1, m2 = sa0 / W, sa1 / W, sa2 / W
            a_mag[w0] = np.sqrt((m0 * m0 + m1 * m1) + m2 * m2)  # numpy's norm along an axis
            w_mean[w0, 0], w_mean[w0, 1], w_mean[w0, 2] = sw0 / W, sw1 / W, sw2 / W
    return S_a, S_w, a_mag, w_mean


def _runs(flag: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) indices of the runs of True."""
    edges = np.diff(np.concatenate([[0], flag.astype(np.int8), [0]]))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def detect_standstills(t: np.ndarray, dt: np.ndarray, dtheta: np.ndarray, dv: np.ndarray,
                       settings: StandstillDetectorSettings, *, initial_standstill_s: float | None = None,
                       position: tuple[float, float] | None = None,
                       odometer: pd.DataFrame | None = None) -> StandstillResult:
    """The standstills of a drive (module docstring; vectorised, one pass of cumulative sums).

    Parameters
    ----------
    t, dt : (N,) ndarray [s]  sample times (end of each interval) and intervals
    dtheta, dv : (N, 3) ndarray  calibrated increments [rad], [m/s], body axes
    settings : StandstillDetectorSettings
    initial_standstill_s : float, optional  the recording's alignment standstill from the start [s]
    position : (lat [rad], h [m]), optional  where the drive starts (normal gravity reference)
    odometer : DataFrame, optional  index ``t_s``; ``speed_mps``

    Returns
    -------
    StandstillResult
    """
    from scipy.special import chdtri  # scipy.stats costs ~2 s to import

    n = len(t)
    dt_nom = float(np.median(dt)) if n else 0.0
    W = max(int(round(settings.window_s / dt_nom)), 2) if dt_nom > 0 else 0
    info: dict[str, Any] = {"detector": "GLRT (SHOE, Skog et al. 2010) with reference uncertainty",
                            "window_samples": W, "n_standstills": 0}
    if not settings.enabled or n < 2 * W or W < 2:
        info["enabled"] = bool(settings.enabled)
        return StandstillResult(empty_standstills(), info)
    sig_a = settings.noise_scale * settings.accel_vrw_mps_rts / np.sqrt(dt_nom)
    sig_w = settings.noise_scale * settings.gyro_arw_rad_rts / np.sqrt(dt_nom)
    sig_a, sig_w = max(sig_a, 1e-9), max(sig_w, 1e-12)
    # (3, n) C-contiguous: a DataFrame's columns come out of ``to_numpy`` as the transpose of that, no copy here
    S_a, S_w, mag, w_mean = window_statistics(np.ascontiguousarray(dt, float), np.ascontiguousarray(dtheta.T, float),
                                              np.ascontiguousarray(dv.T, float), W)
    dof_spread = 6 * (W - 1)
    gate_spread = float(chdtri(dof_spread, 1.0 - settings.stationary_quantile))

    # the initial standstill: the cyclogram's, else the first run of windows whose spread alone passes
    n_ref = 0
    if initial_standstill_s is not None and initial_standstill_s >= settings.reference_min_s:
        n_ref = int(np.searchsorted(t, t[0] - dt[0] + float(initial_standstill_s), side="right"))
        source = "alignment metadata"
    else:
        quiet = S_a / sig_a ** 2 + S_w / sig_w ** 2 <= gate_spread
        starts, ends = _runs(quiet)
        if len(starts) and starts[0] == 0:
            n_ref = int(ends[0]) + W - 1  # the samples the quiet windows cover
        source = "first quiet run"
    T_ref = float(np.sum(dt[:n_ref])) if n_ref else 0.0
    if n_ref >= 2 * W and T_ref >= settings.reference_min_s:
        y_a, y_w = dv[:n_ref] / dt[:n_ref, None], dtheta[:n_ref] / dt[:n_ref, None]
        f_ref, w_ref = y_a.mean(axis=0), y_w.mean(axis=0)
        # the noise measured there raises the model's (vibration of a running engine)
        sig_a = max(sig_a, float(np.sqrt(np.mean(np.var(y_a, axis=0)))))
        sig_w = max(sig_w, float(np.sqrt(np.mean(np.var(y_w, axis=0)))))
        g_ref, b_ref = float(np.linalg.norm(f_ref)), w_ref
        sd_g = sig_a / np.sqrt(n_ref)
        sd_b = float(np.hypot(sig_w / np.sqrt(n_ref), OMEGA_IE))
        ref = {"source": source, "duration_s": T_ref}
    else:
        if position is not None:
            g_north, g_down = gravity_normal(position[0], position[1])
            g_ref = float(np.hypot(g_north, g_down))
        else:
            g_ref = G0_MPS2
        b_ref = np.zeros(3)
        sd_g = float(np.hypot(settings.accel_bias_sd_mps2, settings.accel_scale_sd * g_ref))
        if position is None:
            sd_g = float(np.hypot(sd_g, 0.03))  # normal gravity spans 9.78-9.83 m/s^2 over the latitudes
        sd_b = float(np.hypot(settings.gyro_bias_sd_rps, OMEGA_IE))
        ref = {"source": "noise model and priors (no initial standstill)", "duration_s": 0.0}
    stat = (S_a / sig_a ** 2 + S_w / sig_w ** 2 + (mag - g_ref) ** 2 / (sig_a ** 2 / W + sd_g ** 2)
            + np.sum((w_mean - b_ref) ** 2, axis=1) / (sig_w ** 2 / W + sd_b ** 2))
    dof = 6 * W - 2
    gate = float(chdtri(dof, 1.0 - settings.stationary_quantile))
    still_win = stat <= gate
    # a sample is at rest when the window centred on it is
    still = np.zeros(n, bool)
    half = W // 2
    still[half:half + len(still_win)] = still_win
    # a window at rest fails the gate with probability 1 - quantile: bridge short gaps inside a stop
    n_bridge = int(round(settings.bridge_s / dt_nom))
    if n_bridge > 0:
        starts, ends = _runs(~still)
        inner = (starts > 0) & (ends < n) & (ends - starts <= n_bridge)
        for a, b in zip(starts[inner], ends[inner]):
            still[a:b] = True
    if odometer is not None and len(odometer):
        t_o = odometer.index.to_numpy(float)
        speed = np.abs(odometer["speed_mps"].to_numpy(float))
        k = np.clip(np.searchsorted(t_o, t), 1, len(t_o) - 1)
        near = np.where(np.abs(t_o[k - 1] - t) < np.abs(t_o[k] - t), k - 1, k)
        still &= ~(speed[near] > settings.odometer_max_speed_mps)
    starts, ends = _runs(still)
    t_start_iv = t - dt  # start of each sample's interval
    rows = []
    for a, b in zip(starts, ends):
        t0, t1 = float(t_start_iv[a]), float(t[b - 1])
        if t1 - t0 >= settings.min_duration_s and t1 - t0 > 2.0 * settings.trim_s:
            rows.append((t0 + settings.trim_s, t1 - settings.trim_s))
    segments = pd.DataFrame(rows, columns=list(STANDSTILL_COLUMNS)) if rows else empty_standstills()
    info.update({"enabled": True, "sigma_accel_mps2": sig_a, "sigma_gyro_rps": sig_w, "gravity_mps2": g_ref,
                 "sd_gravity_mps2": sd_g, "gyro_reference_rps": np.asarray(b_ref, float).tolist(),
                 "sd_gyro_reference_rps": sd_b, "dof": dof, "threshold": gate / W,
                 "stationary_quantile": settings.stationary_quantile, "reference": ref,
                 "n_standstills": len(segments),
                 "standstill_s": float(np.sum(segments["end_s"] - segments["start_s"])) if len(segments) else 0.0})
    return StandstillResult(segments, info)
