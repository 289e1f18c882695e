"""The joint posterior of the residual biases and the calibration corrections, and the spread of a
drive-mean bias (the two sigmas the observability gate and the refined file need)."""

from __future__ import annotations

import logging

import numpy as np

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import NAV_COLUMNS, Recording
from bins500_graph.base.units import MPS2_TO_MG, RPS_TO_DPH
from bins500_graph.calibration.model import AXIS_NAMES, Calibration
from bins500_graph.config.smoother import SmootherSettings
from bins500_graph.prefilter.stage import CleanImu
from bins500_graph.smoother.calibration_state import CalibrationState
from bins500_graph.smoother.covariance import ChainArrowSystem
from bins500_graph.smoother.graph import build_graph
from bins500_graph.smoother.batch import BatchedLinearizer
from bins500_graph.smoother.solver import KeyLayout

log = logging.getLogger(__name__)

BIAS_NAMES = tuple(f"gyro_bias_{a}_dph" for a in AXIS_NAMES) + tuple(f"accel_bias_{a}_mg" for a in AXIS_NAMES)
BIAS_TO_HUMAN = np.array([RPS_TO_DPH] * 3 + [MPS2_TO_MG] * 3)


def bias_mean_sd(instability: float, tau_s: float, duration_s: float) -> float:
    """Sigma of the drive mean of a first-order Gauss-Markov bias (steady-state sigma ``instability``,
    correlation time ``tau_s``) over ``duration_s`` (Maybeck 1979, section 4.9)."""
    if instability <= 0.0 or duration_s <= 0.0:
        return 0.0
    if tau_s <= 0.0:
        return 0.0
    x = duration_s / tau_s
    var = 2.0 * instability ** 2 * (x - 1.0 + np.exp(-x)) / x ** 2
    return float(np.sqrt(max(var, 0.0)))


def joint_posterior(rec: Recording, imu: CleanImu, smoothed, settings: SmootherSettings,
                    calibration: Calibration, *, gnss_mask: np.ndarray | None = None, rebuild: bool = False):
    """Joint posterior covariance of the residual biases and the calibration corrections.

    The gate needs the cross-covariance of the biases and the calibration corrections (the
    accelerometer z scale trades off with the z bias).  The smoother computes it with its marginals
    (``SmoothedResult.bias_calibration_covariance``: the chain-arrow marginals of ``docs/smoother.md``
    section 6 at its solution, the bias block of the mid-drive keyframe and its cross-covariance with
    the calibration variable), which is what is used.  A result without it (one read back from a run
    folder) or ``rebuild=True`` rebuilds the graph at the smoothed solution (same keyframes) and
    computes the same marginals from it (the check of the first: ``tests/test_calibrate.py``).
    ``settings``: the smoother settings of the smoothed run.

    Returns
    -------
    names : tuple of str  ``BIAS_NAMES`` + the smoother's calibration parameter names
    covariance : (n, n) ndarray  in the unit of each name
    """
    joint = getattr(smoothed, "bias_calibration_covariance", None)
    if joint is not None and not rebuild:
        names = tuple(smoothed.calibration.index)
        cs = CalibrationState.select(settings.calibration_states, settings.calibration_custom)
        if tuple(cs.names) != names or np.shape(joint) != (6 + len(names),) * 2:
            raise Bins500Error("joint posterior: the smoothed result's calibration states are not the settings'")
        scale = np.concatenate([BIAS_TO_HUMAN, cs.to_human])
        return BIAS_NAMES + names, np.asarray(joint, float) * scale[:, None] * scale[None, :]
    names, blocks = posterior_blocks(rec, imu, smoothed, settings, calibration, gnss_mask=gnss_mask)
    return names, blocks["mid"]


def smoother_blocks(smoothed, settings: SmootherSettings):
    """``posterior_blocks``' ``mid`` and ``first`` blocks from the smoother's own marginals at its solution
    (``SmoothedResult.bias_calibration_covariance[_first]``), in the unit of each name; None when the result
    does not carry them (read back from a run folder, or run without covariance).  What calibrate uses: no
    second graph build and linearisation."""
    mid = getattr(smoothed, "bias_calibration_covariance", None)
    first = getattr(smoothed, "bias_calibration_covariance_first", None)
    if mid is None or first is None:
        return None
    names = tuple(smoothed.calibration.index)
    cs = CalibrationState.select(settings.calibration_states, settings.calibration_custom)
    if tuple(cs.names) != names or np.shape(mid) != (6 + len(names),) * 2 or np.shape(first) != np.shape(mid):
        raise Bins500Error("joint posterior: the smoothed result's calibration states are not the settings'")
    scale = np.concatenate([BIAS_TO_HUMAN, cs.to_human])
    blocks = {label: np.asarray(c, float) * scale[:, None] * scale[None, :] for label, c in
              (("mid", mid), ("first", first))}
    return BIAS_NAMES + names, blocks


