"""Marginal covariances at FOG noise levels: block-tridiagonal chain with a calibration arrow.

``gtsam.Marginals`` fails at FOG noise (DESIGN.md pitfall 3: Cholesky's pivot test throws on a
well-posed graph at 8.7e-7 rad/s/rtHz).  The smoother's information matrix ``H = A^T A`` (whitened
Jacobian at the solution) has a fixed structure: keyframe blocks of 15 (pose 6, velocity 3,
bias 6) coupled only to their neighbours, plus one calibration block coupled to every keyframe::

        [ D_0  U_0                 C_0 ]
        [ L_0  D_1  U_1            C_1 ]
    H = [      ...  ...  ...       ... ]          (L_k = U_k^T)
        [           L_{N-2} D_{N-1} C_{N-1}]
        [ C_0^T ...          C^T   G   ]

After a symmetric Jacobi scaling (unit diagonal) the chain part is factorised by the forward
Schur recursion ``S_k = D_k - L_{k-1} S_{k-1}^-1 U_{k-1}`` (a Cholesky of each 15x15 block), its
diagonal inverse blocks come from the backward recursion
``Sigma_k = S_k^-1 + S_k^-1 U_k Sigma_{k+1} L_k S_k^-1`` (the RTS form of the block-tridiagonal
inverse), and the calibration arrow enters through ``W = A_chain^-1 C``:
``Sigma_cc = (G - C^T W)^-1`` and ``Sigma_kk += W_k Sigma_cc W_k^T`` (``docs/smoother.md`` section 6).
Cost: linear in the number of keyframes.

A system that is not positive definite (a direction the drive leaves without information, or one
whose ties between keyframes are so tight that the recursion's pivots round to zero: a near-constant
gyro bias at standstill; DESIGN.md pitfall 3) is not a failure of the marginals: :meth:`ChainArrowSystem.
factor` with ``regularise=True`` adds a weak prior ``delta I`` to the scaled diagonal block of the
keyframe whose pivot failed (``delta`` from :data:`REG_FIRST`, times :data:`REG_STEP` until the
recursion passes, at most :data:`REG_MAX`: a prior whose sigma is ``1 / sqrt(delta)`` times the
conditional sigma of that keyframe's states, i.e. weak) and the same to the calibration block where its
Schur complement fails; :attr:`ChainArrowSystem.regularised` lists them (the smoother flags them).

References
----------
Rauch, H. E., Tung, F., Striebel, C. T. (1965). Maximum likelihood estimates of linear dynamic
systems. AIAA Journal 3(8), 1445-1450.
Rybicki, G. B., Hummer, D. G. (1991). An accelerated lambda iteration method for multilevel
radiative transfer, appendix B (inversion of block-tridiagonal matrices). Astron. Astrophys. 245.
Golub, G. H., Van Loan, C. F. (2013). Matrix Computations, 4th ed., section 4.5 (block tridiagonal
systems) and 3.2.11 (Schur complements).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from numba import njit

from bins500_graph.base.errors import Bins500Error

BLOCK = 15  # pose 6 (rot, pos in body axes), velocity 3 (ECEF), bias 6 ([acc; gyro])
REG_FIRST = 1.0e-10  # first regularising prior on a failed keyframe (scaled system: unit diagonal)
REG_STEP = 100.0  # ... multiplied by this until the recursion passes
REG_MAX = 1.0e-2  # ... at most (a prior 10 times the conditional sigma)
REG_MAX_ATTEMPTS = 200  # factorisations one regularisation may take
CALIBRATION_BLOCK = -1  # the key of the calibration block in ``regularised``


@dataclass(frozen=True)
class ChainMarginals:
    """Marginal covariances (SI, gtsam tangent coordinates).

    Attributes
    ----------
    keyframe : (N, 15, 15) ndarray  per keyframe [rot_b, pos_b, vel_e, bias_acc, bias_gyro]
    calibration : (n_c, n_c) ndarray
    keyframe_calibration : (N, 15, n_c) ndarray  cross-covariance keyframe / calibration
    """

    keyframe: np.ndarray
    calibration: np.ndarray
    keyframe_calibration: np.ndarray
    regularised: dict = None  # keyframe (or CALIBRATION_BLOCK) -> weak prior delta added; empty: none

@njit(cache=True)
def _chol_inverse(S, out):
    """Inverse of an SPD matrix through its Cholesky factor; False when not positive definite."""
    n = S.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        acc = S[j, j]
        for q in range(j):
            acc -= L[j, q] * L[j, q]
        if not acc > 0.0:
            return False
        L[j, j] = np.sqrt(acc)
        for i in range(j + 1, n):
            acc = 0.5 * (S[i, j] + S[j, i])
            for q in range(j):
                acc -= L[i, q] * L[j, q]
            L[i, j] = acc / L[j, j]
    # inverse of L (lower triangular), then L^-T L^-1
    Li = np.zeros((n, n))
    for j in range(n):
        Li[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            acc = 0.0
            for q in range(j, i):
                acc -= L[i, q] * Li[q, j]
            Li[i, j] = acc / L[i, i]
    for i in range(n):
        for j in range(i, n):
            acc = 0.0
            for q in range(j, n):
                acc += Li[q, i] * Li[q, j]
            out[i, j] = acc
            out[j, i] = acc
    return True


@njit(cache=True)
def _factor_kernel(D, U, C, lam):
    """Forward Schur recursion (V1): inverse Schur blocks S_k^-1 and y; then W = A^-1 C.

    Returns ``(Sinv, W, failed_at)`` with ``failed_at = -1`` on success.
    """
    N, n = D.shape[0], D.shape[1]
    nc = C.shape[2]
    Sinv = np.zeros((N, n, n))
    y = np.zeros((N, n, nc))
    W = np.zeros((N, n, nc))
    S = np.empty((n, n))
    for k in range(N):
        S[:, :] = D[k]
        for i in range(n):
            S[i, i] += lam
        y[k] = C[k]
        if k > 0:
            Lk = np.ascontiguousarray(U[k - 1].T)
            X = Sinv[k - 1] @ U[k - 1]
            S -= Lk @ X
            if nc:
                y[k] -= Lk @ (Sinv[k - 1] @ y[k - 1])
        if not _chol_inverse(S, Sinv[k]):
            return Sinv, W, k
    if nc:
        W[N - 1] = Sinv[N - 1] @ y[N - 1]
        for k in range(N - 2, -1, -1):
            W[k] = Sinv[k] @ (y[k] - U[k] @ W[k + 1])
    return Sinv, W, -1


@njit(cache=True)
def _chain_solve_kernel(Sinv, U, r):
    N = r.shape[0]
    y = np.zeros_like(r)
    y[0] = r[0]
    for k in range(1, N):
        y[k] = r[k] - U[k - 1].T @ (Sinv[k - 1] @ y[k - 1])
    x = np.zeros_like(r)
    x[N - 1] = Sinv[N - 1] @ y[N - 1]
    for k in range(N - 2, -1, -1):
        x[k] = Sinv[k] @ (y[k] - U[k] @ x[k + 1])
    return x


@njit(cache=True)
def _marginal_kernel(Sinv, U):
    """Backward RTS recursion (V2) for the diagonal blocks of the chain's inverse."""
    N = Sinv.shape[0]
    Sig = np.zeros_like(Sinv)
    Sig[N - 1] = Sinv[N - 1]
    for k in range(N - 2, -1, -1):
        F = Sinv[k] @ U[k]
        Sig[k] = Sinv[k] + F @ Sig[k + 1] @ F.T
    return Sig


