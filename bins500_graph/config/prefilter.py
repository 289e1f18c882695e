"""The ``prefilter`` section in SI (``bins500_graph/data/config/prefilter.yaml``).

Every key of the section is already in SI (its unit in the name: ``noise_block_s``, ``gyro_quantum_rad``),
so the settings carry the keys' names; what loading adds is the validation against the defaults (unknown
keys and wrong types refused) and one frozen value the prefilter's steps read
(:mod:`bins500_graph.prefilter.robust`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Mapping

from bins500_graph.config.filter import FilterSettings
from bins500_graph.config.load import validate_config

__all__ = ["PrefilterSettings", "StandstillDetectorSettings"]

SECTION = "prefilter"


@dataclass(frozen=True)
class PrefilterSettings:
    """Settings of the robust prefilter (the ``prefilter`` section, SI).

    Attributes
    ----------
    enabled : bool  False: only non-finite repair and the calibration
    predictor : str  ``two_sided`` (interpolating) or ``causal`` (extrapolating)
    predictor_half_window_samples, predictor_degree : int  the local polynomial predictor
    spike_threshold_sigma : float  |normalised residual| above this is a spike
    max_passes : int  detection/repair passes
    repair_spikes : bool
    noise_block_s, noise_reference_s : float  block of the running residual sigma, span of its reference [s]
    noise_jump_ratio : float  block sigma / reference beyond this (either way): noise_level
    stuck_min_samples : int; stuck_probability_max : float  the stuck-channel test
    dropped_dt_ratio : float  gap in ``t_s`` or ``dt`` above this times the nominal interval: dropped
    gyro_quantum_rad, accel_quantum_mps : float or None  LSB [rad], [m/s]; None: detected from the data
    sigma_floor_relative : float  sigma floor relative to the block's mean |increment|
    gyro_min_noise_rad_rts, accel_min_noise_mps_rts : float  below these white-noise densities
        [rad/sqrt(s)], [(m/s)/sqrt(s)] a channel is noise-free: no fault checks on it
    smoothing_order : int; smoothing_cutoff_hz : float  Butterworth low-pass (order 0: off) [Hz]
    apply_calibration : bool
    """

    enabled: bool = True
    predictor: str = "two_sided"
    predictor_half_window_samples: int = 4
    predictor_degree: int = 2
    spike_threshold_sigma: float = 5.5
    max_passes: int = 4
    repair_spikes: bool = True
    noise_block_s: float = 1.0
    noise_reference_s: float = 30.0
    noise_jump_ratio: float = 3.0
    stuck_min_samples: int = 10
    stuck_probability_max: float = 1e-6
    dropped_dt_ratio: float = 1.5
    gyro_quantum_rad: float | None = None
    accel_quantum_mps: float | None = None
    sigma_floor_relative: float = 1e-6
    gyro_min_noise_rad_rts: float = 3e-8
    accel_min_noise_mps_rts: float = 1e-6
    smoothing_order: int = 0
    smoothing_cutoff_hz: float = 50.0
    apply_calibration: bool = True

    @classmethod
    def from_section(cls, section: Mapping[str, Any] | None = None) -> "PrefilterSettings":
        """From the ``prefilter`` section alone (validated and merged over the defaults)."""
        merged = validate_config({SECTION: dict(section or {})}, "prefilter configuration")[SECTION]
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in merged.items() if k in names})

    @classmethod
    def from_config(cls, config: Mapping[str, Any] | None = None) -> "PrefilterSettings":
        """From a configuration (``{section: {key: value}}``; its ``prefilter`` section, defaults where absent)."""
        return cls.from_section((config or {}).get(SECTION))


@dataclass(frozen=True)
class StandstillDetectorSettings:
    """The standstill detector (``prefilter.standstill``, :mod:`bins500_graph.prefilter.standstill`), SI, with
    the noise model it takes its thresholds from (the ``filter`` section's ``noise`` and ``prior``).

    Attributes
    ----------
    enabled : bool
    window_s : float  detector window [s]
    stationary_quantile : float  a window at rest passes with this probability
    min_duration_s, trim_s : float  shortest standstill; trimmed from both ends [s]
    bridge_s : float  gaps of moving samples this short inside a standstill are closed [s]
    noise_scale : float  multiplies the per-sample sigmas of the noise model
    reference_min_s : float  an initial standstill this long gives the gravity and gyro references [s]
    odometer_max_speed_mps : float  where an odometer is recorded: faster is moving [m/s]
    gyro_arw_rad_rts, accel_vrw_mps_rts : float  white-noise densities of the noise model
    gyro_bias_sd_rps, accel_bias_sd_mps2, accel_scale_sd : float  residual-error priors (the references'
        uncertainty without an initial standstill)
    """

    enabled: bool = True
    window_s: float = 0.5
    stationary_quantile: float = 0.999
    min_duration_s: float = 2.0
    trim_s: float = 0.25
    bridge_s: float = 1.0
    noise_scale: float = 1.0
    reference_min_s: float = 1.0
    odometer_max_speed_mps: float = 0.05
    gyro_arw_rad_rts: float = 0.0
    accel_vrw_mps_rts: float = 0.0
    gyro_bias_sd_rps: float = 0.0
    accel_bias_sd_mps2: float = 0.0
    accel_scale_sd: float = 0.0

    @classmethod
    def from_config(cls, config: Mapping[str, Any] | None = None) -> "StandstillDetectorSettings":
        """From a configuration: ``prefilter.standstill`` and the filter's noise and prior."""
        section = validate_config({SECTION: dict((config or {}).get(SECTION) or {})},
                                  "prefilter configuration")[SECTION]["standstill"]
        fs = FilterSettings.from_config(config)
        return cls(enabled=bool(section["enabled"]), window_s=float(section["window_s"]),
                   stationary_quantile=float(section["stationary_quantile"]),
                   min_duration_s=float(section["min_duration_s"]), trim_s=float(section["trim_s"]),
                   bridge_s=float(section["bridge_s"]),
                   noise_scale=float(section["noise_scale"]), reference_min_s=float(section["reference_min_s"]),
                   odometer_max_speed_mps=float(section["odometer_max_speed_mps"]),
                   gyro_arw_rad_rts=fs.drift.gyro_arw_rad_rts, accel_vrw_mps_rts=fs.drift.accel_vrw_mps_rts,
                   gyro_bias_sd_rps=fs.prior.gyro_bias_sd_rps, accel_bias_sd_mps2=fs.prior.accel_bias_sd_mps2,
                   accel_scale_sd=fs.prior.accel_scale_sd)
