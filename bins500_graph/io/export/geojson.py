"""GeoJSON export (RFC 7946): the trajectory as one LineString Feature.

``coordinates`` are ``[longitude_deg, latitude_deg, ellipsoidal_height_m]`` on WGS-84 (RFC 7946
section 3.1.1: longitude first; the height is the IMU's ellipsoidal height).  The Feature's
``properties`` carry the per-vertex times: ``t_s`` (the run's time axis), ``coordTimes`` (ISO 8601
UTC, the convention of togeojson and Mapbox; only for an absolute time base) and the run's
``solution``, ``time_system``, ``t0_ns``.  Written with plain :mod:`json` (shortest round-trip
floats); a GeoJSON file is JSON, and no library adds anything to writing one.

References
----------
Butler, H. et al. (2016). RFC 7946: The GeoJSON Format.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from bins500_graph._version import __version__
from bins500_graph.base.files import atomic_write_text
from bins500_graph.io.export.trajectory import ExportTrajectory


def geojson_document(traj: ExportTrajectory) -> dict:
    """The FeatureCollection as a dict."""
    coords = np.column_stack([traj.degrees("lon"), traj.degrees("lat"), traj.column("h")]).tolist()
    props: dict[str, object] = {"name": f"bins500 {traj.solution} trajectory", "solution": traj.solution,
                                "time_system": traj.time_system, "t0_ns": int(traj.t0_ns),
                                "t_s": traj.t_s.tolist(), "position": "IMU, WGS-84, ellipsoidal height [m]",
                                "software": f"bins500-graph {__version__}"}
    utc = traj.utc_iso()
    if utc is not None:
        props["coordTimes"] = utc
    feature = {"type": "Feature", "geometry": {"type": "LineString", "coordinates": coords}, "properties": props}
    return {"type": "FeatureCollection", "features": [feature]}


def write_geojson(path: str | os.PathLike, traj: ExportTrajectory) -> Path:
    """Write the GeoJSON export atomically; returns its path."""
    atomic_write_text(path, json.dumps(geojson_document(traj), allow_nan=False) + "\n")
    return Path(path)
