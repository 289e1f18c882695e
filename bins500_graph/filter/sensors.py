"""The residual sensor-error model shared by every error model: compensation, prior, the sensor blocks
of ``F`` and ``Q_c``.

The sensor blocks of the error state are the *residual* sensor errors, true minus compensated, in
body axes (:mod:`bins500_graph.filter.state`): gyro and accelerometer bias ``bg, ba``, scale factors
``sg, sa`` and misalignments ``mg, ma``; the compensated rate and specific force err by::

    d_omega_ib_b = bg + diag(omega_b) sg + sum_ij e_i omega_j mg_ij
    d_f_b        = ba + diag(f_b) sa + sum_ij e_i f_j ma_ij

and the biases drift as first-order Gauss-Markov processes ``db/dt = -beta b + w``.  How these errors
enter a model's attitude and velocity errors is the one thing that differs between the models: the
phi model's attitude error rate is ``-R_nb d_omega_ib_b`` and its velocity error rate
``R_nb d_f_b``; the 17-state model's quaternion error rate is ``1/2 Xi(q0) d_omega_ib_b`` and its
velocity error rate ``R_wb d_f_b``.  :func:`fill_sensor_columns` takes those two matrices
(``G_att``, ``G_vel``) and writes every sensor column of ``F`` from them.

The closed loop feeds each estimate into :class:`Compensation` (``raw = (I + E) u + b``, so the
compensated increment is ``u = (I + E)^-1 (raw - b dt)``) and resets the block to zero.

References
----------
Groves, P. D. (2013), sections 4.4.5 (inertial sensor error models), 14.2.7 (sensor-error states).
Titterton, D., Weston, J. (2004), section 12.3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit

from bins500_graph.calibration.model import MISALIGN_PAIRS, Calibration
from bins500_graph.config.filter import DriftModel, PriorSettings
from bins500_graph.filter.kernels import mounted_R_vb
from bins500_graph.filter.state import MISALIGN_NAMES, StateLayout
from bins500_graph.base.units import ARCSEC_TO_RAD, DPH_TO_RPS, MG_TO_MPS2, PPM_TO_UNIT

# indices into the integer `index` array the kernels take (see `layout_index`)
IX_BG, IX_BA, IX_SG, IX_SA, IX_MG, IX_MA, IX_N, IX_MOUNT, IX_ODO = 0, 1, 2, 3, 4, 5, 6, 7, 8
# indices into the float drift vector the kernels take (see `drift_vector`)
(MD_BETA_G, MD_BETA_A, MD_Q_BG, MD_Q_BA, MD_Q_ARW, MD_Q_VRW, MD_Q_SG, MD_Q_SA, MD_Q_MG, MD_Q_MA, MD_Q_MOUNT,
 MD_Q_ODO) = range(12)
MODEL_SIZE = 12


def layout_index(lay: StateLayout) -> np.ndarray:
    """Integer index array ``[bg, ba, sg, sa, mg, ma, n, mount, odo]`` (-1 for absent blocks) for the kernels."""
    return np.array([lay.start("bg"), lay.start("ba"), lay.start("sg"), lay.start("sa"),
                     lay.start("mg"), lay.start("ma"), lay.size, lay.start("mount"), lay.start("odo")],
                    dtype=np.int64)


def drift_vector(drift: DriftModel, mount_diffusion_rad_per_rts: float = 0.0,
                 odometer_scale_diffusion_per_rts: float = 0.0) -> np.ndarray:
    """The drift model packed for the compiled kernels (``MD_*`` offsets): the Gauss-Markov
    coefficients ``beta`` [1/s] and the PSDs ``q`` (the squared densities) of the driving noises, SI;
    with the random walks of the land-vehicle states (mounting angles [rad/sqrt(s)], odometer scale
    [1/sqrt(s)])."""
    v = np.zeros(MODEL_SIZE)
    v[MD_Q_MOUNT] = mount_diffusion_rad_per_rts ** 2
    v[MD_Q_ODO] = odometer_scale_diffusion_per_rts ** 2
    v[MD_BETA_G] = drift.gyro_bias_beta_per_s
    v[MD_BETA_A] = drift.accel_bias_beta_per_s
    v[MD_Q_BG] = drift.gyro_bias_diffusion_rps_per_rts ** 2
    v[MD_Q_BA] = drift.accel_bias_diffusion_mps2_per_rts ** 2
    v[MD_Q_ARW] = drift.gyro_arw_rad_rts ** 2
    v[MD_Q_VRW] = drift.accel_vrw_mps_rts ** 2
    v[MD_Q_SG] = v[MD_Q_SA] = drift.scale_diffusion_per_rts ** 2
    v[MD_Q_MG] = v[MD_Q_MA] = drift.misalign_diffusion_rad_per_rts ** 2
    return v


@njit(cache=True)
def fill_sensor_columns(F, att_row, G_att, vel_row, G_vel, omega_ib_b, f_b, index, mg_pairs, ma_pairs, drift):
    """The sensor-error columns of ``F`` (n, n), in place (module docstring).

    Parameters
    ----------
    att_row, vel_row : int  first row of the model's attitude and velocity error blocks
    G_att : (r, 3) ndarray  d(attitude error rate) / d(d_omega_ib_b) (r = 3 or 4 rows)
    G_vel : (3, 3) ndarray  d(velocity error rate) / d(d_f_b)
    omega_ib_b, f_b : (3,) ndarray  compensated rate [rad/s] and specific force [m/s^2] (chunk mean)
    index, mg_pairs, ma_pairs, drift : :func:`layout_index`, the layout's pairs, :func:`drift_vector`
    """
    n_att = G_att.shape[0]
    ig, ia = index[IX_BG], index[IX_BA]
    for r in range(n_att):
        for c in range(3):
            F[att_row + r, ig + c] = G_att[r, c]
    for r in range(3):
        for c in range(3):
            F[vel_row + r, ia + c] = G_vel[r, c]
    for k in range(3):
        F[ig + k, ig + k] = -drift[MD_BETA_G]
        F[ia + k, ia + k] = -drift[MD_BETA_A]
    isg, isa = index[IX_SG], index[IX_SA]
    if isg >= 0:
        for r in range(n_att):
            for c in range(3):
                F[att_row + r, isg + c] = G_att[r, c] * omega_ib_b[c]
    if isa >= 0:
        for r in range(3):
            for c in range(3):
                F[vel_row + r, isa + c] = G_vel[r, c] * f_b[c]
    img, ima = index[IX_MG], index[IX_MA]
    if img >= 0:
        for k in range(mg_pairs.shape[0]):
            i, j = mg_pairs[k, 0], mg_pairs[k, 1]
            for r in range(n_att):
                F[att_row + r, img + k] = G_att[r, i] * omega_ib_b[j]
    if ima >= 0:
        for k in range(ma_pairs.shape[0]):
            i, j = ma_pairs[k, 0], ma_pairs[k, 1]
            for r in range(3):
                F[vel_row + r, ima + k] = G_vel[r, i] * f_b[j]


@njit(cache=True)
def fill_Qc_velocity_and_sensors(Qc, vel, index, mg_pairs, ma_pairs, drift):
    """The VRW block at row ``vel``, the sensor-error blocks and the land-vehicle blocks (mounting, odometer
    scale: random walks) of ``Q_c`` (n, n), in place."""
    for k in range(3):
        Qc[vel + k, vel + k] = drift[MD_Q_VRW]
        Qc[index[IX_BG] + k, index[IX_BG] + k] = drift[MD_Q_BG]
        Qc[index[IX_BA] + k, index[IX_BA] + k] = drift[MD_Q_BA]
        if index[IX_SG] >= 0:
            Qc[index[IX_SG] + k, index[IX_SG] + k] = drift[MD_Q_SG]
        if index[IX_SA] >= 0:
            Qc[index[IX_SA] + k, index[IX_SA] + k] = drift[MD_Q_SA]
    if index[IX_MG] >= 0:
        for k in range(mg_pairs.shape[0]):
            Qc[index[IX_MG] + k, index[IX_MG] + k] = drift[MD_Q_MG]
    if index[IX_MA] >= 0:
        for k in range(ma_pairs.shape[0]):
            Qc[index[IX_MA] + k, index[IX_MA] + k] = drift[MD_Q_MA]
    if index[IX_MOUNT] >= 0:
        for k in range(2):
            Qc[index[IX_MOUNT] + k, index[IX_MOUNT] + k] = drift[MD_Q_MOUNT]
    if index[IX_ODO] >= 0:
        Qc[index[IX_ODO], index[IX_ODO]] = drift[MD_Q_ODO]


# --------------------------------------------------------------------------------------------------
# the compensation in force (closed loop)

#: compensation components in the order of :meth:`Compensation.vector` (misalignments in MISALIGN_PAIRS order),
#: then the land-vehicle estimates: the mounting corrections [rad], the odometer scale-factor error and the
#: correction of the lever arm to the vehicle reference point [m, IMU axes]
COMP_NAMES = tuple([f"gyro_bias_{a}" for a in "xyz"] + [f"accel_bias_{a}" for a in "xyz"]
                   + [f"gyro_scale_{a}" for a in "xyz"] + [f"accel_scale_{a}" for a in "xyz"]
                   + [f"gyro_misalign_{m}" for m in MISALIGN_NAMES] + [f"accel_misalign_{m}" for m in MISALIGN_NAMES]
                   + ["mount_pitch", "mount_yaw", "odometer_scale"]
                   + [f"ref_lever_{a}" for a in "xyz"])


_MIS_ROW = np.array([i for i, _ in MISALIGN_PAIRS], np.int64)  # MISALIGN_PAIRS as index arrays (vector)
_MIS_COL = np.array([j for _, j in MISALIGN_PAIRS], np.int64)


@dataclass
class Compensation:
    """The sensor errors compensated so far (SI): biases ``b_g`` [rad/s], ``b_a`` [m/s^2] (3,) and the
    scale/misalignment matrices ``E_g``, ``E_a`` (3, 3) of ``raw = (I + E) u + b``; the land-vehicle
    estimates: ``mount`` (2,) [rad], the mounting correction (pitch, yaw about the vehicle's y, z axes) of
    the recorded ``R_vb`` (:meth:`R_vb`), and ``odo_scale``, the odometer scale-factor error
    (``speed = (1 + odo_scale) v_ref``), and ``ref_lever`` (3,) [m], the correction added to the recorded lever
    arm from the IMU origin to the vehicle reference point (IMU axes; :meth:`lever_b`)."""

    b_g: np.ndarray = field(default_factory=lambda: np.zeros(3))
    b_a: np.ndarray = field(default_factory=lambda: np.zeros(3))
    E_g: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    E_a: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    mount: np.ndarray = field(default_factory=lambda: np.zeros(2))
    odo_scale: float = 0.0
    ref_lever: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def copy(self) -> "Compensation":
        return replace(self, b_g=self.b_g.copy(), b_a=self.b_a.copy(), E_g=self.E_g.copy(), E_a=self.E_a.copy(),
                       mount=self.mount.copy(), ref_lever=self.ref_lever.copy())

    def R_vb(self, R_vb_recorded: np.ndarray) -> np.ndarray:
        """The estimated IMU-to-vehicle rotation ``Exp([0, pitch, yaw]) R_vb_recorded`` (3, 3)."""
        return mounted_R_vb(np.asarray(R_vb_recorded, float), float(self.mount[0]), float(self.mount[1]))

    def lever_b(self, lever_recorded_b: np.ndarray) -> np.ndarray:
        """The estimated lever arm to the vehicle reference point: the recorded one plus ``ref_lever`` (3,) [m]."""
        return np.asarray(lever_recorded_b, float) + self.ref_lever

    def inverses(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A_g, A_a) = ((I + E_g)^-1, (I + E_a)^-1)`` (3, 3) for the kernels (:func:`inverse_3x3`)."""
        return inverse_3x3(self.E_g), inverse_3x3(self.E_a)

    def vector(self) -> np.ndarray:
        """bg(3), ba(3), sg(3), sa(3), mg(6), ma(6), mount(2), odometer scale(1), reference lever(3) in SI
        (:data:`COMP_NAMES`)."""
        E_g, E_a = self.E_g, self.E_a
        return np.concatenate((self.b_g, self.b_a, E_g.diagonal(), E_a.diagonal(), E_g[_MIS_ROW, _MIS_COL],
                               E_a[_MIS_ROW, _MIS_COL], self.mount, (self.odo_scale,), self.ref_lever))

    def inject(self, dx: np.ndarray, lay: StateLayout, index: np.ndarray | None = None) -> None:
        """Add the residual sensor errors of a correction ``dx`` (n,) in layout ``lay`` (``index``: its
        :func:`layout_index`, when the caller holds it); compiled (:func:`inject_compensation`; new arrays, as
        :meth:`inject_reference`)."""
        index = layout_index(lay) if index is None else index
        (self.b_g, self.b_a, self.E_g, self.E_a, self.mount, self.ref_lever,
         self.odo_scale) = inject_compensation(dx, self.b_g, self.b_a, self.E_g, self.E_a, self.mount,
                                               self.ref_lever, float(self.odo_scale), index, lay.mg_pairs,
                                               lay.ma_pairs, lay.start("lever"))

    def inject_reference(self, dx: np.ndarray, lay: StateLayout) -> None:
        """:meth:`inject` in numpy (the reference of the kernel)."""
        self.b_g = self.b_g + dx[lay["bg"]]
        self.b_a = self.b_a + dx[lay["ba"]]
        if lay.has("sg"):
            self.E_g = self.E_g + np.diag(dx[lay["sg"]])
            self.E_a = self.E_a + np.diag(dx[lay["sa"]])
        for block, E, pairs in (("mg", self.E_g, lay.mg_pairs), ("ma", self.E_a, lay.ma_pairs)):
            if lay.has(block):
                for (i, j), value in zip(pairs, dx[lay[block]]):
                    E[i, j] += value
        if lay.has("mount"):
            self.mount = self.mount + dx[lay["mount"]]
        if lay.has("odo"):
            self.odo_scale = float(self.odo_scale + dx[lay["odo"]][0])
        if lay.has("lever"):
            self.ref_lever = self.ref_lever + dx[lay["lever"]]


def inverse_3x3(E: np.ndarray) -> np.ndarray:
    """``(I + E)^-1`` (3, 3) by the adjugate over the determinant, in Python floats.

    The forward filter needs both triads' inverse before every propagation chunk (at every aiding epoch):
    ``numpy.linalg.inv`` spent 7-8 % of the forward filter there (its per-call machinery, measured with
    py-spy on the 1200 s demo calibration drive); this is a few microseconds.  For the small scale and
    misalignment errors ``E`` of an IMU it agrees with LAPACK's inverse to a few ulps
    (tests/test_filter_sensors.py); a singular ``I + E`` gives non-finite elements."""
    (a, b, c), (d, e, f), (g, h, i) = E.tolist()
    a, e, i = a + 1.0, e + 1.0, i + 1.0
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g  # cofactors of the first row
    det = a * A + b * B + c * C
    r = 1.0 / det if det != 0.0 else math.inf
    return np.array([[A * r, (c * h - b * i) * r, (b * f - c * e) * r],
                     [B * r, (a * i - c * g) * r, (c * d - a * f) * r],
                     [C * r, (b * g - a * h) * r, (a * e - b * d) * r]])


@njit(cache=True)
def inject_compensation(dx, b_g, b_a, E_g, E_a, mount, ref_lever, odo_scale, index, mg_pairs, ma_pairs, i_lever):
    """:meth:`Compensation.inject` compiled: the compensation plus the sensor blocks of ``dx``, as new arrays
    ``(b_g, b_a, E_g, E_a, mount, ref_lever, odo_scale)`` (``index``: :func:`layout_index`; ``i_lever`` the
    lever block's first index or -1).  Element by element the reference's additions (the whole scale matrix
    plus a diagonal one, then the misalignments), so the same bits."""
    ig, ia = index[IX_BG], index[IX_BA]
    b_g_new, b_a_new = np.empty(3), np.empty(3)
    for k in range(3):
        b_g_new[k] = b_g[k] + dx[ig + k]
        b_a_new[k] = b_a[k] + dx[ia + k]
    E_g_new, E_a_new = E_g.copy(), E_a.copy()
    isg, isa = index[IX_SG], index[IX_SA]
    if isg >= 0:
        for r in range(3):
            for c in range(3):
                E_g_new[r, c] = E_g[r, c] + (dx[isg + r] if r == c else 0.0)
                E_a_new[r, c] = E_a[r, c] + (dx[isa + r] if r == c else 0.0)
    if index[IX_MG] >= 0:
        for k in range(mg_pairs.shape[0]):
            E_g_new[mg_pairs[k, 0], mg_pairs[k, 1]] += dx[index[IX_MG] + k]
    if index[IX_MA] >= 0:
        for k in range(ma_pairs.shape[0]):
            E_a_new[ma_pairs[k, 0], ma_pairs[k, 1]] += dx[index[IX_MA] + k]
    mount_new = mount.copy()
    if index[IX_MOUNT] >= 0:
        for k in range(2):
            mount_new[k] = mount[k] + dx[index[IX_MOUNT] + k]
    odo = odo_scale
    if index[IX_ODO] >= 0:
        odo = odo_scale + dx[index[IX_ODO]]
    lever_new = ref_lever.copy()
    if i_lever >= 0:
        for k in range(3):
            lever_new[k] = ref_lever[k] + dx[i_lever + k]
    return b_g_new, b_a_new, E_g_new, E_a_new, mount_new, lever_new, odo


def sensor_prior_sd(lay: StateLayout, prior: PriorSettings, cal: Calibration, mount_sd_rad: float = 0.0,
                    odometer_scale_sd: float = 0.0, ref_lever_sd_m: float = 0.0) -> np.ndarray:
    """Initial sigma (n,) of the sensor blocks of ``lay`` (SI; the navigation part zero): the
    calibration file's sigmas where present and ``prior.use_calibration_sd``, else the configuration's;
    the land-vehicle blocks (where ``lay`` has them) ``mount_sd_rad``, ``odometer_scale_sd`` and ``ref_lever_sd_m``."""
    use = prior.use_calibration_sd and bool(cal.sd)

    def pick(name: str, default: float, to_si: float) -> float:
        if use and name in cal.sd:
            return float(cal.sd[name]) * to_si
        return default

    sd = np.zeros(lay.size)
    for a, ax in enumerate("xyz"):
        sd[lay["bg"].start + a] = pick(f"gyro_bias_{ax}_dph", prior.gyro_bias_sd_rps, DPH_TO_RPS)
        sd[lay["ba"].start + a] = pick(f"accel_bias_{ax}_mg", prior.accel_bias_sd_mps2, MG_TO_MPS2)
        if lay.has("sg"):
            sd[lay["sg"].start + a] = pick(f"gyro_scale_{ax}_ppm", prior.gyro_scale_sd, PPM_TO_UNIT)
            sd[lay["sa"].start + a] = pick(f"accel_scale_{ax}_ppm", prior.accel_scale_sd, PPM_TO_UNIT)
    for block, triad, names in (("mg", "gyro", lay.mg_names), ("ma", "accel", lay.ma_names)):
        if lay.has(block):
            default = prior.gyro_misalign_sd_rad if triad == "gyro" else prior.accel_misalign_sd_rad
            for k, name in enumerate(names):
                sd[lay[block].start + k] = pick(f"{triad}_misalign_{name}_arcsec", default, ARCSEC_TO_RAD)
    if lay.has("mount"):
        sd[lay["mount"]] = mount_sd_rad
    if lay.has("odo"):
        sd[lay["odo"]] = odometer_scale_sd
    if lay.has("lever"):
        sd[lay["lever"]] = ref_lever_sd_m
    return sd
