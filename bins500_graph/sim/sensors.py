"""Inertial sensor error model of the simulator: presets, residual calibration, noise, quantisation, faults.

Per triad (gyro, accelerometer), for each sample ``k`` with the true increment ``u_k`` over ``dt`` at
temperature ``T_k`` (the pipeline of :func:`triad_output`, in this order)::

    pre_k = (I + E(T_k)) u_k + b(T_k) dt       TriadCalibration(true_total).raw_from_true
          + beta_k dt                          first-order Gauss-Markov bias (in-run instability)
          + sigma_w sqrt(dt) n_k               white noise (ARW / VRW), n_k ~ N(0, I)
    raw_k = q (round(S_k / q) - round(S_{k-1} / q)),  S_k = sum_{j<=k} pre_j    quantisation
    faults: spikes (one axis of one sample), stuck axes (held at the previous output), dropped samples

``true_total = factory + residual`` (:func:`combine_calibrations`): the factory calibration comes from
the calibration file named by the preset, the residual is drawn per unit from the preset's datasheet
figures (:func:`draw_residual`).

Every figure of a preset is a *datasheet* figure (1 sigma of the class; the sources are cited in the
preset files and ``docs/sensor-defaults.md``).  A simulated unit is not the datasheet: each unit (its
``unit_seed``) draws its own values around the figures, log-normally with the preset's stated spread
(``unit_spread``, the standard deviation ``s`` of the natural logarithm), with the figure as the RMS
over units (a datasheet's 1 sigma describes the population, not one unit):

* residual bias, scale, misalignment and thermal coefficients, per component: magnitude
  ``figure * exp(s_residual n - s_residual^2)``, ``n ~ N(0, 1)``, random sign (:func:`draw_residual`);
* white noise (ARW, VRW), Gauss-Markov sigma and correlation time, per axis:
  ``figure * exp(s n - s^2)`` with ``s_white``, ``s_gm_sigma``, ``s_gm_tau`` (:func:`draw_unit_noise`).

The realised values are recorded (:func:`noise_record`, ``meta.true_sensor_errors``), so a filter
configured from the datasheet is never told the unit's exact noise.  The Gauss-Markov process is
sampled exactly at the IMU rate,
``beta_k = phi beta_{k-1} + sigma sqrt(1 - phi^2) w_k``, ``phi = exp(-dt / tau)``, started from its
stationary distribution; its drift is ``1 / tau`` and its diffusion ``2 sigma^2 / tau`` (continuous
form ``d beta = -beta / tau dt + sqrt(2 sigma^2 / tau) dW``).  Quantising the running sum keeps the
quantisation residue ``S_k - q round(S_k / q)`` within ``q / 2`` for ever: it never accumulates.

Presets are YAML files in ``bins500_graph/data/sensors/`` (``bins500``: FOG unit, ``navgrade``: the
same FOG figures with an RTK receiver, ``mems``: tactical MEMS) with human units in the keys, converted
to SI once in :func:`load_sensor_preset` (schema version 2: one datasheet figure per key).

References
----------
Groves, P. D. (2013), section 4.4 (inertial sensor errors, eq. 4.18) and 14.2.7 (Gauss-Markov).
IEEE Std 952-1997, annex C (FOG noise terms: angle random walk, bias instability, quantisation).
Savage, P. G. (1998), part 1, section 6 (pulse-integrating outputs quantise accumulated angle).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.signal import lfilter

from bins500_graph.calibration.model import MISALIGN_PAIRS, Calibration, TriadCalibration
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.units import (ARCSEC_TO_RAD, DEG_RTH_TO_RAD_RTS, DEG_TO_RAD, DPH_TO_RPS, MG_TO_MPS2,
                                 MPS_RTH_TO_MPS_RTS, PPM_TO_UNIT, RAD_TO_ARCSEC, RAD_TO_DEG, RPS_TO_DPH,
                                 MPS2_TO_MG)

SENSOR_DIR = Path(__file__).resolve().parents[1] / "data" / "sensors"
CALIB_DIR = Path(__file__).resolve().parents[1] / "data" / "calib"
AXES = ("x", "y", "z")
_CAL_CHUNK = 500_000  # samples per block of the calibration model
FIX_CODES = {"none": 0, "single": 1, "dgnss": 2, "rtk_float": 3, "rtk_fixed": 4}

# file keys per triad: (key, SI factor, is a [lo, hi] range)
_TRIAD_KEYS = {
    "gyro": {"residual_bias_dph": (DPH_TO_RPS, False), "residual_scale_ppm": (PPM_TO_UNIT, False),
             "residual_misalign_arcsec": (ARCSEC_TO_RAD, False),
             "residual_bias_temp_dph_per_c": (DPH_TO_RPS, False),
             "residual_scale_temp_ppm_per_c": (PPM_TO_UNIT, False),
             "gm_sigma_dph": (DPH_TO_RPS, False), "gm_tau_s": (1.0, False),
             "arw_deg_rth": (DEG_RTH_TO_RAD_RTS, False), "quantum_arcsec": (ARCSEC_TO_RAD, False),
             "spike_per_h": (1.0, False), "spike_deg": (DEG_TO_RAD, False), "stuck_per_h": (1.0, False),
             "stuck_samples": (1.0, True)},
    "accel": {"residual_bias_mg": (MG_TO_MPS2, False), "residual_scale_ppm": (PPM_TO_UNIT, False),
              "residual_misalign_arcsec": (ARCSEC_TO_RAD, False),
              "residual_bias_temp_mg_per_c": (MG_TO_MPS2, False),
              "residual_scale_temp_ppm_per_c": (PPM_TO_UNIT, False),
              "gm_sigma_mg": (MG_TO_MPS2, False), "gm_tau_s": (1.0, False),
              "vrw_mps_rth": (MPS_RTH_TO_MPS_RTS, False), "quantum_mps": (1.0, False),
              "spike_per_h": (1.0, False), "spike_mps": (1.0, False), "stuck_per_h": (1.0, False),
              "stuck_samples": (1.0, True)},
}
_SECTION_KEYS = {
    "imu": ("dropped_per_h",),
    "temperature": ("start_c", "end_c", "tau_s", "ripple_c", "ripple_period_s"),
    "gnss": ("sd_horizontal_m", "sd_vertical_m", "sd_vel_mps", "fix", "num_sats", "outlier_fraction",
             "outlier_m"),
    "installation": ("boresight_rpy_deg", "lever_imu_to_ant_m"),
    "unit_spread": ("residual_ln_sd", "white_ln_sd", "gm_sigma_ln_sd", "gm_tau_ln_sd"),
}
_TOP_KEYS = ("schema_version", "name", "model", "gnss_receiver", "factory_calibration", "unit_spread", "gyro",
             "accel", "imu", "temperature", "gnss", "installation")
PRESET_SCHEMA_VERSION = 2
_OPTIONAL_TOP_KEYS = ("odometer",)
#: the optional installation key: the vehicle's reference point (rear-axle centre) from the IMU origin, IMU axes
_INSTALLATION_OPTIONAL_KEYS = ("lever_imu_to_vehicle_ref_m",)
_ODOMETER_KEYS = ("rate_hz", "residual_scale_ppm", "sd_mps", "quantum_mps")


@dataclass(frozen=True)
class TriadNoise:
    """Datasheet figures of one triad, SI (a unit draws its own values around them).

    Attributes
    ----------
    residual_bias, residual_scale, residual_misalign, residual_bias_temp, residual_scale_temp : float
        1-sigma figures of the residual (post-factory) errors per component: bias [rad/s or m/s^2],
        scale [-], misalignment [rad], thermal bias [unit/deg C], thermal scale [1/deg C].
    gm_sigma : float  Gauss-Markov steady-state sigma (in-run bias instability) [rad/s or m/s^2]
    gm_tau_s : float  correlation time [s]
    white : float  white-noise density (ARW or VRW) [rad/sqrt(s) or m/s/sqrt(s)]
    quantum : float  increment quantum [rad or m/s]; 0 turns quantisation off
    spike_per_h, stuck_per_h : float  fault rates [1/h]
    spike_size : float  maximum spike [rad or m/s]
    stuck_samples : (2,)  range of stuck lengths [samples]
    """

    residual_bias: float = 0.0
    residual_scale: float = 0.0
    residual_misalign: float = 0.0
    residual_bias_temp: float = 0.0
    residual_scale_temp: float = 0.0
    gm_sigma: float = 0.0
    gm_tau_s: float = 1.0
    white: float = 0.0
    quantum: float = 0.0
    spike_per_h: float = 0.0
    spike_size: float = 0.0
    stuck_per_h: float = 0.0
    stuck_samples: tuple = (1, 1)


@dataclass(frozen=True)
class UnitSpread:
    """How far a simulated unit lies from its datasheet: standard deviations of ``ln(value / figure)``.

    ``residual``: every residual calibration component (bias, scale, misalignment, thermal terms);
    ``white``: ARW / VRW per axis; ``gm_sigma``, ``gm_tau``: the Gauss-Markov sigma and correlation
    time per axis.  0 gives the datasheet figure itself (magnitude; the residuals keep a random sign).
    """

    residual: float = 0.0
    white: float = 0.0
    gm_sigma: float = 0.0
    gm_tau: float = 0.0

    def to_dict(self) -> dict:
        return {"distribution": "log-normal: value = figure * exp(ln_sd * n - ln_sd^2), n ~ N(0, 1) (RMS over "
                                "units = figure)",
                "residual_ln_sd": self.residual, "white_ln_sd": self.white, "gm_sigma_ln_sd": self.gm_sigma,
                "gm_tau_ln_sd": self.gm_tau}


@dataclass(frozen=True)
class SensorPreset:
    """A simulator sensor preset in SI (see ``data/sensors/bins500.yaml`` for the file form).

    ``file`` keeps the preset's file content verbatim (human units) for the recording's metadata.
    """

    name: str
    model: str
    gnss_receiver: str
    factory_calibration: str
    gyro: TriadNoise
    accel: TriadNoise
    dropped_per_h: float
    temperature: dict
    gnss: dict
    boresight_rpy: np.ndarray
    lever_imu_to_ant_b: np.ndarray
    file: dict
    spread: UnitSpread = UnitSpread()
    #: the vehicle's reference point (rear-axle centre on the road) from the IMU origin, IMU axes [m];
    #: None: the IMU origin is the reference point
    lever_imu_to_vehicle_ref_b: np.ndarray | None = None
    #: the wheel-speed sensor (``odometer`` section, SI): rate_hz, residual_scale (lo, hi) magnitude range
    #: of its scale-factor error, sd_mps white noise, quantum_mps; None: the preset has none
    odometer: dict | None = None

    def triad(self, name: str) -> TriadNoise:
        return {"gyro": self.gyro, "accel": self.accel}[name]

    def factory_calibration_path(self) -> Path:
        """Path of the factory calibration file named by the preset (relative to ``data/calib``)."""
        path = Path(self.factory_calibration)
        return path if path.is_absolute() else CALIB_DIR / path


def _fail(message: str, path) -> None:
    raise Bins500Error(message, path)


def _num(value, key, path) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        _fail(f"{key}: expected a finite number, got {value!r}", path)
    return float(value)


def _range(value, key, path) -> tuple:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        _fail(f"{key}: expected [lo, hi], got {value!r}", path)
    lo, hi = (_num(v, key, path) for v in value)
    if lo < 0.0 or hi < lo:
        _fail(f"{key}: expected 0 <= lo <= hi, got {value!r}", path)
    return lo, hi


def _check_keys(section, allowed, prefix, path, optional=()) -> None:
    if not isinstance(section, dict):
        _fail(f"{prefix}: expected a mapping", path)
    unknown = sorted(set(section) - set(allowed) - set(optional))
    if unknown:
        _fail(f"unknown key {prefix}.{unknown[0]} (allowed: {', '.join(tuple(allowed) + tuple(optional))})", path)
    missing = [k for k in allowed if k not in section]
    if missing:
        _fail(f"missing key {prefix}.{missing[0]}", path)


def sensor_preset_from_dict(d: dict, path=None) -> SensorPreset:
    """Validate a preset's file form (human units) and convert it to SI.

    Raises
    ------
    Bins500Error
        Unknown or missing key, wrong type, bad range; one line naming the file and the key.
    """
    if isinstance(d, dict) and d.get("schema_version") == 1:
        _fail("schema_version 1 (residual ranges) is no longer read: give one datasheet figure per key and a "
              "unit_spread section (schema_version 2, see bins500_graph/data/sensors/bins500.yaml)", path)
    _check_keys(d, _TOP_KEYS, "preset", path, _OPTIONAL_TOP_KEYS)
    if d["schema_version"] != PRESET_SCHEMA_VERSION:
        _fail(f"schema_version: unsupported {d['schema_version']!r}", path)
    triads = {}
    for triad, keys in _TRIAD_KEYS.items():
        section = d[triad]
        _check_keys(section, tuple(keys), triad, path)
        values = {}
        for key, (factor, is_range) in keys.items():
            dotted = f"{triad}.{key}"
            if is_range:
                lo, hi = _range(section[key], dotted, path)
                values[key] = (lo * factor, hi * factor)
            else:
                v = _num(section[key], dotted, path)
                if v < 0.0:
                    _fail(f"{dotted}: must be non-negative", path)
                values[key] = v * factor
        if values["gm_tau_s"] <= 0.0:
            _fail(f"{triad}.gm_tau_s: must be positive", path)
        bias_key = "residual_bias_dph" if triad == "gyro" else "residual_bias_mg"
        temp_key = "residual_bias_temp_dph_per_c" if triad == "gyro" else "residual_bias_temp_mg_per_c"
        triads[triad] = TriadNoise(
            residual_bias=values[bias_key], residual_scale=values["residual_scale_ppm"],
            residual_misalign=values["residual_misalign_arcsec"], residual_bias_temp=values[temp_key],
            residual_scale_temp=values["residual_scale_temp_ppm_per_c"],
            gm_sigma=values["gm_sigma_dph" if triad == "gyro" else "gm_sigma_mg"], gm_tau_s=values["gm_tau_s"],
            white=values["arw_deg_rth" if triad == "gyro" else "vrw_mps_rth"],
            quantum=values["quantum_arcsec" if triad == "gyro" else "quantum_mps"],
            spike_per_h=values["spike_per_h"], spike_size=values["spike_deg" if triad == "gyro" else "spike_mps"],
            stuck_per_h=values["stuck_per_h"],
            stuck_samples=(int(values["stuck_samples"][0]), int(values["stuck_samples"][1])))
    for name, keys in _SECTION_KEYS.items():
        _check_keys(d[name], keys, name, path, _INSTALLATION_OPTIONAL_KEYS if name == "installation" else ())
    temp = d["temperature"]
    temperature = {k: _num(temp[k], f"temperature.{k}", path) for k in ("start_c", "end_c", "tau_s")}
    ripple_c = [_num(v, "temperature.ripple_c", path) for v in temp["ripple_c"]]
    ripple_p = [_num(v, "temperature.ripple_period_s", path) for v in temp["ripple_period_s"]]
    if len(ripple_c) != len(ripple_p) or any(p <= 0 for p in ripple_p) or temperature["tau_s"] <= 0:
        _fail("temperature: ripple_c and ripple_period_s need equal lengths, periods and tau_s > 0", path)
    temperature.update(ripple_c=ripple_c, ripple_period_s=ripple_p)
    g = d["gnss"]
    if g["fix"] not in FIX_CODES:
        _fail(f"gnss.fix: {g['fix']!r} is not one of {', '.join(FIX_CODES)}", path)
    gnss = {"sd_horizontal_m": _num(g["sd_horizontal_m"], "gnss.sd_horizontal_m", path),
            "sd_vertical_m": _num(g["sd_vertical_m"], "gnss.sd_vertical_m", path),
            "sd_vel_mps": _num(g["sd_vel_mps"], "gnss.sd_vel_mps", path),
            "fix": FIX_CODES[g["fix"]],
            "num_sats": _range(g["num_sats"], "gnss.num_sats", path),
            "outlier_fraction": _num(g["outlier_fraction"], "gnss.outlier_fraction", path),
            "outlier_m": _range(g["outlier_m"], "gnss.outlier_m", path)}
    sp = d["unit_spread"]
    spread = {k: _num(sp[k], f"unit_spread.{k}", path) for k in _SECTION_KEYS["unit_spread"]}
    if any(v < 0.0 or v > 2.0 for v in spread.values()):
        _fail("unit_spread: every ln_sd must lie in [0, 2]", path)
    inst = d["installation"]
    boresight = np.array([_num(v, "installation.boresight_rpy_deg", path) for v in inst["boresight_rpy_deg"]])
    lever = np.array([_num(v, "installation.lever_imu_to_ant_m", path) for v in inst["lever_imu_to_ant_m"]])
    if boresight.shape != (3,) or lever.shape != (3,):
        _fail("installation: boresight_rpy_deg and lever_imu_to_ant_m need 3 numbers each", path)
    ref = None
    if "lever_imu_to_vehicle_ref_m" in inst:
        ref = np.array([_num(v, "installation.lever_imu_to_vehicle_ref_m", path)
                        for v in inst["lever_imu_to_vehicle_ref_m"]])
        if ref.shape != (3,):
            _fail("installation: lever_imu_to_vehicle_ref_m needs 3 numbers", path)
    odometer = None
    if "odometer" in d:
        o = d["odometer"]
        _check_keys(o, _ODOMETER_KEYS, "odometer", path)
        lo, hi = _range(o["residual_scale_ppm"], "odometer.residual_scale_ppm", path)
        odometer = {"rate_hz": _num(o["rate_hz"], "odometer.rate_hz", path),
                    "residual_scale": (lo * PPM_TO_UNIT, hi * PPM_TO_UNIT),
                    "sd_mps": _num(o["sd_mps"], "odometer.sd_mps", path),
                    "quantum_mps": _num(o["quantum_mps"], "odometer.quantum_mps", path)}
        if odometer["rate_hz"] <= 0.0 or odometer["sd_mps"] < 0.0 or odometer["quantum_mps"] < 0.0:
            _fail("odometer: rate_hz must be positive, sd_mps and quantum_mps non-negative", path)
    return SensorPreset(name=str(d["name"]), model=str(d["model"]), gnss_receiver=str(d["gnss_receiver"]),
                        factory_calibration=str(d["factory_calibration"]), gyro=triads["gyro"],
                        accel=triads["accel"],
                        dropped_per_h=_num(d["imu"]["dropped_per_h"], "imu.dropped_per_h", path),
                        temperature=temperature, gnss=gnss, boresight_rpy=boresight * DEG_TO_RAD,
                        lever_imu_to_ant_b=lever, file=d,
                        spread=UnitSpread(residual=spread["residual_ln_sd"], white=spread["white_ln_sd"],
                                          gm_sigma=spread["gm_sigma_ln_sd"], gm_tau=spread["gm_tau_ln_sd"]),
                        lever_imu_to_vehicle_ref_b=ref, odometer=odometer)


def load_sensor_preset(name_or_path: str | os.PathLike) -> SensorPreset:
    """A preset by name (``bins500``, ``mems``: package data) or from a YAML file path."""
    text = os.fspath(name_or_path)
    path = SENSOR_DIR / f"{text}.yaml" if (SENSOR_DIR / f"{text}.yaml").is_file() else Path(text)
    if not path.is_file():
        names = sorted(p.stem for p in SENSOR_DIR.glob("*.yaml"))
        raise Bins500Error(f"unknown sensor preset {text!r} (choose one of {', '.join(names)} or give a YAML file)")
    try:
        d = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise Bins500Error(f"cannot read sensor preset: {' '.join(str(exc).split())}", path) from None
    return sensor_preset_from_dict(d, path)


# ---------------------------------------------------------------------------- residual calibration
def _lognormal(rng: np.random.Generator, figure: float, ln_sd: float, size) -> np.ndarray:
    """``figure * exp(ln_sd * n - ln_sd^2)``, ``n ~ N(0, 1)``: log-normal with the RMS ``figure`` over
    units (the datasheet's 1 sigma; the median is ``figure * exp(-ln_sd^2)``); the draw is made even
    when ``ln_sd`` is 0."""
    return figure * np.exp(ln_sd * rng.standard_normal(size) - ln_sd ** 2)


def _signed(rng: np.random.Generator, figure: float, ln_sd: float, size) -> np.ndarray:
    return _lognormal(rng, figure, ln_sd, size) * rng.choice([-1.0, 1.0], size)


def draw_residual(preset: SensorPreset, rng: np.random.Generator) -> Calibration:
    """Residual (post-factory) calibration errors of one unit around the preset's datasheet figures:
    per component a log-normal magnitude ``figure * exp(s n - s^2)`` (``s =
    unit_spread.residual_ln_sd``; RMS over units = figure) with a random sign; thermal reference as the factory's (set by the caller)."""
    s = preset.spread.residual
    triads = {}
    for name in ("gyro", "accel"):
        p = preset.triad(name)
        misalign = np.zeros((3, 3))
        values = _signed(rng, p.residual_misalign, s, 6)
        for (i, j), v in zip(MISALIGN_PAIRS, values):
            misalign[i, j] = v
        triads[name] = TriadCalibration(bias=_signed(rng, p.residual_bias, s, 3),
                                        scale=_signed(rng, p.residual_scale, s, 3), misalign=misalign,
                                        bias_temp=_signed(rng, p.residual_bias_temp, s, 3),
                                        scale_temp=_signed(rng, p.residual_scale_temp, s, 3))
    return Calibration(gyro=triads["gyro"], accel=triads["accel"])


@dataclass(frozen=True)
class UnitNoise:
    """The noise one simulated unit realises, per axis (3,), SI: white-noise density, Gauss-Markov sigma
    and correlation time of each triad."""

    gyro_white: np.ndarray
    gyro_gm_sigma: np.ndarray
    gyro_gm_tau_s: np.ndarray
    accel_white: np.ndarray
    accel_gm_sigma: np.ndarray
    accel_gm_tau_s: np.ndarray

    def triad(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(white, gm_sigma, gm_tau_s)`` of ``"gyro"`` or ``"accel"``."""
        return getattr(self, f"{name}_white"), getattr(self, f"{name}_gm_sigma"), getattr(self, f"{name}_gm_tau_s")


def draw_unit_noise(preset: SensorPreset, rng: np.random.Generator) -> UnitNoise:
    """One unit's noise around the preset's datasheet figures: per axis ``figure * exp(s n - s^2)`` with the
    preset's ``unit_spread`` (white, gm_sigma, gm_tau); the draws are made in a fixed order whatever
    the spreads, so a preset with another spread keeps the same normal variates."""
    sp = preset.spread
    out = {}
    for name in ("gyro", "accel"):
        p = preset.triad(name)
        out[f"{name}_white"] = _lognormal(rng, p.white, sp.white, 3)
        out[f"{name}_gm_sigma"] = _lognormal(rng, p.gm_sigma, sp.gm_sigma, 3)
        out[f"{name}_gm_tau_s"] = _lognormal(rng, p.gm_tau_s, sp.gm_tau, 3)
    return UnitNoise(**out)


def combine_calibrations(factory: Calibration, residual: Calibration, **fields: Any) -> Calibration:
    """``factory + residual`` parameter by parameter (thermal reference of the factory)."""
    triads = {}
    for name in ("gyro", "accel"):
        f, r = factory.triad(name), residual.triad(name)
        triads[name] = TriadCalibration(bias=f.bias + r.bias, scale=f.scale + r.scale,
                                        misalign=f.misalign + r.misalign, bias_temp=f.bias_temp + r.bias_temp,
                                        scale_temp=f.scale_temp + r.scale_temp, temp_ref_c=f.temp_ref_c)
    return Calibration(gyro=triads["gyro"], accel=triads["accel"], **fields)


def with_temp_ref(cal: Calibration, temp_ref_c: float, **fields: Any) -> Calibration:
    """The same parameters with another thermal reference temperature (for residual records)."""
    triads = {}
    for name in ("gyro", "accel"):
        t = cal.triad(name)
        triads[name] = TriadCalibration(bias=t.bias, scale=t.scale, misalign=t.misalign, bias_temp=t.bias_temp,
                                        scale_temp=t.scale_temp, temp_ref_c=temp_ref_c)
    return Calibration(gyro=triads["gyro"], accel=triads["accel"], **fields)


# ---------------------------------------------------------------------------- temperature
@dataclass(frozen=True)
class TemperatureProfile:
    """IMU temperature: exponential warm-up plus sinusoidal ripple.

    ``T(t) = end + (start - end) exp(-t / tau) + sum_i A_i sin(2 pi t / P_i + phase_i)`` [deg C].
    """

    start_c: float
    end_c: float
    tau_s: float
    ripple_c: tuple
    ripple_period_s: tuple
    ripple_phase_rad: tuple

    @classmethod
    def from_preset(cls, preset: SensorPreset, rng: np.random.Generator) -> "TemperatureProfile":
        tp = preset.temperature
        phases = tuple(float(x) for x in rng.uniform(0.0, 2.0 * np.pi, len(tp["ripple_c"])))
        return cls(tp["start_c"], tp["end_c"], tp["tau_s"], tuple(tp["ripple_c"]), tuple(tp["ripple_period_s"]),
                   phases)

    def temp_c(self, t_s) -> np.ndarray:
        """Temperature [deg C] at times ``t_s`` [s]."""
        t = np.asarray(t_s, float)
        out = self.end_c + (self.start_c - self.end_c) * np.exp(-t / self.tau_s)
        for amp, period, phase in zip(self.ripple_c, self.ripple_period_s, self.ripple_phase_rad):
            out = out + amp * np.sin(2.0 * np.pi * t / period + phase)
        return out

    def to_dict(self) -> dict:
        return {"start_c": self.start_c, "end_c": self.end_c, "tau_s": self.tau_s,
                "ripple_c": list(self.ripple_c), "ripple_period_s": list(self.ripple_period_s),
                "ripple_phase_rad": list(self.ripple_phase_rad),
                "formula": "end_c + (start_c - end_c) exp(-t/tau_s) + sum ripple_c sin(2 pi t/period + phase)"}


# ---------------------------------------------------------------------------- stochastic parts
def gauss_markov(n: int, dt: float, sigma, tau_s, rng: np.random.Generator, axes: int = 3) -> np.ndarray:
    """First-order Gauss-Markov sequence sampled exactly every ``dt``, stationary from the start.

    ``sigma`` and ``tau_s`` are scalars or one value per axis.

    Returns
    -------
    (n + 1, axes) ndarray
        Row 0 is the state at the start; row ``k`` the value during sample ``k`` (ending at ``k dt``).
    """
    out = np.zeros((n + 1, axes))
    sigma = np.broadcast_to(np.asarray(sigma, float), (axes,))
    tau_s = np.broadcast_to(np.asarray(tau_s, float), (axes,))
    if not np.any(sigma) or n == 0:
        return out
    out[0] = sigma * rng.standard_normal(axes)
    w = rng.standard_normal((n, axes))
    for j in range(axes):
        phi = np.exp(-dt / tau_s[j])
        drive = sigma[j] * np.sqrt(-np.expm1(-2.0 * dt / tau_s[j]))  # sigma sqrt(1 - phi^2), accurate for dt << tau
        out[1:, j], _ = lfilter([drive], [1.0, -phi], w[:, j], zi=[phi * out[0, j]])
    return out


def quantise_running_sum(increments: np.ndarray, quantum: float) -> np.ndarray:
    """Quantise the running sum of increments (k, 3) and difference it: the residue stays within q/2."""
    if quantum <= 0.0:
        return np.array(increments, float, copy=True)
    counts = np.rint(np.cumsum(increments, axis=0) / quantum)
    out = np.diff(counts, axis=0, prepend=0.0) * quantum
    return out


def triad_output(true_inc: np.ndarray, dt: np.ndarray, temp_c: np.ndarray | None, cal: TriadCalibration,
                 gm_bias: np.ndarray | None, white, quantum: float,
                 rng: np.random.Generator | None) -> np.ndarray:
    """One triad's output before faults (see the module docstring for the pipeline).

    Parameters
    ----------
    true_inc : (k, 3) ndarray  true increments [rad or m/s], body axes
    dt : (k,) ndarray  sample intervals [s]
    temp_c : (k,) ndarray or None  temperature [deg C]
    cal : TriadCalibration  the unit's true total parameters
    gm_bias : (k, 3) ndarray or None  Gauss-Markov bias during each sample [rad/s or m/s^2]
    white : float or (3,) ndarray  white-noise density [unit/sqrt(s)], one value or one per axis
    quantum : float  [rad or m/s]; 0 for none
    rng : Generator  for the white noise (may be None when ``white`` is 0)
    """
    out = np.empty_like(np.asarray(true_inc, float))
    for lo in range(0, len(out), _CAL_CHUNK):  # bounded memory: raw_from_true builds (k, 3, 3) matrices
        hi = min(lo + _CAL_CHUNK, len(out))
        out[lo:hi] = cal.raw_from_true(true_inc[lo:hi], dt[lo:hi], None if temp_c is None else temp_c[lo:hi])
    if gm_bias is not None:
        out += gm_bias * dt[:, None]
    white = np.broadcast_to(np.asarray(white, float), (3,))
    if np.any(white > 0.0):
        out += white[None, :] * np.sqrt(dt)[:, None] * rng.standard_normal(true_inc.shape)
    return quantise_running_sum(out, quantum)


def _fault_slots(n: int, count: int, rng: np.random.Generator, spacing: int = 20) -> np.ndarray:
    """Distinct sample indices at least ``spacing`` apart, away from the first and last samples."""
    slots = max((n - 2 * spacing) // spacing, 0)
    count = min(count, slots)
    if count == 0:
        return np.zeros(0, dtype=np.int64)
    return np.sort(rng.choice(slots, size=count, replace=False)).astype(np.int64) * spacing + spacing


def inject_faults(gyro: np.ndarray, accel: np.ndarray, t_s: np.ndarray, preset: SensorPreset,
                  rng: np.random.Generator):
    """Rare faults at random samples: spikes, stuck axes, dropped samples.

    Returns
    -------
    gyro, accel : (k, 3) ndarray  outputs with spikes and stuck axes (new arrays)
    keep : (k,) bool ndarray  False for dropped samples
    faults : list of dict
        ``{"t_s", "sensor", "axis", "kind", "size", "unit"}`` per fault, sorted by time; a stuck fault
        also has ``"end_t_s"`` (its last held sample).  Spikes: ``size`` in deg (gyro) or m/s (accel);
        stuck: ``size`` in samples; dropped: sensor ``"imu"``, axis ``None``, size 1 sample.
    """
    out = {"gyro": np.array(gyro, float, copy=True), "accel": np.array(accel, float, copy=True)}
    n = len(t_s)
    hours = (n * np.median(np.diff(t_s)) if n > 1 else 0.0) / 3600.0
    plan = []
    for sensor in ("gyro", "accel"):
        p = preset.triad(sensor)
        plan += [(sensor, "spike")] * int(rng.poisson(p.spike_per_h * hours))
        plan += [(sensor, "stuck")] * int(rng.poisson(p.stuck_per_h * hours))
    plan += [("imu", "dropped")] * int(rng.poisson(preset.dropped_per_h * hours))
    order = rng.permutation(len(plan))
    slots = _fault_slots(n, len(plan), rng)
    faults = []
    keep = np.ones(n, dtype=bool)
    for slot, idx in zip(slots, order):
        sensor, kind = plan[idx]
        k = int(slot)
        if kind == "dropped":
            keep[k] = False
            faults.append({"t_s": float(t_s[k]), "sensor": "imu", "axis": None, "kind": "dropped",
                           "size": 1, "unit": "samples"})
            continue
        axis = int(rng.integers(3))
        p = preset.triad(sensor)
        arr = out[sensor]
        if kind == "spike":
            size = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0) * p.spike_size)
            arr[k, axis] += size
            human, unit = (size * RAD_TO_DEG, "deg") if sensor == "gyro" else (size, "mps")
            faults.append({"t_s": float(t_s[k]), "sensor": sensor, "axis": AXES[axis], "kind": "spike",
                           "size": human, "unit": unit})
        else:
            length = int(rng.integers(p.stuck_samples[0], p.stuck_samples[1] + 1))
            length = max(1, min(length, n - k))
            arr[k:k + length, axis] = arr[k - 1, axis]
            faults.append({"t_s": float(t_s[k]), "end_t_s": float(t_s[k + length - 1]), "sensor": sensor,
                           "axis": AXES[axis], "kind": "stuck", "size": length, "unit": "samples"})
    faults.sort(key=lambda f: f["t_s"])
    return out["gyro"], out["accel"], keep, faults


def odometer_output(speed_mps: np.ndarray, preset: SensorPreset, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """Wheel speed of the reference point: ``(1 + k) v + w``, quantised to ``quantum_mps`` (exactly 0 where
    the vehicle stands).

    Parameters
    ----------
    speed_mps : (m,) ndarray  true signed speed of the vehicle reference point along its x axis [m/s]
    preset : SensorPreset  with an ``odometer`` section
    rng : Generator  the odometer's own stream (scale factor, then noise)

    Returns
    -------
    speed : (m,) ndarray [m/s]
    truth : dict  ``scale_error_ppm``, ``sd_mps``, ``quantum_mps``, ``rate_hz`` (human units in the keys)
    """
    o = preset.odometer
    lo, hi = o["residual_scale"]
    scale = float(rng.choice([-1.0, 1.0]) * rng.uniform(lo, hi))
    noise = rng.standard_normal(len(speed_mps)) * o["sd_mps"]
    out = (1.0 + scale) * np.asarray(speed_mps, float) + noise
    if o["quantum_mps"] > 0.0:
        out = np.round(out / o["quantum_mps"]) * o["quantum_mps"]
    out = np.where(np.asarray(speed_mps) == 0.0, 0.0, out)  # wheels that do not turn give no ticks
    return out, {"scale_error_ppm": scale / PPM_TO_UNIT, "sd_mps": o["sd_mps"], "quantum_mps": o["quantum_mps"],
                 "rate_hz": o["rate_hz"], "model": "speed = (1 + scale_error) v_ref + white noise, rounded to "
                                                    "the quantum; v_ref the true speed of the reference point"}


def _rms(v) -> float:
    return float(np.sqrt(np.mean(np.square(v))))


def noise_record(preset: SensorPreset, unit: UnitNoise | None = None) -> dict:
    """The unit's stochastic parameters in human units for ``meta.true_sensor_errors["noise"]``.

    The scalar keys summarise the three axes of a triad (densities and sigmas: RMS over the axes, the
    correlation time: geometric mean, the drift ``1 / tau`` and diffusion ``2 sigma^2 / tau`` of those
    summaries); ``axes`` holds the
    realised value of every axis, ``datasheet`` the preset's figures the unit was drawn around and
    ``unit_spread`` how.  ``unit`` None: the datasheet figures themselves (an ideal drive's record).
    """
    g, a = preset.gyro, preset.accel
    if unit is None:
        unit = UnitNoise(*(np.full(3, v) for v in (g.white, g.gm_sigma, g.gm_tau_s, a.white, a.gm_sigma, a.gm_tau_s)))
    rec = {}
    for name, p, white_key, white_f, rate_f, rate_u in (
            ("gyro", g, "arw_deg_rth", DEG_RTH_TO_RAD_RTS, RPS_TO_DPH, "dph"),
            ("accel", a, "vrw_mps_rth", MPS_RTH_TO_MPS_RTS, MPS2_TO_MG, "mg")):
        white, sig, tau = unit.triad(name)
        diff_unit = "rad2_per_s3" if name == "gyro" else "m2_per_s5"
        rec[f"{name}_{white_key}"] = _rms(white) / white_f
        rec[f"{name}_bias_instability_{rate_u}"] = _rms(sig) * rate_f
        rec[f"{name}_gm_sigma_{rate_u}"] = _rms(sig) * rate_f
        tau_g = float(np.exp(np.mean(np.log(tau))))
        rec[f"{name}_gm_tau_s"] = tau_g
        rec[f"{name}_gm_drift_per_s"] = 1.0 / tau_g
        rec[f"{name}_gm_diffusion_{diff_unit}"] = 2.0 * _rms(sig) ** 2 / tau_g
    rec["gyro_quantum_arcsec"] = g.quantum * RAD_TO_ARCSEC
    rec["accel_quantum_mps"] = a.quantum
    rec["axes"] = {}
    for name, white_key, white_f, rate_f, rate_u in (("gyro", "arw_deg_rth", DEG_RTH_TO_RAD_RTS, RPS_TO_DPH, "dph"),
                                                     ("accel", "vrw_mps_rth", MPS_RTH_TO_MPS_RTS, MPS2_TO_MG, "mg")):
        white, sig, tau = unit.triad(name)
        for j, axis in enumerate(AXES):
            rec["axes"][f"{name}_{axis}"] = {white_key: float(white[j] / white_f),
                                             f"gm_sigma_{rate_u}": float(sig[j] * rate_f),
                                             "gm_tau_s": float(tau[j])}
    rec["datasheet"] = {"gyro_arw_deg_rth": g.white / DEG_RTH_TO_RAD_RTS, "gyro_gm_sigma_dph": g.gm_sigma * RPS_TO_DPH,
                        "gyro_gm_tau_s": g.gm_tau_s, "accel_vrw_mps_rth": a.white / MPS_RTH_TO_MPS_RTS,
                        "accel_gm_sigma_mg": a.gm_sigma * MPS2_TO_MG, "accel_gm_tau_s": a.gm_tau_s}
    rec["unit_spread"] = preset.spread.to_dict()
    rec["summary"] = ("per triad: densities and sigmas RMS over the axes, tau the geometric mean, drift 1/tau and "
                      "diffusion 2 sigma^2/tau of those summaries; per axis in 'axes'")
    rec["quantisation"] = "running sum of increments quantised (residue bounded by quantum/2)"
    rec["gm_model"] = ("beta_k = exp(-dt/tau) beta_{k-1} + sigma sqrt(1 - exp(-2 dt/tau)) w_k at the IMU rate, per "
                       "axis; truth columns gyro_gm_x..z [rad/s], accel_gm_x..z [m/s^2]")
    return rec


def ideal_preset(preset: SensorPreset) -> SensorPreset:
    """The same preset with every error off (residual ranges, noise, quantum, faults, GNSS noise);
    the installation (mounting, lever arm) is kept."""
    zero = TriadNoise()
    gnss = dict(preset.gnss, outlier_fraction=0.0)
    return SensorPreset(name=preset.name, model=preset.model, gnss_receiver=preset.gnss_receiver,
                        factory_calibration=preset.factory_calibration, gyro=zero, accel=zero,
                        dropped_per_h=0.0, temperature=preset.temperature, gnss=gnss,
                        boresight_rpy=preset.boresight_rpy, lever_imu_to_ant_b=preset.lever_imu_to_ant_b,
                        file=preset.file, lever_imu_to_vehicle_ref_b=preset.lever_imu_to_vehicle_ref_b,
                        odometer=None if preset.odometer is None else
                        dict(preset.odometer, residual_scale=(0.0, 0.0), sd_mps=0.0, quantum_mps=0.0))
