"""Vectorised linearisation of the smoother's IMU and GNSS factors (DESIGN.md pitfall 2).

Every LM iteration linearises the graph once and evaluates its error at least once.  Through
``gtsam.NonlinearFactorGraph.linearize`` each ``CustomFactor`` is one Python callback (about 60 us
for the IMU factor), which made the callbacks most of the smoother's time: 5,000 of them per pass on a
30-min drive, 15-20 passes per solve.  The three families of Python factors the graph is made of
(IMU, GNSS position, GNSS velocity, and the land vehicle's non-holonomic and odometer factors) are
therefore also kept as arrays (:class:`FactorBatch`, filled by
:func:`bins500_graph.smoother.graph.build_graph` next to the gtsam factors) and evaluated here in one
compiled loop per family, with the *same* residual kernel the factors call
(:func:`~bins500_graph.smoother.factors.imu_factor.imu_residual`) and the same whitening matrix (the
factor's own noise model ``R``).  All other factors (the built-in C++ priors, between factors, zero
velocity and known position, and any factor added later without a batched form) stay in a gtsam graph
of their own, linearised by gtsam.  The sum is the system gtsam would build (``tests/test_smoother_batch.py``
compares the two): whitened Jacobian ``A`` (CSR, columns in sorted key order) and right-hand side
``b = -whitened error``; robust GNSS factors are reweighted as gtsam does (``sqrt(w(|r|))`` on the
rows, error ``rho(|r|)``).

A GNSS mask (the outage protocol) is a row selection of the batched GNSS families
(:meth:`BatchedLinearizer.masked`): no rebuild.

References
----------
Dellaert, F., Kaess, M. (2017). Factor graphs for robot perception, section 2 (linearisation).
Zhang, Z. (1997). Parameter estimation techniques: a tutorial with application to conic fitting.
Image and Vision Computing 15(1), 59-76 (M-estimators: Huber and Cauchy weights and losses).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from numba import njit

import gtsam

from bins500_graph.base.earth import OMEGA_IE
from bins500_graph.base.errors import Bins500Error
from bins500_graph.smoother.factors.imu_factor import imu_residual
from bins500_graph.smoother.preintegration import skew3

BLOCK = 15  # columns per keyframe: pose 6, velocity 3, bias 6
KERNELS = {"none": 0, "huber": 1, "cauchy": 2}


@dataclass
class ImuRows:
    """The IMU factors as arrays (factor ``f`` ties keyframe ``kf[f]`` to ``kf[f] + 1``)."""

    kf: list = field(default_factory=list)
    dR: list = field(default_factory=list)
    dP: list = field(default_factory=list)
    dV: list = field(default_factory=list)
    J: list = field(default_factory=list)  # (9, 6 + n_c) rows [rot, pos, vel] of d(deltas)/d[bias; calib]
    T: list = field(default_factory=list)
    G_v: list = field(default_factory=list)
    G_p: list = field(default_factory=list)
    W: list = field(default_factory=list)  # (9, 9) whitening matrix R of the noise model (R^T R = info)


@dataclass
class GnssRows:
    """GNSS position (``r = p + R l - m``) or velocity (``r = v + R a - m``) factors as arrays.

    ``term``: the lever arm ``l`` (position) or ``omega_eb_b x l`` (velocity), body axes;
    ``epoch``: the row of ``rec.gnss`` the fix came from (what a mask selects)."""

    kf: list = field(default_factory=list)
    epoch: list = field(default_factory=list)
    meas: list = field(default_factory=list)
    term: list = field(default_factory=list)
    W: list = field(default_factory=list)


@dataclass
class LandRows:
    """Non-holonomic (``r = (M u)[1:3]``) or odometer (``r = (M u)[0] - speed``) factors as arrays, with
    ``u = R^T v + omega_eb_b x l_ref`` (:mod:`bins500_graph.smoother.factors.land_factors`; the mounting
    ``M`` fixed, one for the drive).  ``term``: ``omega_eb_b x l_ref``; ``offset``: the measured speed."""

    kf: list = field(default_factory=list)
    term: list = field(default_factory=list)
    offset: list = field(default_factory=list)
    W: list = field(default_factory=list)


LAND_ROWS = {"nhc": (1, 2), "odometer": (0, 1)}  # kind -> (first row of M u, number of rows)


@dataclass
class FactorBatch:
    """The batched families of one graph and the graph positions of their gtsam factors."""

    n_keyframes: int
    n_calib: int
    kernel: str = "none"
    threshold: float = 1.0
    imu: ImuRows = field(default_factory=ImuRows)
    gnss_position: GnssRows = field(default_factory=GnssRows)
    gnss_velocity: GnssRows = field(default_factory=GnssRows)
    land: dict = field(default_factory=lambda: {kind: LandRows() for kind in LAND_ROWS})
    land_M: np.ndarray | None = None  # the mounted IMU-to-vehicle rotation of every land factor
    land_threshold: float = 1.0  # their Huber threshold
    positions: list = field(default_factory=list)  # graph positions of the batched factors

    @staticmethod
    def whitening(factor) -> np.ndarray:
        """The Gaussian whitening matrix ``R`` of a factor's noise model (the base of a robust one)."""
        nm = factor.noiseModel()
        base = nm.noise() if isinstance(nm, gtsam.noiseModel.Robust) else nm
        return np.asarray(base.R(), float)

    def add_imu(self, position: int, factor, q: int, data) -> None:
        r = self.imu
        r.kf.append(q)
        r.dR.append(data.dR)
        r.dP.append(data.dP)
        r.dV.append(data.dV)
        r.J.append(np.concatenate([data.J_R, data.J_P, data.J_V]))
        r.T.append(data.T)
        r.G_v.append(data.G_v)
        r.G_p.append(data.G_p)
        r.W.append(self.whitening(factor))
        self.positions.append(position)

    def add_gnss(self, kind: str, position: int, factor, k: int, epoch: int, meas, term) -> None:
        r = self.gnss_position if kind == "gnss_position" else self.gnss_velocity
        r.kf.append(k)
        r.epoch.append(epoch)
        r.meas.append(np.asarray(meas, float))
        r.term.append(np.asarray(term, float))
        r.W.append(self.whitening(factor))
        self.positions.append(position)

    def add_land(self, kind: str, position: int, factor, k: int, M, term, offset: float, threshold: float) -> None:
        """A land factor (Huber-robust) of keyframe ``k``; every one of a graph shares ``M`` and ``threshold``."""
        M = np.asarray(M, float)
        if self.land_M is None:
            self.land_M, self.land_threshold = M, float(threshold)
        elif not (np.array_equal(M, self.land_M) and float(threshold) == self.land_threshold):
            raise Bins500Error("smoother: land factors with different mountings or thresholds cannot be batched")
        r = self.land[kind]
        r.kf.append(k)
        r.term.append(np.asarray(term, float))
        r.offset.append(float(offset))
        r.W.append(self.whitening(factor))
        self.positions.append(position)


