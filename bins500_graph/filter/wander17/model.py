"""The 17-state wander-azimuth model behind the error-model protocol: its navigation state, the
closed-loop feedback with the unit-quaternion constraints, and the NED (phi) coordinates of the
outputs through the linear maps of :mod:`.error_model` (docs/bins500-17-state.md, sections 3 and 8).

Alignment capabilities: the in-motion alignment is the phi model's, taken over by
:meth:`~bins500_graph.filter.model_base.ModelBase.take_over` (docs section 7); after a static alignment
that could not gyrocompass the heading is re-initialised from the GNSS course
(:func:`bins500_graph.filter.initialise.reinit_heading_from_course`), and the static alignment's
initial attitude sigma is bounded by ``robust.att_sd_max_rad``.

References
----------
Trawny, N., Roumeliotis, S. I. (2005). Indirect Kalman filter for 3D attitude estimation. Univ. of
Minnesota TR 2005-002 (quaternion error, normalisation and covariance).
Simon, D. (2010). Kalman filtering with state constraints: a survey of linear and nonlinear
algorithms. IET Control Theory & Applications 4(8), 1303-1318.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from bins500_graph.config.filter import FilterSettings, RobustSettings
from bins500_graph.filter.model_base import ModelBase
from bins500_graph.filter.state import NAV_ERROR_SIZE, StateLayout, layout
from bins500_graph.filter.wander17.error_model import (H17, NAV17, inverse_ned_maps, layout17, nav_cov_from_phi,
                                                      phi_cov, project_tangent)
from bins500_graph.filter.wander17.kernels import propagate_segment17
from bins500_graph.filter.wander17.measurements import MEASUREMENTS
from bins500_graph.strapdown import wander as W
from bins500_graph.strapdown.ned import NAV_H, NAV_LAT, NAV_LON, NAV_Q, NAV_SIZE, NAV_VEL


class Wander17Model(ModelBase):
    """Mutable state of one 17-state forward run (:class:`~bins500_graph.filter.model_base.ModelBase`).

    Parameters
    ----------
    st : FilterSettings;  lay : StateLayout  (:func:`.error_model.layout17` of ``st.state_set``)
    t, dt : (N,) ndarray [s];  dth, dv : (N, 3) ndarray  calibrated increments [rad], [m/s]
    """

    name: ClassVar[str] = "bins500-17"
    in_motion_alignment_by: ClassVar[str | None] = "phi"
    reinit_heading_from_course: ClassVar[bool] = True
    bound_initial_attitude_sd: ClassVar[bool] = True
    MEASUREMENTS = MEASUREMENTS
    n_nav: ClassVar[int] = NAV17
    layout_for = staticmethod(layout17)

    def __init__(self, st: FilterSettings, lay: StateLayout, t: np.ndarray, dt: np.ndarray, dth: np.ndarray,
                 dv: np.ndarray):
        super().__init__(st, lay, layout(st.state_set, lay.aiding), t, dt, dth, dv, W.WNAV_SIZE)

    def propagate(self, i1: int, A_g: np.ndarray, A_a: np.ndarray) -> int:
        lay, comp = self.layout, self.comp
        return propagate_segment17(
            self.nav, self.hist_dth, self.hist_dv, self.dth, self.dv, self.dt, self.k, i1, A_g, comp.b_g, A_a,
            comp.b_a, self.P, self.Qc, self.F, self.index, lay.mg_pairs, lay.ma_pairs, self.drift,
            self.method_id, self.cov_every, self.acc, self.work_dth, self.work_dv, self.out_every, self.out_idx,
            self.out_nav, self.out_sd, self.n_out)

    def inject(self, dx: np.ndarray) -> None:
        """Closed-loop correction: subtract the navigation errors, renormalise q0 and q1, re-project P."""
        lay, nav = self.layout, self.nav
        nav[W.WVEL] = nav[W.WVEL] - dx[lay["vel"]]
        for block, sl in (("q0", W.WQ0), ("q1", W.WQ1)):
            q = nav[sl] - dx[lay[block]]
            nav[sl] = q / np.linalg.norm(q)
        nav[W.WH] = nav[W.WH] - dx[H17]
        self.comp.inject(dx, lay, self.index)
        project_tangent(self.P, nav)

    def constrain(self) -> None:
        """Keep ``P`` on the tangent space of the unit quaternions."""
        project_tangent(self.P, self.nav)

    @property
    def speed_mps(self) -> float:
        return float(np.linalg.norm(self.nav[W.WVEL]))

    # ---- the NED coordinates
    def nav_ned(self) -> np.ndarray:
        out = np.zeros(NAV_SIZE)
        W.ned_from_wander(self.nav, out)
        return out

    @property
    def P_ned(self) -> np.ndarray:
        """Covariance in the phi model's coordinates ((n - 3), (n - 3)): NED nav errors, then sensors."""
        return phi_cov(self.nav, self.P)

    def set_from_ned(self, nav_ned: np.ndarray, P_ned: np.ndarray) -> None:
        """Initialise from a NED state (10,) and a covariance in the phi coordinates (n - 3, n - 3)."""
        self.nav[:] = W.wander_from_ned(nav_ned[NAV_LAT], nav_ned[NAV_LON], nav_ned[NAV_H], nav_ned[NAV_VEL],
                                        nav_ned[NAV_Q])
        n, m = self.n, NAV_ERROR_SIZE
        P = np.zeros((n, n))
        P[:NAV17, :NAV17] = nav_cov_from_phi(self.nav, P_ned[:m, :m])
        P[NAV17:, NAV17:] = P_ned[m:, m:]
        # cross terms nav-sensor (in-motion start from a phi alignment)
        L, G = inverse_ned_maps(self.nav)
        C = G @ L @ P_ned[:m, m:]
        P[:NAV17, NAV17:] = C
        P[NAV17:, :NAV17] = C.T
        project_tangent(P, self.nav)
        self.P = P
        self.set_sd0_from_P()

    def add_nav_variance(self, var_ned: np.ndarray) -> None:
        """Add independent variances (9,) given in the NED navigation coordinates (position [m^2],
        velocity [(m/s)^2], phi [rad^2]) to the navigation block of ``P``.

        The increment is ``G L diag(var) L^T G^T`` with the inverse NED map of :func:`nav_cov_from_phi`
        (the wander-angle error ``eps1_zeta`` gets none): it lies on the quaternions' tangent space
        (``G`` maps through ``Xi(q)``, orthogonal to ``q``) and raises :attr:`P_ned` by exactly
        ``diag(var)``; the projection afterwards only removes round-off.
        """
        self.P[:NAV17, :NAV17] += nav_cov_from_phi(self.nav, np.diag(np.asarray(var_ned, float)))
        project_tangent(self.P, self.nav)

    def variance_bounds(self, robust: RobustSettings) -> np.ndarray:
        lay = self.layout
        var_max = np.full(lay.size, np.inf)
        var_max[lay["vel"]] = robust.vel_sd_max_mps ** 2
        var_max[H17] = robust.pos_sd_max_m ** 2
        return var_max
