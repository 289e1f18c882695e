"""Accuracy of a forward and a smoothed run: errors against truth (or GNSS), consistency, outage protocol.

Errors are *computed minus reference*: horizontal position error on WGS-84 radii (NED metres),
velocity, and the attitude error ``phi = rotvec(R_nb_true R_nb_computed^T)`` (the filter's phi
convention).  "vs truth" where the recording has truth, else "vs reference" where it carries a reference
trajectory (``Recording.reference``), else "vs GNSS": the solution carried to the
antenna (lever arm) against the GNSS fixes, which inside a protocol outage are exactly the cut-out
fixes; ``reference`` in the summary says which.

NEES uses the 9-state navigation block of the covariance at the GNSS epochs; NEES and NIS are
reported divided by their degrees of freedom (1 = consistent).

The smoothed half of the protocol (``smoothed=True``): each masked pattern is also solved by the
batch smoother (:func:`bins500_graph.smoother.smooth`) with the same GNSS mask, fed the same
prefiltered increments and calibration; the metric is the forward one evaluated on the smoother's
keyframe trajectory (1 s keyframes by default, so the maximum inside an outage is taken over keyframe
samples; against GNSS only the fixes that fall on a keyframe are used, so the interpolation between
keyframes is not counted as error).

How the runs are made (``docs/evaluation.md``): the prefilter runs once; the GNSS-aided forward run
stops at the first outage of each pattern for a snapshot, and each pattern's forward run goes on
from its snapshot with its mask (the result of a masked run from ``t = 0``, bit for bit); each
masked smoother solve starts from the aided smoother's solution on the aided graph less the masked
GNSS factors (:class:`~bins500_graph.smoother.resolve.MaskedResolver`: the same minimum, one to three
LM iterations).  The masked runs of all patterns are independent and run on the machine's cores
(:mod:`bins500_graph.evaluation.parallel`).

References
----------
Bar-Shalom, Y., Li, X. R., Kirubarajan, T. (2001). Estimation with Applications to Tracking and
Navigation, section 5.4 (NEES, NIS).
DESIGN.md, "Outage protocol".
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import pandas as pd

from bins500_graph.base import progress
from bins500_graph.base.errors import Bins500Error
from bins500_graph.evaluation.outage import (DEFAULT_OUTAGES_S, PERIOD_FACTOR, SHIFT_FRACTIONS, gnss_mask,
                                  max_error_per_window, outage_windows, rms, windows_with_gnss)
from bins500_graph.evaluation.parallel import run_tasks, workers_for
from bins500_graph.base.flags import clock_flags
from bins500_graph.calibration.file import calibration_for
from bins500_graph.evaluation.metrics import (forward_metrics, gnss_errors, navigation_errors, reference_of,
                                              smoothed_metrics)
from bins500_graph.prefilter.stage import CleanImu, clean_imu
from bins500_graph.config import load_config
from bins500_graph.filter.forward import start_forward
from bins500_graph.smoother import smooth_with_resolver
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


def _smooth_masked(rec, smoother_inputs, forward_result, mask: np.ndarray | None, errors: list | None = None,
                   *, with_resolver: bool = False):
    """Smooth one (masked) run from the forward solution of the same masked run.

    A smoother failure (:class:`Bins500Error`, e.g. an indefinite information matrix) is logged and
    appended to ``errors`` when given (the result is then None); without ``errors`` it propagates.
    ``with_resolver``: return ``(result, MaskedResolver)`` (None, None on a failure).
    """

    imu, cal, cfg = smoother_inputs
    try:
        sm, resolver = smooth_with_resolver(rec, imu, forward_initial(forward_result), cfg, cal, gnss_mask=mask,
                                            extra_flags=clock_flags(forward_result))
    except Bins500Error as exc:
        if errors is None:
            raise
        n_out = 0 if mask is None else int(np.sum(~np.asarray(mask, bool)))
        msg = f"smoother failed ({n_out} GNSS fixes masked): {exc}"
        log.warning("%s", msg)
        errors.append(msg)
        return (None, None) if with_resolver else None
    solver = sm.info.get("solver", {})
    if not solver.get("ok", False):
        log.warning("smoother did not improve on the forward solution (%s iterations, error %s -> %s)",
                    solver.get("iterations"), solver.get("initial_error"), solver.get("final_error"))
    return (sm, resolver) if with_resolver else sm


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


@dataclass(frozen=True)
class Pattern:
    """One shifted outage pattern: its windows (kept and skipped), GNSS mask and first outage start."""

    outage_s: float
    period_s: float
    shift_s: float
    windows: list
    skipped: list
    mask: np.ndarray
    t_first_s: float


def protocol_patterns(rec, t_nav_start_s: float, lengths: list[tuple[float, float]]) -> list[Pattern]:
    """The patterns of the protocol (three shifts per ``(outage_s, period_s)``; a pattern left without
    a window, every one merging with the drive's own GNSS gaps, has an empty mask: nothing to run)."""
    t_gnss = rec.gnss.index.to_numpy(float)
    t_end = float(rec.imu.index[-1])
    usable = (rec.gnss["fix"].to_numpy() > 0) & np.all(np.isfinite(rec.gnss[["lat", "lon", "h"]].to_numpy()), axis=1)
    out = []
    for length, period in lengths:
        for frac in SHIFT_FRACTIONS:
            windows = outage_windows(t_nav_start_s, t_end, length, period, shift_s=frac * period)
            windows, skipped = windows_with_gnss(windows, t_gnss, usable)
            mask = gnss_mask(t_gnss, windows) if windows else np.zeros(0, bool)
            out.append(Pattern(float(length), float(period), frac * period, windows, skipped, mask,
                               float(windows[0][0]) if windows else float("nan")))
    return out


class _ProtocolJob:
    """The masked runs of the protocol as tasks ``("forward" | "smoother", pattern index)``.

    Holds the forward run with its snapshots and the smoother's resolver; worker processes inherit it
    (:mod:`bins500_graph.evaluation.parallel`).  A task returns ``(kind, j, maxima, seconds, error)``.
    """

    def __init__(self, rec, patterns: list[Pattern], fr, snaps, resolver, reference: str, imu_interval_s: float):
        self.rec, self.patterns, self.fr, self.snaps = rec, patterns, fr, snaps
        self.resolver, self.reference, self.imu_interval_s = resolver, reference, imu_interval_s

    def tasks(self, smoothed: bool) -> list[tuple[str, int]]:
        """Forward tasks latest first snapshot first (each process must restore in that order), then the
        smoother tasks (any order; last, so they fill the processes' tails)."""
        run = [j for j, p in enumerate(self.patterns) if p.windows]
        fwd = [("forward", j) for j in sorted(run, key=lambda j: -self.patterns[j].t_first_s)]
        return fwd + ([("smoother", j) for j in run] if smoothed else [])

    def __call__(self, task: tuple[str, int]):
        kind, j = task
        p = self.patterns[j]
        t0 = time.perf_counter()
        if kind == "forward":
            res = self.fr.run_pattern(self.snaps.get(p.t_first_s), p.mask)
            maxima = _window_maxima(self.rec, res.trajectory, res.epochs, p.windows, self.reference)
            return kind, j, maxima.tolist(), time.perf_counter() - t0, None
        try:
            sol = self.resolver.solve(p.mask)
        except Bins500Error as exc:
            n_out = int(np.sum(~p.mask))
            msg = f"smoother failed ({n_out} GNSS fixes masked): {exc}"
            log.warning("%s", msg)
            return kind, j, [float("nan")] * len(p.windows), time.perf_counter() - t0, msg
        if not sol.solver.get("ok", False) and sol.solver.get("initial_error", 0.0) > sol.solver.get("final_error", 0.0):
            log.warning("masked smoother: %s", sol.solver)
        maxima = _window_maxima(self.rec, sol.trajectory, None, p.windows, self.reference,
                                imu_interval_s=self.imu_interval_s)
        return kind, j, maxima.tolist(), time.perf_counter() - t0, None


def _run_protocol(rec, config, calibration, lengths, sm_inputs, smoothed: bool, workers: int | None,
                  t_nav_start_s: float | None = None):
    """:func:`_protocol_runs` with the progress bar ("outage protocol": the aided run, then one unit per
    pattern and half, forward and smoothed)."""
    total = 1 + len(SHIFT_FRACTIONS) * len(lengths) * (2 if smoothed else 1)
    with progress.task("outage protocol", total=total) as bar:
        return _protocol_runs(rec, config, calibration, lengths, sm_inputs, smoothed, workers, t_nav_start_s, bar)


def _protocol_runs(rec, config, calibration, lengths, sm_inputs, smoothed: bool, workers: int | None,
                   t_nav_start_s: float | None, bar: progress.Task):
    """The aided forward (and smoothed) run and every masked pattern; returns ``(base, sm_base, patterns,
    results, timing, smoother_errors, n_workers)`` with ``results[(kind, j)] = (maxima, seconds, error)``."""
    timing: dict[str, float] = {}
    imu, cal, cfg = sm_inputs
    t0 = time.perf_counter()
    fr = start_forward(rec, config, calibration, imu=imu)
    patterns = protocol_patterns(rec, fr.t_nav_start if t_nav_start_s is None else float(t_nav_start_s), lengths)
    span = float(fr.model.t[-1] - fr.model.t[0])
    with progress.task("forward filter [s]", total=span) as fbar:  # the aided run, in recording seconds
        base, snaps = fr.run_aided([p.t_first_s for p in patterns if p.windows], bar=fbar)
        fbar.advance(span - fbar.done)
    timing["forward_aided"] = time.perf_counter() - t0
    reference = reference_of(rec)[0]
    sm_base = resolver = None
    smoother_errors: list[str] = []
    if smoothed:
        t0 = time.perf_counter()
        sm_base, resolver = _smooth_masked(rec, sm_inputs, base, None, smoother_errors, with_resolver=True)
        timing["smoother_aided"] = time.perf_counter() - t0
    bar.advance(1, pattern="GNSS-aided run")
    job = _ProtocolJob(rec, patterns, fr, snaps, resolver, reference, imu.interval_s)
    tasks = job.tasks(smoothed and resolver is not None)
    n_workers = workers_for(workers, len(tasks))
    bar.advance(bar.total - 1 - len(tasks), pattern="patterns without windows")

    def done(res) -> None:
        p = patterns[res[1]]
        bar.advance(1, pattern=f"{p.outage_s:g} s outages, shift {p.shift_s:.0f} s ({res[0]})")

    t0 = time.perf_counter()
    results = {(kind, j): (maxima, sec, err)
               for kind, j, maxima, sec, err in run_tasks(job, tasks, n_workers, done)}
    timing["patterns_wall"] = time.perf_counter() - t0
    timing["forward_patterns"] = sum(v[1] for k, v in results.items() if k[0] == "forward")
    timing["smoother_patterns"] = sum(v[1] for k, v in results.items() if k[0] == "smoother")
    return base, sm_base, patterns, results, timing, smoother_errors, n_workers


def outage_metric(rec, config: Mapping | None, calibration, outage_s: float, period_s: float,
                  t_nav_start_s: float | None = None, *, smoothed: bool = False, workers: int | None = 1
                  ) -> dict[str, Any]:
    """The three shifted patterns of one outage length (forward, and smoothed with ``smoothed=True``).

    Returns ``{"outage_s", "period_s", "max_h_error_rms_m", "max_h_error_m", "windows",
    "skipped_windows", "reference", "timing_s", "smoothed"}`` as one entry of :func:`evaluate`'s
    ``details``.  The windows start from ``t_nav_start_s`` (default: the aided run's navigation start).
    """
    sm_inputs = _smoother_inputs(rec, config, calibration)
    _, sm_base, patterns, results, _, errors, _ = _run_protocol(
        rec, config, calibration, [(float(outage_s), float(period_s))], sm_inputs, smoothed, workers, t_nav_start_s)
    return _length_details(list(enumerate(patterns)), results, errors,
                           reference_of(rec)[0],
                           smoothed and sm_base is not None)


def _length_details(patterns: list[Pattern], results: dict, errors: list[str], reference: str,
                    smoothed: bool) -> dict[str, Any]:
    """The details of one outage length from its patterns' results (maxima in window order)."""
    maxima, maxima_sm, windows_all, skipped_all = [], [], [], []
    errs = list(errors)
    timing = {"forward": 0.0, "smoother": 0.0}
    for j, p in patterns:
        skipped_all.extend(p.skipped)
        if not p.windows:
            continue
        m, sec, _ = results[("forward", j)]
        maxima.extend(m)
        timing["forward"] += sec
        if smoothed:
            if ("smoother", j) in results:
                m, sec, err = results[("smoother", j)]
                timing["smoother"] += sec
                if err:
                    errs.append(err)
            else:
                m = [float("nan")] * len(p.windows)
            maxima_sm.extend(m)
        windows_all.extend(p.windows)
    p0 = patterns[0][1]
    return {"outage_s": p0.outage_s, "period_s": p0.period_s, "max_h_error_rms_m": rms(maxima),
            "max_h_error_m": maxima, "windows": windows_all, "skipped_windows": skipped_all,
            "reference": reference, "timing_s": timing,
            "smoothed": {"max_h_error_rms_m": rms(maxima_sm) if not errs else float("nan"),
                         "max_h_error_m": maxima_sm, "errors": errs} if smoothed else None}


def evaluate(rec, config: Mapping | None, calibration=None, outage_s: float | None = None,
             period_s: float | None = None, *, smoothed: bool = False, imu: CleanImu | None = None,
             workers: int | None = None) -> dict[str, Any]:
    """The outage protocol for the forward (and with ``smoothed=True`` the smoothed) solution (DESIGN.md).

    Returns ``{"forward": {pos_rms_h_m, vel_rms_h_mps, heading_rms_deg, outage: {"<len_s>": m}},
    "smoothed": {same keys} or None, "consistency": {forward_nees_mean, smoothed_nees_mean, nis_mean},
    "reference", "details", "timing_s", "smoother_errors", "workers", "result", "smoothed_result"}``.
    ``timing_s`` [s]: ``prefilter`` (the one pass every run navigates on), ``forward`` and ``smoother``
    (all runs of each: the aided run plus the masked ones, summed over the worker processes), and
    their parts ``forward_aided``, ``forward_patterns``, ``smoother_aided``, ``smoother_patterns``,
    ``patterns_wall`` (wall time of the masked runs, ``workers`` processes in parallel).
    ``result`` is the GNSS-aided :class:`ForwardResult` without outages, ``smoothed_result`` the
    :class:`SmoothedResult` of the same run (None without ``smoothed``).  The smoothed outage metric
    is the forward one applied to the smoother's keyframe trajectory of each masked run.

    A smoother failure does not stop the protocol: its message goes to ``smoother_errors`` and the
    smoothed values it would have given are None/NaN (all of them when the unmasked run fails).
    ``imu``: the prefilter stage's output for this recording, calibration and configuration when the
    caller has it already (a sweep's cache); else the prefilter runs here, once.  ``workers``: worker
    processes for the masked runs (None or 0: every available core; 1: none,
    :func:`bins500_graph.evaluation.parallel.workers_for`).
    """

    t0 = time.perf_counter()
    sm_inputs = _smoother_inputs(rec, config, calibration, imu)
    prefilter_s = time.perf_counter() - t0
    if outage_s is None:
        lengths = [(o, PERIOD_FACTOR * o) for o in DEFAULT_OUTAGES_S]
    else:
        lengths = [(float(outage_s), float(period_s) if period_s is not None else PERIOD_FACTOR * float(outage_s))]
    base, sm_base, patterns, results, ptiming, smoother_errors, n_workers = _run_protocol(
        rec, config, calibration, lengths, sm_inputs, smoothed, workers)
    want_smoothed = smoothed
    metrics = forward_metrics(base, rec)
    sm_metrics = None
    if smoothed:
        if sm_base is None:
            # no smoothed solution at all: the forward half of the protocol still ran
            smoothed = False
            sm_metrics = {"pos_rms_h_m": None, "vel_rms_h_mps": None, "heading_rms_deg": None,
                          "smoothed_nees_mean": None}
        else:
            sm_metrics = smoothed_metrics(sm_base, rec, base.t_nav_start_s)
    outage, outage_sm, details = {}, {}, {}
    for length, period in lengths:
        mine = [(j, p) for j, p in enumerate(patterns) if p.outage_s == length and p.period_s == period]
        part = _length_details(mine, results, [], metrics["reference"], smoothed)
        key = f"{length:g}"
        outage[key] = part["max_h_error_rms_m"]
        details[key] = part
        if smoothed:
            outage_sm[key] = part["smoothed"]["max_h_error_rms_m"]
            smoother_errors.extend(f"{key} s outages: {e}" for e in part["smoothed"]["errors"])
            log.info("outage %s s every %s s: forward %.3f m, smoothed %.3f m (%d outages)", key, period,
                     outage[key], outage_sm[key], len(part["max_h_error_m"]))
        else:
            log.info("outage %s s every %s s: %.3f m (%d outages)", key, period, part["max_h_error_rms_m"],
                     len(part["max_h_error_m"]))
    timing = {"prefilter": prefilter_s,
              "forward": ptiming["forward_aided"] + ptiming["forward_patterns"],
              "smoother": ptiming.get("smoother_aided", 0.0) + ptiming["smoother_patterns"], **ptiming}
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
            "smoother_errors": smoother_errors, "workers": n_workers, "result": base, "smoothed_result": sm_base}
