"""The bookkeeping every error model shares: IMU samples and cadence, the compensation in force, the
output buffers, snapshots, the hand-over of an alignment.

An error model (:mod:`bins500_graph.filter.protocol`) derives from :class:`ModelBase` and adds its
navigation state, its propagation kernel (:meth:`ModelBase.propagate`), its measurement functions
(``MEASUREMENTS``), the feedback of the navigation errors and the conversions to and from the NED
coordinates of the outputs.

References
----------
Groves, P. D. (2013), section 14.1.1 (closed-loop correction of the inertial navigation solution).
"""

from __future__ import annotations

from typing import Any, Callable, ClassVar

import numpy as np

from bins500_graph.base.errors import Bins500Error
from bins500_graph.config.filter import FilterSettings
from bins500_graph.filter.kernels import ACC_SIZE
from bins500_graph.filter.protocol import Rows
from bins500_graph.filter.sensors import Compensation, drift_vector, layout_index
from bins500_graph.filter.state import StateLayout
from bins500_graph.strapdown.ned import METHOD_IDS, NAV_SIZE


def run_cadence(st: FilterSettings, dt: np.ndarray) -> tuple[int, int, int]:
    """``(cov_every, out_every, method_id)`` of a forward run on samples ``dt`` [s]: covariance
    propagation every ``cov_every`` samples, output every ``out_every`` (a multiple of it), and the
    strapdown method's kernel id."""
    rate = 1.0 / float(np.median(dt))
    cov_every = max(1, int(round(rate / st.covariance_rate_hz)))
    out_every = max(1, int(round(rate / st.output_rate_hz)))
    if st.strapdown_method not in METHOD_IDS:
        raise Bins500Error(f"strapdown.method {st.strapdown_method!r} unknown; known: {sorted(METHOD_IDS)}")
    return cov_every, max(cov_every, (out_every // cov_every) * cov_every), METHOD_IDS[st.strapdown_method]


class ModelBase:
    """Mutable state of one forward run common to the error models.

    Parameters
    ----------
    st : FilterSettings
    lay : StateLayout  the model's error state
    ned_layout : StateLayout  the phi layout of the same state set (coordinates of ``P_ned`` and the outputs)
    t, dt : (N,) ndarray [s];  dth, dv : (N, 3) ndarray  calibrated increments [rad], [m/s]
    nav_size : int  length of the model's navigation state vector
    """

    name: ClassVar[str]
    #: the model (by name) whose in-motion alignment this one takes over (:meth:`take_over`); None: its own
    in_motion_alignment_by: ClassVar[str | None] = None
    #: re-initialise the heading from the GNSS course after a static alignment that could not gyrocompass
    reinit_heading_from_course: ClassVar[bool] = False
    #: bound the static alignment's initial attitude sigma by robust.att_sd_max_rad (else the first update's
    #: divergence guard bounds it)
    bound_initial_attitude_sd: ClassVar[bool] = False
    #: measurement kind -> rows function (one per kind, :mod:`bins500_graph.filter.protocol`)
    MEASUREMENTS: ClassVar[dict[str, Callable[[Any, Any], Rows]]] = {}
    n_nav: ClassVar[int]

    def __init__(self, st: FilterSettings, lay: StateLayout, ned_layout: StateLayout, t: np.ndarray,
                 dt: np.ndarray, dth: np.ndarray, dv: np.ndarray, nav_size: int):
        self.settings = st
        self.layout, self.ned_layout = lay, ned_layout
        self.t, self.dt, self.dth, self.dv = t, dt, dth, dv
        self.n = lay.size
        self.cov_every, self.out_every, self.method_id = run_cadence(st, dt)
        self.index = layout_index(lay)
        self.drift = drift_vector(st.drift, st.nhc.mount_diffusion_rad_per_rts, st.odometer.scale_diffusion_per_rts)
        self.Qc = np.zeros((self.n, self.n))
        self.F = np.zeros((self.n, self.n))
        self.P = np.zeros((self.n, self.n))
        self.nav = np.zeros(nav_size)
        self.hist_dth = np.zeros((2, 3))
        self.hist_dv = np.zeros((2, 3))
        self.acc = np.zeros(ACC_SIZE)
        self.comp = Compensation()
        self.work_dth = np.zeros((self.cov_every, 3))
        self.work_dv = np.zeros((self.cov_every, 3))
        n_rows = len(t) // self.out_every + 2
        self.out_idx = np.zeros(n_rows, np.int64)
        self.out_nav = np.zeros((n_rows, NAV_SIZE))
        self.out_sd = np.zeros((n_rows, ned_layout.size))
        self.n_out = 0
        self.k = 0  # next IMU sample to process
        self.comp_rows: list[tuple[int, np.ndarray]] = []  # (first output row, compensation vector)
        self.sd0 = np.ones(self.n)

    @staticmethod
    def layout_for(state_set: str, aiding: tuple[str, ...] = ()) -> StateLayout:
        """The model's error-state layout of a named state set with the land-vehicle blocks ``aiding``."""
        raise NotImplementedError

    @classmethod
    def for_run(cls, st: FilterSettings, t: np.ndarray, dt: np.ndarray, dth: np.ndarray, dv: np.ndarray,
                aiding: tuple[str, ...] = ()):
        """The model of ``st.state_set`` (with the land-vehicle state blocks ``aiding``:
        :data:`bins500_graph.filter.state.AIDING_BLOCKS`) on the IMU samples of a run."""
        return cls(st, cls.layout_for(st.state_set, aiding), t, dt, dth, dv)

    # ---- propagation
    def propagate(self, i1: int, A_g: np.ndarray, A_a: np.ndarray) -> int:
        """Run the model's kernel over samples ``self.k .. i1 - 1``; returns the new output row count."""
        raise NotImplementedError

    def run_to(self, i1: int) -> None:
        """Propagate through IMU sample ``i1 - 1``."""
        i1 = min(int(i1), len(self.t))
        if i1 <= self.k:
            return
        A_g, A_a = self.comp.inverses()
        self.comp_rows.append((self.n_out, self.comp.vector()))
        self.n_out = self.propagate(i1, A_g, A_a)
        self.k = i1

    def skip_to(self, i1: int) -> None:
        """Advance the sample counter without navigating (before the navigation starts)."""
        self.k = int(i1)

    def omega_ib_b(self) -> np.ndarray:
        """Latest compensated angular rate (3,) [rad/s]."""
        k = max(self.k - 1, 0)
        return self.hist_dth[1] / self.dt[k]

    def mean_rate_ib_b(self, n: int) -> tuple[np.ndarray, float]:
        """Compensated angular rate (3,) [rad/s] averaged over the ``n`` samples before :attr:`k`, and their
        time [s] (the compensation in force, ``(I + E_g)^-1 (sum dtheta / T - b_g)``)."""
        k1 = self.k
        k0 = max(k1 - max(int(n), 1), 0)
        T = float(np.sum(self.dt[k0:k1]))
        if T <= 0.0:
            return np.zeros(3), 0.0
        return np.linalg.solve(np.eye(3) + self.comp.E_g, np.sum(self.dth[k0:k1], axis=0) / T - self.comp.b_g), T

    # ---- measurements and feedback
    def measure(self, obs) -> Rows:
        """The rows of measurement ``obs`` in this model's coordinates (its ``MEASUREMENTS[obs.kind]``)."""
        rows_of = self.MEASUREMENTS.get(obs.kind)
        if rows_of is None:
            raise Bins500Error(f"error model {self.name!r} has no measurement {obs.kind!r}; "
                               f"known: {sorted(self.MEASUREMENTS)}")
        return rows_of(self, obs)

    def constrain(self) -> None:
        """Restore the covariance's constraints after an update attempt (none by default)."""

    def set_sd0_from_P(self) -> None:
        """The updater's sigma floor reference: the sigmas of the initial ``P``."""
        self.sd0 = np.maximum(np.sqrt(np.maximum(np.diag(self.P), 0.0)), 1e-12)

    # ---- snapshots and hand-over
    def snapshot(self) -> dict:
        """Everything :meth:`run_to`, ``inject`` and ``set_from_ned`` change (for :meth:`restore`)."""
        return {"nav": self.nav.copy(), "P": self.P.copy(), "comp": self.comp.copy(), "hist_dth": self.hist_dth.copy(),
                "hist_dv": self.hist_dv.copy(), "acc": self.acc.copy(), "k": self.k, "n_out": self.n_out,
                "n_comp": len(self.comp_rows), "sd0": self.sd0.copy()}

    def restore(self, snap: dict) -> None:
        """Return to a :meth:`snapshot` (the output rows written since are overwritten by the next run)."""
        for name in ("nav", "hist_dth", "hist_dv", "acc"):
            getattr(self, name)[:] = snap[name]
        self.P, self.sd0, self.comp = snap["P"].copy(), snap["sd0"].copy(), snap["comp"].copy()
        self.k, self.n_out = snap["k"], snap["n_out"]
        del self.comp_rows[snap["n_comp"]:]

    def take_over(self, other: "ModelBase") -> None:
        """Start from where another model's alignment ended: its NED state and covariance, compensation,
        increment history and sample counter (no output rows are taken over)."""
        self.set_from_ned(other.nav_ned(), other.P_ned)
        self.comp = other.comp.copy()
        self.hist_dth[:], self.hist_dv[:] = other.hist_dth, other.hist_dv
        self.skip_to(other.k)

    # ---- supplied by the model
    def nav_ned(self) -> np.ndarray:
        raise NotImplementedError

    @property
    def P_ned(self) -> np.ndarray:
        raise NotImplementedError

    def set_from_ned(self, nav_ned: np.ndarray, P_ned: np.ndarray) -> None:
        raise NotImplementedError
