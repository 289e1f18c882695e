"""Drift density from the whole drive: maximum likelihood of the forward filter's innovations.

A standstill of ten minutes cannot bound the drift density of a navigation-grade unit (the Allan curve
is still falling at the longest tau it gives, :mod:`.gauss_markov`'s interval stays open).  The whole
drive can: the GNSS updates of the forward filter are Gaussian innovations ``nu_k ~ N(0, S_k)`` *of the
model the filter is told*, and their log-likelihood

    ln L(q) = -1/2 sum_k (ln det S_k + nu_k' S_k^-1 nu_k + m_k ln 2 pi)

is the exact likelihood of the measurements under that model (prediction-error decomposition; Schweppe
1965, Mehra 1970).  Scanning a triad's bias-drift density ``q`` (random walk) and maximising ``ln L``
identifies the density the data support; the profile-likelihood interval (``2 (ln L_max - ln L(q)) <=
chi2_1(level)``) says whether they bound it.  What the scan identifies is the *effective* drift for this
filter: the in-run instability plus whatever slow error it does not model (a residual thermal drift is
the usual one), which is what the filter should be told.  No truth is used.

The scan itself (one forward pass per density) runs where the filter is importable
(``bins500 identify``, :mod:`bins500_graph.cli.commands.identify`); this module holds the statistics.

References
----------
Schweppe, F. C. (1965). Evaluation of likelihood functions for Gaussian signals. *IEEE Trans. Inf.
Theory* 11(1), 61-70.
Mehra, R. K. (1970). On the identification of variances and adaptive Kalman filtering. *IEEE Trans.
Autom. Control* 15(2), 175-184.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
import pandas as pd
from scipy import stats

from bins500_graph.identify.allan import CONFIDENCE

#: innovation kinds that enter the likelihood (the drive's aiding; the alignment's pseudo-measurements
#: are the filter's own constraints, not data about the drift)
GNSS_KINDS = ("gnss_pos", "gnss_vel")
#: an update's NIS enters at most at this chi-square quantile of its dof (the reject gate's default: one
#: outlier cannot decide the scan; a rejected update still counts, so a gate cannot hide a bad model)
NIS_CAP_PROB = 0.999999
#: density factor between scan points, and the widest factor from the configured density either way
STEP = math.sqrt(10.0)
MAX_FACTOR = 1000.0


def innovation_loglik(innovations: pd.DataFrame, kinds=GNSS_KINDS, cap_prob: float = NIS_CAP_PROB) -> dict[str, Any]:
    """Gaussian log-likelihood of a forward run's innovations (module docstring).

    ``innovations``: ``ForwardResult.innovations`` (``kind, nis, dof, ln_det_s``).  Rows with a
    non-finite NIS or ``ln det S`` (an update whose S was not positive definite) are left out and counted.

    Returns ``{"loglik", "n", "skipped"}``.
    """
    inn = innovations[innovations["kind"].astype(str).isin(kinds)]
    nis = inn["nis"].to_numpy(float)
    dof = inn["dof"].to_numpy(float)
    ld = inn["ln_det_s"].to_numpy(float) if "ln_det_s" in inn else np.full(len(inn), np.nan)
    ok = np.isfinite(nis) & np.isfinite(ld) & (dof > 0)
    cap = stats.chi2.ppf(cap_prob, dof[ok])
    ll = -0.5 * float(np.sum(ld[ok] + np.minimum(nis[ok], cap) + dof[ok] * math.log(2.0 * math.pi)))
    return {"loglik": ll, "n": int(ok.sum()), "skipped": int((~ok).sum())}


def scan_density(loglik: Callable[[float], float], start: float, level: float = CONFIDENCE,
                 step: float = STEP, max_factor: float = MAX_FACTOR) -> dict[str, Any]:
    """Maximise ``loglik(q)`` over a geometric grid of densities from ``start`` and bound the maximum.

    The grid walks from ``start`` by factors of ``step`` towards the larger likelihood until, on both
    sides of the best point, it has dropped by more than ``chi2_1(level) / 2`` (a closed interval) or the
    walk has gone ``max_factor`` from ``start`` (that side is open).  The point estimate is the vertex of
    the parabola in ``ln q`` through the best point and its neighbours; the interval ends interpolate
    ``ln L`` linearly in ``ln q`` between the grid points that bracket the threshold.

    Returns ``{"value", "ci": [lo | None, hi | None], "bounded", "grid": [{"density", "loglik"}], "level"}``.
    """
    drop = stats.chi2.ppf(level, 1) / 2.0
    pts: dict[float, float] = {}

    def ll(q: float) -> float:
        key = float(q)
        if key not in pts:
            pts[key] = float(loglik(key))
        return pts[key]

    lo_lim, hi_lim = start / max_factor * (1 - 1e-9), start * max_factor * (1 + 1e-9)
    ll(start)
    for direction in (1.0, -1.0):  # each side walked outwards until it drops below the threshold
        while True:
            best = max(pts, key=pts.get)
            side = [x for x in pts if (x - best) * direction > 0]
            if side and max(pts[best] - pts[x] for x in side) > drop:
                break
            nxt = (max(pts) if direction > 0 else min(pts)) * step ** direction
            if not lo_lim <= nxt <= hi_lim:
                break
            ll(nxt)
    grid = sorted(pts)
    vals = np.array([pts[q] for q in grid])
    j = int(np.argmax(vals))
    lq = np.log(grid)
    peak, top = float(lq[j]), float(vals[j])
    par = None  # ln L = top - k (ln q - peak)^2 near the maximum (the parabola through j and its neighbours)
    if 0 < j < len(grid) - 1:
        coef = np.polyfit(lq[j - 1:j + 2], vals[j - 1:j + 2], 2)
        if coef[0] < 0:
            peak = float(np.clip(-coef[1] / (2 * coef[0]), lq[j - 1], lq[j + 1]))
            top = float(np.polyval(coef, peak))
            par = -coef[0]
    value = float(math.exp(peak))
    ci: list = []
    for sign, rng in ((-1.0, range(j - 1, -1, -1)), (1.0, range(j + 1, len(grid)))):
        end = None
        prev = j
        for i in rng:
            if top - vals[i] > drop:
                if par is not None and abs(i - j) == 1:  # inside the parabola's span: its crossing
                    end = float(math.exp(peak + sign * math.sqrt(drop / par)))
                else:  # linear in ln q between the bracketing grid points
                    f = (top - drop - vals[prev]) / (vals[i] - vals[prev]) if prev != j else \
                        (top - drop - vals[j]) / (vals[i] - vals[j])
                    end = float(math.exp(lq[prev] + float(np.clip(f, 0.0, 1.0)) * (lq[i] - lq[prev])))
                break
            prev = i
        ci.append(end)
    return {"value": value, "ci": ci, "bounded": all(v is not None for v in ci),
            "grid": [{"density": q, "loglik": pts[q]} for q in grid], "level": level}
