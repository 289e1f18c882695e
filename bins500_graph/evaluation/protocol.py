"""Accuracy of a forward and a smoothed run: errors against truth (or GNSS), consistency, outage protocol.

Errors are *computed minus reference*: horizontal position error on WGS-84 radii (NED metres),
velocity, and the attitude error ``phi = rotvec(R_nb_true R_nb_computed^T)`` (the filter's phi
convention).  "vs truth" where the recording has truth, else "vs reference" where it carries a reference
trajectory (``Recording.reference``), else "vs GNSS": the solution carried to the
antenna (lever arm) against the GNSS fixes, which inside a protocol outage are exactly the cut-out
fixes; ``reference`` in the summary says which.

NEES uses the 9-state navigation block of the covariance at the GNSS epochs; NEES and NIS are
reported divided by their degrees of freedom (1 = consistent).

The smoothed half of the protocol (``smoothed=True``): every masked forward run is followed by the
batch smoother (:func:`bins500_graph.smoother.smooth`) with the same GNSS mask, initialised from that
forward run (:func:`bins500_graph.calibration.pipeline.forward_initial`) and fed the same prefiltered increments
and calibration; the metric is the forward one evaluated on the smoother's keyframe trajectory
(1 s keyframes by default, so the maximum inside an outage is taken over keyframe samples; against
GNSS only the fixes that fall on a keyframe are used, so the interpolation between keyframes is not
counted as error).

References
----------
Bar-Shalom, Y., Li, X. R., Kirubarajan, T. (2001). Estimation with Applications to Tracking and
Navigation, section 5.4 (NEES, NIS).
DESIGN.md, "Outage protocol".
"""

from __future__ import annotations

import functools
import logging
import time
from typing import Any, Mapping

import numpy as np
import pandas as pd

from bins500_graph.base import progress
from bins500_graph.base.errors import Bins500Error
from bins500_graph.evaluation.outage import (DEFAULT_OUTAGES_S, PERIOD_FACTOR, SHIFT_FRACTIONS, gnss_mask,
                                  max_error_per_window, outage_windows, rms, windows_with_gnss)
from bins500_graph.base.flags import clock_flags
from bins500_graph.calibration.file import calibration_for
from bins500_graph.evaluation.metrics import (forward_metrics, gnss_errors, navigation_errors, reference_of,
                                              smoothed_metrics)
from bins500_graph.prefilter.stage import CleanImu, clean_imu
from bins500_graph.config import load_config
from bins500_graph.filter.forward import run_forward
from bins500_graph.smoother import smooth
from bins500_graph.smoother.initial import forward_initial

log = logging.getLogger(__name__)

KEYFRAME_MATCH_S = 1e-3  # a GNSS fix within this (or half an IMU interval) of a smoother keyframe is compared there
MATCH_SLACK_S = 1e-6  # on top of half an interval: the snapped keyframe time and the fix time are sums of floats


def _smoother_inputs(rec, config: Mapping | None, calibration, imu: CleanImu | None = None):
    """(imu, calibration, config) the smoother needs: the forward filter's clean increments (the
    caller's ``imu``, else :func:`~bins500_graph.prefilter.stage.clean_imu` of the recording), the
    calibration it applied, a full config."""

    cfg = dict(config) if config is not None else load_config()
    if "smoother" not in cfg:
        cfg = load_config(overrides=cfg) if cfg else load_config()
    cal = calibration_for(rec, calibration)
    if imu is None:
        imu = clean_imu(rec, cal, cfg)
    return imu, cal, cfg


