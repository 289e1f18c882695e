"""KML export (OGC KML 2.2, written with simplekml): the trajectory for Google Earth and GIS maps.

One Document with two Placemarks: a ``LineString`` of the path and, for an absolute time base, a
``gx:Track`` with a ``when`` (ISO 8601 UTC, nanoseconds) per ``gx:coord`` so that the time slider
plays the drive.  Coordinates are ``longitude,latitude,height`` in degrees and metres; the height is
the IMU's ellipsoidal height, while KML's altitudes are above mean sea level, so both Placemarks
use ``altitudeMode clampToGround`` (the path drapes on the terrain; the height stays in the file).

References
----------
Open Geospatial Consortium (2008). OGC KML 2.2, OGC 07-147r2; Google, KML extensions (gx:Track).
"""

from __future__ import annotations

import os
from pathlib import Path

from bins500_graph._version import __version__
from bins500_graph.base.extras import require
from bins500_graph.base.files import atomic_write_text
from bins500_graph.io.export.trajectory import ExportTrajectory


def kml_text(traj: ExportTrajectory) -> str:
    """The KML document as text."""
    simplekml = require("simplekml", extra="export", what="KML export")
    coords = list(zip(traj.degrees("lon").tolist(), traj.degrees("lat").tolist(), traj.column("h").tolist()))
    kml = simplekml.Kml(name=f"bins500 {traj.solution} trajectory")
    kml.document.description = (f"bins500-graph {__version__}: {traj.solution} solution, IMU position, WGS-84 "
                                f"ellipsoidal heights; time system {traj.time_system}, t0_ns {traj.t0_ns}")
    line = kml.newlinestring(name=f"{traj.solution} path", coords=coords)
    line.altitudemode = simplekml.AltitudeMode.clamptoground
    line.style.linestyle.width = 3
    line.style.linestyle.color = simplekml.Color.red if traj.solution == "smoothed" else simplekml.Color.blue
    when = traj.utc_iso()
    if when is not None:
        track = kml.newgxtrack(name=f"{traj.solution} track")
        track.altitudemode = simplekml.AltitudeMode.clamptoground
        track.newwhen(when)
        track.newgxcoord(coords)
    return kml.kml()


def write_kml(path: str | os.PathLike, traj: ExportTrajectory) -> Path:
    """Write the KML export atomically; returns its path."""
    atomic_write_text(path, kml_text(traj))
    return Path(path)
