"""The ``filter`` configuration section in SI: frozen dataclasses built once at load.

The YAML keys (``bins500_graph/data/config/filter.yaml``) keep their human units (``_deg``,
``_dph``, ``_mg``, ``_ppm``, ``_arcsec``, ``_per_h``, ``_rth``); :meth:`FilterSettings.from_config`
converts each of them once, so the filter reads radians, seconds, metres and their powers and never
converts at the point of use.  Every field names its SI unit as the sibling sections do
(:mod:`bins500_graph.config.smoother`: ``_rad``, ``_rps`` rad/s, ``_mps2`` m/s^2, ``_rad_rts``
rad/sqrt(s), ``_per_rts`` per sqrt(s), ``_per_s``); scale factors and probabilities are dimensionless.
Loading validates the section against its defaults (unknown keys and wrong types refused).

One name per concept: ``error_model`` is the filter's error model (the YAML key ``filter.model``:
``phi`` or ``bins500-17``), ``drift`` the sensor-drift model (the YAML ``drift_model`` and ``noise``
sections as named SI coefficients; the filter packs them into its compiled kernels' vector itself,
:func:`bins500_graph.filter.sensors.drift_vector`).

This module is part of the low ``config`` layer: it imports nothing of the filter.

References
----------
Maybeck, P. S. (1979). Stochastic Models, Estimation and Control, vol. 1, section 4.11 (first-order
Gauss-Markov processes: ``beta = 1/tau``, driving-noise PSD ``q = 2 sigma^2 beta``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.units import (ARCSEC_TO_RAD, DEG_RTH_TO_RAD_RTS, DEG_TO_RAD, DPH_TO_RPS, MG_TO_MPS2,
                                      MPS_RTH_TO_MPS_RTS, PPM_TO_UNIT)
from bins500_graph.config.load import validate_config
from bins500_graph.config.strapdown import StrapdownSettings

__all__ = ["AlignmentSettings", "DriftModel", "FilterSettings", "GnssSettings", "InitTruthSettings", "NhcSettings",
           "OdometerSettings", "PriorSettings", "RobustSettings", "StandstillSettings", "filter_section", "switch"]

SECTION = "filter"
PER_H_TO_PER_S = 1.0 / 3600.0  # [1/h] -> [1/s]
RTH_TO_RTS = 1.0 / 60.0  # x / sqrt(h) -> x / sqrt(s)


def filter_section(config: Mapping[str, Any] | None) -> dict[str, Any]:
    """The ``filter`` section of a configuration (human units), validated and merged over the package
    defaults (unknown keys and wrong types refused, :func:`bins500_graph.config.load.validate_config`)."""
    section = (config or {}).get(SECTION) or {}
    return validate_config({SECTION: dict(section)}, "filter configuration")[SECTION]


@dataclass(frozen=True)
class AlignmentSettings:
    """``filter.alignment`` in SI."""

    coarse_s: float | None  # end of coarse alignment from the start [s]; None: the recording's metadata
    fine_s: float | None  # end of fine alignment from the start [s]; None: the recording's metadata
    min_static_fine_s: float  # shorter fine standstill: in-motion alignment [s]
    min_levelling_s: float  # shortest standstill used for levelling [s]
    standstill_speed_mps: float  # GNSS speed below this counts as standing still
    fine_update_interval_s: float  # step of the fine-alignment observations [s]
    zupt_sd_mps: float  # zero-velocity observation sigma
    alignment_point_sd_m: float  # known-position observation sigma
    earth_rate_observation: bool  # the paper's observation (1)
    earth_rate_noise_scale: float  # its sigma = scale * gyro ARW * sqrt(step)
    in_motion_min_speed_mps: float | None  # also faster than this [m/s]; None: the course sigma alone decides
    in_motion_course_sd_max_rad: float  # heading from the first GNSS course known to this sigma [rad]
    in_motion_heading_sd_rad: float  # land vehicle: heading minus course (sideslip, mounting yaw) sigma [rad]
    in_motion_heading_sd_free_rad: float  # other or unknown vehicles: heading minus course sigma [rad]
    in_motion_level_sd_rad: float  # tilt sigma after levelling on a short standstill [rad]
    no_standstill_level_window_s: float  # without a standstill: level on the mean specific force over this [s]
    no_standstill_level_sd_rad: float  # ... its tilt sigma where GNSS cannot tell the acceleration [rad]
    standstill_gyro_bias: bool  # in-motion: gyro bias from the standstill mean rate (MEMS, inconsistent prior)
    standstill_accel_bias: bool  # in-motion: vertical accelerometer error from |f| - g (inconsistent prior)
    coarse_att_sd_floor_rad: float  # lower bound of the coarse-alignment attitude sigma [rad]

    @classmethod
    def from_section(cls, a: Mapping[str, Any]) -> "AlignmentSettings":
        def opt(value):
            return None if value is None else float(value)

        return cls(coarse_s=opt(a["coarse_s"]), fine_s=opt(a["fine_s"]),
                   min_static_fine_s=float(a["min_static_fine_s"]), min_levelling_s=float(a["min_levelling_s"]),
                   standstill_speed_mps=float(a["standstill_speed_mps"]),
                   fine_update_interval_s=float(a["fine_update_interval_s"]), zupt_sd_mps=float(a["zupt_sd_mps"]),
                   alignment_point_sd_m=float(a["alignment_point_sd_m"]),
                   earth_rate_observation=bool(a["earth_rate_observation"]),
                   earth_rate_noise_scale=float(a["earth_rate_noise_scale"]),
                   in_motion_min_speed_mps=opt(a["in_motion_min_speed_mps"]),
                   in_motion_course_sd_max_rad=a["in_motion_course_sd_max_deg"] * DEG_TO_RAD,
                   in_motion_heading_sd_rad=a["in_motion_heading_sd_deg"] * DEG_TO_RAD,
                   in_motion_heading_sd_free_rad=a["in_motion_heading_sd_free_deg"] * DEG_TO_RAD,
                   in_motion_level_sd_rad=a["in_motion_level_sd_deg"] * DEG_TO_RAD,
                   no_standstill_level_window_s=float(a["no_standstill_level_window_s"]),
                   no_standstill_level_sd_rad=a["no_standstill_level_sd_deg"] * DEG_TO_RAD,
                   standstill_gyro_bias=bool(a["standstill_gyro_bias"]),
                   standstill_accel_bias=bool(a["standstill_accel_bias"]),
                   coarse_att_sd_floor_rad=a["coarse_att_sd_floor_deg"] * DEG_TO_RAD)


@dataclass(frozen=True)
class DriftModel:
    """Sensor noise and drift (``filter.noise`` and ``filter.drift_model``) as SI coefficients.

    The bias drift is first-order Gauss-Markov ``db/dt = -beta b + w`` (``beta = 0``: random walk);
    the ``*_diffusion_*`` fields are the densities ``sqrt(q)`` of the driving white noises (the file's
    diffusion coefficients; ``drift_model_scale`` multiplies every bias drift coefficient).
    """

    gyro_arw_rad_rts: float  # angle random walk [rad/sqrt(s)]
    accel_vrw_mps_rts: float  # velocity random walk [(m/s)/sqrt(s)]
    gyro_bias_beta_per_s: float  # Gauss-Markov coefficient 1/tau [1/s]
    accel_bias_beta_per_s: float  # [1/s]
    gyro_bias_diffusion_rps_per_rts: float  # [(rad/s)/sqrt(s)]
    accel_bias_diffusion_mps2_per_rts: float  # [(m/s^2)/sqrt(s)]
    scale_diffusion_per_rts: float  # scale-factor random walk, both triads [1/sqrt(s)]
    misalign_diffusion_rad_per_rts: float  # misalignment random walk, both triads [rad/sqrt(s)]

    @classmethod
    def from_sections(cls, noise: Mapping[str, Any], drift: Mapping[str, Any]) -> "DriftModel":
        scale = float(drift["drift_model_scale"])
        return cls(
            gyro_arw_rad_rts=noise["gyro_arw_deg_rth"] * DEG_RTH_TO_RAD_RTS,
            accel_vrw_mps_rts=noise["accel_vrw_mps_rth"] * MPS_RTH_TO_MPS_RTS,
            gyro_bias_beta_per_s=scale * drift["gyro_bias_drift_per_h"] * PER_H_TO_PER_S,
            accel_bias_beta_per_s=scale * drift["accel_bias_drift_per_h"] * PER_H_TO_PER_S,
            gyro_bias_diffusion_rps_per_rts=(scale * drift["gyro_bias_diffusion_dph_per_rth"] * DPH_TO_RPS
                                             * RTH_TO_RTS),
            accel_bias_diffusion_mps2_per_rts=(scale * drift["accel_bias_diffusion_mg_per_rth"] * MG_TO_MPS2
                                               * RTH_TO_RTS),
            scale_diffusion_per_rts=drift["scale_diffusion_ppm_per_rth"] * PPM_TO_UNIT * RTH_TO_RTS,
            misalign_diffusion_rad_per_rts=drift["misalign_diffusion_arcsec_per_rth"] * ARCSEC_TO_RAD * RTH_TO_RTS)


@dataclass(frozen=True)
class PriorSettings:
    """``filter.prior``: 1-sigma of the residual sensor errors at the start, SI."""

    use_calibration_sd: bool  # the calibration file's sigmas where it has them
    gyro_bias_sd_rps: float  # [rad/s]
    accel_bias_sd_mps2: float  # [m/s^2]
    gyro_scale_sd: float  # dimensionless
    accel_scale_sd: float  # dimensionless
    gyro_misalign_sd_rad: float
    accel_misalign_sd_rad: float

    @classmethod
    def from_section(cls, p: Mapping[str, Any]) -> "PriorSettings":
        return cls(use_calibration_sd=bool(p["use_calibration_sd"]),
                   gyro_bias_sd_rps=float(p["gyro_bias_sd_dph"]) * DPH_TO_RPS,
                   accel_bias_sd_mps2=float(p["accel_bias_sd_mg"]) * MG_TO_MPS2,
                   gyro_scale_sd=float(p["gyro_scale_sd_ppm"]) * PPM_TO_UNIT,
                   accel_scale_sd=float(p["accel_scale_sd_ppm"]) * PPM_TO_UNIT,
                   gyro_misalign_sd_rad=float(p["gyro_misalign_sd_arcsec"]) * ARCSEC_TO_RAD,
                   accel_misalign_sd_rad=float(p["accel_misalign_sd_arcsec"]) * ARCSEC_TO_RAD)


@dataclass(frozen=True)
class InitTruthSettings:
    """``filter.init_truth``: sigma of the navigation state started from truth."""

    pos_sd_m: float
    vel_sd_mps: float
    att_sd_rad: float

    @classmethod
    def from_section(cls, it: Mapping[str, Any]) -> "InitTruthSettings":
        return cls(pos_sd_m=float(it["pos_sd_m"]), vel_sd_mps=float(it["vel_sd_mps"]),
                   att_sd_rad=it["att_sd_deg"] * DEG_TO_RAD)


@dataclass(frozen=True)
class GnssSettings:
    """``filter.gnss``: which GNSS observations are used and their noise (already SI in the file)."""

    use_position: bool
    use_velocity: bool
    min_fix: int  # lowest fix code used (1 single, 2 dgnss, 3 rtk float, 4 fixed)
    pos_sd_scale: float  # multiplies the receiver's position sigma
    vel_sd_scale: float
    pos_sd_floor_m: float
    vel_sd_floor_mps: float
    vel_sd_default_mps: float | None  # where the receiver gives no velocity sigma; None: by fix type
    vel_window_s: float | None  # the velocity is the mean over this window [s] (prefilter.velocity_window); None: the installation's
    max_gap_s: float  # longer without a used GNSS update: mode ins_autonomous

    @classmethod
    def from_section(cls, g: Mapping[str, Any]) -> "GnssSettings":
        return cls(use_position=bool(g["use_position"]), use_velocity=bool(g["use_velocity"]),
                   min_fix=int(g["min_fix"]), pos_sd_scale=float(g["pos_sd_scale"]),
                   vel_sd_scale=float(g["vel_sd_scale"]), pos_sd_floor_m=float(g["pos_sd_floor_m"]),
                   vel_sd_floor_mps=float(g["vel_sd_floor_mps"]), vel_sd_default_mps=(None if g["vel_sd_default_mps"] is None
                                                     else float(g["vel_sd_default_mps"])),
                   vel_window_s=None if g.get("vel_window_s") is None else float(g["vel_window_s"]),
                   max_gap_s=float(g["max_gap_s"]))


@dataclass(frozen=True)
class RobustSettings:
    """``filter.robust``: chi-square gates, the consistency monitor and the divergence guard."""

    enabled: bool
    gate_inflate_prob: float  # chi-square quantile above which R is inflated by NIS / gate
    gate_reject_prob: float  # chi-square quantile above which the update is rejected
    max_consecutive_rejections: int
    monitor_window: int  # updates in the NIS running mean
    monitor_threshold: float  # running mean NIS/dof above this inflates the navigation covariance
    pos_sd_max_m: float  # covariance bounds
    vel_sd_max_mps: float
    att_sd_max_rad: float  # [rad]
    sd_min_fraction: float  # lower bound of each sigma as a fraction of its initial value
    reinit_after_rejections: int  # GNSS epochs of one kind in a row beyond the reject gate ...
    reinit_nis_factor: float  # ... one-sided or with a median NIS this many gates: re-initialise from GNSS
    reinit_att_sd_rad: float  # tilt sigma after a re-initialisation, at least [rad]
    reinit_heading_sd_rad: float  # heading sigma after one without a usable course, at least [rad]
    reinit_sensor_sd_factor: float  # sensor sigmas widened by this power of the re-initialisation count
    nonfinite_reset: bool  # a non-finite state: reset from GNSS (else stop with an error)

    @classmethod
    def from_section(cls, r: Mapping[str, Any]) -> "RobustSettings":
        return cls(enabled=bool(r["enabled"]), gate_inflate_prob=float(r["gate_inflate_prob"]),
                   gate_reject_prob=float(r["gate_reject_prob"]),
                   max_consecutive_rejections=int(r["max_consecutive_rejections"]),
                   monitor_window=int(r["monitor_window"]), monitor_threshold=float(r["monitor_threshold"]),
                   pos_sd_max_m=float(r["pos_sd_max_m"]), vel_sd_max_mps=float(r["vel_sd_max_mps"]),
                   att_sd_max_rad=r["att_sd_max_deg"] * DEG_TO_RAD, sd_min_fraction=float(r["sd_min_fraction"]),
                   reinit_after_rejections=int(r["reinit_after_rejections"]),
                   reinit_nis_factor=float(r["reinit_nis_factor"]),
                   reinit_att_sd_rad=r["reinit_att_sd_deg"] * DEG_TO_RAD,
                   reinit_heading_sd_rad=r["reinit_heading_sd_deg"] * DEG_TO_RAD,
                   reinit_sensor_sd_factor=float(r["reinit_sensor_sd_factor"]),
                   nonfinite_reset=bool(r["nonfinite_reset"]))


def switch(value: Any) -> str:
    """An ``enabled: auto | true | false`` key as ``"auto"``, ``"on"`` or ``"off"``."""
    if value is True:
        return "on"
    if value is False:
        return "off"
    return "auto"


@dataclass(frozen=True)
class NhcSettings:
    """``filter.nhc``: the non-holonomic constraint of land vehicles, SI (``docs/land-vehicle-aiding.md``)."""

    enabled: str  # "auto" (where the recording's vehicle is land), "on", "off"
    rate_hz: float  # updates per second [Hz]
    sd_lateral_mps: float
    sd_vertical_mps: float
    correlation_time_s: float  # of the violations; 0: white [s]
    unknown_ref_lever_m: float  # reference point unknown: the prior sigma of its lever states, or the sigma
    # widened by |omega x| this lever [m] without them
    reference_point_states: bool  # reference point unknown: its lever arm as three states
    min_speed_mps: float
    min_distance_m: float
    max_yaw_rate_rps: float  # [rad/s]
    max_lateral_accel_mps2: float
    reject_reversing: bool
    mount_states: bool  # residual mounting pitch and heading as states
    mount_sd_rad: float  # their prior sigma [rad]
    mount_diffusion_rad_per_rts: float  # their random walk [rad/sqrt(s)]

    def sd_scale(self, interval_s: float) -> float:
        """The factor on both sigmas for updates ``interval_s`` [s] apart: ``sqrt(max(1, 2 tau / interval))``
        (a violation correlated over ``tau`` gives one independent value per ``2 tau``)."""
        if self.correlation_time_s <= 0.0 or interval_s <= 0.0:
            return 1.0
        return float(np.sqrt(max(1.0, 2.0 * self.correlation_time_s / interval_s)))

    @classmethod
    def from_section(cls, n: Mapping[str, Any]) -> "NhcSettings":
        return cls(enabled=switch(n["enabled"]), rate_hz=float(n["rate_hz"]), sd_lateral_mps=float(n["sd_lateral_mps"]),
                   sd_vertical_mps=float(n["sd_vertical_mps"]), correlation_time_s=float(n["correlation_time_s"]),
                   unknown_ref_lever_m=float(n["unknown_ref_lever_m"]),
                   reference_point_states=bool(n["reference_point_states"]),
                   min_speed_mps=float(n["min_speed_mps"]), min_distance_m=float(n["min_distance_m"]),
                   max_yaw_rate_rps=n["max_yaw_rate_dps"] * DEG_TO_RAD,
                   max_lateral_accel_mps2=float(n["max_lateral_accel_mps2"]),
                   reject_reversing=bool(n["reject_reversing"]), mount_states=bool(n["mount_states"]),
                   mount_sd_rad=n["mount_sd_deg"] * DEG_TO_RAD,
                   mount_diffusion_rad_per_rts=n["mount_diffusion_deg_per_rth"] * DEG_TO_RAD * RTH_TO_RTS)


@dataclass(frozen=True)
class OdometerSettings:
    """``filter.odometer``: the wheel-speed measurement, SI."""

    enabled: str  # "auto" (where the recording has an odometer table), "on", "off"
    rate_hz: float  # at most this many updates per second [Hz]
    sd_mps: float  # sigma where the table gives none
    sd_floor_mps: float
    scale_state: bool  # the odometer scale-factor error as a state
    scale_sd: float  # its prior sigma (dimensionless)
    scale_diffusion_per_rts: float  # its random walk [1/sqrt(s)]

    @classmethod
    def from_section(cls, o: Mapping[str, Any]) -> "OdometerSettings":
        return cls(enabled=switch(o["enabled"]), rate_hz=float(o["rate_hz"]), sd_mps=float(o["sd_mps"]),
                   sd_floor_mps=float(o["sd_floor_mps"]), scale_state=bool(o["scale_state"]),
                   scale_sd=o["scale_sd_ppm"] * PPM_TO_UNIT,
                   scale_diffusion_per_rts=o["scale_diffusion_ppm_per_rth"] * PPM_TO_UNIT * RTH_TO_RTS)


@dataclass(frozen=True)
class StandstillSettings:
    """``filter.standstill``: zero-velocity and zero-angular-rate updates at the detected standstills, SI."""

    enabled: bool
    rate_hz: float  # updates per second of standstill [Hz]
    zupt_sd_mps: float
    zaru: bool
    zaru_sd_floor_rps: float  # [rad/s]
    max_speed_mps: float  # the filter faster than this (and 3 sigma): no update

    @classmethod
    def from_section(cls, z: Mapping[str, Any]) -> "StandstillSettings":
        return cls(enabled=bool(z["enabled"]), rate_hz=float(z["rate_hz"]), zupt_sd_mps=float(z["zupt_sd_mps"]),
                   zaru=bool(z["zaru"]), zaru_sd_floor_rps=z["zaru_sd_floor_dph"] * DPH_TO_RPS,
                   max_speed_mps=float(z["max_speed_mps"]))


@dataclass(frozen=True)
class FilterSettings:
    """The ``filter`` section (and ``strapdown.method``) in SI, built once by :meth:`from_config`."""

    error_model: str  # "phi" or "bins500-17" (YAML key filter.model)
    state_set: str  # bins500_graph.filter.state.STATE_SETS
    output_rate_hz: float
    covariance_rate_hz: float
    alignment: AlignmentSettings
    drift: DriftModel
    prior: PriorSettings
    init_truth: InitTruthSettings
    gnss: GnssSettings
    robust: RobustSettings
    strapdown_method: str  # strapdown.method (config.strapdown.StrapdownSettings): rate, two_sample, high_order
    nhc: NhcSettings
    odometer: OdometerSettings
    standstill: StandstillSettings
    tune: str = "none"  # "auto": noise identified from the drive's standstills before the run (the commands do it)

    @classmethod
    def from_config(cls, config: Mapping[str, Any] | None) -> "FilterSettings":
        """Convert the ``filter`` (merged over the defaults) and ``strapdown.method`` sections to SI."""
        f = filter_section(config)
        if f["output_rate_hz"] <= 0 or f["covariance_rate_hz"] <= 0:
            raise Bins500Error("filter.output_rate_hz and filter.covariance_rate_hz must be positive")
        return cls(error_model=str(f.get("model", "phi")), state_set=str(f["state_set"]),
                   output_rate_hz=float(f["output_rate_hz"]), covariance_rate_hz=float(f["covariance_rate_hz"]),
                   alignment=AlignmentSettings.from_section(f["alignment"]),
                   drift=DriftModel.from_sections(f["noise"], f["drift_model"]),
                   prior=PriorSettings.from_section(f["prior"]),
                   init_truth=InitTruthSettings.from_section(f["init_truth"]),
                   gnss=GnssSettings.from_section(f["gnss"]), robust=RobustSettings.from_section(f["robust"]),
                   strapdown_method=StrapdownSettings.from_config(config).method, tune=str(f["tune"]),
                   nhc=NhcSettings.from_section(f["nhc"]), odometer=OdometerSettings.from_section(f["odometer"]),
                   standstill=StandstillSettings.from_section(f["standstill"]))