# ------------------------------------------------------------------------------------------------
# compiled kernels


@njit(cache=True)
def _imu_rows(kf, R, p, v, bias, calib, dR, dP, dV, J, T, G_v, G_p, W, w, jac):
    """Whitened residuals (n, 9) and Jacobians (n, 9, 24 + n_c) of the IMU factors.

    Columns of a factor's Jacobian: pose_i 6, vel_i 3, bias_i 6, pose_j 6, vel_j 3, calibration n_c
    (keyframe i's 15 columns and keyframe j's first 9 are contiguous in the sorted key order)."""
    n = kf.shape[0]
    nc = calib.shape[0]
    nx = 6 + nc
    e_out = np.zeros((n, 9))
    J_out = np.zeros((n, 9, 24 + nc)) if jac else np.zeros((0, 9, 24 + nc))
    x = np.empty(nx)
    H = np.zeros((9, 24 + nc))
    for f in range(n):
        i = kf[f]
        j = i + 1
        x[:6] = bias[i]
        x[6:] = calib
        J_R = np.ascontiguousarray(J[f, 0:3])
        J_P = np.ascontiguousarray(J[f, 3:6])
        J_V = np.ascontiguousarray(J[f, 6:9])
        err, H_pi, H_vi, H_pj, H_vj, H_x = imu_residual(R[i], p[i], v[i], R[j], p[j], v[j], x, dR[f], dP[f], dV[f],
                                                        J_R, J_P, J_V, T[f], G_v[f], G_p[f], w, jac)
        Wf = W[f]
        e_out[f] = Wf @ err
        if jac:
            H[:, 0:6] = H_pi
            H[:, 6:9] = H_vi
            H[:, 9:15] = H_x[:, 0:6]
            H[:, 15:21] = H_pj
            H[:, 21:24] = H_vj
            H[:, 24:] = H_x[:, 6:]
            J_out[f] = Wf @ H
    return e_out, J_out


