"""Installation YAML (mounting, lever arms, time offset, height reference) and helpers shared by the importers.

An installation file describes how one IMU and one GNSS antenna sit in one vehicle, in human units
with the unit in every key (``calib/installations/*.yaml``; ``docs/importers.md`` is the reference)::

    schema_version: 1
    description: "..."
    vehicle: land                              # land, pedestrian, air, marine or unknown (the default)
    sensor: {model: "...", serial: "...", gnss_receiver: "..."}
    imu_mounting:
      rpy_deg: [180.0, 0.0, 180.0]            # nominal IMU axes in the vehicle frame
      boresight_rpy_deg: [0.0, -6.79, 5.35]   # residual rotation, applied in vehicle axes
    lever_arms_m:                              # points from the system origin, vehicle FRD [m]
      imu: [0.0, 0.0, -0.65]
      gnss_antenna: [0.0, -0.05, -0.65]
      vehicle_ref: [-1.3, 0.0, 0.0]            # optional: the rear-axle centre on the road
    time: {imu_time_offset_s: -0.125,          # added to every IMU time stamp
           gnss_vel_window_s: 0.5}             # optional: the GNSS velocity is the mean over this window
    height: {reference: msl, geoid_undulation_m: -17.0}

Mounting convention.  Each ``*_rpy_deg`` triple ``[roll, pitch, yaw]`` is the z-y-x Euler triple of
the package (``R = Rz(yaw) Ry(pitch) Rx(roll)``, :func:`bins500_graph.base.transform.rpy_to_R`) of a
rotation from the rotated axes into the reference axes.  The mounting is composed as::

    R_vb = R(boresight_rpy) @ R(rpy)

i.e. the nominal mounting takes IMU axes to nominal vehicle axes, and the residual boresight then
corrects the result *in vehicle axes*.  This order is not a matter of taste: on the real drive
(``rtklib-drive-0708``) it is the one of the two orders under which the longitudinal specific force
carries no centripetal acceleration in turns (regression coefficient -0.002 against 0.194 for the
other order); see ``docs/importers.md``.

The lever arm handed to the recording is the antenna relative to the IMU in IMU axes,
``lever_imu_to_ant_b = R_vb.T @ (p_ant_v - p_imu_v)``; the vehicle reference point (where a land
vehicle's lateral and vertical velocities vanish and the wheel speed is measured: the rear-axle centre)
likewise, ``lever_imu_to_vehicle_ref_b = R_vb.T @ (p_ref_v - p_imu_v)`` (files that give the lever arm
in IMU axes, ``lever_imu_to_ant_b_m``, give it as ``lever_imu_to_vehicle_ref_b_m``).  Without it the
reference point is unknown (the recording says so; the filter then widens the constraint's sigma).

Heights.  ``reference: ellipsoid`` (heights are WGS-84 ellipsoidal; nothing to do) or ``reference:
msl`` with a constant ``geoid_undulation_m`` N (``h = H_msl + N``).  A geoid model is not used: over a
drive of a few kilometres N changes by centimetres, far below the GNSS height sigma.

References
----------
Groves, P. D. (2013). *Principles of GNSS, Inertial, and Multisensor Integrated Navigation
Systems*, 2nd ed., sections 2.2 (frames and rotations), 2.4.4 (geoid and orthometric height),
14.2.5 (lever arm).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import FIX_RTK_FIXED, VEHICLES, InstallationMeta, SensorMeta
from bins500_graph.base.transform import rpy_to_R
from bins500_graph.base.units import DEG_TO_RAD
from bins500_graph.calibration.file import calibration_to_dict, new_provenance
from bins500_graph.calibration.model import Calibration
from bins500_graph.config import safe_load_yaml
from bins500_graph.io.mcap import write_recording

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
GPS_EPOCH_UNIX_S = 315_964_800  # 1980-01-06T00:00:00 on the 1970 calendar (GPST has no leap seconds)
GPS_EPOCH_UNIX_NS = GPS_EPOCH_UNIX_S * 1_000_000_000

_TOP_KEYS = ("schema_version", "description", "vehicle", "sensor", "imu_mounting", "lever_arms_m",
             "lever_imu_to_ant_b_m", "lever_imu_to_vehicle_ref_b_m", "time", "height")
_SENSOR_KEYS = ("model", "serial", "gnss_receiver")
_MOUNT_KEYS = ("rpy_deg", "boresight_rpy_deg")
_LEVER_KEYS = ("imu", "gnss_antenna")
_LEVER_OPTIONAL_KEYS = ("vehicle_ref",)
_TIME_KEYS = ("imu_time_offset_s", "gnss_vel_window_s")
_HEIGHT_KEYS = ("reference", "geoid_undulation_m")
HEIGHT_REFERENCES = ("ellipsoid", "msl")


@dataclass(frozen=True)
class HeightSpec:
    """How the GNSS heights of a source relate to the WGS-84 ellipsoid.

    ``reference`` is ``"ellipsoid"`` or ``"msl"``; for ``"msl"`` the constant geoid undulation
    ``geoid_undulation_m`` N [m] gives ``h = H + N``.
    """

    reference: str = "ellipsoid"
    geoid_undulation_m: float | None = None

    def to_ellipsoidal(self, h_src: np.ndarray) -> tuple[np.ndarray, str]:
        """Ellipsoidal heights (k,) [m] and a one-line note on the conversion for ``meta.source``."""
        h_src = np.asarray(h_src, dtype=float)
        if self.reference == "ellipsoid":
            return h_src.copy(), "heights are ellipsoidal in the source; not converted"
        n_m = float(self.geoid_undulation_m)
        return h_src + n_m, (f"source heights above mean sea level; h_ellipsoid = H_msl + N with a "
                             f"constant geoid undulation N = {n_m:+.3f} m")


@dataclass(frozen=True)
class Installation:
    """Mounting, lever arm, time offset, height reference and sensor names, SI.

    Parameters
    ----------
    R_vb : (3, 3) ndarray
        Rotation from IMU axes ``b`` to vehicle axes ``v`` (FRD).
    lever_imu_to_ant_b : (3,) ndarray [m]
        Antenna phase centre relative to the IMU origin, IMU axes.
    lever_imu_to_vehicle_ref_b : (3,) ndarray [m] or None
        The vehicle reference point (rear-axle centre) relative to the IMU origin, IMU axes; None: unknown.
    imu_time_offset_s : float [s]
        Added to every IMU time stamp.
    gnss_vel_window_s : float [s]
        The GNSS velocity is the mean velocity over this window centred on its epoch (0: at the epoch).
    height : HeightSpec
    sensor : dict
        ``model``, ``serial``, ``gnss_receiver`` (strings) where given.
    vehicle : str
        What carries the IMU (:data:`~bins500_graph.base.tables.VEHICLES`; default ``unknown``).
    content : dict
        The file's content as loaded (for provenance); ``path`` and ``sha256`` of the file.
    """

    R_vb: np.ndarray = field(default_factory=lambda: np.eye(3))
    lever_imu_to_ant_b: np.ndarray = field(default_factory=lambda: np.zeros(3))
    lever_imu_to_vehicle_ref_b: np.ndarray | None = None
    imu_time_offset_s: float = 0.0
    gnss_vel_window_s: float = 0.0
    height: HeightSpec = field(default_factory=HeightSpec)
    sensor: dict[str, str] = field(default_factory=dict)
    vehicle: str = "unknown"
    content: dict[str, Any] = field(default_factory=dict)
    path: str | None = None
    sha256: str | None = None

    def meta(self) -> InstallationMeta:
        """The recording's :class:`~bins500_graph.base.tables.InstallationMeta`."""
        ref = self.lever_imu_to_vehicle_ref_b
        return InstallationMeta(R_vb=np.array(self.R_vb, dtype=float),
                                lever_imu_to_ant_b=np.array(self.lever_imu_to_ant_b, dtype=float),
                                vehicle=self.vehicle,
                                lever_imu_to_vehicle_ref_b=None if ref is None else np.array(ref, dtype=float),
                                gnss_vel_window_s=float(self.gnss_vel_window_s))

    def sensor_meta(self, imu_rate_hz: float, output: str, *, default_model: str = "unknown",
                    default_serial: str = "unknown", default_receiver: str = "unknown") -> SensorMeta:
        """A :class:`~bins500_graph.base.tables.SensorMeta` with this file's names (or the defaults)."""
        return SensorMeta(model=self.sensor.get("model", default_model),
                          serial=self.sensor.get("serial", default_serial),
                          imu_rate_hz=float(imu_rate_hz), output=output,
                          gnss_receiver=self.sensor.get("gnss_receiver", default_receiver))

    def provenance(self) -> dict[str, Any]:
        """Plain dict for ``meta.source["installation"]``."""
        return {"path": self.path, "sha256": self.sha256, "content": copy.deepcopy(self.content),
                "R_vb": np.asarray(self.R_vb).round(12).tolist(),
                "lever_imu_to_ant_b_m": np.asarray(self.lever_imu_to_ant_b).round(12).tolist(),
                "imu_time_offset_s": self.imu_time_offset_s, "gnss_vel_window_s": self.gnss_vel_window_s,
                "vehicle": self.vehicle,
                "lever_imu_to_vehicle_ref_b_m": (None if self.lever_imu_to_vehicle_ref_b is None else
                                                 np.asarray(self.lever_imu_to_vehicle_ref_b).round(12).tolist()),
                "height_reference": self.height.reference,
                "geoid_undulation_m": self.height.geoid_undulation_m}


