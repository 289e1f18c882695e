"""The smoother's solve, the keyframe states of a solution, and re-solving with GNSS fixes removed.

:class:`MaskedResolver` serves the outage protocol: a masked smoother problem differs from the
unmasked one only by the GNSS factors of the masked epochs (same keyframes: there is one at every GNSS
epoch the recording has, masked ones included; same IMU, bias, alignment and prior factors), so it is
solved from the unmasked solution with the unmasked graph's batched factors minus the masked rows
(:meth:`bins500_graph.smoother.batch.BatchedLinearizer.masked`): no rebuild, and one to three LM
iterations instead of the five to ten a solve from the forward solution takes.  The minimum is the
same; what differs from a graph rebuilt with the mask is only where the build reads the *initial*
values (the GNSS epoch snapped to its keyframe by the initial velocity, below half an IMU interval
with keyframes at the epochs; the IMU-gap widening by the initial speed; gravitation at the initial
mid-points), which the unmasked solution supplies instead of the masked forward run
(``docs/evaluation.md``, "The smoothed protocol").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

import gtsam

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import NAV_COLUMNS
from bins500_graph.base.transform import R_en, R_to_rpy, ecef_to_lla
from bins500_graph.config.smoother import SmootherSettings
from bins500_graph.smoother.batch import BatchedLinearizer
from bins500_graph.smoother.graph import SmootherGraph
from bins500_graph.smoother.solver import SolverResult, levenberg_marquardt


def solve_graph(sg: SmootherGraph, settings: SmootherSettings, values: gtsam.Values, linearizer) -> SolverResult:
    """Levenberg-Marquardt on the smoother's chain from ``values`` with the configured solver settings."""
    s = settings.solver
    return levenberg_marquardt(sg.graph, values, chain=(sg.n_keyframes, sg.calib_state.size),
                               max_iterations=s.max_iterations, lambda_initial=s.lambda_initial,
                               lambda_factor=s.lambda_factor, lambda_max=s.lambda_max,
                               relative_error_tol=s.relative_error_tol, absolute_error_tol=s.absolute_error_tol,
                               step_tol=s.step_tol, linearizer=linearizer)


def solver_verdict(sol: SolverResult) -> dict:
    """The ``solver`` block of a result: errors, iterations, convergence, ``ok`` (iterated and the error fell)."""
    return {"initial_error": sol.initial_error, "final_error": sol.final_error, "iterations": sol.iterations,
            "converged": sol.converged, "reason": sol.reason,
            "ok": bool(sol.iterations > 0 and sol.final_error < sol.initial_error)}


@dataclass(frozen=True)
class KeyframeStates:
    """A solution's keyframe states (ECEF and NED, SI) and the calibration vector."""

    R_eb: np.ndarray
    p_e: np.ndarray
    v_e: np.ndarray
    bias: np.ndarray  # (N, 6) [acc; gyro]
    calib: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    R_ne: np.ndarray
    R_nb: np.ndarray
    vel_n: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    heading: np.ndarray

    def nav_frame(self, t_kf: np.ndarray, t0_ns: int) -> pd.DataFrame:
        """The trajectory table (:data:`~bins500_graph.base.tables.NAV_COLUMNS`, index ``t_s``)."""
        vel = self.vel_n
        traj = pd.DataFrame(dict(zip(NAV_COLUMNS, (self.lat, self.lon, self.h, vel[:, 0], vel[:, 1], vel[:, 2],
                                                   self.roll, self.pitch, self.heading))),
                            index=pd.Index(np.asarray(t_kf, float), name="t_s"))
        traj.attrs["t0_ns"] = int(t0_ns)
        return traj


def keyframe_states(linearizer: BatchedLinearizer, values: gtsam.Values) -> KeyframeStates:
    """The keyframe states of ``values`` (the arrays the linearizer reads)."""
    R_eb, p_e, v_e, bias, calib = linearizer.arrays(values)
    lat, lon, h = ecef_to_lla(p_e)
    R_ne = np.transpose(R_en(lat, lon), (0, 2, 1))
    R_nb = np.einsum("kij,kjl->kil", R_ne, R_eb)
    roll, pitch, heading = R_to_rpy(R_nb)
    vel_n = np.einsum("kij,kj->ki", R_ne, v_e)
    return KeyframeStates(R_eb, p_e, v_e, bias, calib, lat, lon, h, R_ne, R_nb, vel_n, roll, pitch, heading)


@dataclass(frozen=True)
class MaskedSolution:
    """The keyframe trajectory of a masked solve and its solver verdict (:func:`solver_verdict`)."""

    trajectory: pd.DataFrame
    solver: dict


class MaskedResolver:
    """Solves a smoothed drive again with GNSS fixes removed, from its unmasked solution.

    Made by :func:`bins500_graph.smoother.smooth_with_resolver`; holds the built graph, its
    linearizer and the solution.  Not picklable (gtsam graphs with Python factors, DESIGN.md pitfall 2):
    worker processes inherit it by ``fork``.
    """

    def __init__(self, sg: SmootherGraph, linearizer: BatchedLinearizer, values: gtsam.Values,
                 settings: SmootherSettings, t0_ns: int, n_gnss: int):
        self.sg, self.linearizer, self.values, self.settings = sg, linearizer, values, settings
        self.t0_ns, self.n_gnss = int(t0_ns), int(n_gnss)

    @property
    def t_kf(self) -> np.ndarray:
        return self.sg.t_kf

    def solve(self, gnss_mask: np.ndarray) -> MaskedSolution:
        """Solve with the fixes whose ``rec.gnss`` row is False in ``gnss_mask`` removed.

        Raises
        ------
        Bins500Error
            The mask has the wrong length, or the solve failed (e.g. an indefinite system).
        """
        mask = np.asarray(gnss_mask, bool)
        if mask.shape != (self.n_gnss,):
            raise Bins500Error(f"gnss_mask has shape {mask.shape}, expected ({self.n_gnss},)")
        lin = self.linearizer.masked(mask)
        sol = solve_graph(self.sg, self.settings, self.values, lin)
        states = keyframe_states(lin, sol.values)
        return MaskedSolution(states.nav_frame(self.sg.t_kf, self.t0_ns), solver_verdict(sol))
