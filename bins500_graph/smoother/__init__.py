"""GTSAM batch smoother: Earth-correct preintegrated IMU factors, GNSS, bias and calibration states.

After the drive, a factor graph that mirrors the forward filter refines the trajectory, the
residual biases and a selection of scale-factor and misalignment corrections (the calibration
variable).  The navigation frame is ECEF; the IMU factor carries the exact rotating-frame
transition and the gravitational field at each interval's mid-point (DESIGN.md pitfall 1); the
Levenberg-Marquardt iteration is driven from Python (pitfall 2) and the marginals come from a
block-tridiagonal chain inverse of the information matrix (pitfall 3).  Derivations:
``docs/smoother.md``.

Public API: :func:`smooth` and :class:`~bins500_graph.smoother.result.SmoothedResult`;
:func:`smooth_with_resolver` also returns a :class:`~bins500_graph.smoother.resolve.MaskedResolver` that
solves the same drive again with GNSS fixes removed (the outage protocol).

References
----------
Forster, C., Carlone, L., Dellaert, F., Scaramuzza, D. (2017). On-manifold preintegration for
real-time visual-inertial odometry. IEEE Trans. Robotics 33(1), 1-21.
Dellaert, F., Kaess, M. (2017). Factor graphs for robot perception. Foundations and Trends in
Robotics 6(1-2), 1-139.
Groves, P. D. (2013). Principles of GNSS, Inertial, and Multisensor Integrated Navigation Systems,
2nd ed., chapters 5 and 14.
"""

from __future__ import annotations

import logging
import time
from typing import Any, Mapping

import numpy as np
import pandas as pd

from bins500_graph.calibration.model import Calibration
from bins500_graph.config.smoother import SmootherSettings
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.flags import flag_counts, merge_flags
from bins500_graph.base.tables import EULER_SD_COLUMNS, TRAJECTORY_SD_COLUMNS, Recording
from bins500_graph.prefilter.stage import CleanImu
from bins500_graph.smoother.result import (BIAS_COLUMNS, BIAS_SD_COLUMNS, SmoothedResult, attitude_sd,
                                          nav_covariance_ned)
from bins500_graph.base.flags import build_flags, flag_frame
from bins500_graph.smoother.batch import BatchedLinearizer
from bins500_graph.smoother.covariance import ChainArrowSystem
from bins500_graph.smoother.graph import KeyframeIntegrals, build_graph, keyframe_integrals
from bins500_graph.smoother.resolve import MaskedResolver, keyframe_states, solve_graph, solver_verdict
from bins500_graph.smoother.solver import KeyLayout

__all__ = ["smooth", "smooth_with_resolver", "smoother_flags", "SmoothedResult", "MaskedResolver", "KeyframeIntegrals",
           "keyframe_integrals"]

log = logging.getLogger(__name__)


def _whitened_residuals(factors, types, values, linearizer: BatchedLinearizer) -> dict[str, np.ndarray]:
    """Whitened residuals per factor type (Gaussian part of the noise model), in graph order within a
    type: the batched families from the linearizer, the other factors one by one."""
    import gtsam

    out: dict[str, list[np.ndarray]] = {}
    for pos in linearizer.rest_positions:
        f = factors[pos]
        e = np.asarray(f.unwhitenedError(values), float)
        nm = f.noiseModel()
        base = nm.noise() if isinstance(nm, gtsam.noiseModel.Robust) else nm
        out.setdefault(types[pos], []).append(np.asarray(base.whiten(e), float))
    batched = {k: v for k, v in linearizer.whitened_residuals(values).items() if len(v)}
    return batched | {k: np.array(v) for k, v in out.items() if k != "prior"} | (
        {"prior": np.concatenate(out["prior"])[:, None]} if "prior" in out else {})


def _bias_calibration_block(K_k: np.ndarray, K_kc: np.ndarray | None, cov_c: np.ndarray, perm: np.ndarray):
    """Joint covariance of keyframe ``k``'s biases (``perm`` of its 15 columns) and the calibration."""
    n_c = cov_c.shape[0]
    joint = np.zeros((6 + n_c, 6 + n_c))
    joint[:6, :6] = K_k[np.ix_(perm, perm)]
    if n_c:
        cross = K_kc[perm]
        joint[:6, 6:], joint[6:, :6], joint[6:, 6:] = cross, cross.T, cov_c
    return joint