def _smooth_masked(rec, smoother_inputs, forward_result, mask: np.ndarray | None, errors: list | None = None):
    """Smooth one (masked) run from the forward solution of the same masked run.

    A smoother failure (:class:`Bins500Error`, e.g. an indefinite information matrix) is logged and
    appended to ``errors`` when given (the result is then None); without ``errors`` it propagates.
    """

    imu, cal, cfg = smoother_inputs
    try:
        sm = smooth(rec, imu, forward_initial(forward_result), cfg, cal, gnss_mask=mask,
                    extra_flags=clock_flags(forward_result))
    except Bins500Error as exc:
        if errors is None:
            raise
        n_out = 0 if mask is None else int(np.sum(~np.asarray(mask, bool)))
        msg = f"smoother failed ({n_out} GNSS fixes masked): {exc}"
        log.warning("%s", msg)
        errors.append(msg)
        return None
    solver = sm.info.get("solver", {})
    if not solver.get("ok", False):
        log.warning("smoother did not improve on the forward solution (%s iterations, error %s -> %s)",
                    solver.get("iterations"), solver.get("initial_error"), solver.get("final_error"))
    return sm


def _window_maxima(rec, traj: pd.DataFrame, epochs: pd.DataFrame | None, windows, reference: str,
                   imu_interval_s: float | None = None) -> np.ndarray:
    """Max horizontal error inside each window: vs truth (or the recording's reference trajectory), else vs
    the cut-out GNSS fixes.

    ``epochs`` None: ``traj`` is the smoother's keyframe trajectory, whose keyframes sit on the samples
    of the increments it navigated on, ``imu_interval_s`` apart (:attr:`CleanImu.interval_s`, after the
    decimation to ``strapdown.imu_rate_hz``).
    """
    if reference in ("truth", "reference"):
        err = navigation_errors(traj, reference_of(rec)[1])["pos_h"]
    else:
        # the cut-out fixes are the reference: the solution at the GNSS epochs (no update there)
        gnss = rec.gnss
        if epochs is None:
            # a keyframe trajectory (1 s): compare at the fixes that fall on a keyframe, so that the
            # linear interpolation between keyframes (0.1-1 m chord error in a turn) is not measured
            t_fix = gnss.index.to_numpy(float)
            t_kf = traj.index.to_numpy(float)
            k = np.clip(np.searchsorted(t_kf, t_fix), 1, max(len(t_kf) - 1, 1))
            # keyframes sit on the smoother's (decimated) IMU samples: a fix is at most half of their
            # interval from its own keyframe
            tol = max(KEYFRAME_MATCH_S, 0.5 * imu_interval_s + MATCH_SLACK_S) if imu_interval_s else KEYFRAME_MATCH_S
            near = np.minimum(np.abs(t_kf[k] - t_fix), np.abs(t_kf[k - 1] - t_fix)) <= tol
            if np.any(near):
                gnss = gnss.loc[near]
        src = epochs if epochs is not None else traj
        err = gnss_errors(src, gnss, rec.meta.installation.lever_imu_to_ant_b)["pos_h"]
    return max_error_per_window(err.index.to_numpy(float), err.to_numpy(), windows)


