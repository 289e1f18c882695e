"""Levenberg-Marquardt driven from Python over a gtsam graph (DESIGN.md pitfalls 2 and 3).

gtsam's own optimisers copy the whole ``Values`` for every Python ``CustomFactor`` callback (cost
quadratic in the graph size) and, at FOG noise levels, its Cholesky can throw
``IndeterminateSystemException`` or silently return the initial guess.  Here each iteration

1. linearises the graph once (``graph.linearize(values)``, the only pass over the Python factors),
2. takes the whitened sparse Jacobian ``A, b`` (``sparseJacobian_``; columns in sorted key order),
3. solves the Marquardt-damped normal equations ``(A^T A + lambda diag(A^T A)) d = A^T b`` after a
   symmetric Jacobi scaling (which makes the system scale-free: rotations tied at 1e-6 rad and
   positions at metres get unit diagonals) with a sparse LU (SuperLU, minimum-degree ordering of
   ``A^T + A``),
4. retracts (``values.retract(delta)``), evaluates the nonlinear error and accepts the step when the
   error fell (gain ratio > 0), decreasing lambda; otherwise it raises lambda and retries.

The log records iteration, error, lambda, gain ratio, step norm and time; the caller checks that
the optimiser iterated and that the error fell.  A damped system that is not positive definite (the
chain recursion fails, or the step is not finite) is not an error: lambda is raised (stronger damping)
and the count returned (``damping_raised``; the smoother flags it).

References
----------
Marquardt, D. W. (1963). An algorithm for least-squares estimation of nonlinear parameters.
J. SIAM 11(2), 431-441.
Madsen, K., Nielsen, H. B., Tingleff, O. (2004). Methods for non-linear least squares problems,
2nd ed., IMM DTU, section 3.2 (gain ratio and damping update).
Dellaert, F., Kaess, M. (2017). Factor graphs for robot perception (linearisation, elimination).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

import gtsam

from bins500_graph.base import progress
from bins500_graph.base.errors import Bins500Error
from bins500_graph.smoother.covariance import ChainArrowSystem

log = logging.getLogger(__name__)

DIAG_MIN = 1e-12  # floor of the Hessian diagonal used for scaling and damping (relative to its max)


@dataclass(frozen=True)
class KeyLayout:
    """Column layout of the linear system: sorted keys, their dimensions and offsets."""

    keys: np.ndarray
    dims: np.ndarray
    offsets: np.ndarray

    @property
    def n(self) -> int:
        return int(self.offsets[-1])

    @classmethod
    def from_values(cls, values: gtsam.Values) -> "KeyLayout":
        keys = np.array(sorted(int(k) for k in values.keys()), dtype=np.int64)
        zero = values.zeroVectors()
        dims = np.array([zero.at(int(k)).size for k in keys], dtype=np.int64)
        return cls(keys, dims, np.concatenate([[0], np.cumsum(dims)]))

    def slice_of(self, key: int) -> slice:
        i = int(np.searchsorted(self.keys, key))
        return slice(int(self.offsets[i]), int(self.offsets[i + 1]))

    def to_vector_values(self, delta: np.ndarray) -> gtsam.VectorValues:
        vv = gtsam.VectorValues()
        off = self.offsets
        for i, k in enumerate(self.keys):
            vv.insert(int(k), delta[off[i]:off[i + 1]])
        return vv


def whitened_system(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, layout: KeyLayout):
    """``(A, b)``: whitened Jacobian (m, n) as CSR and right-hand side (m,) at ``values``.

    The linear model of the error is ``0.5 ||A d - b||^2`` (gtsam JacobianFactor convention).
    """
    lin = graph.linearize(values)
    trip = lin.sparseJacobian_()
    rows = trip[0].astype(np.int64) - 1
    cols = trip[1].astype(np.int64) - 1
    vals = trip[2]
    n = layout.n
    m = int(rows.max()) + 1 if rows.size else 0
    is_b = cols == n
    b = np.zeros(m)
    np.add.at(b, rows[is_b], vals[is_b])
    keep = ~is_b
    A = sp.csr_matrix((vals[keep], (rows[keep], cols[keep])), shape=(m, n))
    return A, b


def _scaled_normal(A: sp.csr_matrix, b: np.ndarray):
    H = (A.T @ A).tocsc()
    g = A.T @ b
    diag = H.diagonal()
    dmax = float(diag.max()) if diag.size else 1.0
    diag = np.maximum(diag, DIAG_MIN * dmax)
    scale = 1.0 / np.sqrt(diag)
    S = sp.diags(scale)
    Hs = (S @ H @ S).tocsc()
    return Hs, scale * g, scale


def damped_step(Hs: sp.csc_matrix, gs: np.ndarray, scale: np.ndarray, lam: float) -> np.ndarray:
    """Solve ``(Hs + lam I) y = gs`` and return the unscaled step ``scale * y``."""
    n = Hs.shape[0]
    M = (Hs + lam * sp.identity(n, format="csc")).tocsc()
    lu = spla.splu(M, permc_spec="MMD_AT_PLUS_A", options={"SymmetricMode": True})
    y = lu.solve(gs)
    return scale * y


@dataclass(frozen=True)
class SolverResult:
    """Solution values, the convergence log and a verdict."""

    values: gtsam.Values
    log: list[dict[str, Any]]
    initial_error: float
    final_error: float
    iterations: int
    converged: bool
    reason: str
    damping_raised: int = 0  # times lambda was raised because the damped system was not positive definite


class GraphLinearizer:
    """Error and whitened system of a graph through gtsam (every factor, Python ones by callback)."""

    def __init__(self, graph: gtsam.NonlinearFactorGraph):
        self.graph = graph

    def error(self, values: gtsam.Values) -> float:
        return float(self.graph.error(values))

    def system(self, values: gtsam.Values, layout: KeyLayout):
        return whitened_system(self.graph, values, layout)


def levenberg_marquardt(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, *,
                        max_iterations: int = 30, lambda_initial: float = 1e-9, lambda_factor: float = 10.0,
                        lambda_max: float = 1e10, relative_error_tol: float = 1e-6,
                        absolute_error_tol: float = 1e-3, step_tol: float = 1e-10,
                        chain: tuple[int, int] | None = None, linearizer=None) -> SolverResult:
    """Minimise ``graph.error`` from ``values`` (returned new; the input is not modified).

    ``chain = (n_keyframes, n_calib)`` declares the smoother's chain-plus-arrow structure (15
    columns per keyframe in sorted key order, the calibration last): the damped system is then
    solved by the linear-time block recursion of
    :class:`bins500_graph.smoother.covariance.ChainArrowSystem`; otherwise by sparse LU.
    ``linearizer``: an object with ``error(values)`` and ``system(values, layout) -> (A, b)`` for the
    same graph (default :class:`GraphLinearizer`: gtsam's own;
    :class:`bins500_graph.smoother.batch.BatchedLinearizer` evaluates the IMU and GNSS factors vectorised).

    Raises
    ------
    Bins500Error
        Non-finite error at the initial values.

    Progress: a ``smoother iterations`` task (:mod:`bins500_graph.base.progress`) advanced per iteration
    with the graph error.
    """
    with progress.task("smoother iterations", total=max_iterations) as bar:
        return _iterate(graph, values, bar, max_iterations=max_iterations, lambda_initial=lambda_initial,
                        lambda_factor=lambda_factor, lambda_max=lambda_max, relative_error_tol=relative_error_tol,
                        absolute_error_tol=absolute_error_tol, step_tol=step_tol, chain=chain,
                        linearizer=linearizer)


def _iterate(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, bar: progress.Task, *, max_iterations: int,
             lambda_initial: float, lambda_factor: float, lambda_max: float, relative_error_tol: float,
             absolute_error_tol: float, step_tol: float, chain: tuple[int, int] | None,
             linearizer=None) -> SolverResult:
    """The iterations of :func:`levenberg_marquardt` (same parameters), advancing ``bar`` once each."""
    layout = KeyLayout.from_values(values)
    lin = GraphLinearizer(graph) if linearizer is None else linearizer
    t_start = time.perf_counter()
    err = float(lin.error(values))
    if not np.isfinite(err):
        raise Bins500Error("smoother: the graph error at the initial values is not finite")
    err0 = err
    lam = float(lambda_initial)
    entries: list[dict[str, Any]] = [{"iteration": 0, "error": err, "lambda": lam, "gain_ratio": np.nan,
                                      "step_norm": 0.0, "accepted": True, "time_s": 0.0}]
    converged, reason = False, "max_iterations"
    it = 0
    damping_raised = 0
    for it in range(1, max_iterations + 1):
        A, b = lin.system(values, layout)
        if chain is not None:
            system = ChainArrowSystem(None, chain[0], chain[1], jacobian=A)
            g = A.T @ b
            scale = system.d
        else:
            Hs, gs, scale = _scaled_normal(A, b)
        accepted = False
        while True:
            try:
                delta = system.solve(g, lam) if chain is not None else damped_step(Hs, gs, scale, lam)
            except Bins500Error:
                delta = np.full(layout.n, np.nan)
            if not np.all(np.isfinite(delta)):
                damping_raised += 1  # stronger damping: the system at this lambda is not positive definite
                lam *= lambda_factor
                if lam > lambda_max:
                    break
                continue
            # predicted decrease of 0.5 ||A d - b||^2
            Ad = A @ delta
            predicted = float(delta @ (A.T @ b) - 0.5 * Ad @ Ad)
            new_values = values.retract(layout.to_vector_values(delta))
            new_err = float(lin.error(new_values))
            rho = (err - new_err) / predicted if predicted > 0 else -1.0
            step_norm = float(np.linalg.norm(delta / scale))
            if np.isfinite(new_err) and new_err <= err:
                accepted = True
                entries.append({"iteration": it, "error": new_err, "lambda": lam, "gain_ratio": rho,
                                "step_norm": step_norm, "accepted": True,
                                "time_s": time.perf_counter() - t_start})
                decrease = err - new_err
                values, err = new_values, new_err
                lam = max(lam / lambda_factor, 1e-15) if rho > 0.25 else lam
                break
            entries.append({"iteration": it, "error": new_err, "lambda": lam, "gain_ratio": rho,
                            "step_norm": step_norm, "accepted": False,
                            "time_s": time.perf_counter() - t_start})
            lam *= lambda_factor
            if lam > lambda_max:
                break
        log.debug("LM iteration %d: error %.6g lambda %.3g", it, err, lam)
        bar.advance(1, error=f"{err:.6g} (initial {err0:.6g})")
        if not accepted:
            converged, reason = True, "no_decrease"
            break
        if decrease <= absolute_error_tol or decrease <= relative_error_tol * max(err, 1e-300):
            converged, reason = True, "error_tolerance"
            break
        if step_norm <= step_tol:
            converged, reason = True, "step_tolerance"
            break
    if it >= 1 and not (err < err0 or reason == "no_decrease" and err <= err0):
        log.warning("smoother LM did not reduce the error (%.6g -> %.6g)", err0, err)
    return SolverResult(values=values, log=entries, initial_error=err0, final_error=err,
                        iterations=sum(1 for e in entries[1:] if e["accepted"]), converged=converged,
                        reason=reason, damping_raised=damping_raised)
