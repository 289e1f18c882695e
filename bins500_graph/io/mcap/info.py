"""A recording's summary without decoding any sample: :func:`read_info`.

The container is read once to verify its CRCs (and hash it); everything else comes from the MCAP
summary (channels, message counts) and the metadata records, including the write-time ``statistics``.

References
----------
Foxglove (2022). MCAP file format specification, https://mcap.dev/spec (records, CRCs, summary).
ROS 2 design, "Interface definition" (``.msg`` syntax), https://design.ros2.org/articles/interface_definition.html.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from typing import Any

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import FIX_NAMES
from bins500_graph.io.mcap.container import Container, channel_type, open_container
from bins500_graph.io.mcap.metadata import float_or_nan, meta_from_records
from bins500_graph.io.mcap.schema import (FORMAT_NAME, IMU_INCREMENT_BATCH, IMU_RATE_BATCH, TOPIC_GNSS, TOPIC_IMU,
                                          TOPIC_ODOMETER, TOPIC_REFERENCE, TOPIC_TEMPERATURE, TOPIC_TRUTH)


def read_info(path) -> dict[str, Any]:
    """Summary of a recording without decoding any sample.

    The container is read once to verify its CRCs (and hash it); everything else comes from the
    MCAP summary (channels, message counts) and the metadata records, including the write-time
    ``statistics`` (sample counts, measured rates, gaps, GNSS fix counts, check findings).

    Returns
    -------
    dict
        Keys include ``path, size_bytes, sha256, format_version, channels, t0_ns, duration_s,
        imu_rate_hz, imu_sample_count, imu_output, imu_gaps, imu_gap_count, gnss_available,
        gnss_rate_hz, gnss_fix_count, gnss_fix_counts, temperature_sample_count, has_truth,
        truth_sample_count, odometer_sample_count, odometer_rate_hz, sensor, installation, factory_calibration, true_sensor_errors,
        alignment, source, findings, sanity_checks`` (SI units, unit in the key).

    Raises
    ------
    Bins500Error
        The file is not a readable bins500 recording, or its checks refuse it (the same problems
        :func:`~bins500_graph.io.mcap.reader.read_recording` refuses).
    """
    c = open_container(path)
    try:
        return _info(c)
    except Bins500Error:
        raise
    except Exception as exc:  # noqa: BLE001
        raise Bins500Error(f"corrupt recording metadata ({type(exc).__name__}: {exc})", c.path) from None
    finally:
        c.close()


def _info(c: Container) -> dict[str, Any]:
    meta = meta_from_records(c.metadata, c.path)
    imu_ch = c.channel(TOPIC_IMU)
    if imu_ch is None:
        raise Bins500Error(f"no IMU channel '{TOPIC_IMU}' in the recording", c.path)
    channel_type(c, imu_ch, (IMU_INCREMENT_BATCH, IMU_RATE_BATCH))
    stats_rec = c.metadata.get("statistics")
    if stats_rec is None:
        raise Bins500Error("lacks the 'statistics' metadata record", c.path)
    stats = json.loads(stats_rec["json"])
    findings = stats.get("findings", [])
    for f in findings:
        if f["severity"] == "error":
            raise Bins500Error(f["message"], c.path)
    imu, gnss_s = stats["imu"], stats.get("gnss", {})
    t0 = meta.t0_ns
    t_first, t_last = imu.get("t_first_ns"), imu.get("t_last_ns")
    duration = (((t_last - t0) / 1e9) - ((t_first - t0) / 1e9)) if t_first is not None else 0.0

    channels = [{"topic": ch.topic, "schema": c.schema_name(ch), "message_encoding": ch.message_encoding,
                 "message_count": c.message_count(ch)}
                for ch in sorted(c.summary.channels.values(), key=lambda ch: ch.id)]
    gnss_ch = c.channel(TOPIC_GNSS)
    gnss_available = gnss_ch is not None and c.message_count(gnss_ch) != 0 and gnss_s.get("count", 0) > 0
    temp_ch, truth_ch = c.channel(TOPIC_TEMPERATURE), c.channel(TOPIC_TRUTH)
    gnss_measured = float_or_nan(gnss_s.get("rate_hz"))
    gnss_rate = meta.gnss_rate_hz if math.isfinite(meta.gnss_rate_hz) else gnss_measured

    checks = [{"check": "container", "status": "ok",
               "message": "MCAP CRCs verified" if c.data_crc_checked else "MCAP summary verified (no data CRC)"}]
    if not gnss_available:
        checks.append({"check": "gnss_missing", "status": "warning",
                       "message": f"no GNSS {'channel' if gnss_ch is None else 'fixes'}: a free-inertial "
                                  "recording"})
    for f in findings:
        if f["kind"] == "gnss_missing" and not gnss_available:
            continue
        checks.append({"check": f["kind"], "status": "info" if f["severity"] == "info" else "warning",
                       "message": f["message"]})
    if len(checks) == 1:
        checks.append({"check": "samples", "status": "ok",
                       "message": "time order, finiteness, units and GNSS plausibility checks passed"})

    info: dict[str, Any] = {
        "path": str(c.path),
        "size_bytes": len(c.data),
        "sha256": hashlib.sha256(c.data).hexdigest(),
        "format": FORMAT_NAME,
        "format_version": int(c.metadata["bins500"].get("format_version", 0)),
        "writer": c.metadata["bins500"].get("writer"),
        "profile": c.header.profile,
        "compression": sorted({ci.compression for ci in c.summary.chunk_indexes}),
        "channels": channels,
        "t0_ns": int(t0),
        "time_system": meta.time_system,
        "height_reference": meta.height_reference,
        "start_t_s": float_or_nan(imu.get("t_first_s")),
        "duration_s": float(duration),
        "imu_rate_hz": float_or_nan(imu.get("rate_hz")),
        "imu_sample_count": int(imu.get("count_kept", imu.get("count", 0))),
        "imu_output": imu.get("output", meta.sensor.output),
        "imu_gap_count": int(imu.get("gap_count", 0)),
        "imu_gaps": imu.get("gaps", []),
        "imu_nonfinite_count": int(imu.get("nonfinite_count", 0)),
        "accel_median_sf_mps2": float_or_nan(imu.get("accel_median_sf_mps2")),
        "gnss_available": bool(gnss_available),
        "gnss_rate_hz": gnss_rate if gnss_available else float("nan"),
        "gnss_measured_rate_hz": gnss_measured if gnss_available else float("nan"),
        "gnss_fix_count": int(gnss_s.get("count_kept", gnss_s.get("count", 0))) if gnss_available else 0,
        "gnss_fix_counts": gnss_s.get("fix_counts", {}) if gnss_available else
        {name: 0 for name in FIX_NAMES.values()},
        "gnss_jump_count": int(gnss_s.get("jump_count", 0)),
        "temperature_sample_count": int(stats.get("temperature", {}).get("count", 0)) if temp_ch else 0,
        "odometer_sample_count": int(stats.get("odometer", {}).get("count", 0)) if c.channel(TOPIC_ODOMETER) else 0,
        "odometer_rate_hz": (float_or_nan(stats.get("odometer", {}).get("rate_hz")) if c.channel(TOPIC_ODOMETER)
                             else float("nan")),
        "has_truth": truth_ch is not None,
        "truth_sample_count": int(stats.get("truth", {}).get("count", 0)) if truth_ch else 0,
        "truth_rate_hz": float_or_nan(stats.get("truth", {}).get("rate_hz")) if truth_ch else float("nan"),
        "has_reference": c.channel(TOPIC_REFERENCE) is not None,
        "reference_message_count": c.message_count(c.channel(TOPIC_REFERENCE)) if c.channel(TOPIC_REFERENCE) else 0,
        "sensor": dataclasses.asdict(meta.sensor),
        "installation": {"R_vb": meta.installation.R_vb.tolist(),
                         "lever_imu_to_ant_b_m": meta.installation.lever_imu_to_ant_b.tolist(),
                         "vehicle": meta.installation.vehicle,
                         "lever_imu_to_vehicle_ref_b_m": (None if meta.installation.lever_imu_to_vehicle_ref_b is None
                                                          else meta.installation.lever_imu_to_vehicle_ref_b.tolist())},
        "factory_calibration": meta.factory_calibration,
        "true_sensor_errors": meta.true_sensor_errors,
        "alignment": meta.alignment,
        "source": meta.source,
        "findings": [f for f in findings if f["severity"] != "error"],
        "sanity_checks": checks,
    }
    return info
