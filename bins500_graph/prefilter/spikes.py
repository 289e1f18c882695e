"""Spike detection and repair: the chi^2 part of the predictive check (step 3 of
:mod:`bins500_graph.prefilter.robust`), compiled.

``z_k = r_k / sigma_r`` with ``z_k^2 ~ chi^2(1)`` for a sample the predictor
(:mod:`bins500_graph.prefilter.predictor`) explains; ``|z_k|`` above the threshold at a local maximum of
``|z|`` is a *spike* (two-sided: a spike leaks ``w_j`` of itself into its neighbours' residuals, so only the
largest of a cluster is one), replaced by its prediction.  Spikes closer than the predictor's half window
are resolved in further passes; the causal variant checks sample by sample, the repaired past feeding the
prediction, as a real-time filter would.

References
----------
Chernodarov, A. V. et al. Semi-natural testing of the software of the BINS-500 inertial-satellite
navigation system (``shared/seed``), section 2, and its references [4] and [6] on robust digital
filtering and fault localisation.
Resnick, S. I. (2007). *Heavy-Tail Phenomena*. Springer, section 4.4 (tail estimation from exceedances;
the exponential tail here is the simplest such model).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["spike_threshold", "spikes_causal", "spikes_two_sided", "tail_count"]


@njit(cache=True)
def _is_local_max(r, sig_blk, block, k, radius, zk):
    n = r.shape[0]
    for j in range(max(0, k - radius), min(n, k + radius + 1)):
        if j == k:
            continue
        v = r[j]
        if v == v:
            zj = abs(v) / sig_blk[j // block]
            if zj > zk or (zj == zk and j < k):
                return False
    return True


@njit(cache=True)
def _scan_over(r, sig_blk, block, thr):
    """Indices where |r| exceeds ``thr`` block sigmas (NaN never does)."""
    n = r.shape[0]
    cnt = 0
    for b in range(sig_blk.shape[0]):
        limit = thr * sig_blk[b]
        for k in range(b * block, min(n, (b + 1) * block)):
            cnt += abs(r[k]) > limit
    out = np.empty(cnt, dtype=np.int64)
    i = 0
    for b in range(sig_blk.shape[0]):
        limit = thr * sig_blk[b]
        for k in range(b * block, min(n, (b + 1) * block)):
            if abs(r[k]) > limit:
                out[i] = k
                i += 1
    return out


@njit(cache=True)
def spikes_two_sided(y, r, checkable, offsets, weights, sig_blk, block, thr, max_passes, repair,
                      out_idx, out_z):
    """Detect (local maxima of |z| above thr) and repair spikes; returns the number found.

    ``y`` is modified in place (a private copy); ``r`` is kept up to date around repairs.
    """
    n = y.shape[0]
    m = offsets.shape[0]
    radius = 0
    for j in range(m):
        radius = max(radius, abs(offsets[j]))
    cap = out_idx.shape[0]
    nfound = 0
    done = np.zeros(n, dtype=np.bool_)
    over = _scan_over(r, sig_blk, block, thr)
    cand = np.empty(over.shape[0], dtype=np.int64)
    ncand = 0
    for c in range(over.shape[0]):
        k = over[c]
        zk = abs(r[k]) / sig_blk[k // block]
        if _is_local_max(r, sig_blk, block, k, radius, zk):
            cand[ncand] = k
            ncand += 1
    lo = radius
    hi = n - radius
    for _ in range(max_passes):
        if ncand == 0:
            break
        for c in range(ncand):
            k = cand[c]
            pred = 0.0
            for j in range(m):
                pred += weights[j] * y[k + offsets[j]]
            if nfound < cap:
                out_idx[nfound] = k
                out_z[nfound] = abs(y[k] - pred) / sig_blk[k // block]
            nfound += 1
            done[k] = True
            if repair:
                y[k] = pred
        if not repair:
            break
        # refresh residuals around the repairs, then look for what they were hiding
        for c in range(ncand):
            k = cand[c]
            for i in range(max(lo, k - radius), min(hi, k + radius + 1)):
                if checkable[i]:
                    pred = 0.0
                    for j in range(m):
                        pred += weights[j] * y[i + offsets[j]]
                    r[i] = y[i] - pred
        nnew = 0
        new = np.empty(ncand * (2 * radius + 1), dtype=np.int64)
        for c in range(ncand):
            k = cand[c]
            for i in range(max(lo, k - radius), min(hi, k + radius + 1)):
                v = r[i]
                if done[i] or v != v:
                    continue
                zi = abs(v) / sig_blk[i // block]
                if zi > thr and _is_local_max(r, sig_blk, block, i, radius, zi):
                    dup = False
                    for q in range(nnew):
                        if new[q] == i:
                            dup = True
                            break
                    if not dup:
                        new[nnew] = i
                        nnew += 1
        cand = np.sort(new[:nnew])
        ncand = nnew
    # a spike repaired while a neighbour was still faulty: re-predict every repaired sample from
    # the final neighbours (Gauss-Seidel sweeps; the adjacent weights are < 1/2, so few suffice)
    if repair:
        nlog = min(nfound, cap)
        for _ in range(4):
            for c in range(nlog):
                k = out_idx[c]
                pred = 0.0
                for j in range(m):
                    pred += weights[j] * y[k + offsets[j]]
                y[k] = pred
    return nfound


@njit(cache=True)
def spikes_causal(y, checkable, offsets, weights, sig_blk, block, thr, repair, out_idx, out_z):
    """Sequential predictive check: past samples already repaired feed the prediction."""
    n = y.shape[0]
    m = offsets.shape[0]
    lo = -offsets.min()
    cap = out_idx.shape[0]
    nfound = 0
    for k in range(lo, n):
        if not checkable[k]:
            continue
        pred = 0.0
        for j in range(m):
            pred += weights[j] * y[k + offsets[j]]
        z = abs(y[k] - pred) / sig_blk[k // block]
        if z > thr:
            if nfound < cap:
                out_idx[nfound] = k
                out_z[nfound] = z
            nfound += 1
            if repair:
                y[k] = pred
    return nfound


@njit(cache=True)
def tail_count(r, sig_blk, block, level):
    """Finite residuals and how many exceed ``level`` normalised sigma."""
    n = r.shape[0]
    n_ok = 0
    n_over = 0
    for b in range(sig_blk.shape[0]):
        limit = level * sig_blk[b]
        for k in range(b * block, min(n, (b + 1) * block)):
            v = abs(r[k])
            if v == v:
                n_ok += 1
                if v > limit:
                    n_over += 1
    return n_ok, n_over


#: the residual tail is called heavier than Gaussian when the fraction beyond 3 sigma exceeds the
#: Gaussian one this many times, with at least TAIL_MIN_COUNT residuals beyond 3 sigma
TAIL_RATIO_HEAVY = 2.0
TAIL_MIN_COUNT = 20


def spike_threshold(r: np.ndarray, sig_local: np.ndarray, block: int, threshold: float) -> tuple[float, dict]:
    """The spike threshold [normalised sigma] of one channel: ``threshold`` where its residuals are
    Gaussian, higher where their tail is heavier, so that the false-alarm rate per sample stays the
    Gaussian one at ``threshold``.

    A chi-square check is designed for Gaussian residuals.  In motion the residuals of a low-cost unit
    are not (vibration, rate-dependent errors: a real MEMS car drive has 6 times the Gaussian fraction
    beyond 3 sigma), and a fixed threshold flags hundreds of samples of genuine motion as spikes.  The
    fractions ``f3``, ``f4`` of residuals beyond 3 and 4 sigma give an exponential tail
    ``P(|z| > x) = f3 exp(-(x - 3) / lam)``, ``lam = 1 / ln(f3 / f4)``; the threshold is where that tail
    equals the Gaussian false-alarm rate ``alpha = erfc(threshold / sqrt 2)``:
    ``x = 3 + lam ln(f3 / alpha)``, never below ``threshold``.  Applied when ``f3`` exceeds the Gaussian
    fraction :data:`TAIL_RATIO_HEAVY` times (on at least :data:`TAIL_MIN_COUNT` residuals); Gaussian
    noise (the simulator's) keeps ``threshold``.  Returns ``(threshold, stats)``."""
    n_ok, n3 = tail_count(r, sig_local, block, 3.0)
    _, n4 = tail_count(r, sig_local, block, 4.0)
    _, n_thr = tail_count(r, sig_local, block, threshold)
    # the band below the threshold: genuine spikes beyond it do not make the tail look heavy
    n3, n4 = n3 - n_thr, n4 - n_thr
    p3 = math.erfc(3.0 / math.sqrt(2.0)) - math.erfc(threshold / math.sqrt(2.0))
    ratio = n3 / (p3 * n_ok) if n_ok else float("nan")
    stats = {"tail_ratio_3sigma": float(ratio)}
    if not n_ok or n3 < TAIL_MIN_COUNT or ratio < TAIL_RATIO_HEAVY:
        return float(threshold), stats
    f3, f4 = n3 / n_ok, max(n4, 0.5) / n_ok  # band fractions: the tail slope between 3 and 4 sigma
    lam = 1.0 / math.log(max(f3 / f4, 1.0 + 1e-9))
    alpha = math.erfc(threshold / math.sqrt(2.0))
    x = 3.0 + lam * math.log(f3 / alpha)
    return float(max(threshold, x)), stats
