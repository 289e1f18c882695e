"""``bins500 info REC.mcap [--json]``: what a recording holds, without decoding its samples."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any
from bins500_graph.io.mcap import read_info


def _fmt(value: Any, digits: int = 6) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return "-" if not math.isfinite(value) else f"{value:.{digits}g}"
    return str(value)


def _json_ready(obj: Any) -> Any:
    """NaN/inf to null so the output is strict JSON."""
    if isinstance(obj, dict):
        return {k: _json_ready(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_json_ready(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def run(recording: Path, json_out: bool = False) -> dict[str, Any]:
    """Print the summary of ``recording`` as a table, or as JSON with ``json_out``.

    Returns the :func:`bins500_graph.io.mcap.info.read_info` dictionary.
    """

    info = read_info(recording)
    if json_out:
        print(json.dumps(_json_ready(info), indent=2, allow_nan=False))
        return info

    from rich.console import Console
    from rich.table import Table

    console = Console()
    overview = Table(title=f"{info['path']}", show_header=False, title_justify="left")
    overview.add_column("key", style="bold")
    overview.add_column("value")
    sensor, inst = info["sensor"], info["installation"]
    rows = [
        ("format", f"{info['format']} v{info['format_version']} ({info['writer']})"),
        ("size", f"{info['size_bytes'] / 1e6:.1f} MB, chunks {', '.join(info['compression']) or 'none'}"),
        ("time", f"t0_ns {info['t0_ns']} ({info['time_system']}), duration {_fmt(info['duration_s'])} s"),
        ("sensor", f"{sensor['model']} s/n {sensor['serial']}, output {info['imu_output']}"
                   + (f", preset {sensor['preset']}" if sensor.get("preset") else "")),
        ("IMU", f"{info['imu_sample_count']} samples at {_fmt(info['imu_rate_hz'])} Hz "
                f"(declared {_fmt(sensor['imu_rate_hz'])}), {info['imu_gap_count']} gaps"),
        ("GNSS", (f"{info['gnss_fix_count']} fixes at {_fmt(info['gnss_rate_hz'])} Hz; "
                  + ", ".join(f"{k} {v}" for k, v in info["gnss_fix_counts"].items() if v))
         if info["gnss_available"] else "none (free-inertial)"),
        ("receiver", sensor.get("gnss_receiver", "-")),
        ("temperature", f"{info['temperature_sample_count']} samples"),
        ("odometer", f"{info['odometer_sample_count']} samples at {_fmt(info['odometer_rate_hz'])} Hz"
         if info.get("odometer_sample_count") else "none"),
        ("truth", f"{info['truth_sample_count']} samples at {_fmt(info['truth_rate_hz'])} Hz"
         if info["has_truth"] else "none"),
        ("reference", (f"{info['reference_message_count']} messages ("
                       + str((info["source"].get("reference") or {}).get("source", "?")) + ")")
         if info.get("has_reference") else "none"),
        ("R_vb", "[" + "; ".join(" ".join(f"{x:.9g}" for x in row) for row in inst["R_vb"]) + "]"),
        ("lever IMU->antenna", " ".join(f"{x:+.3f}" for x in inst["lever_imu_to_ant_b_m"]) + " m (b)"),
        ("vehicle", inst.get("vehicle", "unknown") + (
            ", reference point " + " ".join(f"{x:+.3f}" for x in inst["lever_imu_to_vehicle_ref_b_m"]) + " m (b)"
            if inst.get("lever_imu_to_vehicle_ref_b_m") is not None else ", reference point unknown")),
        ("factory calibration", "snapshot present" if info["factory_calibration"] else "none"),
        ("true sensor errors", "present (simulated drive)" if info["true_sensor_errors"] else "none"),
        ("alignment", ", ".join(f"{k} {_fmt(v)}" for k, v in info["alignment"].items()) or "-"),
        ("source", ", ".join(f"{k} {_fmt(v)}" for k, v in info["source"].items()
                              if k not in ("repairs", "reference")) or "-"),
    ]
    for key, value in rows:
        overview.add_row(key, value)
    console.print(overview)

    channels = Table(title="channels", title_justify="left")
    for col in ("topic", "schema", "encoding", "messages"):
        channels.add_column(col)
    for ch in info["channels"]:
        channels.add_row(ch["topic"], ch["schema"], ch["message_encoding"], str(ch["message_count"]))
    console.print(channels)

    checks = Table(title="sanity checks", title_justify="left")
    checks.add_column("check")
    checks.add_column("status")
    checks.add_column("message", overflow="fold")
    style = {"ok": "green", "warning": "yellow", "info": "cyan"}
    for chk in info["sanity_checks"]:
        checks.add_row(chk["check"], f"[{style.get(chk['status'], 'red')}]{chk['status']}[/]", chk["message"])
    console.print(checks)
    return info
