"""The smoother's result: trajectory and biases at keyframes with sigmas, calibration, diagnostics.

The trajectory's sigmas follow the one scheme of every estimated trajectory
(:data:`~bins500_graph.base.tables.TRAJECTORY_SD_COLUMNS`: NED position, NED velocity, NED attitude-error
angles) plus the Euler-angle sigmas :data:`~bins500_graph.base.tables.EULER_SD_COLUMNS`, both from the
body-axis rotation covariance of each keyframe (:func:`attitude_sd`).  :meth:`SmoothedResult.save`
writes the result into a run folder through :mod:`bins500_graph.io.run_folder`.

References
----------
Groves, P. D. (2013), section 2.2.2 (Euler angles; the attitude-error to Euler-rate mapping used for
the attitude sigmas).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.flags import empty_flags
from bins500_graph.base.tables import AXES
from bins500_graph.io import run_folder

BIAS_COLUMNS = tuple(f"gyro_bias_{a}" for a in AXES) + tuple(f"accel_bias_{a}" for a in AXES)  # SI
BIAS_SD_COLUMNS = tuple(f"sd_{c}" for c in BIAS_COLUMNS)


def euler_rate_map(roll: np.ndarray, pitch: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """(k, 3, 3): maps Euler-angle rates [roll, pitch, heading] to the NED attitude-error vector
    (Groves 2013, section 2.2.2)."""
    cp, sp = np.cos(pitch), np.sin(pitch)
    ch, sh = np.cos(heading), np.sin(heading)
    M = np.zeros(np.shape(roll) + (3, 3))
    M[..., 0, 0], M[..., 1, 0], M[..., 2, 0] = ch * cp, sh * cp, -sp
    M[..., 0, 1], M[..., 1, 1] = -sh, ch
    M[..., 2, 2] = 1.0
    return M


def attitude_sd(R_nb: np.ndarray, cov_rot_b: np.ndarray, roll: np.ndarray, pitch: np.ndarray,
                heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Attitude sigmas of keyframes from their body-axis rotation covariance.

    GTSAM perturbs a pose on the right, ``R = R_hat Exp(delta_b)``, so the NED attitude error is
    ``phi_n = R_nb delta_b`` with covariance ``R_nb C_b R_nb^T`` (the forward filter's phi angles); the
    Euler-angle errors are ``M^-1 phi_n`` with :func:`euler_rate_map` ``M``.

    Parameters
    ----------
    R_nb : (k, 3, 3)  attitude of the keyframes
    cov_rot_b : (k, 3, 3)  rotation covariance in body axes [rad^2]
    roll, pitch, heading : (k,)  Euler angles of ``R_nb`` [rad]

    Returns
    -------
    sd_att_n : (k, 3)  sigmas of the NED attitude-error angles [rad] (``sd_att_n/e/d``)
    sd_euler : (k, 3)  sigmas of roll, pitch, heading [rad]
    """
    cov_rot_n = np.einsum("kij,kjl,kml->kim", R_nb, cov_rot_b, R_nb)
    Minv = np.linalg.inv(euler_rate_map(roll, pitch, heading))
    cov_eul = np.einsum("kij,kjl,kml->kim", Minv, cov_rot_n, Minv)
    return (np.sqrt(np.diagonal(cov_rot_n, axis1=1, axis2=2)), np.sqrt(np.diagonal(cov_eul, axis1=1, axis2=2)))


def nav_covariance_ned(cov_kf: np.ndarray, R_nb: np.ndarray, R_ne: np.ndarray) -> np.ndarray:
    """Navigation-error covariance per keyframe in the forward filter's coordinates (k, 9, 9).

    ``cov_kf`` (k, >= 9, >= 9): the keyframe marginals in the graph's tangent coordinates, rotation
    ``d theta`` (body, ``R = R_eb Exp(d theta)``), position ``d t`` (body, ``p = p_eb + R_eb d t``), velocity
    (ECEF, additive).  Out: NED position error ``R_nb d t``, NED velocity error ``R_ne d v`` and the phi
    angle of :func:`bins500_graph.evaluation.metrics.navigation_errors` (``Exp(phi) = R_true R_est^T``, so
    ``phi = -R_nb d theta`` to first order), the order and signs of ``ForwardResult.nav_cov``, cross terms included.
    """
    k = len(cov_kf)
    T = np.zeros((k, 9, 9))
    T[:, 0:3, 3:6] = R_nb
    T[:, 3:6, 6:9] = R_ne
    T[:, 6:9, 0:3] = -R_nb
    return np.einsum("kij,kjl,kml->kim", T, np.asarray(cov_kf)[:, :9, :9], T)


