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
from bins500_graph.smoother.solver import KeyLayout, whitened_system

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
    init = smoothed.trajectory[list(NAV_COLUMNS)].copy()
    for col in smoothed.bias.columns:
        if not col.startswith("sd_"):
            init[col] = smoothed.bias[col].to_numpy()
    sg = build_graph(rec, imu, init, settings, calibration, gnss_mask=gnss_mask)
    t_kf = np.asarray(sg.t_kf, float)
    if len(t_kf) != len(smoothed.trajectory) or not np.allclose(t_kf, smoothed.trajectory.index.to_numpy(float),
                                                                 atol=1e-9):
        raise Bins500Error("joint posterior: rebuilt graph has other keyframes than the smoothed result")
    values = sg.values
    cs = sg.calib_state
    nc = cs.size
    if sg.calib_key is not None:
        values.update(sg.calib_key, np.asarray(smoothed.calibration["estimate_si"].to_numpy(float)))
    layout = KeyLayout.from_values(values)
    A, _ = whitened_system(sg.graph, values, layout)
    marg = ChainArrowSystem(None, len(t_kf), nc, jacobian=A).marginals()
    k = len(t_kf) // 2
    perm = np.array([3, 4, 5, 0, 1, 2])  # gtsam bias [acc; gyro] -> [gyro; acc]
    P_bb = marg.keyframe[k][9:15, 9:15][np.ix_(perm, perm)]
    n = 6 + nc
    cov = np.zeros((n, n))
    cov[:6, :6] = P_bb
    if nc:
        P_bc = marg.keyframe_calibration[k][9:15, :][perm]
        cov[:6, 6:] = P_bc
        cov[6:, :6] = P_bc.T
        cov[6:, 6:] = marg.calibration
        ref = np.asarray(smoothed.calibration_covariance, float)
        if ref.shape == marg.calibration.shape and np.all(np.isfinite(ref)):
            rel = np.max(np.abs(np.sqrt(np.diag(marg.calibration)) / np.sqrt(np.diag(ref)) - 1.0))
            if rel > 0.05:
                log.warning("joint posterior: calibration sigmas differ by %.1f %% from the smoother's", 100 * rel)
    scale = np.concatenate([BIAS_TO_HUMAN, cs.to_human])
    cov = cov * scale[:, None] * scale[None, :]
    return BIAS_NAMES + tuple(cs.names), cov