def outage_metric(rec, config: Mapping | None, calibration, outage_s: float, period_s: float,
                  t_nav_start_s: float, *, run=None, smoothed: bool = False,
                  smoother_inputs=None, bar: progress.Task | None = None) -> dict[str, Any]:
    """Run the three shifted patterns of one outage length; returns the metric and its parts.

    With ``smoothed=True`` each masked forward run is also smoothed (same mask, the forward solution
    as initial values) and ``"smoothed": {"max_h_error_rms_m", "max_h_error_m", "errors"}`` is added
    (the maxima in the order of ``windows``); otherwise ``"smoothed"`` is None.  When the smoother
    fails on a pattern, its windows get NaN, the message goes to ``errors`` and the metric of this
    length is NaN (an RMS over the remaining patterns would not be the stated protocol).  ``smoother_inputs`` (the
    prefiltered increments, calibration and full config) may be passed to avoid recomputing them.
    """

    run = run or run_forward
    t_gnss = rec.gnss.index.to_numpy(float)
    t_end = float(rec.imu.index[-1])
    maxima, maxima_sm, windows_all, skipped_all = [], [], [], []
    usable = (rec.gnss["fix"].to_numpy() > 0) & np.all(np.isfinite(rec.gnss[["lat", "lon", "h"]].to_numpy()), axis=1)
    reference = reference_of(rec)[0]
    if smoothed and smoother_inputs is None:
        smoother_inputs = _smoother_inputs(rec, config, calibration)
    timing = {"forward": 0.0, "smoother": 0.0}
    errors: list[str] = []
    for frac in SHIFT_FRACTIONS:
        windows = outage_windows(t_nav_start_s, t_end, outage_s, period_s, shift_s=frac * period_s)
        windows, skipped = windows_with_gnss(windows, t_gnss, usable)
        skipped_all.extend(skipped)
        if not windows:
            if bar is not None:
                bar.advance(1, pattern=f"{outage_s:g} s outages, shift {frac:.2f} (no windows)")
            continue
        mask = gnss_mask(t_gnss, windows)
        t0 = time.perf_counter()
        res = run(rec, config, calibration, gnss_mask=mask)
        timing["forward"] += time.perf_counter() - t0
        maxima.extend(_window_maxima(rec, res.trajectory, res.epochs, windows, reference).tolist())
        if smoothed:
            t0 = time.perf_counter()
            sm = _smooth_masked(rec, smoother_inputs, res, mask, errors)
            timing["smoother"] += time.perf_counter() - t0
            if sm is None:
                maxima_sm.extend([float("nan")] * len(windows))
            else:
                maxima_sm.extend(_window_maxima(rec, sm.trajectory, None, windows, reference,
                                                imu_interval_s=smoother_inputs[0].interval_s).tolist())
        windows_all.extend(windows)
        if bar is not None:
            bar.advance(1, pattern=f"{outage_s:g} s outages, shift {frac:.2f}")
    return {"outage_s": outage_s, "period_s": period_s, "max_h_error_rms_m": rms(maxima),
            "max_h_error_m": maxima, "windows": windows_all, "skipped_windows": skipped_all,
            "reference": reference, "timing_s": timing,
            "smoothed": {"max_h_error_rms_m": rms(maxima_sm) if not errors else float("nan"),
                         "max_h_error_m": maxima_sm, "errors": errors} if smoothed else None}


def evaluate(rec, config: Mapping | None, calibration=None, outage_s: float | None = None,
             period_s: float | None = None, *, smoothed: bool = False, imu: CleanImu | None = None) -> dict[str, Any]:
    """The outage protocol for the forward (and with ``smoothed=True`` the smoothed) solution (DESIGN.md).

    Returns ``{"forward": {pos_rms_h_m, vel_rms_h_mps, heading_rms_deg, outage: {"<len_s>": m}},
    "smoothed": {same keys} or None, "consistency": {forward_nees_mean, smoothed_nees_mean, nis_mean},
    "reference", "details", "timing_s", "smoother_errors", "result", "smoothed_result"}``.  ``timing_s`` holds the wall
    time [s] of all forward runs (``forward``), all smoother runs (``smoother``) and the one prefilter
    pass they all share (``prefilter``).  ``result`` is the GNSS-aided
    :class:`ForwardResult` without outages, ``smoothed_result`` the :class:`SmoothedResult` of the same
    run (None without ``smoothed``).  The smoothed outage metric is the forward one applied to the
    smoother's keyframe trajectory of each masked run.

    A smoother failure does not stop the protocol: its message goes to ``smoother_errors`` and the
    smoothed values it would have given are None/NaN (all of them when the unmasked run fails).
    ``imu``: the prefilter stage's output for this recording, calibration and configuration when the
    caller has it already (a sweep's cache); else the prefilter runs here, once.
    """

    timing = {"forward": 0.0, "smoother": 0.0}
    # the prefilter runs once: every forward run of the protocol (and the smoother) navigates on it
    t0 = time.perf_counter()
    sm_inputs = _smoother_inputs(rec, config, calibration, imu)
    timing["prefilter"] = time.perf_counter() - t0
    run = functools.partial(run_forward, imu=sm_inputs[0])
    if outage_s is None:
        lengths = [(o, PERIOD_FACTOR * o) for o in DEFAULT_OUTAGES_S]
    else:
        lengths = [(float(outage_s), float(period_s) if period_s is not None else PERIOD_FACTOR * float(outage_s))]
    with progress.task("outage protocol", total=1 + len(SHIFT_FRACTIONS) * len(lengths)) as bar:
        return _evaluate_patterns(rec, config, calibration, run, sm_inputs, lengths, timing, smoothed, bar)


