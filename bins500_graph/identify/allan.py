"""Allan deviation of the standstill segments and the IEEE 952 noise terms read off it.

*Allan deviation* (overlapping, ``allantools.oadev``) of every gyro and accelerometer axis over each
segment, on the integrated increments (phase data): short averaging times on the full rate with few tau
points, long ones on the phase decimated to 10 Hz (exact: the same estimator with start offsets on the
coarser grid).  A linear temperature dependence is removed from the 10 Hz data when the segment's
temperature spans more than ``thermal_min_span_c`` (the residual thermal drift of the unit would
otherwise dominate the long-tau curve).  Segments are pooled per tau, weighted by their equivalent
degrees of freedom (edf, Greenhall & Riley 2003, via ``allantools.edf_greenhall`` with the noise type of
the locally dominant model term).

*Read-off*: the IEEE Std 952 power-law model
``AVAR = 3 Q^2/tau^2 + N^2/tau + (2 ln 2/pi) B^2 + K^2 tau/3 + R^2 tau^2/2`` fitted by non-negative
weighted least squares (weights from the model and the edf, iterated); ARW/VRW ``N`` from the white-noise
region (points where the ``N`` term is at least 90 % of the model), fitted jointly with the quantisation
term, with a chi-square interval whose edf is bounded by Cauchy-Schwarz for the correlated points (any
correlation); bias instability ``B = min ADEV / 0.664`` (IEEE 952 flicker-floor convention) with the
chi-square interval of the minimum; quantisation ``Q``, rate random walk ``K``, ramp ``R`` from the fit.

References
----------
IEEE Std 952-1997 (R2008), IEEE Standard Specification Format Guide and Test Procedure for
Single-Axis Interferometric Fiber Optic Gyros, annex C (Allan variance noise terms).
El-Sheimy, N., Hou, H., Niu, X. (2008). Analysis and modeling of inertial sensors using Allan
variance. *IEEE Trans. Instrum. Meas.*, 57(1), 140-149 (Gauss-Markov Allan variance, eq. 19).
Greenhall, C. A., Riley, W. J. (2003). Uncertainty of stability variances based on finite
differences. *Proc. 35th PTTI*, 267-280 (equivalent degrees of freedom).
Riley, W. J. (2008). *Handbook of Frequency Stability Analysis*. NIST SP 1065 (eq. 11, 45).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numpy as np
from scipy import optimize, stats

from bins500_graph.base.errors import Bins500Error

FLICKER_FLOOR = math.sqrt(2.0 * math.log(2.0) / math.pi)  # 0.664: ADEV floor / B for flicker rate noise
TERMS = ("quantisation", "white", "flicker", "rate_random_walk", "ramp")
_TERM_ALPHA = {"quantisation": 2, "white": 0, "flicker": -1, "rate_random_walk": -2, "ramp": -2}
SHORT_TAU_SAMPLES = (1, 2, 5, 10, 20, 50, 100)  # full-rate averaging factors
DECIMATED_RATE_HZ = 10.0
CONFIDENCE = 0.95
WHITE_SHARE_MIN = 0.9


# ============================================================================ Allan model
def allan_basis(tau_s: np.ndarray) -> np.ndarray:
    """IEEE 952 power-law basis of the Allan variance, columns in :data:`TERMS` order.

    ``AVAR = [3/tau^2, 1/tau, 2 ln2/pi, tau/3, tau^2/2] @ [Q^2, N^2, B^2, K^2, R^2]``
    (Q [rad or m/s], N [unit/sqrt(s)], B [unit], K [unit*sqrt(1/s)], R [unit/s]).

    Returns
    -------
    (k, 5) ndarray
    """
    tau = np.asarray(tau_s, float)[:, None]
    return np.hstack([3.0 / tau ** 2, 1.0 / tau, np.full_like(tau, FLICKER_FLOOR ** 2), tau / 3.0,
                      tau ** 2 / 2.0])


def gauss_markov_avar(tau_s, sigma: float, tau_c_s: float) -> np.ndarray:
    """Allan variance of a first-order Gauss-Markov rate error (El-Sheimy et al. 2008, eq. 19).

    ``AVAR = (2 sigma^2 T^2 / tau^2) (tau/T - 3/2 + 2 exp(-tau/T) - exp(-2 tau/T) / 2)``; for
    ``tau << T`` it is ``q tau / 3`` with ``q = 2 sigma^2 / T`` (a rate random walk), for ``tau >> T``
    ``2 sigma^2 T / tau`` (white).  Its deviation peaks at ``0.617 sigma`` near ``tau = 1.89 T``.
    """
    x = np.asarray(tau_s, float) / tau_c_s
    # series for small x (cancellation): x^3/3 - x^4/4 + 7 x^5 / 60
    bracket = np.where(x < 1e-3, x ** 3 / 3.0 - x ** 4 / 4.0 + 7.0 * x ** 5 / 60.0,
                       x - 1.5 + 2.0 * np.exp(-x) - 0.5 * np.exp(-2.0 * x))
    return 2.0 * sigma ** 2 / x ** 2 * bracket


def model_adev(tau_s, white: float = 0.0, quantum: float = 0.0, gm_sigma: float = 0.0,
               gm_tau_s: float = 1.0) -> np.ndarray:
    """Theoretical Allan deviation of white noise + running-sum quantisation + Gauss-Markov.

    ``white`` [unit/sqrt(s)], ``quantum`` the increment LSB ``q`` [rad or m/s] (uniform residue:
    ``Q^2 = q^2/12``, AVAR ``3 Q^2/tau^2``), ``gm_sigma`` [unit], ``gm_tau_s`` [s].
    """
    tau = np.asarray(tau_s, float)
    avar = white ** 2 / tau + 3.0 * (quantum ** 2 / 12.0) / tau ** 2
    if gm_sigma > 0.0:
        avar = avar + gauss_markov_avar(tau, gm_sigma, gm_tau_s)
    return np.sqrt(avar)


@lru_cache(maxsize=100_000)
def _edf(alpha: int, m: int, n_phase: int) -> float:
    """Greenhall-Riley edf of the overlapping ADEV (d = 2) at averaging factor ``m``."""
    import allantools

    if n_phase < 2 * m + 2:
        return 1.0
    try:
        return float(max(allantools.edf_greenhall(alpha=int(alpha), d=2, m=int(m), N=int(n_phase),
                                                  overlapping=True, modified=False), 1.0))
    except (ValueError, ZeroDivisionError, OverflowError, NotImplementedError):
        # NotImplementedError: allantools has no formula for alpha = 2 when N / m <= 2 d + ... (short segments)
        return float(max((n_phase - 2 * m) / (2.0 * m), 1.0))


def _oadev(phase: np.ndarray, rate_hz: float, m_list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    import allantools

    m_list = np.asarray([m for m in m_list if 2 * m < len(phase) - 1], dtype=np.int64)
    if len(m_list) == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0, np.int64)
    taus, adev, _, _ = allantools.oadev(phase, rate=rate_hz, data_type="phase", taus=m_list / rate_hz)
    m_used = np.rint(np.asarray(taus) * rate_hz).astype(np.int64)
    return np.asarray(taus, float), np.asarray(adev, float), m_used


def _long_m_list(n_phase: int, per_decade: int = 8, min_m: int = 2) -> np.ndarray:
    top = (n_phase - 1) // 3  # beyond N/3 the edf falls near 1: little information, strong bias
    if top < min_m:
        return np.zeros(0, np.int64)
    return np.unique(np.rint(np.logspace(np.log10(min_m), np.log10(top),
                                         max(2, int(per_decade * np.log10(top / min_m)) + 1))).astype(np.int64))


def segment_allan(inc: np.ndarray, dt_s: float, t_s: np.ndarray | None = None,
                  temp_c: np.ndarray | None = None, thermal_min_span_c: float = 0.5) -> dict[str, Any]:
    """Overlapping Allan deviation of one axis over one standstill segment.

    Parameters
    ----------
    inc : (n,) ndarray  increments [rad or m/s] at the nominal interval ``dt_s`` [s]
    t_s : (n,) ndarray, optional  sample times [s] (for the temperature)
    temp_c : (n,) ndarray, optional  temperature at the samples [deg C]
    thermal_min_span_c : float  remove a linear temperature term when the span exceeds this

    Returns
    -------
    dict
        ``tau_s, avar, m, n_phase`` (arrays, rate units^2 per tau), ``thermal`` (coefficient
        [unit/degC] or None).
    """
    inc = np.asarray(inc, float)
    rate_hz = 1.0 / dt_s
    phase = np.concatenate([[0.0], np.cumsum(inc - inc.mean())])
    tau_a, adev_a, m_a = _oadev(phase, rate_hz, SHORT_TAU_SAMPLES)
    n_a = np.full(len(m_a), len(phase))
    # decimated phase at 10 Hz (every step-th point: exact overlapping estimator on a coarser grid)
    step = max(int(round(rate_hz / DECIMATED_RATE_HZ)), 1)
    phase_d = phase[::step]
    thermal = None
    if temp_c is not None and t_s is not None and len(phase_d) > 20:
        k = np.arange(len(phase_d)) * step
        rate_d = np.diff(phase_d) / (step * dt_s)
        temp_d = np.interp(0.5 * (k[1:] + k[:-1]), np.arange(len(temp_c)), temp_c)
        if np.ptp(temp_d) > thermal_min_span_c:
            x = temp_d - temp_d.mean()
            thermal = float(np.dot(x, rate_d - rate_d.mean()) / np.dot(x, x))
            phase_d = np.concatenate([[0.0], np.cumsum((rate_d - thermal * x) * step * dt_s)])
    short_top = tau_a.max() if len(tau_a) else 0.0
    m_long = _long_m_list(len(phase_d))
    m_long = m_long[m_long * step * dt_s > short_top * 1.5]
    tau_b, adev_b, m_b = _oadev(phase_d, rate_hz / step, m_long)
    n_b = np.full(len(m_b), len(phase_d))
    return {"tau_s": np.r_[tau_a, tau_b], "avar": np.r_[adev_a, adev_b] ** 2, "m": np.r_[m_a, m_b],
            "n_phase": np.r_[n_a, n_b], "thermal": thermal}


def fit_allan(tau_s: np.ndarray, avar: np.ndarray, edf_fn, terms=TERMS, iterations: int = 3) -> dict[str, Any]:
    """Non-negative weighted least squares of the IEEE 952 model to an Allan variance curve.

    ``edf_fn(alpha) -> (k,) edf`` gives the equivalent degrees of freedom of each point for a noise
    type; the weights ``edf / (2 model^2)`` come from the current model (quasi-likelihood), starting
    from the data and white frequency noise, and the noise type of each point from its dominant term.

    Returns
    -------
    dict  ``coef`` (k-vector of squared coefficients, :data:`TERMS` order), ``model_avar``, ``edf``,
    ``alpha`` (per point), ``share`` ((k, 5) share of each term in the model)
    """
    basis = allan_basis(tau_s)
    use = np.array([t in terms for t in TERMS])
    alpha = np.zeros(len(tau_s), int)
    edf = edf_fn(alpha)
    ref = avar.copy()
    coef = np.zeros(len(TERMS))
    for _ in range(iterations):
        w = np.sqrt(edf / 2.0) / np.maximum(ref, 1e-300)
        sol, _ = optimize.nnls(basis[:, use] * w[:, None], avar * w)
        coef = np.zeros(len(TERMS))
        coef[use] = sol
        ref = np.maximum(basis @ coef, 1e-300)
        contrib = basis * coef[None, :]
        alpha = np.array([_TERM_ALPHA[TERMS[j]] for j in np.argmax(contrib, axis=1)])
        edf = edf_fn(alpha)
    contrib = basis * coef[None, :]
    return {"coef": coef, "model_avar": basis @ coef, "edf": edf, "alpha": alpha,
            "share": contrib / np.maximum(contrib.sum(axis=1, keepdims=True), 1e-300)}


def chi2_interval(var_hat: float, edf: float, level: float = CONFIDENCE) -> tuple[float, float]:
    """Interval of a variance with ``edf`` degrees of freedom (NIST SP 1065 eq. 45)."""
    lo_q = stats.chi2.ppf((1 - level) / 2, edf)
    hi_q = stats.chi2.ppf((1 + level) / 2, edf)
    return var_hat * edf / hi_q, var_hat * edf / lo_q


def read_off(tau_s, avar, fit: dict, level: float = CONFIDENCE) -> dict[str, Any]:
    """Noise coefficients with confidence intervals from a pooled Allan curve and its fit (SI).

    ``white``: over the white region, the white coefficient ``N^2 = sum c_i AVAR_i`` of a weighted
    least-squares fit of the white and (when the fit has one) quantisation terms, the others subtracted;
    the points are correlated, so its variance is bounded by ``(sum |c_i| s_i)^2`` (Cauchy-Schwarz, any
    correlation; ``s_i = AVAR_i sqrt(2/edf_i)``) and the chi-square interval uses ``edf = 2 N^4 / bound``.
    ``bias_instability``: ``min ADEV / 0.664`` over ``tau >= 1 s`` with the chi-square interval of
    that point (flicker-noise edf); ``reached`` false when the minimum is the longest tau.
    """
    tau_s, avar = np.asarray(tau_s, float), np.asarray(avar, float)
    basis = allan_basis(tau_s)
    coef, edf, share = fit["coef"], fit["edf"], fit["share"]
    out: dict[str, Any] = {}
    j_white = TERMS.index("white")
    region = share[:, j_white] >= WHITE_SHARE_MIN
    if region.any():
        # linear estimator N^2 = sum c_i AVAR_i: the white coefficient of a weighted least-squares fit
        # over the white region, jointly with the quantisation coefficient when the fit has one (its
        # subtraction at the shortest tau, where the white point's edf is largest, is otherwise taken
        # as exact: too narrow an interval); the other terms are subtracted from the fit.
        j_q = TERMS.index("quantisation")
        free = [j_white] + ([j_q] if coef[j_q] > 0.0 and region.sum() >= 3 else [])
        fixed = basis @ coef - basis[:, free] @ coef[free]
        sd_i = avar[region] * np.sqrt(2.0 / edf[region])  # sd of each point (chi-square, edf)
        w = 1.0 / np.maximum(sd_i, 1e-300) ** 2
        Bw = basis[region][:, free] * w[:, None]
        C = np.linalg.solve(basis[region][:, free].T @ Bw, Bw.T)  # (len(free), k) estimator rows
        c = C[0]
        n2 = float(max(c @ (avar[region] - fixed[region]), 1e-300))
        # the points are strongly correlated (overlapping estimates of one record): Cauchy-Schwarz
        # bounds the variance of any linear combination by (sum |c_i| sd_i)^2 (all correlations one)
        var_bound = float(np.sum(np.abs(c) * sd_i) ** 2)
        edf_eff = max(2.0 * n2 ** 2 / var_bound, 1.0)
        lo, hi = chi2_interval(n2, edf_eff, level)
        out["white"] = {"value": math.sqrt(n2), "ci": [math.sqrt(lo), math.sqrt(hi)], "edf": edf_eff,
                        "tau_range_s": [float(tau_s[region].min()), float(tau_s[region].max())],
                        "points": int(region.sum()), "fit_value": math.sqrt(coef[j_white])}
    else:
        out["white"] = {"value": math.sqrt(coef[j_white]), "ci": [None, None], "edf": None,
                        "tau_range_s": None, "points": 0, "fit_value": math.sqrt(coef[j_white])}
    long = tau_s >= 1.0
    if long.any():
        idx = np.flatnonzero(long)[np.argmin(avar[long])]
        e = _edf_at(fit, idx, alpha=-1)
        lo, hi = chi2_interval(avar[idx], e, level)
        out["bias_instability"] = {"value": math.sqrt(avar[idx]) / FLICKER_FLOOR,
                                   "ci": [math.sqrt(lo) / FLICKER_FLOOR, math.sqrt(hi) / FLICKER_FLOOR],
                                   "tau_s": float(tau_s[idx]), "edf": e,
                                   "reached": bool(idx != len(tau_s) - 1),
                                   "fit_value": math.sqrt(coef[TERMS.index("flicker")])}
    out["quantisation"] = {"value": math.sqrt(coef[TERMS.index("quantisation")])}
    out["rate_random_walk"] = {"value": math.sqrt(coef[TERMS.index("rate_random_walk")])}
    out["ramp"] = {"value": math.sqrt(coef[TERMS.index("ramp")])}
    return out


def _edf_at(fit: dict, idx: int, alpha: int) -> float:
    fn = fit.get("edf_point")
    return float(fn(idx, alpha)) if fn is not None else float(fit["edf"][idx])


def pool_segments(curves: list[dict]) -> dict:
    """Pool the segments' Allan variances per tau (weights: white-noise edf; exact for equal edf)."""
    if not curves:
        raise Bins500Error("no standstill segment long enough for an Allan deviation")
    taus = np.unique(np.round(np.concatenate([c["tau_s"] for c in curves]), 9))
    parts = []
    for tau in taus:
        items = []
        for c in curves:
            j = np.flatnonzero(np.isclose(c["tau_s"], tau, rtol=1e-9))
            if len(j):
                items.append((c["avar"][j[0]], int(c["m"][j[0]]), int(c["n_phase"][j[0]])))
        parts.append(items)
    avar = np.array([sum(a * _edf(0, m, n) for a, m, n in it) / sum(_edf(0, m, n) for _, m, n in it)
                     for it in parts])
    return {"tau_s": taus, "avar": avar, "parts": parts}


def pooled_edf(pooled: dict, alpha) -> np.ndarray:
    alpha = np.broadcast_to(np.asarray(alpha), len(pooled["tau_s"]))
    return np.array([sum(_edf(int(al), m, n) for _, m, n in it) for al, it in zip(alpha, pooled["parts"])])