# ---------------------------------------------------------------- strict parsing helpers


def fail(message: str, path=None) -> None:
    """Raise the one-line :class:`Bins500Error` of bad input."""
    raise Bins500Error(message, path)


def check_keys(section: Any, allowed: tuple[str, ...], where: str, path) -> Mapping:
    """``section`` must be a mapping whose keys are all in ``allowed``; returns it."""
    if not isinstance(section, Mapping):
        fail(f"{where} must be a mapping, got {type(section).__name__}", path)
    unknown = [str(k) for k in section if k not in allowed]
    if unknown:
        fail(f"unknown key(s) {unknown} in {where} (allowed: {list(allowed)})", path)
    return section


def number(value: Any, where: str, path) -> float:
    """A finite float (booleans and strings rejected)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        fail(f"{where} must be a finite number, got {value!r}", path)
    return float(value)


def vector3(value: Any, where: str, path) -> np.ndarray:
    """A list of three finite numbers as a (3,) array."""
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        fail(f"{where} must be a list of 3 numbers, got {value!r}", path)
    return np.array([number(v, f"{where}[{i}]", path) for i, v in enumerate(value)])


def load_yaml(path: str | os.PathLike, what: str) -> dict[str, Any]:
    """Read a YAML mapping; missing, empty or malformed files raise :class:`Bins500Error`."""
    import yaml


    path = Path(path)
    if not path.is_file():
        fail(f"{what} not found", path)
    try:
        content = safe_load_yaml(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        fail(f"{what} is not valid YAML ({' '.join(str(exc).split())})", path)
    if content is None:
        fail(f"{what} is empty", path)
    if not isinstance(content, dict):
        fail(f"{what} must be a YAML mapping", path)
    return content


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 hex digest of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def require_file(path: str | os.PathLike, what: str) -> Path:
    """The path of an existing, non-empty file, else :class:`Bins500Error`."""
    path = Path(path)
    if not path.exists():
        fail(f"{what} not found", path)
    if not path.is_file():
        fail(f"{what} is not a regular file", path)
    if path.stat().st_size == 0:
        fail(f"{what} is empty", path)
    return path


# ---------------------------------------------------------------- installation files


def parse_height(section: Any, where: str, path) -> HeightSpec:
    """A ``height: {reference, geoid_undulation_m}`` block."""
    check_keys(section, _HEIGHT_KEYS, where, path)
    reference = section.get("reference")
    if reference not in HEIGHT_REFERENCES:
        fail(f"{where}.reference must be one of {list(HEIGHT_REFERENCES)}, got {reference!r}", path)
    undulation = section.get("geoid_undulation_m")
    if reference == "msl":
        if undulation is None:
            fail(f"{where}: reference msl needs geoid_undulation_m (h = H_msl + N)", path)
        undulation = number(undulation, f"{where}.geoid_undulation_m", path)
        if abs(undulation) > 150.0:
            fail(f"{where}.geoid_undulation_m = {undulation} m is outside the Earth's -107..+86 m", path)
    elif undulation is not None:
        fail(f"{where}: geoid_undulation_m is only meaningful with reference msl", path)
    return HeightSpec(reference=reference, geoid_undulation_m=undulation)


def installation_from_dict(content: Mapping[str, Any], path=None) -> Installation:
    """Build an :class:`Installation` from a loaded installation mapping (strict)."""
    check_keys(content, _TOP_KEYS, "installation", path)
    version = content.get("schema_version", SCHEMA_VERSION)
    if version != SCHEMA_VERSION:
        fail(f"installation schema_version {version!r} not supported (expected {SCHEMA_VERSION})", path)
    sensor = {}
    if "sensor" in content:
        check_keys(content["sensor"], _SENSOR_KEYS, "sensor", path)
        for key, value in content["sensor"].items():
            if not isinstance(value, (str, int)) or isinstance(value, bool):
                fail(f"sensor.{key} must be a string, got {value!r}", path)
            sensor[key] = str(value)

    vehicle = content.get("vehicle", "unknown")
    if vehicle not in VEHICLES:
        fail(f"vehicle {vehicle!r} unknown (one of {', '.join(VEHICLES)})", path)

    R_vb = np.eye(3)
    if "imu_mounting" in content:
        mounting = check_keys(content["imu_mounting"], _MOUNT_KEYS, "imu_mounting", path)
        rpy = vector3(mounting.get("rpy_deg", [0.0, 0.0, 0.0]), "imu_mounting.rpy_deg", path)
        bore = vector3(mounting.get("boresight_rpy_deg", [0.0, 0.0, 0.0]),
                       "imu_mounting.boresight_rpy_deg", path)
        # nominal mounting first (IMU -> nominal vehicle axes), then the residual in vehicle axes
        R_vb = rpy_to_R(*(bore * DEG_TO_RAD)) @ rpy_to_R(*(rpy * DEG_TO_RAD))

    if "lever_arms_m" in content and ("lever_imu_to_ant_b_m" in content
                                      or "lever_imu_to_vehicle_ref_b_m" in content):
        fail("give either lever_arms_m (vehicle frame points) or lever_imu_to_ant_b_m / "
             "lever_imu_to_vehicle_ref_b_m (IMU axes), not both", path)
    lever_b = np.zeros(3)
    ref_b = None
    if "lever_arms_m" in content:
        arms = check_keys(content["lever_arms_m"], _LEVER_KEYS + _LEVER_OPTIONAL_KEYS, "lever_arms_m", path)
        missing = [k for k in _LEVER_KEYS if k not in arms]
        if missing:
            fail(f"lever_arms_m lacks {missing}", path)
        p_imu_v = vector3(arms["imu"], "lever_arms_m.imu", path)
        p_ant_v = vector3(arms["gnss_antenna"], "lever_arms_m.gnss_antenna", path)
        lever_b = R_vb.T @ (p_ant_v - p_imu_v)
        if "vehicle_ref" in arms:
            ref_b = R_vb.T @ (vector3(arms["vehicle_ref"], "lever_arms_m.vehicle_ref", path) - p_imu_v)
    else:
        if "lever_imu_to_ant_b_m" in content:
            lever_b = vector3(content["lever_imu_to_ant_b_m"], "lever_imu_to_ant_b_m", path)
        if "lever_imu_to_vehicle_ref_b_m" in content:
            ref_b = vector3(content["lever_imu_to_vehicle_ref_b_m"], "lever_imu_to_vehicle_ref_b_m", path)
    for name, lever in (("antenna", lever_b), ("vehicle reference", ref_b)):
        if lever is not None and np.linalg.norm(lever) > 50.0:
            fail(f"{name} lever arm of {np.linalg.norm(lever):.1f} m is implausible (units are metres)", path)

    offset_s = vel_window_s = 0.0
    if "time" in content:
        time_section = check_keys(content["time"], _TIME_KEYS, "time", path)
        if "imu_time_offset_s" in time_section:
            offset_s = number(time_section["imu_time_offset_s"], "time.imu_time_offset_s", path)
        if "gnss_vel_window_s" in time_section:
            vel_window_s = number(time_section["gnss_vel_window_s"], "time.gnss_vel_window_s", path)
            if not 0.0 <= vel_window_s <= 5.0:
                fail(f"time.gnss_vel_window_s = {vel_window_s:g} s is outside [0, 5] s", path)

    height = HeightSpec()
    if "height" in content:
        height = parse_height(content["height"], "height", path)
    return Installation(R_vb=R_vb, lever_imu_to_ant_b=lever_b, lever_imu_to_vehicle_ref_b=ref_b,
                        imu_time_offset_s=offset_s, gnss_vel_window_s=vel_window_s,
                        height=height, sensor=sensor, vehicle=str(vehicle), content=copy.deepcopy(dict(content)),
                        path=None if path is None else os.fspath(path))


def load_installation(path: str | os.PathLike) -> Installation:
    """Load and check an installation YAML file (see the module docstring for the schema)."""
    content = load_yaml(path, "installation file")
    inst = installation_from_dict(content, path)
    return dataclasses.replace(inst, sha256=file_sha256(path))


# ---------------------------------------------------------------- shared import helpers

ACCEL_NORM_MIN_MPS2 = 2.0  # median |f| below this: the unit is probably g while the mapping says m/s^2
ACCEL_NORM_MAX_MPS2 = 30.0  # median |f| above this: already m/s^2 while the mapping says g


def check_accel_magnitude(f_b: np.ndarray, unit: str, path) -> float:
    """Reject accelerometer data whose median magnitude shows a wrong unit; returns the median [m/s^2].

    A land vehicle's median specific-force magnitude is close to 1 g.  Data read as g that is
    really m/s^2 gives about 96 m/s^2; data read as m/s^2 that is really g gives about 1.
    """
    norm = float(np.median(np.linalg.norm(np.asarray(f_b, float), axis=1)))
    if norm > ACCEL_NORM_MAX_MPS2:
        fail(f"accelerometer median |f| = {norm:.1f} m/s^2 after converting from {unit}; "
             f"the data look like m/s^2 already (expected about 9.8)", path)
    if norm < ACCEL_NORM_MIN_MPS2:
        fail(f"accelerometer median |f| = {norm:.3f} m/s^2 after converting from {unit}; "
             f"the data look like g (expected about 9.8)", path)
    return norm


def check_increasing(t: np.ndarray, what: str, path, *, first_row: int = 0, label: str = "row") -> None:
    """Times must increase strictly; names the first offending row (1-based after ``first_row`` lines)."""
    bad = np.flatnonzero(np.diff(np.asarray(t)) <= 0)
    if len(bad):
        i = int(bad[0]) + 1
        fail(f"{what} time does not increase at {label} {i + 1 + first_row} (goes from "
             f"{t[i - 1]} to {t[i]})", path)


def increments_from_rates(t_s: np.ndarray, rate: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Increments of rate samples over the interval ending at each sample.

    Parameters
    ----------
    t_s : (k,) ndarray [s]
        Strictly increasing sample times.
    rate : (k, 3) ndarray
        Rates (rad/s or m/s^2), held constant over the interval that ends at the sample.

    Returns
    -------
    dt : (k,) ndarray [s]
        ``t_s[i] - t_s[i-1]``; the first sample gets the nominal (median) interval.
    increments : (k, 3) ndarray
        ``rate * dt``.
    nominal_dt : float [s]
    """
    dt = np.empty(len(t_s))
    dt[1:] = np.diff(t_s)
    nominal_dt = float(np.median(dt[1:])) if len(t_s) > 1 else float("nan")
    dt[0] = nominal_dt
    return dt, np.asarray(rate, float) * dt[:, None], nominal_dt