@njit(cache=True)
def _gnss_rows(kf, R, p_or_v, meas, term, W, velocity):
    """Whitened residuals (n, 3) and Jacobians (n, 3, 9) [pose 6, vel 3] of GNSS factors."""
    n = kf.shape[0]
    e_out = np.zeros((n, 3))
    J_out = np.zeros((n, 3, 9))
    H = np.zeros((3, 9))
    for f in range(n):
        k = kf[f]
        Rk = R[k]
        a = term[f]
        Ra = Rk @ a
        err = p_or_v[k] + Ra - meas[f]
        # d(R a)/d phi = -R [a]x
        H[:, :] = 0.0
        H[:, 0:3] = -(Rk @ skew3(a))
        if velocity:
            H[0, 6] = 1.0
            H[1, 7] = 1.0
            H[2, 8] = 1.0
        else:
            H[:, 3:6] = Rk
        Wf = W[f]
        e_out[f] = Wf @ err
        J_out[f] = Wf @ H
    return e_out, J_out


@njit(cache=True)
def _land_rows(kf, R, v, M, term, offset, W, first):
    """Whitened residuals (n, d) and Jacobians (n, d, 9) [pose 6, vel 3] of land factors, rows
    ``first .. first + d`` of ``M (R^T v + term)`` minus ``offset``."""
    n, d = kf.shape[0], W.shape[1]
    e_out = np.zeros((n, d))
    J_out = np.zeros((n, d, 9))
    H = np.zeros((d, 9))
    for f in range(n):
        Rk = R[kf[f]]
        u_vel = Rk.T @ v[kf[f]]
        w = M @ (u_vel + term[f])
        A = M @ skew3(u_vel)  # d(R^T v)/d phi = [R^T v]x
        B = M @ Rk.T
        err = w[first:first + d].copy()
        err[0] -= offset[f]
        H[:, :] = 0.0
        H[:, 0:3] = A[first:first + d]
        H[:, 6:9] = B[first:first + d]
        e_out[f] = W[f] @ err
        J_out[f] = W[f] @ H
    return e_out, J_out


@njit(cache=True)
def _csr_rows(starts, widths, calib_start, nc, Jrows, indptr, indices, data, row0, nnz0):
    """Append the rows of one family to CSR arrays: factor ``f`` has ``Jrows.shape[1]`` rows whose
    nonzeros are columns ``starts[f] .. starts[f] + widths`` and then ``calib_start .. + nc``."""
    r = row0
    q = nnz0
    for f in range(Jrows.shape[0]):
        s = starts[f]
        for a in range(Jrows.shape[1]):
            for c in range(widths):
                indices[q] = s + c
                data[q] = Jrows[f, a, c]
                q += 1
            for c in range(nc):
                indices[q] = calib_start + c
                data[q] = Jrows[f, a, widths + c]
                q += 1
            r += 1
            indptr[r] = q
    return r, q


def _robust(norm: np.ndarray, kernel: int, k: float) -> tuple[np.ndarray, np.ndarray]:
    """``(loss, weight)`` of the robust kernel at whitened residual norms (gtsam's mEstimators)."""
    if kernel == 1:  # Huber
        inside = norm <= k
        return (np.where(inside, 0.5 * norm ** 2, k * (norm - 0.5 * k)),
                np.where(inside, 1.0, k / np.maximum(norm, 1e-300)))
    if kernel == 2:  # Cauchy
        return 0.5 * k * k * np.log1p((norm / k) ** 2), k * k / (k * k + norm ** 2)
    return 0.5 * norm ** 2, np.ones_like(norm)


# ------------------------------------------------------------------------------------------------
# the linearizer


@dataclass(frozen=True)
class _ImuArrays:
    kf: np.ndarray
    dR: np.ndarray
    dP: np.ndarray
    dV: np.ndarray
    J: np.ndarray
    T: np.ndarray
    G_v: np.ndarray
    G_p: np.ndarray
    W: np.ndarray


@dataclass(frozen=True)
class _GnssArrays:
    kf: np.ndarray
    epoch: np.ndarray
    meas: np.ndarray
    term: np.ndarray
    W: np.ndarray

    def select(self, keep: np.ndarray) -> "_GnssArrays":
        return _GnssArrays(self.kf[keep], self.epoch[keep], self.meas[keep], self.term[keep], self.W[keep])


@dataclass(frozen=True)
class _LandArrays:
    kf: np.ndarray
    term: np.ndarray
    offset: np.ndarray
    W: np.ndarray


def _stack(rows: list, shape: tuple, dtype=float) -> np.ndarray:
    return np.ascontiguousarray(np.array(rows, dtype=dtype).reshape((len(rows),) + shape))


