"""Build the smoother's factor graph from a recording, prefiltered increments and initial values.

Variables (integer keys, so that gtsam's sorted key order is the chain order with the calibration
last, which the solver and the marginals rely on): per keyframe ``k`` a ``Pose3`` ``R_eb, p_e``
(key ``3k``), an ECEF velocity (``3k + 1``), a ``ConstantBias`` [acc; gyro] (``3k + 2``); one
calibration vector for the drive (key ``3 N``) when calibration states are selected.

Factors: the Earth-rotating IMU factor per interval, GNSS position and velocity (robust, lever
arm), zero velocity and known position during the stationary alignment, the bias process between
keyframes, priors on the first keyframe (gauge) and on the calibration (factory sigmas); for land
vehicles the non-holonomic and odometer factors, and zero velocity and zero rotation at every detected
standstill (:mod:`bins500_graph.smoother.land`).

References
----------
Forster, C. et al. (2017), IEEE Trans. Robotics 33(1) (the preintegrated IMU factor).
Dellaert, F., Kaess, M. (2017). Factor graphs for robot perception. Foundations and Trends in
Robotics 6(1-2), 1-139.
Groves, P. D. (2013), chapters 5 and 14 (ECEF navigation equations, loosely coupled integration).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation, Slerp

import gtsam

from bins500_graph.calibration.model import Calibration
from bins500_graph.config.smoother import BiasProcessSettings, SmootherSettings
from bins500_graph.base.earth import OMEGA_IE, gravitation_n, gravity_normal
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import (DTHETA_COLUMNS, DV_COLUMNS, GNSS_POS_SD_COLUMNS, GNSS_VEL_SD_COLUMNS,
                                     NAV_COLUMNS, Recording, check_columns)
from bins500_graph.prefilter.gaps import GAP_ACCEL_MPS2, GAP_RATE_RPS
from bins500_graph.prefilter.stage import CleanImu
from bins500_graph.prefilter.velocity_window import vel_window_s, velocity_window_offset
from bins500_graph.smoother.batch import FactorBatch
from bins500_graph.smoother.calibration_state import CalibrationState
from bins500_graph.smoother.factors.bias_factor import bias_process, make_bias_factor
from bins500_graph.smoother.factors.calibration_prior import make_bias_prior, make_calibration_prior
from bins500_graph.smoother.factors.gnss_position_factor import make_gnss_position_factor
from bins500_graph.smoother.factors.gnss_velocity_factor import make_gnss_velocity_factor
from bins500_graph.smoother.factors.imu_factor import ImuFactorData, make_imu_factor
from bins500_graph.smoother.land import add_land_factors
from bins500_graph.smoother.factors.zero_velocity_factor import (make_known_position_factor,
                                                                 make_zero_rotation_factor,
                                                                 make_zero_velocity_factor)
from bins500_graph.smoother.preintegration import Preintegrated, preintegrate
from bins500_graph.base.transform import R_en, cross3, ecef_to_lla, lla_to_ecef, rpy_to_R
from bins500_graph.base.units import DEG_TO_RAD, DPH_TO_RPS, MG_TO_MPS2

log = logging.getLogger(__name__)

INITIAL_COLUMNS = NAV_COLUMNS
GYRO_BIAS_COLUMNS = ("gyro_bias_x", "gyro_bias_y", "gyro_bias_z")  # [rad/s]
ACCEL_BIAS_COLUMNS = ("accel_bias_x", "accel_bias_y", "accel_bias_z")  # [m/s^2]
KEYS_PER_KEYFRAME = 3
# factor types, the names of the whitened-residual tables
FACTOR_TYPES = ("imu", "gnss_position", "gnss_velocity", "zero_velocity", "zero_rotation", "known_position", "bias",
                "prior", "nhc", "odometer")


def pose_key(k: int) -> int:
    return KEYS_PER_KEYFRAME * int(k)


def vel_key(k: int) -> int:
    return KEYS_PER_KEYFRAME * int(k) + 1


def bias_key(k: int) -> int:
    return KEYS_PER_KEYFRAME * int(k) + 2


# ------------------------------------------------------------------------------------------------
# the bias process


def bias_process_arrays(bias: BiasProcessSettings) -> tuple[np.ndarray, np.ndarray]:
    """Correlation times ``tau_s`` (6,) [s] (inf: random walk) and densities (6,) [unit/sqrt(s)] of the bias
    process in GTSAM's bias order [acc; gyro]."""
    tau_s = np.array([bias.accel_tau_s] * 3 + [bias.gyro_tau_s] * 3)
    density = np.array([bias.accel_diffusion_mps2_per_rts] * 3 + [bias.gyro_diffusion_rps_per_rts] * 3)
    return tau_s, density