def median_rate_hz(t_s: np.ndarray) -> float:
    """Rate from the median interval [Hz] (NaN for fewer than two samples)."""
    return float(1.0 / np.median(np.diff(t_s))) if len(t_s) > 1 else float("nan")


def validate(rec, path=None):
    """Hand the recording to :func:`bins500_graph.io.validate.validate_recording` where it exists."""
    try:
        from bins500_graph.io.validate import validate_recording
    except ImportError:  # the validator is optional for the importers
        log.warning("bins500_graph.io.validate not available; recording not validated")
        return rec
    return validate_recording(rec, path)


def identity_calibration_dict(sensor: SensorMeta) -> dict[str, Any]:
    """Factory-calibration snapshot for a unit without a published calibration: the identity."""

    provenance = new_provenance("manual", notes="no factory calibration published; identity "
                                "(zero bias, scale and misalignment)", unit_model=sensor.model)
    return calibration_to_dict(Calibration(unit_serial=sensor.serial, provenance=provenance))


def check_output(output: str | os.PathLike, force: bool, inputs: tuple = ()) -> Path:
    """Refuse (before any work) an existing output without ``force`` or an output that is an input."""
    output = Path(output)
    for p in inputs:
        if p is not None and Path(p).exists() and output.exists() and os.path.samefile(p, output):
            fail("output would overwrite an input file", output)
    if output.exists() and not force:
        raise Bins500Error("output exists (use --force to overwrite)", output, exit_code=3)
    if output.exists() and output.is_dir():
        fail("output is a directory", output)
    if not output.parent.exists():
        fail("output folder does not exist", output.parent)
    return output