@njit(cache=True)
def _blocks_from_jacobian(indptr, indices, data, N, nc):
    """Blocks of ``A^T A`` (chain D, U; arrow C; calibration G) straight from a CSR Jacobian.

    Returns ``(D, U, C, G, ok)``; ``ok`` is False when a row couples keyframes more than one apart.
    """
    n_chain = BLOCK * N
    D = np.zeros((N, BLOCK, BLOCK))
    U = np.zeros((max(N - 1, 0), BLOCK, BLOCK))
    C = np.zeros((N, BLOCK, nc))
    G = np.zeros((nc, nc))
    m = indptr.shape[0] - 1
    for r in range(m):
        lo, hi = indptr[r], indptr[r + 1]
        for p in range(lo, hi):
            c1 = indices[p]
            v1 = data[p]
            for q in range(lo, hi):
                c2 = indices[q]
                if c2 < c1:
                    continue
                v = v1 * data[q]
                if c1 >= n_chain:
                    G[c1 - n_chain, c2 - n_chain] += v
                    if c2 != c1:
                        G[c2 - n_chain, c1 - n_chain] += v
                elif c2 >= n_chain:
                    C[c1 // BLOCK, c1 % BLOCK, c2 - n_chain] += v
                else:
                    k1, k2 = c1 // BLOCK, c2 // BLOCK
                    i1, i2 = c1 % BLOCK, c2 % BLOCK
                    if k1 == k2:
                        D[k1, i1, i2] += v
                        if i1 != i2:
                            D[k1, i2, i1] += v
                    elif k2 == k1 + 1:
                        U[k1, i1, i2] += v
                    else:
                        return D, U, C, G, False
    return D, U, C, G, True


class ChainArrowSystem:
    """The Jacobi-scaled information matrix split into chain and arrow blocks.

    ``H = diag(d)^-1 Hs diag(d)^-1``; ``Hs`` has a unit diagonal.  :meth:`solve` solves
    ``(H + lam diag(H)) x = g`` (Marquardt damping; ``lam = 0`` the plain system) and
    :meth:`marginals` gives the diagonal blocks of ``H^-1``.
    """

    def __init__(self, H: sp.spmatrix | None, n_keyframes: int, n_calib: int, *,
                 jacobian: sp.spmatrix | None = None):
        """From the information matrix ``H`` or (faster) the whitened Jacobian ``A`` (``H = A^T A``)."""
        N, nc = int(n_keyframes), int(n_calib)
        n_chain = BLOCK * N
        n = n_chain + nc
        if jacobian is not None:
            A = sp.csr_matrix(jacobian)
            if A.shape[1] != n:
                raise Bins500Error(f"Jacobian has {A.shape[1]} columns, expected {n}")
            A.sort_indices()
            D, U, C, G, ok = _blocks_from_jacobian(A.indptr.astype(np.int64), A.indices.astype(np.int64),
                                                   A.data.astype(np.float64), N, nc)
            if not ok:
                raise Bins500Error("information matrix is not block tridiagonal "
                                   "(a factor spans more than two keyframes)")
        else:
            D, U, C, G = self._blocks_from_information(H, N, nc)
        diag = np.concatenate([np.diagonal(D, axis1=1, axis2=2).ravel(), np.diag(G)])
        if not np.all(np.isfinite(diag)):
            raise Bins500Error("information matrix is not finite")
        # an unconstrained state (zero diagonal) keeps a zero scaled diagonal: damping or a regularising
        # prior handles it (factor)
        self.unconstrained = np.flatnonzero(diag <= 0)
        diag = np.where(diag > 0, diag, 1.0)
        d = 1.0 / np.sqrt(diag)
        dk = d[:n_chain].reshape(N, BLOCK)
        dc = d[n_chain:]
        # symmetric Jacobi scaling: unit diagonal
        self.D = np.ascontiguousarray(D * dk[:, :, None] * dk[:, None, :])
        self.U = np.ascontiguousarray(U * dk[:-1, :, None] * dk[1:, None, :]) if N > 1 else U
        self.C = np.ascontiguousarray(C * dk[:, :, None] * dc[None, None, :])
        self.G = G * dc[:, None] * dc[None, :]
        self.N, self.nc, self.d = N, nc, d
        self.diag = diag
        self._lam = None
        self.regularised: dict[int, float] = {}

    @staticmethod
    def _blocks_from_information(H, N: int, nc: int):
        n_chain = BLOCK * N
        if H.shape != (n_chain + nc, n_chain + nc):
            raise Bins500Error(f"information matrix has shape {H.shape}, expected {(n_chain + nc,) * 2}")
        H = sp.csr_matrix(H)
        chain = sp.bsr_matrix(H[:n_chain, :n_chain], blocksize=(BLOCK, BLOCK))
        chain.sort_indices()
        D = np.zeros((N, BLOCK, BLOCK))
        U = np.zeros((max(N - 1, 0), BLOCK, BLOCK))
        for r in range(N):
            for p in range(chain.indptr[r], chain.indptr[r + 1]):
                c = chain.indices[p]
                if c == r:
                    D[r] = chain.data[p]
                elif c == r + 1:
                    U[r] = chain.data[p]
                elif c != r - 1:
                    raise Bins500Error("information matrix is not block tridiagonal "
                                       "(a factor spans more than two keyframes)")
        C = H[:n_chain, n_chain:].toarray().reshape(N, BLOCK, nc) if nc else np.zeros((N, BLOCK, 0))
        G = H[n_chain:, n_chain:].toarray() if nc else np.zeros((0, 0))
        return D, U, C, G

    def factor(self, lam: float = 0.0, regularise: bool = False) -> None:
        """Block Cholesky of the chain of ``Hs + lam I`` and the arrow's Schur complement.

        ``regularise``: where a pivot fails, add the weak prior of the module docstring to that block
        and factor again (recorded in :attr:`regularised`); otherwise a failure raises."""
        nc = self.nc
        reg = dict(self.regularised) if regularise else {}
        for _ in range(REG_MAX_ATTEMPTS):
            D = self.D
            if any(k != CALIBRATION_BLOCK for k in reg):
                D = self.D.copy()
                for k, delta in reg.items():
                    if k != CALIBRATION_BLOCK:
                        D[k] += delta * np.eye(BLOCK)
            Sinv, W, failed = _factor_kernel(D, self.U, self.C, float(lam))
            if failed >= 0:
                if not regularise:
                    raise Bins500Error(f"information matrix is not positive definite at keyframe {failed}")
                reg[failed] = reg.get(failed, REG_FIRST / REG_STEP) * REG_STEP
                if reg[failed] > REG_MAX:
                    raise Bins500Error(f"information matrix is not positive definite at keyframe {failed}, "
                                       f"not even with a regularising prior of {REG_MAX:g}")
                continue
            schur_chol = np.zeros((nc, nc))
            if nc:
                schur = self.G + (lam + reg.get(CALIBRATION_BLOCK, 0.0)) * np.eye(nc) - np.einsum("kia,kib->ab",
                                                                                                   self.C, W)
                try:
                    schur_chol = np.linalg.cholesky(0.5 * (schur + schur.T))
                except np.linalg.LinAlgError:
                    if not regularise:
                        raise Bins500Error("calibration block of the information matrix is not positive "
                                           "definite") from None
                    reg[CALIBRATION_BLOCK] = reg.get(CALIBRATION_BLOCK, REG_FIRST / REG_STEP) * REG_STEP
                    if reg[CALIBRATION_BLOCK] > REG_MAX:
                        raise Bins500Error("calibration block of the information matrix is not positive "
                                           f"definite, not even with a regularising prior of {REG_MAX:g}") from None
                    continue
            break
        else:
            raise Bins500Error(f"information matrix is not positive definite: {len(reg)} blocks regularised in "
                               f"{REG_MAX_ATTEMPTS} factorisations")
        self.regularised = reg
        self._lam, self._Sinv, self._W, self._schur_chol = lam, Sinv, W, schur_chol

    def _chain_solve(self, r: np.ndarray) -> np.ndarray:
        """``A_chain^-1 r`` for r (N, 15) with the stored factorisation."""
        return _chain_solve_kernel(self._Sinv, self.U, np.ascontiguousarray(r))

    def solve(self, g: np.ndarray, lam: float = 0.0) -> np.ndarray:
        """Solve ``(H + lam diag(H)) x = g`` (g, x unscaled, shape (15 N + n_c,))."""
        if self._lam != lam:
            self.factor(lam)
        N, nc, d = self.N, self.nc, self.d
        gs = d * g
        ra = gs[:BLOCK * N].reshape(N, BLOCK)
        rc = gs[BLOCK * N:]
        xa0 = self._chain_solve(ra)
        if nc:
            # Schur: (G - C^T W) xc = rc - C^T A^-1 ra;  xa = A^-1 ra - W xc
            rhs = rc - np.einsum("kia,ki->a", self.C, xa0)
            xc = sla.cho_solve((self._schur_chol, True), rhs)
            xa = xa0 - np.einsum("kia,a->ki", self._W, xc)
        else:
            xc = np.zeros(0)
            xa = xa0
        return d * np.concatenate([xa.ravel(), xc])

    def marginals(self, regularise: bool = True) -> "ChainMarginals":
        """Diagonal blocks of ``H^-1`` (backward RTS recursion plus the arrow correction); a system that
        is not positive definite is regularised (``regularise``, the module docstring) and says so in
        ``ChainMarginals.regularised``."""
        if self._lam != 0.0:
            self.factor(0.0, regularise=regularise)
        N, nc, W = self.N, self.nc, self._W
        Sig = _marginal_kernel(self._Sinv, self.U)
        if nc:
            cc = sla.cho_solve((self._schur_chol, True), np.eye(nc))
            Sig = Sig + np.einsum("kia,ab,kjb->kij", W, cc, W)
            cross = -np.einsum("kia,ab->kib", W, cc)
        else:
            cc = np.zeros((0, 0))
            cross = np.zeros((N, BLOCK, 0))
        d = self.d
        dk = d[:BLOCK * N].reshape(N, BLOCK)
        dc = d[BLOCK * N:]
        Sig = Sig * dk[:, :, None] * dk[:, None, :]
        cross = cross * dk[:, :, None] * dc[None, None, :]
        cc = cc * dc[:, None] * dc[None, :]
        return ChainMarginals(keyframe=Sig, calibration=cc, keyframe_calibration=cross,
                              regularised=dict(self.regularised))


def chain_arrow_marginals(H: sp.spmatrix, n_keyframes: int, n_calib: int) -> ChainMarginals:
    """Diagonal blocks of ``H^-1`` for the chain-plus-arrow structure (see the module docstring).

    Parameters
    ----------
    H : (15 N + n_c, 15 N + n_c) sparse SPD matrix (information matrix, sorted key order)
    n_keyframes, n_calib : int
    """
    return ChainArrowSystem(H, n_keyframes, n_calib).marginals()