@dataclass(frozen=True)
class SmoothedResult:
    """Output of :func:`bins500_graph.smoother.smooth`.

    Attributes
    ----------
    trajectory : DataFrame
        Index ``t_s`` (keyframes); :data:`~bins500_graph.base.tables.NAV_COLUMNS` (IMU origin, SI: rad,
        m, m/s), the sigmas :data:`~bins500_graph.base.tables.TRAJECTORY_SD_COLUMNS` and
        :data:`~bins500_graph.base.tables.EULER_SD_COLUMNS` (NaN when covariance is off).
    bias : DataFrame
        Index ``t_s``; :data:`BIAS_COLUMNS` [rad/s, m/s^2] residual biases after the prefilter's
        calibration, and their sigmas.
    calibration : DataFrame
        Index: parameter names (``gyro_scale_z_ppm`` ...); columns ``estimate``, ``sd``,
        ``prior_sd`` in the unit of the name (the correction to the applied calibration) and
        ``estimate_si``, ``sd_si``.
    calibration_covariance : (n_c, n_c) ndarray  SI, the order of ``calibration.index``
    residuals : dict of str -> ndarray
        Whitened residuals (k, dim) per factor type (``imu``, ``gnss_position``, ...), Gaussian
        part of the noise model (before the robust weight).
    solver_log : DataFrame  iteration, error, lambda, gain_ratio, step_norm, accepted, time_s
    info : dict  counts, timings, chi-square per factor type, solver verdict, flag counts
    flags : DataFrame
        Flagged segments (:data:`bins500_graph.base.flags.FLAG_COLUMNS`): the prefilter's and the
        reader's findings and the factors the smoother found far from the solution
        (:func:`bins500_graph.smoother.smoother_flags`).
    bias_calibration_covariance : (6 + n_c, 6 + n_c) ndarray or None
        Joint covariance (SI) of the residual biases of the keyframe in the middle of the drive
        (:data:`BIAS_COLUMNS` order: gyro x/y/z, accel x/y/z) and the calibration corrections (the order
        of ``calibration.index``): what the calibration gate needs (``calibration.posterior``).  Not
        written by :meth:`save` (None after :meth:`load` and without covariance).
    bias_calibration_covariance_first : (6 + n_c, 6 + n_c) ndarray or None
        The same for the first keyframe, the one that carries the bias prior (the joint calibration's
        per-drive information, ``calibration.joint``).  Not written by :meth:`save`.
    nav_covariance : (k, 9, 9) ndarray or None
        Per keyframe, the covariance of the navigation errors (NED position, NED velocity, phi; the order,
        frames and signs of ``ForwardResult.nav_cov``, :func:`nav_covariance_ned`), for the NEES against a
        reference.  Not written by :meth:`save` (None after :meth:`load` and without covariance).
    """

    trajectory: pd.DataFrame
    bias: pd.DataFrame
    calibration: pd.DataFrame
    calibration_covariance: np.ndarray
    residuals: dict[str, np.ndarray]
    solver_log: pd.DataFrame
    info: dict[str, Any] = field(default_factory=dict)
    flags: pd.DataFrame = field(default_factory=lambda: empty_flags())
    bias_calibration_covariance: np.ndarray | None = None
    bias_calibration_covariance_first: np.ndarray | None = None
    nav_covariance: np.ndarray | None = None

    def calibration_estimate(self) -> dict[str, float]:
        """``{name: correction}`` in the unit of each name."""
        return {k: float(v) for k, v in self.calibration["estimate"].items()}

    def save(self, out_dir: str | os.PathLike) -> list[Path]:
        """Write the result files (atomically) into the run folder ``out_dir``; returns their paths.

        Files (:mod:`bins500_graph.io.run_folder`): ``smoothed_trajectory``, ``smoothed_bias``,
        ``smoothed_calibration``, ``smoothed_calibration_covariance``, ``smoothed_residuals`` (long:
        kind, r_0..r_k), ``smoothed_flags`` and ``solver_log`` parquet files, ``smoothed_info.json``.
        """
        names = list(self.calibration.index)
        cov = pd.DataFrame(np.asarray(self.calibration_covariance, float).reshape(len(names), len(names)),
                           index=pd.Index(names, name="parameter"), columns=names)
        tables = {"trajectory": self.trajectory, "bias": self.bias, "calibration": self.calibration,
                  "calibration_covariance": cov, "residuals": run_folder.residuals_table(self.residuals),
                  "flags": self.flags, "solver_log": self.solver_log}
        return run_folder.save_smoothed(out_dir, tables, self.info)

    @classmethod
    def load(cls, run_dir: str | os.PathLike) -> "SmoothedResult":
        """Read a result written by :meth:`save` (``info`` as JSON gives it back).

        Raises
        ------
        Bins500Error
            The folder holds no smoothed result.
        """
        tables, info = run_folder.load_smoothed(run_dir)
        missing = [n for n in ("trajectory", "bias", "calibration", "solver_log") if n not in tables]
        if missing:
            raise Bins500Error(f"no complete smoothed result (missing: {', '.join(missing)})", Path(run_dir))
        cov = tables.get("calibration_covariance")
        n = len(tables["calibration"])
        return cls(trajectory=tables["trajectory"], bias=tables["bias"], calibration=tables["calibration"],
                   calibration_covariance=cov.to_numpy(float) if cov is not None else np.full((n, n), np.nan),
                   residuals=run_folder.residuals_from_table(tables.get("residuals")),
                   solver_log=tables["solver_log"], info=info,
                   flags=tables["flags"] if "flags" in tables else empty_flags())
