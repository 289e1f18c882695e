"""Compiled core of the robust measurement update (:class:`bins500_graph.filter.ekf.RobustUpdater`).

:func:`gated_joseph` is the numeric part of one update in one call: the nominal innovation covariance
and its log-determinant, the NIS, the chi-square gates, the Joseph-form update with the diagonal
bounds.  The gating *decision* it takes from its arguments (the gates, and whether a rejection is
allowed: the run of rejections is counted by the caller); statuses, counters and logging stay in Python.

It repeats the numpy reference (:meth:`RobustUpdater.update_reference
<bins500_graph.filter.ekf.RobustUpdater.update_reference>`) operation for operation: the same products
in the same order and the same memory layouts (BLAS ``gemm``/``gemv``, LAPACK ``potrf``/``gesv``/``getrf``
through numba), so that its results are those of the reference to the bit on the machines measured
(``tests/test_ekf_kernels.py`` checks it).  Inputs that are not finite, or an innovation covariance that
is not positive definite, it does not handle: it returns :data:`CODE_FALLBACK` and the caller runs the
reference.

References
----------
Bar-Shalom, Y., Li, X. R., Kirubarajan, T. (2001). Estimation with Applications to Tracking and
Navigation, sections 5.2 (Joseph form) and 5.4 (consistency tests).
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: status codes of :func:`gated_joseph`
CODE_ACCEPTED, CODE_INFLATED, CODE_REJECTED, CODE_FALLBACK = 0, 1, 2, 3


@njit(cache=True)
def _all_finite(a):
    for v in a.flat:
        if not np.isfinite(v):
            return False
    return True


@njit(cache=True, fastmath={"contract"})
def _dot_fused(L, j):
    """``sum_k<j L[j, k]^2`` with fused multiply-adds, as the BLAS dot kernel behind LAPACK's ``potf2``."""
    d = 0.0
    for k in range(j):
        d += L[j, k] * L[j, k]
    return d


@njit(cache=True)
def cholesky_lower(A):
    """Lower Cholesky factor of ``A`` (m, m) (its lower triangle read) as numpy's ``linalg.cholesky``
    computes it (LAPACK ``potf2``, lower: a fused dot for the diagonal, a column update ``gemv``, a scaling
    by the reciprocal).  (numba's own cholesky runs the upper
    variant, whose rounding differs.)  Returns ``(ok, L)``, ``ok`` False when ``A`` is not positive definite."""
    m = A.shape[0]
    L = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1):
            L[i, j] = A[i, j]
    for j in range(m):
        ajj = L[j, j] - _dot_fused(L, j)
        if not ajj > 0.0:
            return False, L
        ajj = np.sqrt(ajj)
        L[j, j] = ajj
        for k in range(j):
            t = -1.0 * L[j, k]
            for i in range(j + 1, m):
                L[i, j] = L[i, j] + t * L[i, k]
        r = 1.0 / ajj
        for i in range(j + 1, m):
            L[i, j] = L[i, j] * r
    return True, L


@njit(cache=True)
def clamp_diagonal_kernel(P, var_min, var_max):
    """:func:`bins500_graph.filter.ekf.clamp_diagonal`, compiled (same operations, in place)."""
    n = P.shape[0]
    d = np.empty(n)
    for i in range(n):
        d[i] = P[i, i]
    scale = np.ones(n)
    bad = False
    for i in range(n):
        t = d[i]
        # np.clip: minimum(maximum(d, lo), hi); NaN stays NaN
        if t < var_min[i]:
            t = var_min[i]
        if t > var_max[i]:
            t = var_max[i]
        if t != d[i] and d[i] > 0:
            scale[i] = np.sqrt(t / d[i])
            bad = True
    if bad:
        for i in range(n):
            for j in range(n):
                P[i, j] *= scale[i] * scale[j]
    for i in range(n):
        if d[i] <= 0:
            P[i, i] = var_min[i]