def bias_phi_sd(bias: BiasProcessSettings, T: float):
    """``(phi, sd)`` (6,) [acc; gyro] of the bias process over ``T`` [s] (GM: sd_ss from the driving noise)."""
    tau_s, density = bias_process_arrays(bias)
    # Gauss-Markov: steady-state sigma from the driving-noise density q: sd_ss^2 = q tau / 2
    sd_ss = np.where(np.isfinite(tau_s), density * np.sqrt(0.5 * np.where(np.isfinite(tau_s), tau_s, 0.0)), 0.0)
    return bias_process(T, tau_s, sd_ss, density)


# ------------------------------------------------------------------------------------------------
# the built graph


@dataclass
class SmootherGraph:
    """The graph, its initial values and what is needed to read the solution back.

    Attributes
    ----------
    graph : gtsam.NonlinearFactorGraph
    values : gtsam.Values  initial values
    t_kf : (N,) ndarray  [s] keyframe times (IMU sample boundaries)
    factor_types : list of str  type of each factor in graph order
    calib_key : int or None
    calib_state : CalibrationState  the calibration variable's parameters (``calib_key``'s layout)
    settings : SmootherSettings
    info : dict  counts and choices
    batch : FactorBatch  the IMU and GNSS factors as arrays (:mod:`bins500_graph.smoother.batch`)
    """

    graph: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    t_kf: np.ndarray
    factor_types: list[str]
    calib_key: int | None
    calib_state: CalibrationState
    settings: SmootherSettings
    gnss_times: dict[str, np.ndarray]
    info: dict[str, Any]
    keepalive: list[Any] = field(default_factory=list)  # the factors, in graph order
    batch: FactorBatch | None = None

    @property
    def n_keyframes(self) -> int:
        return len(self.t_kf)


def _imu_arrays(imu: pd.DataFrame):
    check_columns(imu, ("dt",) + DTHETA_COLUMNS + DV_COLUMNS, "IMU")
    t = imu.index.to_numpy(dtype=float)
    dt = imu["dt"].to_numpy(dtype=float)
    dth = imu[list(DTHETA_COLUMNS)].to_numpy(dtype=float)
    dv = imu[list(DV_COLUMNS)].to_numpy(dtype=float)
    if len(t) < 2:
        raise Bins500Error("IMU table has fewer than two samples; nothing to smooth")
    if not (np.all(np.isfinite(dth)) and np.all(np.isfinite(dv)) and np.all(dt > 0)):
        raise Bins500Error("IMU table has non-finite increments or non-positive dt (run the prefilter first)")
    return t, dt, dth, dv


#: a regular keyframe closer than this fraction of the interval to a GNSS-epoch keyframe is left out
MIN_KEYFRAME_GAP = 0.25


