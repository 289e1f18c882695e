"""The phi model behind the error-model protocol: NED navigation state, closed-loop feedback, the
NED coordinates (its own).

State and conventions: :mod:`bins500_graph.filter.state`; F and Q_c: :mod:`.error_model`.  The
attitude feedback is ``R_true = (I + [phi x]) R_computed`` (Titterton 12.2).

References
----------
Titterton, D., Weston, J. (2004), ch. 12.
Groves, P. D. (2013), section 14.2.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from bins500_graph.base import earth
from bins500_graph.base.transform import quat_multiply, rotvec_to_quat
from bins500_graph.config.filter import FilterSettings, RobustSettings
from bins500_graph.filter.model_base import ModelBase
from bins500_graph.filter.phi.error_model import fill_Qc
from bins500_graph.filter.phi.kernels import inject_nav, propagate_segment, quat_to_R_normalised
from bins500_graph.filter.phi.measurements import MEASUREMENTS
from bins500_graph.filter.state import NAV_ERROR_SIZE, StateLayout, layout
from bins500_graph.strapdown.ned import NAV_H, NAV_LAT, NAV_LON, NAV_Q, NAV_SIZE, NAV_VEL


class PhiModel(ModelBase):
    """Mutable state of one forward run of the phi model (:class:`~bins500_graph.filter.model_base.ModelBase`).

    Parameters
    ----------
    st : FilterSettings;  lay : StateLayout  (:func:`bins500_graph.filter.state.layout` of ``st.state_set``)
    t, dt : (N,) ndarray [s];  dth, dv : (N, 3) ndarray  calibrated increments [rad], [m/s]
    """

    name: ClassVar[str] = "phi"
    MEASUREMENTS = MEASUREMENTS
    n_nav: ClassVar[int] = NAV_ERROR_SIZE
    layout_for = staticmethod(layout)

    def __init__(self, st: FilterSettings, lay: StateLayout, t: np.ndarray, dt: np.ndarray, dth: np.ndarray,
                 dv: np.ndarray):
        super().__init__(st, lay, lay, t, dt, dth, dv, NAV_SIZE)
        fill_Qc(self.Qc, self.index, lay.mg_pairs, lay.ma_pairs, self.drift)
        self.work_out = np.zeros((self.cov_every, NAV_SIZE))

    def propagate(self, i1: int, A_g: np.ndarray, A_a: np.ndarray) -> int:
        lay, comp = self.layout, self.comp
        return propagate_segment(
            self.nav, self.hist_dth, self.hist_dv, self.dth, self.dv, self.dt, self.k, i1, A_g, comp.b_g,
            A_a, comp.b_a, self.P, self.Qc, self.index, lay.mg_pairs, lay.ma_pairs, self.drift,
            self.method_id, self.cov_every, self.acc, self.F, self.work_dth, self.work_dv, self.work_out,
            self.out_every, self.out_idx, self.out_nav, self.out_sd, self.n_out)

    def inject(self, dx: np.ndarray) -> None:
        """Closed-loop correction: nav -= nav errors, compensation += residual sensor errors (compiled:
        :func:`.kernels.inject_nav`; :meth:`inject_reference` in numpy)."""
        lay = self.layout
        inject_nav(self.nav, dx, lay.start("pos"), lay.start("vel"), lay.start("att"))
        self.comp.inject(dx, lay, self.index)

    def inject_reference(self, dx: np.ndarray) -> None:
        """:meth:`inject` in numpy (the reference the kernel repeats)."""
        lay, nav = self.layout, self.nav
        lat, h = nav[NAV_LAT], nav[NAV_H]
        r_m, r_n = earth.radii(lat)
        d_pos, d_vel, phi = dx[lay["pos"]], dx[lay["vel"]], dx[lay["att"]]
        nav[NAV_LAT] = lat - d_pos[0] / (r_m + h)
        nav[NAV_LON] = nav[NAV_LON] - d_pos[1] / ((r_n + h) * np.cos(lat))
        nav[NAV_H] = h + d_pos[2]
        nav[NAV_VEL] = nav[NAV_VEL] - d_vel
        # R_true = (I + [phi x]) R_computed
        q = quat_multiply(rotvec_to_quat(phi), nav[NAV_Q])
        q = q / np.linalg.norm(q)
        nav[NAV_Q] = q if q[0] >= 0 else -q
        self.comp.inject_reference(dx, lay)

    # ---- geometry
    @property
    def R_nb(self) -> np.ndarray:
        return quat_to_R_normalised(self.nav[NAV_Q])  # base.transform.quat_to_R, compiled

    def pos_diff_ned(self, lat: float, lon: float, h: float) -> np.ndarray:
        """Computed position minus (lat, lon, h), NED metres (3,)."""
        nav = self.nav
        r_m, r_n = earth.radii(nav[NAV_LAT])
        d_lon = (nav[NAV_LON] - lon + np.pi) % (2 * np.pi) - np.pi
        return np.array([(nav[NAV_LAT] - lat) * (r_m + nav[NAV_H]),
                         d_lon * (r_n + nav[NAV_H]) * np.cos(nav[NAV_LAT]), -(nav[NAV_H] - h)])

    @property
    def speed_mps(self) -> float:
        return float(np.linalg.norm(self.nav[NAV_VEL]))

    # ---- the NED coordinates: the model's own
    def nav_ned(self) -> np.ndarray:
        return self.nav.copy()

    @property
    def P_ned(self) -> np.ndarray:
        return self.P

    def set_from_ned(self, nav_ned: np.ndarray, P_ned: np.ndarray) -> None:
        self.nav[:] = nav_ned
        self.P = np.array(P_ned, dtype=float)
        self.set_sd0_from_P()

    def add_nav_variance(self, var_ned: np.ndarray) -> None:
        """Add independent variances (9,) to the navigation errors (pos, vel, att)."""
        idx = np.arange(NAV_ERROR_SIZE)
        self.P[idx, idx] += var_ned

    def variance_bounds(self, robust: RobustSettings) -> np.ndarray:
        lay = self.layout
        var_max = np.full(lay.size, np.inf)
        var_max[lay["pos"]] = robust.pos_sd_max_m ** 2
        var_max[lay["vel"]] = robust.vel_sd_max_mps ** 2
        var_max[lay["att"]] = robust.att_sd_max_rad ** 2
        return var_max