SMOOTHER_FLAG_WEIGHT = 0.1  # a GNSS factor whose robust weight falls below this is flagged degraded
SMOOTHER_FLAG_SIGMA = 5.0  # ... or whose whitened residual norm exceeds this
SMOOTHER_IMU_FLAG_SIGMA = 8.0  # an IMU factor whose whitened residual norm (9 dof) exceeds this is flagged
SMOOTHER_FLAG_PAD_S = 5.0  # a flagged factor's span is widened by this on both sides [s]
SMOOTHER_FAULT_PAD_S = 10.0  # degraded prefilter findings widened by this on both sides [s]


def _robust_weight(r: np.ndarray, kernel: str, threshold: float) -> np.ndarray:
    """Weight of the robust kernel at whitened residual norms ``r`` (1 without a kernel)."""
    r = np.asarray(r, float)
    if kernel == "huber":
        return np.minimum(1.0, threshold / np.maximum(r, 1e-300))
    if kernel == "cauchy":
        return 1.0 / (1.0 + (r / threshold) ** 2)
    return np.ones_like(r)


def _solver_flags(sol, regularised: Mapping[int, float], t_kf: np.ndarray, interval_s: float,
                  covariance_error: str | None = None) -> pd.DataFrame:
    """Flags of a system that needed help: ``smoother/covariance_regularised`` (degraded) at each keyframe
    whose marginals took a weak regularising prior (:mod:`bins500_graph.smoother.covariance`; the
    calibration block: untimed), ``smoother/covariance_failed`` (degraded, untimed) when not even that made
    it positive definite (``covariance_error``: the sigmas are NaN), ``smoother/solver_damping`` (note,
    untimed) when LM had to raise its damping because a solve was not positive definite."""
    rows = []
    if covariance_error is not None:
        rows.append((np.nan, np.nan, "covariance_failed", f"no covariance: {covariance_error}; sigmas NaN"))
    for k, delta in sorted(regularised.items()):
        if k >= 0:
            t = float(t_kf[k])
            rows.append((t - interval_s, t + interval_s, "covariance_regularised",
                         f"information matrix not positive definite at keyframe {k}: weak prior {delta:g} (scaled) "
                         "added; its sigmas are those of the regularised system"))
        else:
            rows.append((np.nan, np.nan, "covariance_regularised",
                         f"calibration block not positive definite: weak prior {delta:g} (scaled) added"))
    frame = flag_frame([r[0] for r in rows], [r[1] for r in rows], ["smoother"] * len(rows), [r[2] for r in rows],
                       ["degraded"] * len(rows), np.ones(len(rows)), [r[3] for r in rows])
    if sol.damping_raised:
        frame = pd.concat([frame, flag_frame([np.nan], [np.nan], ["smoother"], ["solver_damping"], ["note"], [1],
                                             [f"LM raised its damping {sol.damping_raised} times: a damped system "
                                              "was not positive definite"])], ignore_index=True)
    return frame