def _keyframe_indices(boundaries: np.ndarray, interval: float, extra_t: np.ndarray) -> np.ndarray:
    """Boundary indices of the keyframes: regular spacing plus ``extra_t``, snapped, unique.

    A regular keyframe within ``MIN_KEYFRAME_GAP * interval`` of one of ``extra_t`` (the GNSS epochs) is left
    out, the first one excepted: an IMU factor over a few milliseconds has a covariance so small that any
    inconsistency of the initial values makes its error enormous and the system ill-conditioned (the rtklib
    drive imported with its measured IMU time offset had 4 Hz fixes 10 ms from the 0.2 s grid: an initial error
    of 5e14 from one 10 ms factor, LM stuck at 9 times the minimum, marginals not positive definite)."""
    t0, t1 = boundaries[0], boundaries[-1]
    n_reg = int(np.floor((t1 - t0) / interval + 1e-9)) if interval > 0 else 0
    regular = t0 + interval * np.arange(n_reg + 1)
    if len(extra_t) and len(regular) > 1:
        e = np.sort(np.asarray(extra_t, float))
        j = np.clip(np.searchsorted(e, regular), 1, max(len(e) - 1, 1))
        gap = np.minimum(np.abs(regular - e[j - 1]), np.abs(regular - e[np.minimum(j, len(e) - 1)]))
        keep = gap >= MIN_KEYFRAME_GAP * interval
        keep[0] = True
        regular = regular[keep]
    want = np.concatenate([regular, extra_t, [t1]])
    want = want[(want >= t0) & (want <= t1)]
    idx = np.searchsorted(boundaries, want)
    idx = np.clip(idx, 1, len(boundaries) - 1)
    # nearest boundary
    left = boundaries[idx - 1]
    right = boundaries[idx]
    idx = np.where(np.abs(want - left) <= np.abs(right - want), idx - 1, idx)
    return np.unique(idx)


def _interp_initial(initial: pd.DataFrame, t_kf: np.ndarray):
    """Initial (R_eb, p_e, v_e, bias[acc; gyro]) at the keyframe times (linear; slerp for attitude)."""
    check_columns(initial, INITIAL_COLUMNS, "initial trajectory")
    ti = initial.index.to_numpy(dtype=float)
    if len(ti) < 2:
        raise Bins500Error("initial trajectory has fewer than two rows")
    tq = np.clip(t_kf, ti[0], ti[-1])
    col = {c: np.interp(tq, ti, initial[c].to_numpy(dtype=float)) for c in INITIAL_COLUMNS if c != "heading"}
    R_nb = rpy_to_R(initial["roll"].to_numpy(float), initial["pitch"].to_numpy(float),
                    initial["heading"].to_numpy(float))
    lat0, lon0 = initial["lat"].to_numpy(float), initial["lon"].to_numpy(float)
    R_eb_src = np.einsum("kij,kjl->kil", R_en(lat0, lon0), R_nb)
    slerp = Slerp(ti, Rotation.from_matrix(R_eb_src))
    R_eb = slerp(tq).as_matrix()
    p_e = lla_to_ecef(col["lat"], col["lon"], col["h"])
    vel_n = np.stack([col["vel_n"], col["vel_e"], col["vel_d"]], axis=1)
    v_e = np.einsum("kij,kj->ki", R_en(col["lat"], col["lon"]), vel_n)
    bias = np.zeros((len(t_kf), 6))
    for cols, sl in ((ACCEL_BIAS_COLUMNS, slice(0, 3)), (GYRO_BIAS_COLUMNS, slice(3, 6))):
        if all(c in initial.columns for c in cols):
            for a, c in enumerate(cols):
                bias[:, sl.start + a] = np.interp(tq, ti, initial[c].to_numpy(dtype=float))
    bias = np.nan_to_num(bias)
    return R_eb, p_e, v_e, bias


def gravitation_e(p_e: np.ndarray) -> np.ndarray:
    """Gravitational vector (mass attraction only) [m/s^2] in ECEF at ECEF points (k, 3)."""
    lat, lon, h = ecef_to_lla(p_e)
    g_north, g_down = gravitation_n(lat, h)
    g_n = np.stack([g_north, np.zeros_like(g_north), g_down], axis=-1)
    return np.einsum("kij,kj->ki", R_en(lat, lon), g_n)


