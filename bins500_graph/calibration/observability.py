"""Observability gate of a post-drive calibration: which estimated parameters may change the file.

In car driving only a few calibration parameters are observable (DESIGN.md pitfall 7).  A
parameter's estimate from one drive is accepted into the refined calibration file only when the
drive has told us something about it *on its own*.  The rule (``docs/calibration-output.md``),
evaluated on the joint posterior of the residual biases and the calibration variable of the
smoother:

1. **Sigma ratio.**  ``sd_ratio = posterior_sd / prior_sd`` (the prior is the sigma the factory file
   states).  ``sd_ratio > max_sd_ratio`` (default 0.5, i.e. the drive less than quartered the
   variance): *not observable on this drive*.
2. **Correlation with a non-observable parameter.**  A parameter that passed 1 but whose posterior
   correlation with a parameter that failed 1 exceeds ``max_abs_correlation`` in magnitude (default
   0.9) is *not refined* either: the drive observed a combination of the two, the partner keeps its
   factory value, and the whole combination would be attributed to this one parameter (the
   accelerometer z scale factor against the z bias: ``g * ds_z + db_z`` is what a level drive sees).
   Correlations between two parameters that both pass 1 are harmless (both change together, as
   estimated) and are only reported, up to:
3. **A pair that trades off.**  Two parameters that both pass 1 but are correlated beyond
   ``max_pair_correlation`` in magnitude (default 0.99) are both *not refined*: the drive determined
   their combination, not either one (the real rtklib drive: accelerometer z bias -53 mg and z scale
   +66,500 ppm at correlation -0.9999, each absurd, their sum +13 mg right); the file keeps the factory
   values of both and says so.

4. **Plausibility against the prior.**  A parameter that passed 1-3 but whose correction (the estimate
   minus the factory value) lies more than ``max_prior_sigma`` (default 3) sigma outside what its prior
   admits is *not refined*: "correction N sigma outside the factory prior (inconsistent)".  Under the
   prior the posterior mean of a linear-Gaussian estimate is distributed with covariance
   ``P_prior - P_post`` (the information the drive added), so the test statistic is
   ``z = correction / sqrt(prior_sd^2 - posterior_sd^2)``; a drive that "finds" a correction that
   improbable under the factory's own sigma has fitted an unmodelled error (the real MEMS rtklib drive:
   a +22 % gyro y scale factor at 11.9 sigma of a 2 % prior), not the calibration.  Evaluated only when
   the caller passes the estimates, and (in :func:`bins500_graph.calibration.pipeline.calibrate`) only for parameters
   whose prior sigma the factory file states: the smoother's default priors are no statement about a unit.

Every parameter gets a :class:`Verdict` with the reason in words ("sd ratio 0.93: not observable on
this drive", "correlated -0.97 with accel_bias_z_mg (not observable)"), its sigma ratio and its
strongest correlation partners.

References
----------
Groves, P. D. (2013). Principles of GNSS, Inertial, and Multisensor Integrated Navigation Systems,
2nd ed., section 14.1.3 (observability of the INS error states) and 14.2.7.
Rothman, Y., Klein, I., Filin, S. (2014). Analytical observability analysis of INS with vehicle
constraints. Navigation 61(3), 227-236.
Bar-Shalom, Y., Li, X. R., Kirubarajan, T. (2001). Estimation with Applications to Tracking and
Navigation, section 3.7 (posterior-to-prior variance ratio as a measure of information).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from bins500_graph.base.errors import Bins500Error
from bins500_graph.calibration.file import PARAMETER_NAMES
from bins500_graph.config.smoother import CalibrationOutputSettings

__all__ = ["GatingRule", "Verdict", "correlation_matrix", "gate"]


@dataclass(frozen=True)
class GatingRule:
    """Thresholds of the gate (``smoother.calibration_output`` in the configuration).

    Attributes
    ----------
    max_sd_ratio : float  posterior/prior sigma above this: not observable
    max_abs_correlation : float  |correlation| above this with a non-observable parameter: not refined
    max_pair_correlation : float  |correlation| above this between two observable parameters: neither refined
    max_prior_sigma : float  correction beyond this many sigma of what the prior admits: not refined
    correlations_listed : int  strongest partners named per parameter
    """

    max_sd_ratio: float = 0.5
    max_abs_correlation: float = 0.9
    correlations_listed: int = 3
    max_pair_correlation: float = 0.99
    max_prior_sigma: float = 3.0

    @classmethod
    def from_settings(cls, settings: CalibrationOutputSettings) -> "GatingRule":
        """From the ``smoother.calibration_output`` settings."""
        rule = cls(max_sd_ratio=settings.max_sd_ratio, max_abs_correlation=settings.max_abs_correlation,
                   correlations_listed=settings.correlations_listed,
                   max_pair_correlation=settings.max_pair_correlation, max_prior_sigma=settings.max_prior_sigma)
        if not (rule.max_prior_sigma > 0.0 and rule.max_sd_ratio > 0.0 and 0.0 <= rule.max_abs_correlation <= 1.0 and rule.correlations_listed >= 0):
            raise Bins500Error(f"smoother.calibration_output: bad gate thresholds {rule}")
        return rule


@dataclass(frozen=True)
class Verdict:
    """The gate's decision on one parameter.

    Attributes
    ----------
    name : str  flat parameter name (``gyro_scale_z_ppm``)
    observable : bool  True: the refined file takes the estimate
    reason : str  one phrase, e.g. ``"sd ratio 0.93: not observable on this drive"``
    sd_ratio : float or None  posterior/prior sigma (None for parameters not estimated)
    posterior_sd, prior_sd : float or None  in the unit of the name
    correlated_with : tuple of (str, float)  strongest partners and their posterior correlation
    """

    name: str
    observable: bool
    reason: str
    sd_ratio: float | None = None
    posterior_sd: float | None = None
    prior_sd: float | None = None
    correlated_with: tuple[tuple[str, float], ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """Plain form for files (``observability:`` of a refined calibration, ``summary.json``)."""
        return {"observable": bool(self.observable), "reason": self.reason,
                "sd_ratio": None if self.sd_ratio is None else float(self.sd_ratio),
                "posterior_sd": None if self.posterior_sd is None else float(self.posterior_sd),
                "prior_sd": None if self.prior_sd is None else float(self.prior_sd),
                "correlated_with": [{"parameter": p, "correlation": float(c)} for p, c in self.correlated_with]}


def not_estimated(name: str, why: str) -> Verdict:
    """Verdict of a parameter the smoother did not estimate (kept at its factory value)."""
    return Verdict(name=name, observable=False, reason=f"not estimated ({why})")


def every_verdict(estimated: dict[str, Verdict], calibration_states, *,
                  thermal_why: str = "thermal coefficients keep their factory values") -> dict[str, Verdict]:
    """A verdict for every parameter of the calibration file: the gate's where it estimated one, else why
    it was not estimated (a thermal coefficient: ``thermal_why``; otherwise not a smoother state)."""
    out: dict[str, Verdict] = {}
    for name in PARAMETER_NAMES:
        if name in estimated:
            out[name] = estimated[name]
        elif "_temp_" in name:
            out[name] = not_estimated(name, thermal_why)
        else:
            out[name] = not_estimated(name, f"not in smoother.calibration_states: {calibration_states}")
    return out


def correlation_matrix(covariance: np.ndarray) -> np.ndarray:
    """Correlation matrix (n, n) of a covariance (n, n); rows of zero variance give zero correlation."""
    cov = np.asarray(covariance, float)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    inv = np.where(sd > 0, 1.0 / np.where(sd > 0, sd, 1.0), 0.0)
    corr = cov * inv[:, None] * inv[None, :]
    np.fill_diagonal(corr, 1.0)
    return np.clip(corr, -1.0, 1.0)


def gate(names: Sequence[str], covariance: np.ndarray, prior_sd: Sequence[float],
         rule: GatingRule | None = None, estimate: Sequence[float] | None = None) -> dict[str, Verdict]:
    """Apply the rule of the module docstring (steps 1-4) to a joint posterior.

    Parameters
    ----------
    names : sequence of str (n,)
        Parameter names, the order of ``covariance``.
    covariance : (n, n) ndarray
        Joint posterior covariance, in the unit of each name (only ratios and correlations are used,
        so any consistent per-parameter scaling gives the same verdicts).
    prior_sd : (n,) array
        Prior 1-sigma of each parameter, same units.
    rule : GatingRule, optional
    estimate : (n,) array, optional
        The corrections (estimate minus factory value), same units; given, step 4 (plausibility
        against the prior) is applied, otherwise skipped; NaN entries skip it for that parameter
        (:func:`bins500_graph.calibration.pipeline.calibrate` passes NaN where the factory file states no sigma).

    Returns
    -------
    dict of str -> Verdict  in the order of ``names``
    """
    rule = rule or GatingRule()
    names = list(names)
    cov = np.asarray(covariance, float)
    prior = np.asarray(prior_sd, float)
    n = len(names)
    if cov.shape != (n, n) or prior.shape != (n,):
        raise Bins500Error(f"observability gate: {n} names but covariance {cov.shape} and prior {prior.shape}")
    est = None if estimate is None else np.asarray(estimate, float)
    if est is not None and est.shape != (n,):
        raise Bins500Error(f"observability gate: {n} names but {est.shape} estimates")
    if not np.all(np.isfinite(cov)):
        raise Bins500Error("observability gate: the posterior covariance is not finite (covariance off?)")
    post = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    ratio = np.where(prior > 0, post / np.where(prior > 0, prior, 1.0), np.inf)
    corr = correlation_matrix(cov)
    step1 = ratio <= rule.max_sd_ratio
    # step 4: under the prior the estimate is N(0, prior^2 - post^2); floor the spread at 1e-3 prior
    spread = np.sqrt(np.clip(prior ** 2 - post ** 2, (1e-3 * prior) ** 2, None))
    z_prior = (np.full(n, 0.0) if est is None else
               np.where((prior > 0) & np.isfinite(est), np.abs(np.nan_to_num(est)) / np.where(spread > 0, spread, 1.0),
                        0.0))

    out: dict[str, Verdict] = {}
    for i, name in enumerate(names):
        others = [j for j in range(n) if j != i]
        order = sorted(others, key=lambda j: -abs(corr[i, j]))
        listed = tuple((names[j], float(corr[i, j])) for j in order[:rule.correlations_listed])
        if not step1[i]:
            reason = f"sd ratio {ratio[i]:.2f}: not observable on this drive"
            observable = False
        else:
            blockers = [j for j in order if not step1[j] and abs(corr[i, j]) > rule.max_abs_correlation]
            partners = [j for j in order if step1[j] and abs(corr[i, j]) > rule.max_pair_correlation]
            if blockers:
                j = blockers[0]
                reason = (f"correlated {corr[i, j]:+.2f} with {names[j]} (not observable; sd ratio "
                          f"{ratio[i]:.2f} of the combination)")
                observable = False
            elif partners:
                j = partners[0]
                reason = (f"trades off with {names[j]} (correlation {corr[i, j]:+.4f}): the drive determined "
                          f"their combination, not either one")
                observable = False
            elif z_prior[i] > rule.max_prior_sigma:
                reason = (f"not refined: correction {z_prior[i]:.1f} sigma outside the factory prior "
                          f"(inconsistent); sd ratio {ratio[i]:.2f}")
                observable = False
            else:
                reason = f"observable: sd ratio {ratio[i]:.2f}"
                observable = True
        out[name] = Verdict(name=name, observable=observable, reason=reason, sd_ratio=float(ratio[i]),
                            posterior_sd=float(post[i]), prior_sd=float(prior[i]), correlated_with=listed)
    return out
