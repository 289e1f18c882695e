"""The ``smoother`` section in SI (``bins500_graph/data/config/smoother.yaml``), converted once at load.

The file keeps human units in its keys (``gyro_bias_sd_dph``, ``gyro_scale_sd_ppm``,
``initial_att_sd_deg``, ``gyro_diffusion_dph_per_rth``); :meth:`SmootherSettings.from_config` converts
them here and nowhere else.  Every field names its SI unit (``_rps`` rad/s, ``_mps2`` m/s^2, ``_rad``,
``_s``, ``_rad_rts`` rad/sqrt(s), ``_per_rts`` per sqrt(s)); scale factors are dimensionless.

Two groups mirror the ``filter`` section where the smoother's keys say so: ``noise`` (null: the filter's
angle and velocity random walks) and ``bias_model: filter`` (the filter's drift model).  The smoother's own
layouts (the calibration variable, the GTSAM bias order [acc; gyro]) stay in :mod:`bins500_graph.smoother`
and are built there from these settings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from bins500_graph.base.units import (DEG_RTH_TO_RAD_RTS, DEG_TO_RAD, DPH_TO_RPS, MG_TO_MPS2, MPS_RTH_TO_MPS_RTS,
                                      RAD_TO_ARCSEC, UNIT_TO_PPM)
from bins500_graph.config.filter import NhcSettings, OdometerSettings, StandstillSettings
from bins500_graph.config.load import PROVENANCE_KEY, section_names, validate_config

__all__ = ["BiasProcessSettings", "CalibrationOutputSettings", "SmootherAlignmentSettings", "SmootherGnssSettings",
           "SmootherLandSettings", "SmootherNoiseSettings", "SmootherPriorSettings", "SmootherSettings",
           "SolverSettings"]

SECTION = "smoother"
RTH_TO_RTS = 1.0 / 60.0  # (unit)/sqrt(h) -> (unit)/sqrt(s)
S_PER_H = 3600.0


@dataclass(frozen=True)
class SmootherNoiseSettings:
    """IMU noise of the preintegrated factors.

    Attributes
    ----------
    gyro_arw_rad_rts : float  angle random walk [rad/sqrt(s)]
    accel_vrw_mps_rts : float  velocity random walk [(m/s)/sqrt(s)]
    integration_sd_floor_rad, integration_sd_floor_m, integration_sd_floor_mps : float  added to the
        preintegrated rotation [rad], position [m] and velocity [m/s] sigmas (regularisation)
    """

    gyro_arw_rad_rts: float
    accel_vrw_mps_rts: float
    integration_sd_floor_rad: float
    integration_sd_floor_m: float
    integration_sd_floor_mps: float


@dataclass(frozen=True)
class BiasProcessSettings:
    """The residual-bias process between keyframes, per triad (the three axes alike).

    Attributes
    ----------
    model : str  the ``bias_model`` key: ``near_constant``, ``filter``, ``gauss_markov``, ``random_walk``
    gyro_tau_s, accel_tau_s : float  Gauss-Markov correlation time [s]; ``inf``: random walk
    gyro_diffusion_rps_per_rts : float  random-walk density, or the Gauss-Markov driving noise
        [(rad/s)/sqrt(s)]
    accel_diffusion_mps2_per_rts : float  the same [(m/s^2)/sqrt(s)]
    """

    model: str
    gyro_tau_s: float
    accel_tau_s: float
    gyro_diffusion_rps_per_rts: float
    accel_diffusion_mps2_per_rts: float


@dataclass(frozen=True)
class SmootherPriorSettings:
    """Prior sigmas where the calibration file gives none, and the weak prior on the first keyframe.

    Attributes
    ----------
    gyro_bias_sd_rps : float  residual gyro bias [rad/s]
    accel_bias_sd_mps2 : float  residual accelerometer bias [m/s^2]
    gyro_scale_sd, accel_scale_sd : float  scale-factor corrections (dimensionless)
    gyro_misalign_sd_rad, accel_misalign_sd_rad : float  misalignment corrections [rad]
    initial_att_sd_rad, initial_pos_sd_m, initial_vel_sd_mps : float  first keyframe (gauge only)
    """

    gyro_bias_sd_rps: float
    accel_bias_sd_mps2: float
    gyro_scale_sd: float
    accel_scale_sd: float
    gyro_misalign_sd_rad: float
    accel_misalign_sd_rad: float
    initial_att_sd_rad: float
    initial_pos_sd_m: float
    initial_vel_sd_mps: float


@dataclass(frozen=True)
class SmootherGnssSettings:
    """GNSS position and velocity factors.

    Attributes
    ----------
    use_position, use_velocity : bool
    min_fix : int  lowest fix code used
    pos_sd_scale, vel_sd_scale : float  multiply the receiver's sigmas
    pos_sd_floor_m, vel_sd_floor_mps, vel_sd_default_mps : float  floors; velocity sigma where the receiver
        gives none
    robust_kernel : str  ``huber``, ``cauchy`` or ``none``
    robust_threshold : float  kernel threshold on the whitened residual
    omega_window_s : float  span of the increments averaged for the body rate at an epoch [s]
    vel_window_s : float or None  the receiver's velocity is the mean over this window about its epoch [s]
        (:mod:`bins500_graph.prefilter.velocity_window`); None: the installation's ``gnss_vel_window_s``
    """

    use_position: bool
    use_velocity: bool
    min_fix: int
    pos_sd_scale: float
    vel_sd_scale: float
    pos_sd_floor_m: float
    vel_sd_floor_mps: float
    vel_sd_default_mps: float
    robust_kernel: str
    robust_threshold: float
    omega_window_s: float
    vel_window_s: float | None = None


@dataclass(frozen=True)
class SmootherLandSettings:
    """The land-vehicle factors (``smoother.land``): switches here, the switch ``auto``, sigmas and gates of
    the forward filter's ``filter.nhc``, ``filter.odometer`` and ``filter.standstill`` (one description of the
    vehicle for both estimators).

    Attributes
    ----------
    nhc, odometer, standstill : bool  the non-holonomic factor at each moving keyframe, the odometer factor
        at each keyframe with a wheel speed, zero-velocity and zero-rotation factors at the keyframes of each
        detected standstill (where the forward filter's switch is on, or ``auto`` and the recording qualifies)
    zero_rotation_sd_rad : float  zero-rotation 1-sigma between standstill keyframes [rad per interval]
    filter_nhc, filter_odometer, filter_standstill : the filter's settings
    """

    nhc: bool
    odometer: bool
    standstill: bool
    zero_rotation_sd_rad: float
    filter_nhc: NhcSettings
    filter_odometer: OdometerSettings
    filter_standstill: StandstillSettings


@dataclass(frozen=True)
class SmootherAlignmentSettings:
    """Factors of the stationary alignment.

    Attributes
    ----------
    fine_s : float or None  end of the standstill from the start [s]; None: the recording's cyclogram
    zero_velocity : bool; zupt_sd_mps : float  zero-velocity factor per standstill keyframe [m/s]
    zero_rotation : bool; zero_rotation_sd_rad : float  no rotation relative to the Earth between standstill
        keyframes [rad per keyframe interval]
    known_position : bool; alignment_point_sd_m : float  known-position factor [m]
    """

    fine_s: float | None
    zero_velocity: bool
    zupt_sd_mps: float
    zero_rotation: bool
    zero_rotation_sd_rad: float
    known_position: bool
    alignment_point_sd_m: float


@dataclass(frozen=True)
class SolverSettings:
    """Levenberg-Marquardt iteration (:func:`bins500_graph.smoother.solver.levenberg_marquardt`)."""

    max_iterations: int
    lambda_initial: float
    lambda_factor: float
    lambda_max: float
    relative_error_tol: float
    absolute_error_tol: float
    step_tol: float


@dataclass(frozen=True)
class CalibrationOutputSettings:
    """The observability gate of ``bins500 calibrate`` and the in-run wander added to a refined bias sigma
    (:mod:`bins500_graph.calibration.observability`, ``docs/calibration-output.md``).

    Attributes
    ----------
    max_sd_ratio, max_abs_correlation, max_pair_correlation, max_prior_sigma : float  gate thresholds
    correlations_listed : int  strongest correlation partners named per parameter
    gyro_bias_instability_rps : float  in-run gyro bias instability (Gauss-Markov sigma) [rad/s]
    gyro_bias_instability_tau_s : float  its correlation time [s]
    accel_bias_instability_mps2 : float  [m/s^2]
    accel_bias_instability_tau_s : float  [s]
    gyro_bias_repeatability_rps, accel_bias_repeatability_mps2 : float or None
        run-to-run (turn-on) bias repeatability of the unit [rad/s, m/s^2]: the spread of a drive's
        constant bias about the unit's, beyond the drive mean of the in-run wander (joint calibration);
        None: the calibration file's (``Calibration.bias_repeatability``), 0 where it has none
    """

    max_sd_ratio: float
    max_abs_correlation: float
    max_pair_correlation: float
    max_prior_sigma: float
    correlations_listed: int
    gyro_bias_instability_rps: float
    gyro_bias_instability_tau_s: float
    accel_bias_instability_mps2: float
    accel_bias_instability_tau_s: float
    gyro_bias_repeatability_rps: float | None = None
    accel_bias_repeatability_mps2: float | None = None


@dataclass(frozen=True)
class SmootherSettings:
    """The smoother's configuration section in SI (see ``data/config/smoother.yaml``).

    Attributes
    ----------
    keyframe_interval_s : float  regular keyframe spacing [s]
    keyframes_at_gnss : bool  also a keyframe at every GNSS epoch
    compensate_rotation : bool  add 1/2 dtheta x dv to each velocity increment
    noise : SmootherNoiseSettings
    bias : BiasProcessSettings
    prior : SmootherPriorSettings
    calibration_states : str  preset of the calibration variable (``none``, ``scale``, ``misalign``,
        ``scale_misalign``, ``custom``)
    calibration_custom : tuple of str  parameter names of the ``custom`` preset
    gnss : SmootherGnssSettings
    alignment : SmootherAlignmentSettings
    solver : SolverSettings
    covariance : bool  marginal sigmas of the trajectory, biases and calibration
    calibration_output : CalibrationOutputSettings
    """

    keyframe_interval_s: float
    keyframes_at_gnss: bool
    compensate_rotation: bool
    noise: SmootherNoiseSettings
    bias: BiasProcessSettings
    prior: SmootherPriorSettings
    calibration_states: str
    calibration_custom: tuple[str, ...]
    gnss: SmootherGnssSettings
    alignment: SmootherAlignmentSettings
    solver: SolverSettings
    covariance: bool
    calibration_output: CalibrationOutputSettings
    land: SmootherLandSettings | None = None  # None: no land-vehicle factors

    @classmethod
    def from_config(cls, config: Mapping[str, Any] | None) -> "SmootherSettings":
        """From a full configuration (``{"smoother": ..., "filter": ...}``) or the section alone."""
        config = dict(config or {})
        sections = set(section_names()) | {PROVENANCE_KEY}
        if config and not set(config) <= sections:
            config = {SECTION: config}  # the smoother section alone
        cfg = validate_config(config, "smoother configuration")
        s = cfg[SECTION]
        flt = cfg.get("filter", {})
        return cls(keyframe_interval_s=float(s["keyframe_interval_s"]), keyframes_at_gnss=bool(s["keyframes_at_gnss"]),
                   compensate_rotation=bool(s["compensate_rotation"]), noise=_noise(s["noise"], flt),
                   bias=_bias_process(s["bias_model"], s["bias"], flt), prior=_prior(s["prior"]),
                   calibration_states=str(s["calibration_states"]),
                   calibration_custom=tuple(str(n) for n in s["calibration_custom"]),
                   gnss=SmootherGnssSettings(**s["gnss"]), alignment=SmootherAlignmentSettings(**s["alignment"]),
                   solver=SolverSettings(**s["solver"]), covariance=bool(s["covariance"]),
                   calibration_output=_calibration_output(s["calibration_output"]), land=_land(s["land"], flt))


def _land(land: Mapping[str, Any], flt: Mapping[str, Any]) -> SmootherLandSettings:
    return SmootherLandSettings(nhc=bool(land["nhc"]), odometer=bool(land["odometer"]),
                                standstill=bool(land["standstill"]),
                                zero_rotation_sd_rad=float(land["zero_rotation_sd_rad"]),
                                filter_nhc=NhcSettings.from_section(flt["nhc"]),
                                filter_odometer=OdometerSettings.from_section(flt["odometer"]),
                                filter_standstill=StandstillSettings.from_section(flt["standstill"]))


def _noise(noise: Mapping[str, Any], flt: Mapping[str, Any]) -> SmootherNoiseSettings:
    """Null random walks mirror the forward filter's (``filter.noise``)."""
    arw_dr = noise["gyro_arw_deg_rth"]
    vrw = noise["accel_vrw_mps_rth"]
    if arw_dr is None:
        arw_dr = flt.get("noise", {}).get("gyro_arw_deg_rth", 0.003)
    if vrw is None:
        vrw = flt.get("noise", {}).get("accel_vrw_mps_rth", 0.003)
    return SmootherNoiseSettings(gyro_arw_rad_rts=float(arw_dr) * DEG_RTH_TO_RAD_RTS,
                                 accel_vrw_mps_rts=float(vrw) * MPS_RTH_TO_MPS_RTS,
                                 integration_sd_floor_rad=noise["integration_sd_floor_rad"],
                                 integration_sd_floor_m=noise["integration_sd_floor_m"],
                                 integration_sd_floor_mps=noise["integration_sd_floor_mps"])


def _bias_process(model: str, b: Mapping[str, Any], flt: Mapping[str, Any]) -> BiasProcessSettings:
    """Correlation times and diffusions of the ``bias_model`` (``filter``: the forward filter's drift model,
    whose ``drift_model_scale`` multiplies the diffusions)."""
    if model == "filter":
        d = flt.get("drift_model", {})
        scale = float(d.get("drift_model_scale", 1.0))
        g_beta, a_beta = d.get("gyro_bias_drift_per_h", 0.0), d.get("accel_bias_drift_per_h", 0.0)
        g_q = scale * d.get("gyro_bias_diffusion_dph_per_rth", b["gyro_diffusion_dph_per_rth"])
        a_q = scale * d.get("accel_bias_diffusion_mg_per_rth", b["accel_diffusion_mg_per_rth"])
    elif model == "near_constant":
        g_beta = a_beta = 0.0
        g_q, a_q = b["near_constant_gyro_dph_per_rth"], b["near_constant_accel_mg_per_rth"]
    elif model == "random_walk":
        g_beta = a_beta = 0.0
        g_q, a_q = b["gyro_diffusion_dph_per_rth"], b["accel_diffusion_mg_per_rth"]
    else:  # gauss_markov
        g_beta, a_beta = b["gyro_drift_per_h"], b["accel_drift_per_h"]
        g_q, a_q = b["gyro_diffusion_dph_per_rth"], b["accel_diffusion_mg_per_rth"]
    return BiasProcessSettings(model=str(model), gyro_tau_s=math.inf if g_beta <= 0 else S_PER_H / g_beta,
                               accel_tau_s=math.inf if a_beta <= 0 else S_PER_H / a_beta,
                               gyro_diffusion_rps_per_rts=g_q * DPH_TO_RPS * RTH_TO_RTS,
                               accel_diffusion_mps2_per_rts=a_q * MG_TO_MPS2 * RTH_TO_RTS)


def _prior(p: Mapping[str, Any]) -> SmootherPriorSettings:
    # scale and misalignment: divided by the factors a calibration file's sigmas are divided by
    # (smoother.calibration_state), so a default prior equals a file's sigma of the same value bit for bit
    return SmootherPriorSettings(gyro_bias_sd_rps=p["gyro_bias_sd_dph"] * DPH_TO_RPS,
                                 accel_bias_sd_mps2=p["accel_bias_sd_mg"] * MG_TO_MPS2,
                                 gyro_scale_sd=float(p["gyro_scale_sd_ppm"]) / UNIT_TO_PPM,
                                 accel_scale_sd=float(p["accel_scale_sd_ppm"]) / UNIT_TO_PPM,
                                 gyro_misalign_sd_rad=float(p["gyro_misalign_sd_arcsec"]) / RAD_TO_ARCSEC,
                                 accel_misalign_sd_rad=float(p["accel_misalign_sd_arcsec"]) / RAD_TO_ARCSEC,
                                 initial_att_sd_rad=p["initial_att_sd_deg"] * DEG_TO_RAD,
                                 initial_pos_sd_m=p["initial_pos_sd_m"], initial_vel_sd_mps=p["initial_vel_sd_mps"])


def _calibration_output(co: Mapping[str, Any]) -> CalibrationOutputSettings:
    return CalibrationOutputSettings(
        max_sd_ratio=float(co["max_sd_ratio"]), max_abs_correlation=float(co["max_abs_correlation"]),
        max_pair_correlation=float(co["max_pair_correlation"]), max_prior_sigma=float(co["max_prior_sigma"]),
        correlations_listed=int(co["correlations_listed"]),
        gyro_bias_instability_rps=co["gyro_bias_instability_dph"] * DPH_TO_RPS,
        gyro_bias_instability_tau_s=float(co["gyro_bias_instability_tau_s"]),
        accel_bias_instability_mps2=co["accel_bias_instability_mg"] * MG_TO_MPS2,
        accel_bias_instability_tau_s=float(co["accel_bias_instability_tau_s"]),
        gyro_bias_repeatability_rps=(None if co["gyro_bias_repeatability_dph"] is None
                                     else float(co["gyro_bias_repeatability_dph"]) * DPH_TO_RPS),
        accel_bias_repeatability_mps2=(None if co["accel_bias_repeatability_mg"] is None
                                       else float(co["accel_bias_repeatability_mg"]) * MG_TO_MPS2))