def posterior_blocks(rec: Recording, imu: CleanImu, smoothed, settings: SmootherSettings,
                     calibration: Calibration, *, gnss_mask: np.ndarray | None = None,
                     values_initial: bool = False):
    """The joint posterior of (bias, calibration) at the mid-drive keyframe and at the first keyframe.

    ``blocks["mid"]`` is the covariance :func:`joint_posterior` returns; ``blocks["first"]`` the same
    for the bias of the first keyframe, the variable that carries the bias prior, so that the drive's
    own information on (bias, calibration) is ``inv(first) - diag(prior^-2)`` exactly (the priors touch
    only those variables: a Schur complement onto them keeps the prior's information unchanged;
    :mod:`bins500_graph.calibration.joint`).  ``values_initial``: linearise at the graph's initial
    values (the planner's noise-free trajectory; ``smoothed`` is then the initial trajectory table with
    its bias columns, and the calibration is zero).
    """
    if values_initial:
        init = smoothed
    else:
        init = smoothed.trajectory[list(NAV_COLUMNS)].copy()
        for col in smoothed.bias.columns:
            if not col.startswith("sd_"):
                init[col] = smoothed.bias[col].to_numpy()
    sg = build_graph(rec, imu, init, settings, calibration, gnss_mask=gnss_mask)
    t_kf = np.asarray(sg.t_kf, float)
    values = sg.values
    cs = sg.calib_state
    nc = cs.size
    if not values_initial:
        if len(t_kf) != len(smoothed.trajectory) or not np.allclose(
                t_kf, smoothed.trajectory.index.to_numpy(float), atol=1e-9):
            raise Bins500Error("joint posterior: rebuilt graph has other keyframes than the smoothed result")
        if sg.calib_key is not None:
            values.update(sg.calib_key, np.asarray(smoothed.calibration["estimate_si"].to_numpy(float)))
    layout = KeyLayout.from_values(values)
    # the IMU and GNSS factors linearised in the smoother's compiled loops, not one Python callback each
    A, _ = BatchedLinearizer(sg.graph, sg.keepalive, sg.batch).system(values, layout)
    marg = ChainArrowSystem(None, len(t_kf), nc, jacobian=A).marginals()
    perm = np.array([3, 4, 5, 0, 1, 2])  # gtsam bias [acc; gyro] -> [gyro; acc]
    scale = np.concatenate([BIAS_TO_HUMAN, cs.to_human])
    out = {}
    for label, k in (("mid", len(t_kf) // 2), ("first", 0)):
        P_bb = marg.keyframe[k][9:15, 9:15][np.ix_(perm, perm)]
        n = 6 + nc
        cov = np.zeros((n, n))
        cov[:6, :6] = P_bb
        if nc:
            P_bc = marg.keyframe_calibration[k][9:15, :][perm]
            cov[:6, 6:] = P_bc
            cov[6:, :6] = P_bc.T
            cov[6:, 6:] = marg.calibration
        out[label] = cov * scale[:, None] * scale[None, :]
    if nc and not values_initial:
        ref = np.asarray(smoothed.calibration_covariance, float)
        if ref.shape == marg.calibration.shape and np.all(np.isfinite(ref)):
            rel = np.max(np.abs(np.sqrt(np.diag(marg.calibration)) / np.sqrt(np.diag(ref)) - 1.0))
            if rel > 0.05:
                log.warning("joint posterior: calibration sigmas differ by %.1f %% from the smoother's", 100 * rel)
    out["prior_sd_si"] = np.asarray(sg.info["calibration_prior_sd_si"], float)
    # sigmas of the last keyframe's rotation [rad], position [m] (body axes) and velocity [m/s] (ECEF)
    out["last_state_sd_si"] = np.sqrt(np.clip(np.diag(marg.keyframe[-1])[:9], 0.0, None))
    out["n_keyframes"] = len(t_kf)
    return BIAS_NAMES + tuple(cs.names), out