def _robust(noise: gtsam.noiseModel.Base, kernel: str, threshold: float) -> gtsam.noiseModel.Base:
    if kernel == "huber":
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(threshold), noise)
    if kernel == "cauchy":
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(threshold), noise)
    return noise


def _gap_covariance(t: np.ndarray, gaps: tuple[np.ndarray, np.ndarray], kf_idx: np.ndarray,
                    speed_kf: np.ndarray) -> dict[int, np.ndarray]:
    """Extra covariance (9, 9) of the IMU factors whose interval holds an IMU gap, by interval index.

    Mirrors the forward filter (:func:`bins500_graph.prefilter.gaps.gap_nav_sd`): a gap of
    ``T`` unmeasured seconds (time stamps jumping beyond the sample's ``dt``) leaves the motion over
    ``T`` out of the preintegrated deltas: rotation ``w T``, velocity ``a T`` and position
    ``|v| T + a T^2 / 2 + a T t_rest`` (``t_rest``: the rest of the interval after the gap, over which
    the velocity error runs into position), in the factor's [rot, pos, vel] order.  ``gaps``: the
    increments' gaps (:meth:`~bins500_graph.prefilter.stage.CleanImu.gaps`).
    """
    gap_idx, gap_s = gaps
    out: dict[int, np.ndarray] = {}
    if len(gap_idx) == 0:
        return out
    # sample i belongs to interval q when kf_idx[q] <= i < kf_idx[q + 1] (boundaries offset by one)
    q_of = np.searchsorted(kf_idx, gap_idx + 1, side="left") - 1
    for q, i, g in zip(q_of, gap_idx, gap_s):
        if q < 0 or q >= len(kf_idx) - 1:
            continue
        t_rest = max(float(t[min(kf_idx[q + 1] - 1, len(t) - 1)] - t[i]), 0.0)
        sd_pos = float(speed_kf[q]) * g + 0.5 * GAP_ACCEL_MPS2 * g ** 2 + GAP_ACCEL_MPS2 * g * t_rest
        sd = np.r_[[GAP_RATE_RPS * g] * 3, [sd_pos] * 3, [GAP_ACCEL_MPS2 * g] * 3]
        out[int(q)] = out.get(int(q), 0.0) + np.diag(sd ** 2)
    if out:
        log.info("smoother: %d IMU factor(s) widened for IMU gaps (%.3f s longest)", len(out), float(gap_s.max()))
    return out


@dataclass(frozen=True)
class KeyframeIntegrals:
    """The part of a drive's graph that needs no initial trajectory: the keyframes (boundary indices) and the
    increments preintegrated between them.  ``calibrate`` computes it beside the forward filter
    (:func:`keyframe_integrals` in a thread; the kernel releases the GIL) and hands it to :func:`build_graph`."""

    kf_idx: np.ndarray
    pre: Preintegrated
    inputs: tuple = ()  # :func:`_preintegration_inputs` of the settings it was computed with


def _preintegration_inputs(settings: SmootherSettings) -> tuple:
    """What of the settings the preintegration depends on (besides the keyframes)."""
    return (settings.calibration_states, tuple(settings.calibration_custom), float(settings.noise.gyro_arw_rad_rts),
            float(settings.noise.accel_vrw_mps_rts), bool(settings.compensate_rotation))


def _keyframes(gnss: pd.DataFrame, boundaries: np.ndarray, settings: SmootherSettings) -> np.ndarray:
    """Keyframe boundary indices: the regular grid and every GNSS epoch the recording has, masked ones included
    (the outage protocol compares the smoothed solution with the cut-out fixes at those epochs)."""
    if settings.keyframes_at_gnss and len(gnss):
        t_all = gnss.index.to_numpy(float)
        extra = t_all[(t_all >= boundaries[0]) & (t_all <= boundaries[-1])]
    else:
        extra = np.zeros(0)
    return _keyframe_indices(boundaries, settings.keyframe_interval_s, extra)


