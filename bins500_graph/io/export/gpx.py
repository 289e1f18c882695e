"""GPX 1.1 export (written with gpxpy): the trajectory as one track of one segment.

Each ``trkpt`` has ``lat``/``lon`` [deg, WGS-84], ``ele`` [m] (the IMU's ellipsoidal height; GPX
leaves the vertical datum open) and, for an absolute time base, ``time`` in UTC (GPX's
``xsd:dateTime``, written to the microsecond by gpxpy).

References
----------
TopoGrafix (2004). GPX 1.1 Schema Documentation, https://www.topografix.com/GPX/1/1/.
"""

from __future__ import annotations

import os
from datetime import datetime, timezone
from pathlib import Path

from bins500_graph._version import __version__
from bins500_graph.base.extras import require
from bins500_graph.base.files import atomic_write_text
from bins500_graph.io.export.trajectory import ExportTrajectory

NS_PER_US = 1000


def gpx_text(traj: ExportTrajectory) -> str:
    """The GPX document as text."""
    require("gpxpy", extra="export", what="GPX export")
    import gpxpy.gpx

    gpx = gpxpy.gpx.GPX()
    gpx.creator = f"bins500-graph {__version__}"
    track = gpxpy.gpx.GPXTrack(name=f"bins500 {traj.solution} trajectory",
                               description=f"IMU position, ellipsoidal height; time system {traj.time_system}")
    gpx.tracks.append(track)
    segment = gpxpy.gpx.GPXTrackSegment()
    track.segments.append(segment)
    unix = traj.unix_ns()
    lat, lon, h = traj.degrees("lat").tolist(), traj.degrees("lon").tolist(), traj.column("h").tolist()
    for k in range(len(lat)):
        when = None
        if unix is not None:
            when = datetime.fromtimestamp(int(unix[k]) // NS_PER_US // 1_000_000, tz=timezone.utc).replace(
                microsecond=int(unix[k]) // NS_PER_US % 1_000_000)
        segment.points.append(gpxpy.gpx.GPXTrackPoint(lat[k], lon[k], elevation=h[k], time=when))
    return gpx.to_xml(version="1.1")


def write_gpx(path: str | os.PathLike, traj: ExportTrajectory) -> Path:
    """Write the GPX export atomically; returns its path."""
    atomic_write_text(path, gpx_text(traj))
    return Path(path)