def smoother_flags(residuals: Mapping[str, np.ndarray], gnss_times: Mapping[str, np.ndarray], t_kf: np.ndarray,
                   imu: CleanImu, rec: Recording, *, kernel: str, threshold: float,
                   standstills: Any = None) -> pd.DataFrame:
    """Flagged segments of a smoothed run (vectorised).

    Rows: the prefilter's findings (the fault table of the :class:`~bins500_graph.prefilter.stage.CleanImu`
    the smoother navigates on; degraded ones widened by
    :data:`SMOOTHER_FAULT_PAD_S`), the reader's repairs (``rec.meta.source["repairs"]``), GNSS factors
    the solution rejects (robust weight below :data:`SMOOTHER_FLAG_WEIGHT` or whitened residual norm
    above :data:`SMOOTHER_FLAG_SIGMA`: kind ``gnss_position_downweighted`` / ``gnss_velocity_downweighted``),
    and IMU factors with a whitened residual norm above :data:`SMOOTHER_IMU_FLAG_SIGMA` (kind
    ``imu_factor_residual``, the interval between two keyframes); the factor flags are widened by
    :data:`SMOOTHER_FLAG_PAD_S`.  ``standstills`` (k, 2) [s]: the standstills that got zero-velocity
    factors (``standstill`` notes).
    """

    t_kf = np.asarray(t_kf, float)
    t_end = float(t_kf[-1]) if len(t_kf) else 0.0
    dt_nom = imu.recorded_interval_s or imu.interval_s
    base = build_flags(t_end_s=t_end, dt_nom_s=float(dt_nom), prefilter_faults=imu.faults,
                       repairs=(rec.meta.source or {}).get("repairs"), degraded_pad_s=SMOOTHER_FAULT_PAD_S,
                       standstills=standstills)
    parts = [base]
    for kind in ("gnss_position", "gnss_velocity"):
        r = residuals.get(kind)
        t = np.asarray(gnss_times.get(kind, np.zeros(0)), float)
        if r is None or len(r) == 0 or len(r) != len(t):
            continue
        norm = np.linalg.norm(np.asarray(r, float).reshape(len(r), -1), axis=1)
        wgt = _robust_weight(norm, kernel, threshold)
        bad = (wgt < SMOOTHER_FLAG_WEIGHT) | (norm > SMOOTHER_FLAG_SIGMA)
        if np.any(bad):
            detail = [f"whitened residual {n:.1f}, {kernel} weight {w:.2f}" for n, w in zip(norm[bad], wgt[bad])]
            parts.append(flag_frame(t[bad] - SMOOTHER_FLAG_PAD_S, np.minimum(t[bad] + SMOOTHER_FLAG_PAD_S, t_end),
                                     ["smoother"] * int(bad.sum()), [f"{kind}_downweighted"] * int(bad.sum()),
                                     ["degraded"] * int(bad.sum()), np.ones(int(bad.sum())), detail))
    r = residuals.get("imu")
    if r is not None and len(r) == len(t_kf) - 1 and len(r):
        norm = np.linalg.norm(np.asarray(r, float).reshape(len(r), -1), axis=1)
        bad = norm > SMOOTHER_IMU_FLAG_SIGMA
        if np.any(bad):
            nb = int(bad.sum())
            parts.append(flag_frame(t_kf[:-1][bad] - SMOOTHER_FLAG_PAD_S,
                                     np.minimum(t_kf[1:][bad] + SMOOTHER_FLAG_PAD_S, t_end), ["smoother"] * nb,
                                     ["imu_factor_residual"] * nb, ["degraded"] * nb, np.ones(nb),
                                     [f"whitened residual {n:.1f} (9 dof)" for n in norm[bad]]))
    return merge_flags(pd.concat(parts, ignore_index=True))


def smooth(rec: Recording, imu: CleanImu, initial: pd.DataFrame, config: Mapping[str, Any] | None,
           calibration: Calibration | None = None, *, gnss_mask: np.ndarray | None = None,
           extra_flags: pd.DataFrame | None = None, integrals: KeyframeIntegrals | None = None) -> SmoothedResult:
    """Batch-smooth one drive.

    Parameters
    ----------
    rec : Recording
        GNSS fixes, lever arm (``meta.installation``), alignment cyclogram (``meta.alignment``).
    imu : CleanImu
        The prefilter stage's output (:func:`~bins500_graph.prefilter.stage.clean_imu`): calibrated
        increments, their fault table and the calibration applied.
    initial : DataFrame
        Initial trajectory, index ``t_s``: ``lat, lon, h`` [rad, rad, m], ``vel_n, vel_e, vel_d``
        [m/s], ``roll, pitch, heading`` [rad] (IMU origin and axes); optional residual biases
        ``gyro_bias_x..z`` [rad/s], ``accel_bias_x..z`` [m/s^2].
    config : dict
        Full configuration (``{"smoother": ..., "filter": ...}``; the filter's noise and drift
        model are mirrored where the smoother's keys are null) or the smoother section alone.
    calibration : Calibration, optional
        The calibration the prefilter applied (default ``imu.calibration``); its sigmas are the
        priors of the corrections.
    gnss_mask : (n_gnss,) bool ndarray, optional
        False removes a fix (outage protocol).
    extra_flags : DataFrame, optional
        Flag rows (:data:`~bins500_graph.base.flags.FLAG_COLUMNS`) merged into the result's flags:
        the forward run's GNSS time-offset flags (``source == "clock"``; the smoother has no clock
        diagnostic of its own and a time-tag offset biases both solutions alike).
    integrals : KeyframeIntegrals, optional
        :func:`~bins500_graph.smoother.graph.keyframe_integrals` of this drive, computed beforehand.

    Returns
    -------
    SmoothedResult
    """
    return smooth_with_resolver(rec, imu, initial, config, calibration, gnss_mask=gnss_mask,
                                extra_flags=extra_flags, integrals=integrals)[0]


