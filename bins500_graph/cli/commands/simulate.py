"""``bins500 simulate``: simulate a drive and write it as an MCAP recording."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from bins500_graph.base.errors import Bins500Error
from bins500_graph.io.mcap import read_info, write_recording
from bins500_graph.sim.simulate import simulate


def parse_origin(text: str | None) -> tuple[float, float, float] | None:
    """``"LAT,LON,H"`` (degrees, degrees, metres) to a tuple; None stays None.

    Raises
    ------
    Bins500Error
        Not three comma-separated finite numbers.
    """
    if text is None:
        return None
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 3:
        raise Bins500Error(f"--origin expects LAT,LON,H in degrees, degrees and metres, got {text!r}")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise Bins500Error(f"--origin expects three numbers LAT,LON,H, got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise Bins500Error(f"--origin values must be finite, got {text!r}")
    return values  # type: ignore[return-value]


def _json_ready(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_ready(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def run(profile: str = "demo", duration: float | None = None, align_s: float | None = None,
        imu_rate: float = 1000.0, gnss_rate: float = 1.0, origin: str | None = None, seed: int = 0,
        ideal: bool = False, sensor: str = "bins500", output: Path | str = "sim.mcap",
        json_out: bool = False, unit_seed: int | None = None, temp_offset: float = 0.0) -> dict[str, Any]:
    """Simulate, write ``output`` (overwriting: the user named it), print a summary or the info JSON.

    Returns the :func:`bins500_graph.io.mcap.info.read_info` dictionary of the written file.
    """

    origin_lla = parse_origin(origin)
    output = Path(output)
    if output.exists() and output.is_dir():
        raise Bins500Error("output is a folder, expected a .mcap file path", output)
    rec = simulate(profile, duration_s=duration, align_s=align_s, imu_rate_hz=imu_rate, gnss_rate_hz=gnss_rate,
                   origin_lla_deg=origin_lla, seed=seed, ideal=ideal, sensor=sensor,
                   unit_seed=unit_seed, temp_offset_c=temp_offset)
    write_recording(output, rec, overwrite=True)
    info = read_info(output)
    if json_out:
        print(json.dumps(_json_ready(info), indent=2, allow_nan=False, default=str))
        return info
    errors = rec.meta.true_sensor_errors or {}
    align = rec.meta.alignment
    lines = [
        f"wrote {output} ({output.stat().st_size / 1e6:.1f} MB)",
        f"profile {profile}, seed {seed}, sensor {rec.meta.sensor.preset}{' (ideal)' if ideal else ''}: "
        f"{rec.duration_s:.0f} s, {len(rec.imu)} IMU samples at {rec.meta.sensor.imu_rate_hz:g} Hz, "
        f"{len(rec.gnss)} GNSS fixes at {rec.meta.gnss_rate_hz:g} Hz",
        f"alignment: coarse 0-{align['coarse_s']:g} s, fine to {align['fine_s']:g} s at "
        f"{align['lat_deg']:.6f} deg, {align['lon_deg']:.6f} deg, {align['h_m']:.1f} m",
        f"injected: {len(errors.get('faults', []))} IMU faults, {len(errors.get('gnss_outliers', []))} GNSS "
        f"outliers, {len(errors.get('gnss_outages', []))} GNSS outages",
    ]
    print("\n".join(lines))
    return info