class BatchedLinearizer:
    """Error and whitened linear system of a smoother graph, its IMU and GNSS factors vectorised.

    Parameters
    ----------
    graph : gtsam.NonlinearFactorGraph  the full graph (its batched factors are skipped)
    factors : list  the graph's factors in graph order (``SmootherGraph.keepalive``)
    batch : FactorBatch
    """

    def __init__(self, graph: gtsam.NonlinearFactorGraph, factors: list, batch: FactorBatch):
        self.N, self.nc = int(batch.n_keyframes), int(batch.n_calib)
        self.kernel, self.threshold = KERNELS[batch.kernel], float(batch.threshold)
        nx = 6 + self.nc
        im = batch.imu
        self.imu = _ImuArrays(np.asarray(im.kf, np.int64), _stack(im.dR, (3, 3)), _stack(im.dP, (3,)),
                              _stack(im.dV, (3,)), _stack(im.J, (9, nx)), np.asarray(im.T, float),
                              _stack(im.G_v, (3,)), _stack(im.G_p, (3,)), _stack(im.W, (9, 9)))
        self.gnss = {kind: _GnssArrays(np.asarray(r.kf, np.int64), np.asarray(r.epoch, np.int64),
                                       _stack(r.meas, (3,)), _stack(r.term, (3,)), _stack(r.W, (3, 3)))
                     for kind, r in (("gnss_position", batch.gnss_position), ("gnss_velocity", batch.gnss_velocity))}
        self.land = {kind: _LandArrays(np.asarray(r.kf, np.int64), _stack(r.term, (3,)), np.asarray(r.offset, float),
                                       _stack(r.W, (LAND_ROWS[kind][1],) * 2))
                     for kind, r in batch.land.items() if len(r.kf)}
        self.land_M = np.ascontiguousarray(batch.land_M, float) if batch.land_M is not None else np.eye(3)
        self.land_threshold = float(batch.land_threshold)
        skip = set(int(p) for p in batch.positions)
        self.rest = gtsam.NonlinearFactorGraph()
        for pos, f in enumerate(factors):
            if pos not in skip:
                self.rest.add(f)
        self.rest_positions = np.array([p for p in range(len(factors)) if p not in skip], np.int64)
        self._rest_keys = np.array(sorted(int(k) for k in self.rest.keyVector()), np.int64)
        self._w = np.array([0.0, 0.0, OMEGA_IE])
        self._cache: tuple | None = None

    def masked(self, gnss_keep: np.ndarray) -> "BatchedLinearizer":
        """The same problem without the GNSS fixes whose ``rec.gnss`` row is False in ``gnss_keep``."""
        keep = np.asarray(gnss_keep, bool)
        out = object.__new__(BatchedLinearizer)
        out.__dict__.update(self.__dict__)
        out.gnss = {kind: g.select(keep[g.epoch]) for kind, g in self.gnss.items()}
        out._cache = None
        return out

    # ---- values
    def arrays(self, values: gtsam.Values):
        """``(R (N,3,3), p (N,3), v (N,3), bias (N,6) [acc; gyro], calib (n_c,))`` of ``values``."""
        if self._cache is not None and self._cache[0] is values:
            return self._cache[1]
        N = self.N
        P = np.asarray(gtsam.utilities.extractPose3(values), float)
        if P.shape != (N, 12):
            raise Bins500Error(f"smoother values hold {P.shape[0]} poses, expected {N}")
        R = np.ascontiguousarray(P[:, :9].reshape(N, 3, 3))
        p = np.ascontiguousarray(P[:, 9:12])
        v = np.ascontiguousarray(np.array([values.atVector(3 * k + 1) for k in range(N)], float).reshape(N, 3))
        bias = np.ascontiguousarray(np.array([values.atConstantBias(3 * k + 2).vector() for k in range(N)],
                                             float).reshape(N, 6))
        calib = np.ascontiguousarray(values.atVector(3 * N), float) if self.nc else np.zeros(0)
        out = (R, p, v, bias, calib)
        self._cache = (values, out)
        return out

    # ---- residuals
    def _imu(self, values, jac: bool):
        R, p, v, bias, calib = self.arrays(values)
        m = self.imu
        return _imu_rows(m.kf, R, p, v, bias, calib, m.dR, m.dP, m.dV, m.J, m.T, m.G_v, m.G_p, m.W, self._w, jac)

    def _gnss(self, values, kind: str):
        R, p, v, _, _ = self.arrays(values)
        g = self.gnss[kind]
        return _gnss_rows(g.kf, R, v if kind == "gnss_velocity" else p, g.meas, g.term, g.W,
                          kind == "gnss_velocity")

    def _land(self, values, kind: str):
        R, _, v, _, _ = self.arrays(values)
        g = self.land[kind]
        return _land_rows(g.kf, R, v, self.land_M, g.term, g.offset, g.W, LAND_ROWS[kind][0])

    def whitened_residuals(self, values) -> dict[str, np.ndarray]:
        """Whitened residuals (Gaussian part) of the batched families: ``{kind: (n, dim)}``."""
        out = {"imu": self._imu(values, False)[0]}
        for kind in self.gnss:
            out[kind] = self._gnss(values, kind)[0]
        for kind in self.land:
            out[kind] = self._land(values, kind)[0]
        return out

    def error(self, values: gtsam.Values) -> float:
        """``graph.error(values)``: 0.5 |r|^2 per Gaussian factor, ``rho(|r|)`` per robust one."""
        e = 0.5 * float(np.sum(self._imu(values, False)[0] ** 2))
        for kind in self.gnss:
            r = self._gnss(values, kind)[0]
            loss, _ = _robust(np.linalg.norm(r, axis=1), self.kernel, self.threshold)
            e += float(np.sum(loss))
        for kind in self.land:
            r = self._land(values, kind)[0]
            e += float(np.sum(_robust(np.linalg.norm(r, axis=1), KERNELS["huber"], self.land_threshold)[0]))
        return e + float(self.rest.error(values))

    def system(self, values: gtsam.Values, layout) -> tuple[sp.csr_matrix, np.ndarray]:
        """``(A, b)`` as :func:`bins500_graph.smoother.solver.whitened_system` gives them (rows in
        another order: batched families first, then the other factors)."""
        N, nc = self.N, self.nc
        n = int(layout.n)
        if n != BLOCK * N + nc:
            raise Bins500Error(f"smoother layout has {n} columns, expected {BLOCK * N + nc}")
        e_imu, J_imu = self._imu(values, True)
        parts = [(e_imu, J_imu, BLOCK * self.imu.kf, 24, nc)]
        for kind in self.gnss:
            e, J = self._gnss(values, kind)
            _, wgt = _robust(np.linalg.norm(e, axis=1), self.kernel, self.threshold)
            s = np.sqrt(wgt)
            width = 9 if kind == "gnss_velocity" else 6
            parts.append((e * s[:, None], np.ascontiguousarray(J[:, :, :width] * s[:, None, None]),
                          BLOCK * self.gnss[kind].kf, width, 0))
        for kind in self.land:
            e, J = self._land(values, kind)
            s = np.sqrt(_robust(np.linalg.norm(e, axis=1), KERNELS["huber"], self.land_threshold)[1])
            parts.append((e * s[:, None], np.ascontiguousarray(J * s[:, None, None]), BLOCK * self.land[kind].kf, 9, 0))
        m = sum(e.size for e, *_ in parts)
        nnz = sum(J.size for _, J, *_ in parts)
        indptr = np.zeros(m + 1, np.int64)
        indices = np.empty(nnz, np.int64)
        data = np.empty(nnz)
        b = np.empty(m)
        r = q = 0
        for e, J, starts, width, ncols in parts:
            b[r:r + e.size] = -e.ravel()
            r, q = _csr_rows(np.ascontiguousarray(starts, np.int64), width, BLOCK * N, ncols, J, indptr, indices,
                             data, r, q)
        A = sp.csr_matrix((data, indices, indptr), shape=(m, n))
        if self.rest.size():
            A_rest, b_rest = self._rest_system(values, layout)
            A = sp.vstack([A, A_rest], format="csr")
            b = np.concatenate([b, b_rest])
        return A, b

    def _rest_system(self, values, layout):
        lin = self.rest.linearize(values)
        trip = lin.sparseJacobian_()
        rows = trip[0].astype(np.int64) - 1
        cols = trip[1].astype(np.int64) - 1
        vals = trip[2]
        # columns of the rest graph: its own sorted keys; map them to the full layout's offsets
        idx = np.searchsorted(layout.keys, self._rest_keys)
        dims = layout.dims[idx]
        local_off = np.concatenate([[0], np.cumsum(dims)])
        n_local = int(local_off[-1])
        m = int(rows.max()) + 1 if rows.size else 0
        is_b = cols == n_local
        b = np.zeros(m)
        np.add.at(b, rows[is_b], vals[is_b])
        keep = ~is_b
        c = cols[keep]
        blk = np.searchsorted(local_off, c, side="right") - 1
        gcol = layout.offsets[idx[blk]] + (c - local_off[blk])
        A = sp.csr_matrix((vals[keep], (rows[keep], gcol)), shape=(m, int(layout.n)))
        return A, b