def _preintegrate_keyframes(dt, dth, dv, kf_idx, settings: SmootherSettings) -> Preintegrated:
    cs = CalibrationState.select(settings.calibration_states, settings.calibration_custom)
    return preintegrate(dt, dth, dv, kf_idx, cal_triad=cs.triad, cal_row=cs.row, cal_col=cs.col,
                        gyro_arw_rad_rts=settings.noise.gyro_arw_rad_rts,
                        accel_vrw_mps_rts=settings.noise.accel_vrw_mps_rts,
                        compensate_rotation=settings.compensate_rotation)


def keyframe_integrals(rec: Recording, imu: CleanImu, settings: SmootherSettings) -> KeyframeIntegrals:
    """:class:`KeyframeIntegrals` of a drive (what :func:`build_graph` would compute for them)."""
    t, dt, dth, dv = _imu_arrays(imu.imu)
    kf_idx = _keyframes(rec.gnss, np.concatenate([[t[0] - dt[0]], t]), settings)
    return KeyframeIntegrals(kf_idx, _preintegrate_keyframes(dt, dth, dv, kf_idx, settings),
                             _preintegration_inputs(settings))


def build_graph(rec: Recording, imu: CleanImu, initial: pd.DataFrame, settings: SmootherSettings,
                calibration: Calibration, *, gnss_mask: np.ndarray | None = None,
                integrals: KeyframeIntegrals | None = None) -> SmootherGraph:
    """The factor graph and initial values of one drive.

    Parameters
    ----------
    rec : Recording  (GNSS, metadata: lever arm, alignment cyclogram)
    imu : CleanImu  the prefilter stage's output (calibrated increments, :data:`~bins500_graph.base.tables.IMU_COLUMNS`)
    initial : DataFrame  index ``t_s``; :data:`INITIAL_COLUMNS` (+ optional bias columns) [SI]
    settings : SmootherSettings
    calibration : Calibration  the one the prefilter applied (its sigmas are the priors)
    gnss_mask : (n_gnss,) bool ndarray, optional  False = fix removed (outage protocol)
    integrals : KeyframeIntegrals, optional  :func:`keyframe_integrals` of this drive and settings, computed
        beforehand (used when its keyframes and the settings it depends on are the ones here)
    """
    t, dt, dth, dv = _imu_arrays(imu.imu)
    boundaries = np.concatenate([[t[0] - dt[0]], t])

    # GNSS fixes in use
    gnss = rec.gnss
    g_cfg = settings.gnss
    use = np.ones(len(gnss), dtype=bool)
    if gnss_mask is not None:
        gnss_mask = np.asarray(gnss_mask, dtype=bool)
        if gnss_mask.shape != (len(gnss),):
            raise Bins500Error(f"gnss_mask has shape {gnss_mask.shape}, expected ({len(gnss)},)")
        use &= gnss_mask
    if len(gnss):
        use &= gnss["fix"].to_numpy() >= g_cfg.min_fix
        use &= np.all(np.isfinite(gnss[["lat", "lon", "h"]].to_numpy(float)), axis=1)
        tg_all = gnss.index.to_numpy(float)
        use &= (tg_all >= boundaries[0]) & (tg_all <= boundaries[-1])
    gsel = gnss[use] if len(gnss) else gnss
    t_gnss = gsel.index.to_numpy(float) if len(gsel) else np.zeros(0)

    kf_idx = _keyframes(gnss, boundaries, settings)
    t_kf = boundaries[kf_idx]
    n_kf = len(t_kf)
    if n_kf < 2:
        raise Bins500Error("fewer than two keyframes: recording too short for the smoother")

    R_eb, p_e, v_e, bias0 = _interp_initial(initial, t_kf)
    cs = CalibrationState.select(settings.calibration_states, settings.calibration_custom)
    if (integrals is not None and np.array_equal(integrals.kf_idx, kf_idx)
            and integrals.inputs == _preintegration_inputs(settings)):
        pre = integrals.pre
    else:
        pre = _preintegrate_keyframes(dt, dth, dv, kf_idx, settings)
    g_mid = gravitation_e(0.5 * (p_e[:-1] + p_e[1:]))

    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    types: list[str] = []
    keep: list[Any] = []

    def add(factor, kind):
        graph.add(factor)
        types.append(kind)
        keep.append(factor)
        return len(keep) - 1

    batch = FactorBatch(n_kf, cs.size, settings.gnss.robust_kernel, float(settings.gnss.robust_threshold))

    for k in range(n_kf):
        values.insert(pose_key(k), gtsam.Pose3(gtsam.Rot3(R_eb[k]), p_e[k]))
        values.insert(vel_key(k), np.array(v_e[k]))
        values.insert(bias_key(k), gtsam.imuBias.ConstantBias(bias0[k, 0:3], bias0[k, 3:6]))
    calib_key = None
    if cs.size:
        calib_key = KEYS_PER_KEYFRAME * n_kf
        values.insert(calib_key, np.zeros(cs.size))

    # IMU factors (rotating-frame transition, calibration Jacobian)
    nz = settings.noise
    floor = np.diag(np.r_[[nz.integration_sd_floor_rad ** 2] * 3, [nz.integration_sd_floor_m ** 2] * 3,
                          [nz.integration_sd_floor_mps ** 2] * 3])
    gap_cov = _gap_covariance(t, imu.gaps(), kf_idx, np.linalg.norm(v_e, axis=1))
    for q in range(n_kf - 1):
        data = ImuFactorData(pre.delta_R[q], pre.delta_p[q], pre.delta_v[q], pre.jacobian[q], pre.dt[q],
                             g_mid[q], cs.size)
        keys = [pose_key(q), vel_key(q), pose_key(q + 1), vel_key(q + 1), bias_key(q)]
        if calib_key is not None:
            keys.append(calib_key)
        factor = make_imu_factor(keys, data, pre.covariance[q] + floor + gap_cov.get(q, 0.0))
        batch.add_imu(add(factor, "imu"), factor, q, data)

    # bias process
    for q in range(n_kf - 1):
        phi, sd = bias_phi_sd(settings.bias, float(pre.dt[q]))
        add(make_bias_factor(bias_key(q), bias_key(q + 1), phi, np.maximum(sd, 1e-15)), "bias")

    # priors: first keyframe (gauge), residual bias, calibration
    pr = settings.prior
    pose_sd = np.r_[[pr.initial_att_sd_rad] * 3, [pr.initial_pos_sd_m] * 3]
    add(gtsam.PriorFactorPose3(pose_key(0), gtsam.Pose3(gtsam.Rot3(R_eb[0]), p_e[0]),
                               gtsam.noiseModel.Diagonal.Sigmas(pose_sd)), "prior")
    add(gtsam.PriorFactorVector(vel_key(0), np.array(v_e[0]),
                                gtsam.noiseModel.Isotropic.Sigma(3, pr.initial_vel_sd_mps)), "prior")
    sd_g = np.array([calibration.sd.get(f"gyro_bias_{a}_dph", np.nan) for a in "xyz"]) * DPH_TO_RPS
    sd_a = np.array([calibration.sd.get(f"accel_bias_{a}_mg", np.nan) for a in "xyz"]) * MG_TO_MPS2
    sd_g = np.where(np.isfinite(sd_g) & (sd_g > 0), sd_g, pr.gyro_bias_sd_rps)
    sd_a = np.where(np.isfinite(sd_a) & (sd_a > 0), sd_a, pr.accel_bias_sd_mps2)
    add(make_bias_prior(bias_key(0), sd_a, sd_g), "prior")
    calib_prior_sd = np.zeros(0)
    if calib_key is not None:
        sd_c = cs.prior_sigmas(calibration, pr)
        calib_prior_sd = sd_c
        add(make_calibration_prior(calib_key, sd_c), "prior")

    # GNSS
    lever = np.asarray(rec.meta.installation.lever_imu_to_ant_b, float)
    n_pos = n_vel = 0
    gnss_pos_t: list[float] = []
    gnss_vel_t: list[float] = []
    if len(gsel):
        lat_g, lon_g, h_g = (gsel[c].to_numpy(float) for c in ("lat", "lon", "h"))
        pos_g = lla_to_ecef(lat_g, lon_g, h_g)
        Rg = R_en(lat_g, lon_g)
        sd_p = gsel[list(GNSS_POS_SD_COLUMNS)].to_numpy(float) * g_cfg.pos_sd_scale
        sd_p = np.where(np.isfinite(sd_p), np.maximum(sd_p, g_cfg.pos_sd_floor_m), 1.0)
        vel_gn = gsel[["vel_n", "vel_e", "vel_d"]].to_numpy(float)
        sd_v = gsel[list(GNSS_VEL_SD_COLUMNS)].to_numpy(float) * g_cfg.vel_sd_scale
        sd_v = np.where(np.isfinite(sd_v), np.maximum(sd_v, g_cfg.vel_sd_floor_mps), g_cfg.vel_sd_default_mps)
        # nearest keyframe to each epoch
        nxt = np.clip(np.searchsorted(t_kf, t_gnss), 0, n_kf - 1)
        prev = np.clip(nxt - 1, 0, n_kf - 1)
        kf_of = np.where(np.abs(t_kf[prev] - t_gnss) < np.abs(t_kf[nxt] - t_gnss), prev, nxt)
        half_w = max(1, int(round(0.5 * g_cfg.omega_window_s / imu.interval_s)))
        cum_th = np.concatenate([np.zeros((1, 3)), np.cumsum(dth, axis=0)])
        cum_dt = np.concatenate([[0.0], np.cumsum(dt)])
        epoch_of = np.flatnonzero(use)  # the rec.gnss row of each fix in use
        # a velocity that is a window mean, brought to its epoch with the IMU (prefilter.velocity_window; as the filter)
        window_s = vel_window_s(g_cfg.vel_window_s, rec.meta.installation)
        if window_s > 0.0:
            R_nb_g = np.einsum("kji,kjl->kil", Rg, R_eb[kf_of])  # R_ne R_eb at the epoch's keyframe
            vel_gn = vel_gn - velocity_window_offset(t, dt, dv, t_gnss, R_nb_g, gravity_normal(lat_g, h_g)[1],
                                                     window_s)
        for e in range(len(gsel)):
            k = int(kf_of[e])
            off = float(t_gnss[e] - t_kf[k])
            if abs(off) > 0.5 * settings.keyframe_interval_s + 1e-9 and not settings.keyframes_at_gnss:
                continue
            if g_cfg.use_position:
                cov = Rg[e] @ np.diag(sd_p[e] ** 2) @ Rg[e].T
                noise = _robust(gtsam.noiseModel.Gaussian.Covariance(cov), g_cfg.robust_kernel,
                                g_cfg.robust_threshold)
                # the epoch is snapped to the keyframe: move the fix by the initial velocity
                meas = pos_g[e] - v_e[k] * off
                factor = make_gnss_position_factor(pose_key(k), meas, lever, noise)
                batch.add_gnss("gnss_position", add(factor, "gnss_position"), factor, k, int(epoch_of[e]), meas, lever)
                gnss_pos_t.append(t_gnss[e])
                n_pos += 1
            if g_cfg.use_velocity and np.all(np.isfinite(vel_gn[e])):
                b = int(kf_idx[k])
                lo, hi = max(0, b - half_w), min(len(dt), b + half_w)
                omega_ib_b = (cum_th[hi] - cum_th[lo]) / (cum_dt[hi] - cum_dt[lo])
                omega_eb_b = omega_ib_b - R_eb[k].T @ np.array([0.0, 0.0, OMEGA_IE])
                cov = Rg[e] @ np.diag(sd_v[e] ** 2) @ Rg[e].T
                noise = _robust(gtsam.noiseModel.Gaussian.Covariance(cov), g_cfg.robust_kernel,
                                g_cfg.robust_threshold)
                meas = Rg[e] @ vel_gn[e]
                factor = make_gnss_velocity_factor(pose_key(k), vel_key(k), meas, lever, omega_eb_b, noise)
                batch.add_gnss("gnss_velocity", add(factor, "gnss_velocity"), factor, k, int(epoch_of[e]), meas,
                               cross3(omega_eb_b, lever))
                gnss_vel_t.append(t_gnss[e])
                n_vel += 1

    # stationary alignment: zero velocity, known position
    al = settings.alignment
    meta_al = rec.meta.alignment or {}
    fine_s = al.fine_s if al.fine_s is not None else meta_al.get("fine_s")
    n_zupt = 0
    n_zrot = 0
    known = False
    if fine_s is not None and fine_s > 0:
        t_fine_end = boundaries[0] + float(fine_s)
        stat = np.flatnonzero(t_kf <= t_fine_end + 1e-9)
        if al.zero_velocity:
            for k in stat:
                add(make_zero_velocity_factor(vel_key(k), al.zupt_sd_mps), "zero_velocity")
                n_zupt += 1
        if al.zero_rotation:
            for k0, k1 in zip(stat[:-1], stat[1:]):
                add(make_zero_rotation_factor(pose_key(k0), pose_key(k1), al.zero_rotation_sd_rad),
                    "zero_rotation")
                n_zrot += 1
        point = meta_al.get("point", meta_al)
        if al.known_position and len(stat):
            for keys_, scale in ((("lat", "lon", "h"), 1.0), (("lat_deg", "lon_deg", "h_m"), DEG_TO_RAD)):
                if all(point.get(kk) is not None for kk in keys_):
                    p_known = lla_to_ecef(float(point[keys_[0]]) * scale, float(point[keys_[1]]) * scale,
                                          float(point[keys_[2]]))
                    for k in stat:
                        add(make_known_position_factor(pose_key(k), p_known, al.alignment_point_sd_m),
                            "known_position")
                    known = True
                    break

    land_info = add_land_factors(add, rec, imu, initial, settings, t_kf, kf_idx, R_eb, v_e, fine_s, batch)
    n_zupt += land_info["n_zero_velocity"]
    n_zrot += land_info["n_zero_rotation"]

    info = {"n_keyframes": n_kf, "n_imu_samples": len(t), "n_gnss_position": n_pos, "n_gnss_velocity": n_vel,
            "n_zero_velocity": n_zupt, "n_zero_rotation": n_zrot, "land": land_info, "known_position": known, "n_factors": graph.size(),
            "calibration_parameters": list(cs.names), "keyframe_interval_s": settings.keyframe_interval_s,
            "gyro_arw_rad_rts": settings.noise.gyro_arw_rad_rts, "accel_vrw_mps_rts": settings.noise.accel_vrw_mps_rts,
            "bias_model": settings.bias.model, "calibration_prior_sd_si": calib_prior_sd.tolist()}
    log.info("smoother graph: %d keyframes, %d factors, %d GNSS positions, %d velocities, %d calibration states",
             n_kf, graph.size(), n_pos, n_vel, cs.size)
    return SmootherGraph(graph=graph, values=values, t_kf=t_kf, factor_types=types, calib_key=calib_key,
                         calib_state=cs, settings=settings,
                         gnss_times={"gnss_position": np.array(gnss_pos_t), "gnss_velocity": np.array(gnss_vel_t)},
                         info=info, keepalive=keep, batch=batch)
