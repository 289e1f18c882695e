"""The recording's metadata records (MCAP metadata, one JSON document each) <-> :class:`RecordingMeta`.

Records: ``bins500`` (format name, version, writer), ``recording`` (t0_ns, time system, height
reference, GNSS rate), ``sensor``, ``installation``, ``factory_calibration``, ``true_sensor_errors``
(simulated drives), ``alignment``, ``source`` and ``statistics`` (the write-time results of
:func:`bins500_graph.io.validate.inspect_recording`, which let :func:`bins500_graph.io.mcap.info.read_info`
answer without decoding a sample).  JSON is strict: non-finite floats are stored as null.

References
----------
Foxglove (2022). MCAP file format specification, https://mcap.dev/spec (records, CRCs, summary).
ROS 2 design, "Interface definition" (``.msg`` syntax), https://design.ros2.org/articles/interface_definition.html.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
from typing import Any

import numpy as np

from bins500_graph._version import __version__
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import InstallationMeta, Recording, RecordingMeta, SensorMeta
from bins500_graph.io.mcap.schema import FORMAT_NAME, FORMAT_VERSION

log = logging.getLogger(__name__)


def _jsonable(obj: Any) -> Any:
    """Plain JSON types; numpy arrays to lists; non-finite floats to null (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (str, int, bool)) or obj is None:
        return obj
    if dataclasses.is_dataclass(obj):
        return _jsonable(dataclasses.asdict(obj))
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"cannot store {type(obj).__name__} in recording metadata")


def _dumps(obj: Any) -> str:
    return json.dumps(_jsonable(obj), allow_nan=False, separators=(",", ":"))


def float_or_nan(value: Any) -> float:
    return float("nan") if value is None else float(value)


def meta_records(rec: Recording, statistics: dict[str, Any]) -> list[tuple[str, dict[str, str]]]:
    meta = rec.meta
    sensor = dataclasses.asdict(meta.sensor)
    inst = meta.installation
    ref = inst.lever_imu_to_vehicle_ref_b
    installation = {"R_vb": np.asarray(inst.R_vb, dtype=float),
                    "lever_imu_to_ant_b_m": np.asarray(inst.lever_imu_to_ant_b, dtype=float),
                    "vehicle": inst.vehicle,
                    "lever_imu_to_vehicle_ref_b_m": None if ref is None else np.asarray(ref, dtype=float),
                    "gnss_vel_window_s": float(inst.gnss_vel_window_s)}
    recording = {"t0_ns": int(meta.t0_ns), "time_system": meta.time_system,
                 "height_reference": meta.height_reference, "gnss_rate_hz": meta.gnss_rate_hz}
    records = [("bins500", {"format": FORMAT_NAME, "format_version": str(FORMAT_VERSION),
                            "writer": f"bins500-graph {__version__}"}),
               ("recording", {"json": _dumps(recording)}),
               ("sensor", {"json": _dumps(sensor)}),
               ("installation", {"json": _dumps(installation)})]
    for name in ("factory_calibration", "true_sensor_errors"):
        value = getattr(meta, name)
        if value is not None:
            records.append((name, {"json": _dumps(value)}))
    records += [("alignment", {"json": _dumps(meta.alignment)}),
                ("source", {"json": _dumps(meta.source)}),
                ("statistics", {"json": _dumps(statistics)})]
    return records


def meta_from_records(records: dict[str, dict[str, str]], path) -> RecordingMeta:
    fmt = records.get("bins500")
    if fmt is None or fmt.get("format") != FORMAT_NAME:
        raise Bins500Error("not a bins500 recording (no 'bins500' metadata record); convert other "
                           "MCAP files with `bins500 import ros2`", path)
    try:
        version = int(fmt.get("format_version", "0"))
    except ValueError:
        raise Bins500Error(f"unreadable format version {fmt.get('format_version')!r}", path) from None
    if version > FORMAT_VERSION:
        raise Bins500Error(f"written in recording format version {version}; this bins500-graph reads "
                           f"up to version {FORMAT_VERSION} (upgrade bins500-graph)", path)

    def load(name: str, required: bool = True) -> Any:
        rec = records.get(name)
        if rec is None:
            if required:
                raise Bins500Error(f"lacks the '{name}' metadata record", path)
            return None
        try:
            return json.loads(rec["json"])
        except (KeyError, ValueError) as exc:
            raise Bins500Error(f"corrupt '{name}' metadata record ({exc})", path) from None

    recording = load("recording")
    sensor_d = load("sensor")
    known = {f.name for f in dataclasses.fields(SensorMeta)}
    unknown = sorted(set(sensor_d) - known)
    if unknown:
        log.warning("%s: ignoring unknown sensor metadata keys %s", path, unknown)
    sensor_kw = {k: v for k, v in sensor_d.items() if k in known}
    if "imu_rate_hz" in sensor_kw:
        sensor_kw["imu_rate_hz"] = float_or_nan(sensor_kw["imu_rate_hz"])
    inst = load("installation")
    try:
        # files written before the vehicle keys existed: an unknown vehicle, reference point unknown
        ref = inst.get("lever_imu_to_vehicle_ref_b_m")
        vehicle = str(inst.get("vehicle", "unknown"))  # InstallationMeta checks it
        installation = InstallationMeta(
            R_vb=np.asarray(inst["R_vb"], dtype=float).reshape(3, 3),
            lever_imu_to_ant_b=np.asarray(inst["lever_imu_to_ant_b_m"], dtype=float).reshape(3),
            vehicle=vehicle, lever_imu_to_vehicle_ref_b=None if ref is None else np.asarray(ref, dtype=float).reshape(3),
            gnss_vel_window_s=float(inst.get("gnss_vel_window_s", 0.0)))
    except (KeyError, TypeError, ValueError, Bins500Error) as exc:
        raise Bins500Error(f"corrupt 'installation' metadata record ({exc})", path) from None
    return RecordingMeta(
        source=load("source", False) or {},
        sensor=SensorMeta(**sensor_kw),
        installation=installation,
        factory_calibration=load("factory_calibration", False),
        true_sensor_errors=load("true_sensor_errors", False),
        alignment=load("alignment", False) or {},
        gnss_rate_hz=float_or_nan(recording.get("gnss_rate_hz")),
        t0_ns=int(recording.get("t0_ns", 0)),
        time_system=recording.get("time_system", "relative"),
        height_reference=recording.get("height_reference", "ellipsoid"))