def smooth_with_resolver(rec: Recording, imu: CleanImu, initial: pd.DataFrame, config: Mapping[str, Any] | None,
                         calibration: Calibration | None = None, *, gnss_mask: np.ndarray | None = None,
                         extra_flags: pd.DataFrame | None = None,
                         integrals: KeyframeIntegrals | None = None) -> tuple[SmoothedResult, MaskedResolver]:
    """:func:`smooth` (same parameters), and the :class:`MaskedResolver` of its solution."""

    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    settings = SmootherSettings.from_config(config)
    calibration = imu.calibration if calibration is None else calibration
    sg = build_graph(rec, imu, initial, settings, calibration, gnss_mask=gnss_mask, integrals=integrals)
    linearizer = BatchedLinearizer(sg.graph, sg.keepalive, sg.batch)
    timing["build_s"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    sol = solve_graph(sg, settings, sg.values, linearizer)
    timing["solve_s"] = time.perf_counter() - t1
    verdict = solver_verdict(sol)
    solver_ok = verdict["ok"]
    if not solver_ok:
        log.warning("smoother: LM made %d accepted iterations (error %.6g -> %.6g)", sol.iterations,
                    sol.initial_error, sol.final_error)
    values = sol.values

    N = sg.n_keyframes
    cs = sg.calib_state
    st = keyframe_states(linearizer, values)
    bias, calib = st.bias, st.calib  # bias [acc; gyro]
    R_nb, R_ne = st.R_nb, st.R_ne
    roll, pitch, heading = st.roll, st.pitch, st.heading

    t2 = time.perf_counter()
    sd_traj = np.full((N, len(TRAJECTORY_SD_COLUMNS)), np.nan)  # pos n/e/d, vel n/e/d, att n/e/d
    sd_euler = np.full((N, len(EULER_SD_COLUMNS)), np.nan)
    sd_bias = np.full((N, 6), np.nan)
    nav_cov = None
    cov_c = np.full((cs.size, cs.size), np.nan)
    regularised: dict[int, float] = {}
    joint = joint_first = None
    covariance_error = None
    marg = None
    if settings.covariance:
        layout = KeyLayout.from_values(values)
        A, _ = linearizer.system(values, layout)
        try:
            marg = ChainArrowSystem(None, N, cs.size, jacobian=A).marginals(regularise=True)
        except Bins500Error as exc:  # an information matrix indefinite beyond what a weak prior mends
            covariance_error = str(exc)
            log.warning("smoother: no covariance (%s); the smoothed solution is kept, its sigmas are NaN and "
                        "nothing is calibrated from it", exc)
    if marg is not None:
        regularised = marg.regularised
        if regularised:
            log.warning("smoother: the information matrix is not positive definite at %d block(s) (%s); weak "
                        "regularising priors added, their sigmas are those of the regularised system",
                        len(regularised), ", ".join(f"keyframe {k}" if k >= 0 else "calibration" for k in regularised))
        Kc = marg.keyframe
        cov_pos_n = np.einsum("kij,kjl,kml->kim", R_nb, Kc[:, 3:6, 3:6], R_nb)
        cov_vel_n = np.einsum("kij,kjl,kml->kim", R_ne, Kc[:, 6:9, 6:9], R_ne)
        sd_traj[:, 0:3] = np.sqrt(np.diagonal(cov_pos_n, axis1=1, axis2=2))
        sd_traj[:, 3:6] = np.sqrt(np.diagonal(cov_vel_n, axis1=1, axis2=2))
        sd_traj[:, 6:9], sd_euler[:] = attitude_sd(R_nb, Kc[:, 0:3, 0:3], roll, pitch, heading)
        nav_cov = nav_covariance_ned(Kc, R_nb, R_ne)
        sd_b = np.sqrt(np.diagonal(Kc[:, 9:15, 9:15], axis1=1, axis2=2))  # [acc; gyro]
        sd_bias = np.concatenate([sd_b[:, 3:6], sd_b[:, 0:3]], axis=1)
        cov_c = marg.calibration
        # the mid-drive and the first keyframe's biases with the calibration (gtsam [acc; gyro] -> gyro first)
        perm = np.array([12, 13, 14, 9, 10, 11])
        joint, joint_first = (_bias_calibration_block(Kc[k], marg.keyframe_calibration[k] if cs.size else None,
                                                      cov_c, perm) for k in (N // 2, 0))
    timing["covariance_s"] = time.perf_counter() - t2

    index = pd.Index(sg.t_kf, name="t_s")
    t0_ns = int(imu.imu.attrs.get("t0_ns", rec.meta.t0_ns))
    traj = st.nav_frame(sg.t_kf, t0_ns)
    for c, col in enumerate(TRAJECTORY_SD_COLUMNS):
        traj[col] = sd_traj[:, c]
    for c, col in enumerate(EULER_SD_COLUMNS):
        traj[col] = sd_euler[:, c]
    bias_cols = np.concatenate([bias[:, 3:6], bias[:, 0:3]], axis=1)  # gyro first in the table
    bias_df = pd.DataFrame(dict(zip(BIAS_COLUMNS, bias_cols.T)), index=index.copy())
    for c, col in enumerate(BIAS_SD_COLUMNS):
        bias_df[col] = sd_bias[:, c]
    bias_df.attrs["t0_ns"] = t0_ns
    sd_c = np.sqrt(np.diag(cov_c)) if cs.size else np.zeros(0)
    prior_sd = np.asarray(sg.info["calibration_prior_sd_si"], float)
    calib_df = pd.DataFrame({"estimate": calib * cs.to_human, "sd": sd_c * cs.to_human,
                             "prior_sd": prior_sd * cs.to_human, "estimate_si": calib, "sd_si": sd_c},
                            index=pd.Index(list(cs.names), name="parameter"))

    resid = _whitened_residuals(sg.keepalive, sg.factor_types, values, linearizer)
    chi2 = {k: {"chi2": float(np.sum(v ** 2)), "n": int(v.size)} for k, v in resid.items()}
    flags = smoother_flags(resid, {k: np.asarray(v, float) for k, v in sg.gnss_times.items()}, sg.t_kf, imu, rec,
                           kernel=settings.gnss.robust_kernel, threshold=float(settings.gnss.robust_threshold),
                           standstills=sg.info.get("land", {}).get("standstill_segments_s"))
    solver_flags = _solver_flags(sol, regularised, sg.t_kf, float(settings.keyframe_interval_s), covariance_error)
    if extra_flags is not None and len(extra_flags):
        solver_flags = pd.concat([solver_flags, extra_flags], ignore_index=True)
    if len(solver_flags):
        flags = merge_flags(pd.concat([flags, solver_flags], ignore_index=True))
    timing["total_s"] = time.perf_counter() - t0
    info = dict(sg.info)
    info.update({"timing": timing, "solver": {**verdict, "damping_raised": sol.damping_raised,
                                              "regularised": {("calibration" if k < 0 else str(k)): v
                                                              for k, v in regularised.items()},
                                              "covariance_error": covariance_error},
                 "chi2": chi2, "frame": "ecef", "gnss_times": {k: v.tolist() for k, v in sg.gnss_times.items()},
                 "flags": flag_counts(flags)})
    log.info("smoother: %d keyframes, error %.6g -> %.6g in %d iterations, %.2f s", N, sol.initial_error,
             sol.final_error, sol.iterations, timing["total_s"])
    result = SmoothedResult(trajectory=traj, bias=bias_df, calibration=calib_df, calibration_covariance=cov_c,
                            residuals=resid, solver_log=pd.DataFrame(sol.log), info=info, flags=flags,
                            bias_calibration_covariance=joint, bias_calibration_covariance_first=joint_first,
                            nav_covariance=nav_cov)
    return result, MaskedResolver(sg, linearizer, values, settings, t0_ns, len(rec.gnss))