def _evaluate_patterns(rec, config, calibration, run, sm_inputs, lengths, timing, smoothed, bar) -> dict[str, Any]:
    """The body of :func:`evaluate` after the prefilter: the unmasked run, then every pattern."""
    t0 = time.perf_counter()
    base = run(rec, config, calibration)
    timing["forward"] += time.perf_counter() - t0
    metrics = forward_metrics(base, rec)
    sm_base = sm_metrics = None
    smoother_errors: list[str] = []
    want_smoothed = smoothed
    if smoothed:
        t0 = time.perf_counter()
        sm_base = _smooth_masked(rec, sm_inputs, base, None, smoother_errors)
        timing["smoother"] += time.perf_counter() - t0
        if sm_base is None:
            # no smoothed solution at all: the forward half of the protocol still runs
            smoothed = False
            sm_metrics = {"pos_rms_h_m": None, "vel_rms_h_mps": None, "heading_rms_deg": None,
                          "smoothed_nees_mean": None}
        else:
            sm_metrics = smoothed_metrics(sm_base, rec, base.t_nav_start_s)
    bar.advance(1, pattern="GNSS-aided run")
    outage, outage_sm, details = {}, {}, {}
    for length, period in lengths:
        part = outage_metric(rec, config, calibration, length, period, base.t_nav_start_s, run=run,
                             smoothed=smoothed, smoother_inputs=sm_inputs, bar=bar)
        key = f"{length:g}"
        outage[key] = part["max_h_error_rms_m"]
        details[key] = part
        for stage in ("forward", "smoother"):
            timing[stage] += part["timing_s"][stage]
        if smoothed:
            outage_sm[key] = part["smoothed"]["max_h_error_rms_m"]
            smoother_errors.extend(f"{key} s outages: {e}" for e in part["smoothed"]["errors"])
            log.info("outage %s s every %s s: forward %.3f m, smoothed %.3f m (%d outages)", key, period,
                     outage[key], outage_sm[key], len(part["max_h_error_m"]))
        else:
            log.info("outage %s s every %s s: %.3f m (%d outages)", key, period, part["max_h_error_rms_m"],
                     len(part["max_h_error_m"]))
    smoothed_block = None
    if want_smoothed:
        smoothed_block = {"pos_rms_h_m": sm_metrics["pos_rms_h_m"], "vel_rms_h_mps": sm_metrics["vel_rms_h_mps"],
                          "heading_rms_deg": sm_metrics["heading_rms_deg"], "outage": outage_sm}
    return {"forward": {"pos_rms_h_m": metrics["pos_rms_h_m"], "vel_rms_h_mps": metrics["vel_rms_h_mps"],
                        "heading_rms_deg": metrics["heading_rms_deg"], "outage": outage},
            "smoothed": smoothed_block,
            "consistency": {"forward_nees_mean": metrics["forward_nees_mean"],
                            "smoothed_nees_mean": sm_metrics["smoothed_nees_mean"] if want_smoothed else None,
                            "nis_mean": metrics["nis_mean"]},
            "reference": metrics["reference"], "details": details, "timing_s": timing,
            "smoother_errors": smoother_errors, "result": base, "smoothed_result": sm_base}
