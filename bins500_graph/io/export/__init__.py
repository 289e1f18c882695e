"""Trajectory export: a run folder's forward or smoothed solution in the formats other tools read.

``bins500 export RUN/ --format csv|kml|gpx|sbet|geojson [--solution forward|smoothed] -o FILE``
(:func:`export_run`).  Every writer takes an :class:`~bins500_graph.io.export.trajectory.ExportTrajectory`
(the run folder read through :mod:`bins500_graph.io.run_folder`) and writes atomically; the formats,
their columns, units and frames are described in each module and in ``docs/export.md``.
"""

from __future__ import annotations

import os
from pathlib import Path

from bins500_graph.base.errors import Bins500Error
from bins500_graph.io.export.csv import write_csv
from bins500_graph.io.export.geojson import write_geojson
from bins500_graph.io.export.gpx import write_gpx
from bins500_graph.io.export.kml import write_kml
from bins500_graph.io.export.sbet import write_sbet
from bins500_graph.io.export.trajectory import ExportTrajectory, load_export

WRITERS = {"csv": write_csv, "kml": write_kml, "gpx": write_gpx, "sbet": write_sbet, "geojson": write_geojson}
FORMATS = tuple(WRITERS)

__all__ = ["FORMATS", "ExportTrajectory", "export_run", "load_export"]


def export_run(run_dir: str | os.PathLike, fmt: str, output: str | os.PathLike, *, solution: str | None = None,
               overwrite: bool = False) -> tuple[Path, ExportTrajectory]:
    """Write one solution of a run folder as ``fmt``; returns ``(path, trajectory)``.

    Raises
    ------
    Bins500Error
        An unknown format (exit 2), an existing output without ``overwrite`` (exit 3), not a run folder,
        no such solution, or a missing optional package (the ``export`` extra, exit 2).
    """
    if fmt not in WRITERS:
        raise Bins500Error(f"unknown format {fmt!r} (one of {', '.join(FORMATS)})")
    out = Path(output)
    if out.is_dir():
        raise Bins500Error("is a directory; give a file name", out)
    if out.exists() and not overwrite:
        raise Bins500Error("exists; refusing to overwrite it (use --force)", out, exit_code=3)
    traj = load_export(run_dir, solution)
    out.parent.mkdir(parents=True, exist_ok=True)
    return WRITERS[fmt](out, traj), traj
