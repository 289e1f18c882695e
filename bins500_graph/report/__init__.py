"""The accuracy report of a run folder: ``RUN/report.html`` and ``RUN/trajectory.mcap``.

``data`` loads a run folder (through :mod:`bins500_graph.io.run_folder`) and ``availability``,
``accuracy``, ``sensors`` and ``tables`` derive what is drawn (numpy/pandas only), ``figures`` holds
the plot functions (each draws on the Axes or Figure it is given; matplotlib is imported only inside
this package), ``html`` assembles the self-contained page, ``foxglove`` writes the trajectories in
Foxglove's well-known schemas.  Entry point: :func:`write_report`; its wall time is recorded in the
run's ``summary.json`` as ``timing_s.report``.

References
----------
Chernodarov et al., Semi-natural testing of the BINS-500 software, section 3 (figures 4-19).
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Any

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.files import atomic_write_text
from bins500_graph.io import run_folder

log = logging.getLogger(__name__)

__all__ = ["write_report", "ReportPaths", "ReportFigureError"]


class ReportFigureError(Bins500Error):
    """The report was written, but some of its figures raised and show a "could not be drawn" placeholder.

    ``paths``: the :class:`ReportPaths` written; ``failed``: figure name -> error.  Exit code 1 (our defect).
    """

    def __init__(self, paths: "ReportPaths", failed: dict[str, str]):
        self.paths, self.failed = paths, dict(failed)
        names = "; ".join(f"{k} ({v})" for k, v in failed.items())
        super().__init__(f"report written, but {len(failed)} figure(s) could not be drawn: {names}", paths.html,
                         exit_code=1)


class ReportPaths(tuple):
    """``(html, mcap)`` paths written by :func:`write_report`; ``failed``: figures that could not be drawn."""

    failed: dict[str, str] = {}

    @property
    def html(self) -> Path:
        return self[0]

    @property
    def mcap(self) -> Path | None:
        return self[1]


def write_report(run_dir: str | os.PathLike, output: str | os.PathLike | None = None, *, recording: Any = None,
                 foxglove: bool = True, strict: bool = True) -> ReportPaths:
    """Write ``report.html`` (default ``RUN/report.html``) and ``RUN/trajectory.mcap`` of a run folder.

    Parameters
    ----------
    run_dir : run folder (``summary.json`` + result tables)
    output : HTML path; default ``run_dir/report.html``
    recording : Recording, optional  use it instead of reading the file named in summary.json
    foxglove : bool  also write ``trajectory.mcap``
    strict : bool  raise :class:`ReportFigureError` (after writing everything) when a figure could not be
        drawn; False: return, with the failures in ``ReportPaths.failed`` (the page always lists them)

    Returns
    -------
    ReportPaths  (html path, mcap path or None)

    The run's ``summary.json`` gets the report's wall time as ``timing_s.report``
    (:func:`bins500_graph.io.run_folder.record_stage_time`).
    """
    started_s = time.perf_counter()
    import matplotlib

    matplotlib.use("Agg", force=False)  # headless; our figures never use pyplot anyway
    from bins500_graph.report import data as rd
    from bins500_graph.report.html import build_page

    run = Path(run_dir)
    data = rd.load_run(run, recording=recording)
    out = Path(output) if output is not None else run / "report.html"
    page, failed = build_page(data, started_s=started_s)
    atomic_write_text(out, page)
    mcap_path = None
    if foxglove:
        from bins500_graph.report.foxglove import write_trajectory_mcap

        trajs = {"forward": data.forward.get("trajectory"),
                 "smoothed": data.smoothed.get("trajectory") if data.has_smoothed else None}
        origin = rd.origin_of(data)
        mcap_path = write_trajectory_mcap(run / "trajectory.mcap", trajs, t0_ns=data.t0_ns,
                                          time_system=data.time_system, origin_lla=origin,
                                          metadata={"recording_sha256": str((data.summary.get("recording") or {})
                                                                            .get("sha256", ""))})
    run_folder.record_stage_time(run, "report", time.perf_counter() - started_s)
    paths = ReportPaths((out, mcap_path))
    paths.failed = failed
    if failed and strict:
        raise ReportFigureError(paths, failed)
    return paths
