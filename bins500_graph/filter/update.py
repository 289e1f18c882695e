"""One measurement update of an error model, whatever its kind, and the innovation record.

:func:`update` asks the model for the rows of a measurement (:meth:`ErrorModel.measure
<bins500_graph.filter.protocol.ErrorModel.measure>`), runs the robust update
(:class:`~bins500_graph.filter.ekf.RobustUpdater`: chi-square gates, Joseph form, divergence guard)
on the model's covariance, records the innovation, carries the clock diagnostic along, feeds the
correction back into the model and lets the :class:`~bins500_graph.filter.ekf.ConsistencyMonitor`
inflate the navigation covariance of an optimistic filter.

References
----------
Bar-Shalom, Y., Li, X. R., Kirubarajan, T. (2001). Estimation with Applications to Tracking and
Navigation, sections 5.2 and 5.4.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from bins500_graph.filter.clock import ClockSensitivity
from bins500_graph.filter.ekf import ConsistencyMonitor, RobustUpdater
from bins500_graph.filter.protocol import ErrorModel

log = logging.getLogger(__name__)

INNOVATION_COLUMNS = ("t_s", "kind", "nis", "dof", "status", "inflation", "nu_0", "nu_1", "nu_2",
                      "z_0", "z_1", "z_2", "sd_z_0", "sd_z_1", "sd_z_2", "ln_det_s")


_NU = ("nu_0", "nu_1", "nu_2")  # the innovation table's per-component columns
_Z = ("z_0", "z_1", "z_2")
_SD_Z = ("sd_z_0", "sd_z_1", "sd_z_2")


class Recorder:
    """Collects one row per measurement update attempt (:data:`INNOVATION_COLUMNS`) and the flag rows
    of events the run itself decides (re-initialisations, repairs of its inputs: :meth:`flag`)."""

    def __init__(self):
        self.innov: list[dict] = []
        self.flags: list[dict] = []

    def flag(self, t_start_s: float, t_end_s: float, source: str, kind: str, severity: str, detail: str,
             count: int = 1) -> None:
        """One row of the flag table (:data:`bins500_graph.base.flags.FLAG_COLUMNS`)."""
        self.flags.append({"t_start_s": float(t_start_s), "t_end_s": float(t_end_s), "source": source, "kind": kind,
                           "severity": severity, "count": int(count), "detail": detail})

    def innovation(self, t_s, kind, outcome, z, S_diag, ln_det_s=float("nan")):
        row = {"t_s": t_s, "kind": kind, "nis": outcome.nis, "dof": outcome.dof, "status": outcome.status,
               "inflation": outcome.inflation}
        m = min(len(z), 3)
        zs = z[:m].tolist()
        ss = S_diag[:m].tolist()
        nan = np.nan
        for i in range(3):  # the normalised innovation z_i / sqrt(S_ii)
            row[_NU[i]] = zs[i] / math.sqrt(max(ss[i], 1e-300)) if i < m else nan
        for i in range(3):  # raw innovation [m or m/s] and its sigma sqrt(S_ii) (the clock diagnostic)
            row[_Z[i]] = zs[i] if i < m else nan
            row[_SD_Z[i]] = math.sqrt(max(ss[i], 0.0)) if i < m else nan
        row["ln_det_s"] = float(ln_det_s)  # ln det of the nominal S (the Gaussian likelihood of the innovation)
        self.innov.append(row)


def update(model: ErrorModel, updater: RobustUpdater, monitor: ConsistencyMonitor, recorder: Recorder,
           t_s: float, obs, robust: bool = True, clock: ClockSensitivity | None = None) -> bool:
    """Update ``model`` with the measurement ``obs`` (a :mod:`~bins500_graph.filter.protocol` kind) at
    ``t_s`` [s]; returns whether it was used (accepted or inflated)."""
    rows = model.measure(obs)
    z, H, R = rows.z, rows.H, rows.R
    outcome = updater.update(model.P, z, H, R, obs.kind, robust=robust)
    S_diag = outcome.S_diag  # of the nominal innovation covariance (before any inflation)
    recorder.innovation(t_s, obs.kind, outcome, z, S_diag, outcome.ln_det)
    if clock is not None:
        clock.update(H, outcome, rows.clock_u, t_s, z, S_diag)
    if outcome.dx is None:
        model.constrain()
        return False
    model.inject(outcome.dx)
    factor = monitor.observe(t_s, obs.kind, outcome.nis / outcome.dof)
    if factor > 1.0:
        d = np.ones(model.n)
        d[:model.n_nav] = np.sqrt(factor)
        model.P *= np.outer(d, d)
        log.warning("consistency monitor: %s NIS mean high at t=%.1f s; nav covariance x%.1f", obs.kind, t_s, factor)
    return True
