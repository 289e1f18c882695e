"""``bins500 export``: a run's forward or smoothed trajectory as CSV, KML, GPX, SBET or GeoJSON.

The library is :func:`bins500_graph.io.export.export_run`; formats in ``docs/export.md``.
"""

from __future__ import annotations

from pathlib import Path

from bins500_graph.io.export import export_run


def run(run_dir: Path, fmt: str, solution: str | None, output: Path, force: bool = False) -> None:
    """Write the export and print one line naming what was written."""
    path, traj = export_run(run_dir, fmt, output, solution=solution, overwrite=force)
    t = traj.t_s
    span = f"{t[0]:.3f}-{t[-1]:.3f} s" if len(t) else "empty"
    print(f"export: {traj.solution} trajectory, {len(t)} epochs ({span}, time system {traj.time_system}) "
          f"as {fmt}: {path}")
