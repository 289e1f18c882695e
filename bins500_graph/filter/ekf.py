"""Robust measurement update of the error-state Kalman filter.

Each measurement ``z = H x + v``, ``v ~ N(0, R)`` (``z`` the innovation: computed minus measured)
goes through:

1. innovation covariance ``S = H P H^T + R`` and the normalised innovation squared
   ``NIS = z^T S^-1 z`` (chi-square with ``m`` degrees of freedom for a consistent filter);
2. gating: ``NIS`` above the ``reject`` quantile rejects the measurement; above the ``inflate``
   quantile the measurement noise is inflated by ``NIS / chi2_inflate`` (a Huber-like robust
   weight that keeps a moderate outlier from pulling the solution beyond its sigma);
3. the Joseph-form update ``P = (I - K H) P (I - K H)^T + K R K^T`` (positive semi-definite for
   any gain), symmetrised, with the diagonal kept inside configured bounds (divergence guard).

A :class:`ConsistencyMonitor` watches the running mean of ``NIS / m``: a long run of rejections
or a mean far above one means the filter has become optimistic, and ``P`` is inflated.

References
----------
Bar-Shalom, Y., Li, X. R., Kirubarajan, T. (2001). Estimation with Applications to Tracking and
Navigation, sections 5.2 (Joseph form) and 5.4 (consistency tests).
Chernodarov, A. V. et al., the BINS-500 paper, ref. [3] there (robust Kalman filter with divergence
protection).
Groves, P. D. (2013), section 17.3 (integrity monitoring: innovation-based outlier detection).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bins500_graph.filter.ekf_kernels import CODE_FALLBACK, CODE_INFLATED, CODE_REJECTED, gated_joseph


@dataclass
class UpdateOutcome:
    """What happened to one measurement."""

    nis: float
    dof: int
    status: str  # "accepted", "inflated", "rejected"
    inflation: float
    dx: np.ndarray | None
    gain: np.ndarray | None = None  # the Kalman gain K (n, m) of a used measurement
    S_diag: np.ndarray | None = None  # diagonal (m,) of the nominal S = H P H^T + R (before any inflation)
    ln_det: float = float("nan")  # ln det of the nominal S (NaN unless det S > 0)


class RobustUpdater:
    """Chi-square gated Joseph-form update with covariance bounds.

    Parameters
    ----------
    p_inflate, p_reject : float
        Chi-square quantiles (e.g. 0.99, 0.99999) of the inflation and rejection gates.
    var_min, var_max : (n,) ndarray
        Bounds on the diagonal of ``P``.
    max_consecutive_rejections : int
        After this many rejections in a row of one measurement type the next one is accepted with
        inflation (a filter that rejects everything has diverged, not the sensor).
    """

    def __init__(self, p_inflate: float, p_reject: float, var_min: np.ndarray, var_max: np.ndarray,
                 max_consecutive_rejections: int = 5):
        self.p_inflate = float(p_inflate)
        self.p_reject = float(p_reject)
        self.var_min = np.asarray(var_min, float)
        self.var_max = np.asarray(var_max, float)
        self.max_rej = int(max_consecutive_rejections)
        self._gates: dict[int, tuple[float, float]] = {}
        self._rejections: dict[str, int] = {}

    def reset(self) -> None:
        """Forget the runs of rejections (after a re-initialisation of the filter)."""
        self._rejections.clear()

    def gates(self, dof: int) -> tuple[float, float]:
        """Chi-square thresholds (inflate, reject) for ``dof`` degrees of freedom."""
        if dof not in self._gates:
            # chi-square quantiles from the inverse survival function (scipy.stats costs ~2 s to import)
            from scipy.special import chdtri

            self._gates[dof] = (float(chdtri(dof, 1.0 - self.p_inflate)), float(chdtri(dof, 1.0 - self.p_reject)))
        return self._gates[dof]

    def update(self, P: np.ndarray, z: np.ndarray, H: np.ndarray, R: np.ndarray, kind: str,
               robust: bool = True) -> UpdateOutcome:
        """Update ``P`` in place; returns the outcome with the state correction ``dx`` (n,) or None, and the
        nominal innovation covariance's diagonal and log-determinant.

        A measurement with a non-finite innovation, Jacobian or noise (or a non-finite innovation
        covariance) is rejected with NIS NaN: a NaN never enters ``P`` through an update.  The numeric core
        is compiled (:func:`bins500_graph.filter.ekf_kernels.gated_joseph`); what it does not handle (inputs
        not finite, ``S`` not positive definite) goes through :meth:`update_reference`, whose results it
        repeats."""
        m = z.shape[0]
        if robust:
            g_inf, g_rej = self.gates(m)
            may_reject = self._rejections.get(kind, 0) < self.max_rej
        else:
            g_inf, g_rej, may_reject = np.inf, np.inf, False
        code, nis, inflation, dx, Kt, S_diag, ln_det = gated_joseph(
            P, np.ascontiguousarray(z, dtype=float), np.ascontiguousarray(H, dtype=float),
            np.ascontiguousarray(R, dtype=float), g_inf, g_rej, may_reject, self.var_min, self.var_max)
        if code == CODE_FALLBACK:
            return self.update_reference(P, z, H, R, kind, robust)
        if code == CODE_REJECTED:
            self._rejections[kind] = self._rejections.get(kind, 0) + 1
            return UpdateOutcome(nis, m, "rejected", 1.0, None, None, S_diag, ln_det)
        self._rejections[kind] = 0
        return UpdateOutcome(nis, m, "inflated" if code == CODE_INFLATED else "accepted", inflation, dx, Kt.T,
                             S_diag, ln_det)

    def update_reference(self, P: np.ndarray, z: np.ndarray, H: np.ndarray, R: np.ndarray, kind: str,
                         robust: bool = True) -> UpdateOutcome:
        """:meth:`update` in numpy: the reference the compiled core repeats, and the path of the inputs it
        does not handle."""
        m = z.shape[0]
        S0 = H @ P @ H.T + R  # nominal innovation covariance (before any inflation)
        S_diag = np.diag(S0).copy()
        ln_det = float("nan")
        if np.all(np.isfinite(S0)):  # (a non-finite S0 is rejected below; slogdet would only warn)
            sign, ln_det = np.linalg.slogdet(S0)
            ln_det = float(ln_det) if sign > 0 else float("nan")
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(H)) and np.all(np.isfinite(R))):
            return UpdateOutcome(float("nan"), m, "rejected", 1.0, None, None, S_diag, ln_det)
        PHt = P @ H.T
        S = H @ PHt + R
        if not np.all(np.isfinite(S)):
            return UpdateOutcome(float("nan"), m, "rejected", 1.0, None, None, S_diag, ln_det)
        try:
            S_chol = np.linalg.cholesky(S)
        except np.linalg.LinAlgError:
            return UpdateOutcome(float("nan"), m, "rejected", 1.0, None, None, S_diag, ln_det)
        w = np.linalg.solve(S_chol, z)
        nis = float(w @ w)
        inflation = 1.0
        status = "accepted"
        if robust:
            g_inf, g_rej = self.gates(m)
            if nis > g_rej and self._rejections.get(kind, 0) < self.max_rej:
                self._rejections[kind] = self._rejections.get(kind, 0) + 1
                return UpdateOutcome(nis, m, "rejected", 1.0, None, None, S_diag, ln_det)
            if nis > g_inf:
                inflation = nis / g_inf
                status = "inflated"
        self._rejections[kind] = 0
        if inflation != 1.0:
            R = R * inflation
            S = H @ PHt + R
        K = np.linalg.solve(S, PHt.T).T
        dx = K @ z
        I_KH = np.eye(P.shape[0]) - K @ H
        P_new = I_KH @ P @ I_KH.T + K @ R @ K.T
        P_new = 0.5 * (P_new + P_new.T)
        clamp_diagonal(P_new, self.var_min, self.var_max)
        P[:, :] = P_new
        return UpdateOutcome(nis, m, status, inflation, dx, K, S_diag, ln_det)


def clamp_diagonal(P: np.ndarray, var_min: np.ndarray, var_max: np.ndarray) -> None:
    """Keep ``diag(P)`` inside ``[var_min, var_max]`` by rescaling rows/columns (stays PSD)."""
    d = np.diag(P).copy()
    target = np.clip(d, var_min, var_max)
    bad = (target != d) & (d > 0)
    if np.any(bad):
        scale = np.ones_like(d)
        scale[bad] = np.sqrt(target[bad] / d[bad])
        P *= np.outer(scale, scale)
    tiny = d <= 0
    if np.any(tiny):
        P[tiny, tiny] = var_min[tiny]


class ConsistencyMonitor:
    """Running mean of ``NIS / dof`` per measurement type; flags an optimistic filter.

    ``check`` returns the factor by which the navigation covariance should be inflated (1 = none):
    when the exponentially weighted mean of ``NIS / dof`` over about ``window`` updates exceeds
    ``threshold``, the factor is that mean (capped at ``max_factor``).
    """

    def __init__(self, window: int = 30, threshold: float = 4.0, max_factor: float = 10.0):
        self.alpha = 1.0 / max(int(window), 1)
        self.threshold = float(threshold)
        self.max_factor = float(max_factor)
        self.mean: dict[str, float] = {}
        self.count: dict[str, int] = {}
        self.events: list[tuple[float, str, float]] = []

    def observe(self, t_s: float, kind: str, nis_per_dof: float) -> float:
        """Add one normalised innovation; returns the covariance inflation factor to apply."""
        if not np.isfinite(nis_per_dof):
            return 1.0
        prev = self.mean.get(kind, 1.0)
        mean = (1.0 - self.alpha) * prev + self.alpha * min(nis_per_dof, 100.0)
        self.mean[kind] = mean
        self.count[kind] = self.count.get(kind, 0) + 1
        if self.count[kind] > 1.0 / self.alpha and mean > self.threshold:
            factor = min(mean, self.max_factor)
            self.events.append((t_s, kind, factor))
            self.mean[kind] = 1.0
            self.count[kind] = 0
            return factor
        return 1.0