@njit(cache=True)
def gated_joseph(P, z, H, R, g_inf, g_rej, may_reject, var_min, var_max):
    """One gated Joseph-form update of ``P`` (n, n) in place with ``z`` (m,), ``H`` (m, n), ``R`` (m, m).

    ``g_inf``, ``g_rej``: the inflation and rejection gates on the NIS (``inf`` for no gating);
    ``may_reject``: whether a NIS beyond ``g_rej`` rejects (else it inflates).  Returns
    ``(code, nis, inflation, dx (n,), K^T (m, n), S_diag (m,), ln_det)`` with the nominal innovation
    covariance ``S = (H P) H^T + R``'s diagonal and log-determinant (NaN unless ``det S > 0``); ``dx`` and
    ``K^T`` are zero unless the update was used.  :data:`CODE_FALLBACK`: not handled (module docstring),
    ``P`` untouched."""
    n, m = H.shape[1], H.shape[0]
    dx = np.zeros(n)
    Kt = np.zeros((m, n))
    S_diag = np.zeros(m)
    if not (_all_finite(z) and _all_finite(H) and _all_finite(R) and _all_finite(P)):
        return CODE_FALLBACK, np.nan, 1.0, dx, Kt, S_diag, np.nan
    S0 = np.dot(np.dot(H, P), H.T) + R  # the nominal S (update.py), before any inflation
    for i in range(m):
        S_diag[i] = S0[i, i]
    PHt = np.dot(P, H.T)
    S = np.dot(H, PHt) + R
    if not (_all_finite(S0) and _all_finite(S)):
        return CODE_FALLBACK, np.nan, 1.0, dx, Kt, S_diag, np.nan
    sign, ln_det = np.linalg.slogdet(S0)
    if not sign > 0:
        ln_det = np.nan
    ok, L = cholesky_lower(S)
    if not ok:  # not positive definite: the reference rejects it
        return CODE_FALLBACK, np.nan, 1.0, dx, Kt, S_diag, ln_det
    # one solve specialisation (2-D right-hand sides) for both solves: LAPACK gesv with one column is the
    # reference's 1-D solve (and numba's solve costs seconds of compilation per specialisation)
    w = np.linalg.solve(L, np.ascontiguousarray(z.reshape(m, 1)))[:, 0].copy()
    nis = np.dot(w, w)
    inflation = 1.0
    code = CODE_ACCEPTED
    if nis > g_rej and may_reject:
        return CODE_REJECTED, nis, 1.0, dx, Kt, S_diag, ln_det
    if nis > g_inf:
        inflation = nis / g_inf
        code = CODE_INFLATED
    if inflation != 1.0:
        R = R * inflation
        S = np.dot(H, PHt) + R
    # numpy's K = solve(S, PHt^T)^T is the transpose of a C-ordered (m, n) array: keep that layout (gemv, gemm
    # with the same transposition flags as the reference)
    Kt = np.ascontiguousarray(np.linalg.solve(S, np.ascontiguousarray(PHt.T)))
    K = Kt.T
    dx = np.dot(K, z)
    I_KH = np.eye(n) - np.dot(K, H)
    P_new = np.dot(np.dot(I_KH, P), I_KH.T) + np.dot(np.dot(K, R), K.T)
    P_new = 0.5 * (P_new + P_new.T)
    clamp_diagonal_kernel(P_new, var_min, var_max)
    P[:, :] = P_new
    return code, nis, inflation, dx, Kt, S_diag, ln_det


@njit(cache=True)
def nonfinite_code(nav, P, b_g, b_a, E_g, E_a, mount, ref_lever, odo_scale):
    """Which part of a model is not finite, every element tested: 0 none, 1 the navigation state ``nav``, 2 the
    covariance ``P``, 3 the sensor compensation (:class:`~bins500_graph.filter.sensors.Compensation`'s arrays
    and odometer scale), for :func:`bins500_graph.filter.recovery.nonfinite_part`."""
    if not _all_finite(nav):
        return 1
    if not _all_finite(P):
        return 2
    if not (_all_finite(b_g) and _all_finite(b_a) and _all_finite(E_g) and _all_finite(E_a) and _all_finite(mount)
            and _all_finite(ref_lever) and np.isfinite(odo_scale)):
        return 3
    return 0
