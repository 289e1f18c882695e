"""Robust prefilter of the IMU increments: predictive check, fault repair, smoothing, calibration.

This module runs the steps in order (:func:`prefilter`); each step lives in its own module:
:mod:`~bins500_graph.prefilter.integrity` (non-finite, dropped, stuck),
:mod:`~bins500_graph.prefilter.predictor` (the predictor and its residuals),
:mod:`~bins500_graph.prefilter.noise` (noise level), :mod:`~bins500_graph.prefilter.spikes` (detection
and repair), :mod:`~bins500_graph.prefilter.smoothing`, :mod:`~bins500_graph.prefilter.calibrate`, and the
fault table :mod:`~bins500_graph.prefilter.faults`.

The primary processing of the BINS-500 sensor signals as one robust digital filter (Chernodarov
et al., section 2: "input predictive check by a combined chi^2 / G^2 goodness-of-fit criterion,
localisation and repair of random faults, suppression of noise by recursive smoothing, and the
calibration coefficients").  Steps, per axis of both triads (six channels):

1. *Non-finite samples* (NaN, inf) are replaced by linear interpolation and logged ``nonfinite``;
   a non-finite or non-positive ``dt`` is replaced by the nominal interval.
2. *Dropped samples*: a gap in ``t_s`` or a ``dt`` above ``dropped_dt_ratio`` times the nominal
   interval (the median ``dt``) is logged ``dropped`` (sensor ``imu``, axis ``all``, ``samples`` =
   the number missing).  The check works on rate-equivalent increments ``x dt_nom / dt``, so a
   ``dt`` carrying two samples is not a spike; samples near a time gap are not checked.
3. *Predictive check* (the chi^2 part): each sample ``y_k`` is predicted by a local least-squares
   polynomial of degree ``p`` through its neighbours, ``yhat_k = sum_j w_j y_{k+o_j}``:
   ``two_sided`` uses ``o = -h..-1, 1..h`` (interpolation; exact for polynomials of degree
   ``p + 1`` by symmetry, so 1 kHz car dynamics leave ~1e-11 rad of prediction error), ``causal``
   uses ``o = -2h..-1`` (extrapolation, as a real-time filter must).  The residual
   ``r_k = y_k - yhat_k`` has variance ``sigma^2 (1 + sum w_j^2)`` for white noise ``sigma``.
   ``z_k = r_k / sigma_r`` with ``z_k^2 ~ chi^2(1)``; ``|z_k| > spike_threshold_sigma`` at a
   local maximum of ``|z|`` (two-sided: a spike leaks ``w_j`` of itself into its neighbours'
   residuals) is a *spike*, replaced by its prediction.  Spikes closer than ``h`` are resolved in
   further passes (``max_passes``).
4. *Noise level* (the G^2 part): ``sigma_r`` is a running robust estimate, the MAD of the
   residuals (every second one, for speed) over blocks of ``noise_block_s``, averaged over three
   neighbouring blocks (about 3 % relative scatter at 1 kHz), so the
   threshold adapts; a block whose sigma departs from the median of the preceding
   ``noise_reference_s`` by more than ``noise_jump_ratio`` is logged ``noise_level``.  Floors:
   quantisation step / sqrt(12) (LSB given or detected from the data) and
   ``sigma_floor_relative`` times the block's mean |increment| (ideal, noise-free data).  A
   channel whose measured white noise density lies below ``gyro_min_noise_rad_rts`` /
   ``accel_min_noise_mps_rts`` (far below any real sensor) and which is not quantised has no noise
   model for a chi-square test: its fault checks are off (stats say so), so ideal simulated data
   pass through unchanged.
5. *Stuck channel*: a run of at least ``stuck_min_samples`` identical raw values whose probability
   under the measured reference noise level (no floors), ``p_eq^(K-1)`` with
   ``p_eq = q / (2 sqrt(pi) sigma)``, is below ``stuck_probability_max``, is logged ``stuck`` (not
   repaired; the run and its edges are excluded from the spike check).
6. *Smoothing*: a Butterworth low-pass of ``smoothing_order`` (0 = off, the default: it delays the
   signal) at ``smoothing_cutoff_hz``, run as second-order sections with steady-state initial
   conditions; unit DC gain, so the integral of the increments is kept.  Its white-noise variance
   ratio ``sum h_k^2`` (impulse response ``h``) and DC group delay ``sum k h_k / sum h_k`` are in
   the stats.
7. *Calibration* last: ``u = (I + E(T))^-1 (raw - b(T) dt)`` with ``T`` interpolated from the
   temperature table (``temp_ref_c`` without one), :mod:`bins500_graph.calibration.model`.

The fault table has one row per event: ``t_s, sensor ("gyro"/"accel"/"imu"), axis ("x".."z",
"all", "dt"), kind ("spike"/"stuck"/"dropped"/"noise_level"/"nonfinite"), size`` (spike: residual
in units of the per-sample noise sigma; noise_level: the sigma ratio; stuck/dropped: NaN),
``samples`` (samples concerned) and ``repaired``.

References
----------
Chernodarov, A. V. et al. Semi-natural testing of the software of the BINS-500 inertial-satellite
navigation system (``shared/seed``), section 2, and its references [4] and [6] on robust digital
filtering and fault localisation.
Savitzky, A., Golay, M. J. E. (1964). Smoothing and differentiation of data by simplified least
squares procedures. *Analytical Chemistry*, 36(8), 1627-1639 (the local polynomial predictor).
Hampel, F. R. (1974). The influence curve and its role in robust estimation. *JASA*, 69(346),
383-393 (MAD scale estimate, 1.4826 MAD).
Oppenheim, A. V., Schafer, R. W. (2010). *Discrete-Time Signal Processing*, 3rd ed., sections 5.1
and 6.3 (group delay, second-order sections).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import pandas as pd

from bins500_graph.base import progress
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import AXES, DTHETA_COLUMNS, DV_COLUMNS, IMU_COLUMNS, check_columns
from bins500_graph.calibration.model import Calibration
from bins500_graph.config.prefilter import PrefilterSettings
from bins500_graph.prefilter.calibrate import calibrate_increments, temperature_at
from bins500_graph.prefilter.faults import count_faults, events_from_mask, fault_frame
from bins500_graph.prefilter.integrity import dropped_samples, repair_intervals, repair_nonfinite, stuck_channel
from bins500_graph.prefilter.noise import block_sigmas, detect_quantum, measured_noise, noise_level_jumps
from bins500_graph.prefilter.predictor import predictor_weights, residuals_and_blocks
from bins500_graph.prefilter.smoothing import (NO_SMOOTHING, butterworth_sos, smooth_channel, smoothing_response,
                                               unit_initial_state)
from bins500_graph.prefilter.spikes import spike_threshold, spikes_causal, spikes_two_sided, tail_count

__all__ = ["CHANNELS", "PrefilterResult", "prefilter"]

log = logging.getLogger(__name__)

#: the six channels, ``(sensor, axis, column)``, in the order of the prefilter's (6, n) arrays
CHANNELS = tuple(("gyro", a, c) for a, c in zip(AXES, DTHETA_COLUMNS)) + tuple(
    ("accel", a, c) for a, c in zip(AXES, DV_COLUMNS))


@dataclass(frozen=True)
class PrefilterResult:
    """Output of :func:`prefilter`.

    Attributes
    ----------
    imu : pandas.DataFrame
        Cleaned and calibrated increments, same index and columns as the input.
    faults : pandas.DataFrame
        One row per fault event, columns :data:`~bins500_graph.prefilter.faults.FAULT_COLUMNS`.
    interval_s : float
        Nominal interval of the input samples [s]: the median of the usable ``dt`` (0 without samples).
    stats : dict
        ``samples``, ``faults`` (count per kind), ``repaired``, per-channel noise sigma and
        quantum, ``false_alarm_rate_per_sample`` (Gaussian rate at the threshold scaled by the
        observed 3-sigma tail ratio), ``smoothing`` (order, cutoff, ``noise_variance_ratio``,
        ``noise_reduction_db``, ``group_delay_s``).
    """

    imu: pd.DataFrame
    faults: pd.DataFrame
    interval_s: float
    stats: dict[str, Any]


@dataclass(frozen=True)
class _ChannelCheck:
    """What the checks of every channel share (one prefilter run): settings, time axis, predictor,
    noise blocks, smoothing sections."""

    cfg: PrefilterSettings
    t_s: np.ndarray
    dt_nom: float
    checkable: np.ndarray
    offsets: np.ndarray
    weights: np.ndarray
    radius: int
    res_to_raw: float
    block: int
    span: int
    sos: np.ndarray | None
    zi_unit: np.ndarray | None

    def smooth(self, y: np.ndarray) -> np.ndarray:
        return y if self.sos is None else smooth_channel(self.sos, self.zi_unit, y)

    def run(self, x: np.ndarray, y: np.ndarray, sensor: str, axis: str):
        """Steps 3-6 on one channel: raw ``x`` (n,), rate-equivalent ``y`` (n,, a private array: repaired
        in place).  Returns ``(y_clean, fault rows, channel stats, finite residuals, residuals over 3
        sigma)``."""
        cfg, t_s, n, block, radius, res_to_raw = self.cfg, self.t_s, len(x), self.block, self.radius, self.res_to_raw
        rows: list[tuple] = []
        quantum_cfg = cfg.gyro_quantum_rad if sensor == "gyro" else cfg.accel_quantum_mps
        quantum = detect_quantum(x) if quantum_cfg is None else float(quantum_cfg)

        # 3-4. residuals, robust block sigma (with floors), noise-level test
        r, sig_blk, absmean_blk = residuals_and_blocks(y, self.checkable, self.offsets, self.weights, block, 2)
        # a chi-square check needs a noise model: a channel whose measured white noise lies below
        # any real sensor's (ideal or noise-free simulated data) has none, and what the predictor
        # then sees is the dynamics it cannot follow, not faults
        min_density = cfg.gyro_min_noise_rad_rts if sensor == "gyro" else cfg.accel_min_noise_mps_rts
        measured = measured_noise(sig_blk, res_to_raw)
        density = measured / math.sqrt(self.dt_nom)  # per sqrt(s)
        if np.isfinite(measured) and density < min_density and quantum == 0.0:
            log.info("prefilter: %s %s is noise-free (%.2e per sqrt(s) < %.1e): fault checks off",
                     sensor, axis, density, min_density)
            return self.smooth(y), rows, {"noise_sd_per_sample": measured, "noise_density_per_rts": density,
                                          "quantum": quantum, "spikes": 0,
                                          "checks": "off: noise-free channel"}, 0, 0
        sig_floored, sig_local = block_sigmas(sig_blk, absmean_blk, quantum, cfg.sigma_floor_relative, res_to_raw)
        jump, level_ratio = noise_level_jumps(sig_floored, self.span, cfg.noise_jump_ratio)
        for start, length in zip(*events_from_mask(jump)):
            seg = level_ratio[start:start + length]
            size = float(seg[np.argmax(np.abs(np.log(seg)))])
            rows.append((t_s[start * block], sensor, axis, "noise_level", size,
                         int(min(n, (start + length) * block) - start * block), False))

        # 5. stuck runs (raw values), against the reference noise level
        check_ch = self.checkable
        for s, length in zip(*stuck_channel(x, sig_blk, self.span, res_to_raw, block, quantum,
                                            cfg.stuck_min_samples, cfg.stuck_probability_max)):
            rows.append((t_s[s], sensor, axis, "stuck", np.nan, int(length), False))
            # a stuck run is no spike, nor are its edges (the signal moved on meanwhile)
            if check_ch is self.checkable:
                check_ch = self.checkable.copy()
            check_ch[max(0, s - radius):s + length + radius] = False
            r[max(0, s - radius):s + length + radius] = np.nan

        # 3. spikes: detect and repair, at the threshold the channel's own residual tail calls for
        thr, tail = spike_threshold(r, sig_local, block, cfg.spike_threshold_sigma)
        cap = max(16, n // 20)
        sp_idx = np.empty(cap, dtype=np.int64)
        sp_z = np.empty(cap)
        if cfg.predictor == "two_sided":
            nsp = spikes_two_sided(y, r, check_ch, self.offsets, self.weights, sig_local, block, thr,
                                   cfg.max_passes, cfg.repair_spikes, sp_idx, sp_z)
        else:
            nsp = spikes_causal(y, check_ch, self.offsets, self.weights, sig_local, block, thr,
                                cfg.repair_spikes, sp_idx, sp_z)
        if nsp > cap:
            log.warning("prefilter: %s %s: %d spikes, only the first %d logged", sensor, axis, nsp, cap)
        for k, z in zip(sp_idx[:min(nsp, cap)], sp_z[:min(nsp, cap)]):
            rows.append((t_s[k], sensor, axis, "spike", float(z / res_to_raw), 1, bool(cfg.repair_spikes)))
        n_ok, n_over3 = tail_count(r, sig_local, block, 3.0)
        # after repair r is refreshed around the spikes; without repair discount them
        if not (cfg.repair_spikes and cfg.predictor == "two_sided"):
            n_over3 = max(0, n_over3 - nsp)

        # 6. smoothing
        y = self.smooth(y)
        sig_raw = measured_noise(sig_floored, res_to_raw)
        return y, rows, {"noise_sd_per_sample": sig_raw, "noise_density_per_rts": sig_raw / math.sqrt(self.dt_nom),
                         "quantum": quantum, "spikes": int(nsp), "threshold_sigma": thr, **tail}, n_ok, n_over3


# ----------------------------------------------------------------------------------------------
# the prefilter


def prefilter(imu: pd.DataFrame, calibration: Calibration | None,
              config: PrefilterSettings | Mapping[str, Any] | None = None,
              temperature: pd.DataFrame | None = None) -> PrefilterResult:
    """Clean, repair, optionally smooth and calibrate IMU increments.

    Parameters
    ----------
    imu : pandas.DataFrame
        Index ``t_s`` [s], columns ``dt`` [s], ``dtheta_x..z`` [rad], ``dv_x..z`` [m/s] in the
        sensor axes (raw, uncalibrated).  Not modified.
    calibration : Calibration or None
        Applied last (``None``: identity).
    config : PrefilterSettings or dict, optional
        The settings, or the ``prefilter`` section (dict with unit-suffixed keys; defaults where absent).
    temperature : pandas.DataFrame, optional
        Index ``t_s``, column ``temp_c`` [deg C]; interpolated to the IMU times.

    Returns
    -------
    PrefilterResult
    """
    cfg = config if isinstance(config, PrefilterSettings) else PrefilterSettings.from_section(config)
    calibration = calibration if calibration is not None else Calibration()
    check_columns(imu, IMU_COLUMNS, "IMU")
    n = len(imu)
    t_s = imu.index.to_numpy(dtype=float)
    # the gap, predictor and interpolation steps assume a time axis: refuse one that is not
    bad_t = np.flatnonzero(~np.isfinite(t_s) | np.r_[False, np.diff(t_s) < 0])
    if len(bad_t):
        raise Bins500Error(f"prefilter: IMU time stamps must be finite and non-decreasing; sample "
                           f"{int(bad_t[0])} at t_s = {t_s[bad_t[0]]!r} is not (read recordings with "
                           f"read_recording, which refuses such files)")
    raw = np.stack([imu[c].to_numpy(dtype=float) for _, _, c in CHANNELS])  # (6, n), a copy
    stats: dict[str, Any] = {"samples": int(n), "channels": {}}

    if n == 0:
        return PrefilterResult(imu=imu.copy(), faults=fault_frame([]), interval_s=0.0,
                               stats=_finish_stats(stats, [], cfg))

    # 1. non-finite / non-positive dt (nominal interval), non-finite samples
    dt, dt_nom, fault_rows = repair_intervals(t_s, imu["dt"].to_numpy(dtype=float))
    rate_hz = 1.0 / dt_nom
    raw, rows = repair_nonfinite(raw, t_s, CHANNELS)
    fault_rows += rows

    if not cfg.enabled:
        out = _assemble(imu, raw, dt, calibration, cfg, temperature, t_s)
        stats["enabled"] = False
        return PrefilterResult(imu=out, faults=fault_frame(fault_rows), interval_s=dt_nom,
                               stats=_finish_stats(stats, fault_rows, cfg))

    # 2. dropped samples
    offsets, weights = predictor_weights(cfg.predictor, cfg.predictor_half_window_samples, cfg.predictor_degree)
    radius = int(np.abs(offsets).max())
    checkable, rows = dropped_samples(t_s, dt, dt_nom, cfg.dropped_dt_ratio, radius)
    fault_rows += rows
    # rate-equivalent increments: a dt carrying two samples is no spike
    norm = None if np.all(dt == dt_nom) else dt_nom / dt

    pred_var = float(np.sum(weights ** 2))
    thr = cfg.spike_threshold_sigma
    smoothing: dict[str, Any] = dict(NO_SMOOTHING, order=int(cfg.smoothing_order))
    sos = zi_unit = None
    if cfg.smoothing_order > 0:
        sos = butterworth_sos(cfg.smoothing_order, cfg.smoothing_cutoff_hz, rate_hz)
        smoothing.update(smoothing_response(sos, rate_hz), cutoff_hz=float(cfg.smoothing_cutoff_hz))
        zi_unit = unit_initial_state(sos)
    check = _ChannelCheck(
        cfg=cfg, t_s=t_s, dt_nom=dt_nom, checkable=checkable, offsets=offsets, weights=weights, radius=radius,
        res_to_raw=1.0 / math.sqrt(1.0 + pred_var),
        block=max(int(round(cfg.noise_block_s * rate_hz)), 4 * radius + 8, 32),
        span=max(3, int(round(cfg.noise_reference_s / cfg.noise_block_s))) if cfg.noise_block_s > 0 else 30,
        sos=sos, zi_unit=zi_unit)

    total_ok = 0
    total_over3 = 0
    clean = np.empty_like(raw)
    with progress.task("prefilter", total=len(CHANNELS) + 1) as bar:
        for ch, (sensor, axis, _) in enumerate(CHANNELS):
            x = raw[ch]
            y = x if norm is None else x * norm  # a private array (raw is a copy of the input)
            y, rows, channel_stats, n_ok, n_over3 = check.run(x, y, sensor, axis)
            fault_rows += rows
            total_ok += n_ok
            total_over3 += n_over3
            clean[ch] = y if norm is None else y / norm
            stats["channels"][f"{sensor}_{axis}"] = channel_stats
            bar.advance(1, channel=f"{sensor} {axis}")
        out = _assemble(imu, clean, dt, calibration, cfg, temperature, t_s)
        bar.advance(1, channel="calibration")
    stats["enabled"] = True
    stats["dt_nominal_s"] = dt_nom
    stats["predictor"] = {"kind": cfg.predictor, "offsets": offsets.tolist(),
                          "variance_factor": pred_var, "threshold_sigma": thr}
    gauss = math.erfc(thr / math.sqrt(2.0))
    expected3 = math.erfc(3.0 / math.sqrt(2.0)) * max(1, total_ok)
    tail_ratio = total_over3 / expected3 if expected3 > 0 else float("nan")
    stats["tail_ratio_3sigma"] = tail_ratio
    stats["false_alarm_rate_per_sample"] = gauss * max(tail_ratio, 1.0)
    stats["smoothing"] = smoothing
    return PrefilterResult(imu=out, faults=fault_frame(fault_rows), interval_s=dt_nom,
                           stats=_finish_stats(stats, fault_rows, cfg))


def _assemble(imu, channels, dt, calibration, cfg, temperature, t_s) -> pd.DataFrame:
    """The output table: the (calibrated) channels and ``dt`` in the input's layout, extra columns and
    ``attrs`` passed through."""
    gyro = channels[0:3]
    accel = channels[3:6]
    if cfg.apply_calibration:
        temp_c = temperature_at(t_s, temperature)
        gyro = calibrate_increments(gyro, dt, calibration.gyro, temp_c)
        accel = calibrate_increments(accel, dt, calibration.accel, temp_c)
    data = {"dt": dt}
    for i, c in enumerate(DTHETA_COLUMNS):
        data[c] = gyro[i]
    for i, c in enumerate(DV_COLUMNS):
        data[c] = accel[i]
    out = pd.DataFrame({c: data[c] for c in imu.columns if c in data}, index=imu.index.copy())
    for c in imu.columns:  # extra columns pass through untouched
        if c not in data:
            out[c] = imu[c].to_numpy(copy=True)
    out = out[list(imu.columns)]
    out.attrs = dict(imu.attrs)
    return out


def _finish_stats(stats: dict, rows: list[tuple], cfg: PrefilterSettings) -> dict:
    stats["faults"], stats["repaired"] = count_faults(rows)
    stats.setdefault("smoothing", dict(NO_SMOOTHING, order=int(cfg.smoothing_order)))
    return stats