def write_imported(rec, output: str | os.PathLike, force: bool) -> tuple[Path, dict[str, Any]]:
    """Validate an imported recording, write it atomically and return its path and summary line data."""

    rec = validate(rec, output)
    path = write_recording(output, rec, overwrite=force)
    gnss = rec.gnss
    fixed = int((gnss["fix"].to_numpy() == FIX_RTK_FIXED).sum()) if len(gnss) else 0
    summary = {"path": str(path), "duration_s": rec.duration_s, "imu_rate_hz": rec.imu_rate_hz,
               "imu_samples": len(rec.imu), "gnss_rate_hz": rec.meta.gnss_rate_hz,
               "gnss_epochs": len(gnss), "gnss_rtk_fixed": fixed}
    log.info("wrote %s", path)
    return path, summary


def summary_line(summary: Mapping[str, Any]) -> str:
    """One human line about an imported recording."""
    return (f"wrote {summary['path']}: {summary['duration_s']:.1f} s, IMU {summary['imu_samples']} samples at "
            f"{summary['imu_rate_hz']:.1f} Hz, GNSS {summary['gnss_epochs']} epochs at "
            f"{summary['gnss_rate_hz']:.2f} Hz ({summary['gnss_rtk_fixed']} RTK fixed)")


def record_repairs(source: dict[str, Any], repairs: list[dict[str, Any]]) -> dict[str, Any]:
    """``source`` with the importer's repair records appended to ``repairs`` and their messages to ``notes``.

    The records have the shape of :meth:`bins500_graph.io.validate.Finding.to_dict`, so the reader's
    flag table and ``bins500 info`` treat them like the validator's own repairs.
    """
    out = dict(source)
    out["repairs"] = [dict(r) for r in out.get("repairs", [])] + [dict(r) for r in repairs]
    out["notes"] = list(out.get("notes", [])) + [r["message"] for r in repairs]
    return out
