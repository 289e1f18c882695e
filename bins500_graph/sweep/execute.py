"""Running a sweep: the tasks not yet stored, on a local process pool or a Dask cluster.

:func:`run_sweep` builds the tasks of a matrix (:mod:`.tasks`), skips those the store holds
(:mod:`.store`), runs the rest (:mod:`.worker`) where asked and rebuilds the results tables.  The
comparison report is written from the table by :func:`bins500_graph.report.sweep_report.write_sweep_report`.

References
----------
Rocklin, M. (2015). Dask: parallel computation with blocked algorithms and task scheduling.
Proc. 14th Python in Science Conference, 130-136 (``distributed``: futures, ``as_completed``).
Python Software Foundation, ``concurrent.futures.ProcessPoolExecutor`` documentation.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from bins500_graph.base import progress
from bins500_graph.base.errors import Bins500Error
from bins500_graph.sweep.matrix import SweepMatrix, load_matrix
from bins500_graph.sweep.store import (RESULT_SCHEMA, remove_stale_temporaries, results_table, store_result,
                                       stored_results, variants_dir, write_tables)
from bins500_graph.sweep.tasks import Task, build_tasks
from bins500_graph.sweep.worker import run_task

log = logging.getLogger(__name__)


def _run_local(tasks: list[Task], workers: int, on_done: Callable[[dict], None]) -> None:
    if workers == 0:
        for t in tasks:
            on_done(run_task(t))
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # forkserver: no fork of a parent that may run threads (a Dask client, a test harness)
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["bins500_graph.sweep.worker"])
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {pool.submit(run_task, t): t for t in tasks}
        for fut in as_completed(futures):
            try:
                outcome = fut.result()
            except Exception as exc:  # noqa: BLE001 - a worker died (killed, out of memory)
                outcome = _infrastructure_failure(futures[fut], exc)
            on_done(outcome)


def _run_dask(tasks: list[Task], scheduler: str, on_done: Callable[[dict], None]) -> dict[str, Any]:
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover - a core dependency
        raise Bins500Error("--scheduler needs dask[distributed] (pip install 'dask[distributed]')") from None
    try:
        client = Client(scheduler, timeout="20s")
    except (OSError, TimeoutError) as exc:
        raise Bins500Error(f"cannot connect to the Dask scheduler {scheduler}: {exc}") from None
    try:
        n_workers = len(client.scheduler_info().get("workers", {}))
        futures = {}
        for t in tasks:
            fut = client.submit(run_task, t, pure=False, key=f"bins500-sweep-{t.key}-{time.time_ns()}")
            futures[fut.key] = (fut, t)
        for fut in as_completed([f for f, _ in futures.values()]):
            try:
                outcome = fut.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker, lost connection
                outcome = _infrastructure_failure(futures[fut.key][1], exc)
            on_done(outcome)
            fut.release()
    finally:
        client.close()
    return {"dask_workers": n_workers}


def _infrastructure_failure(task: Task, exc: BaseException) -> dict[str, Any]:
    row = {"schema": RESULT_SCHEMA, "key": task.key, "recording": task.recording,
           "recording_sha256": task.recording_sha256, "variant_hash": task.variant_hash,
           "variant": task.variant.label, "axes": task.variant.values, "smoothed": task.variant.smoothed,
           "config": task.config, "status": "failed", "transient": True,
           "error": " ".join(f"worker lost: {type(exc).__name__}: {exc}".split()), "wall_s": None, "cpu_s": None}
    return {"result": row, "files": {}}


@dataclass
class SweepOutcome:
    """What :func:`run_sweep` did."""

    out_dir: Path
    table: Any  # pandas.DataFrame of every pair of this matrix
    n_tasks: int
    n_run: int
    n_skipped: int
    n_failed: int
    wall_s: float
    executor: str
    workers: int
    files: dict[str, Path] = field(default_factory=dict)


def run_sweep(matrix: SweepMatrix | str | os.PathLike, out_dir: str | os.PathLike, *,
              scheduler: str | None = None, workers: int | None = None,
              retry_failed: bool = True) -> SweepOutcome:
    """Run (or complete) a sweep and rebuild its tables (the report: :func:`bins500_graph.report.sweep_report.write_sweep_report`).

    Parameters
    ----------
    matrix : SweepMatrix or path
    out_dir : path  ``SWEEP/``
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a Dask scheduler; default a local process pool.  Dask workers must
        see the recordings at the same paths (shared file system).
    workers : int, optional
        Local pool size (overrides the matrix; default ``os.cpu_count()``; 0 = in this process).
    retry_failed : bool
        Re-run pairs stored as failed (default); pairs stored as ok are always skipped.
    """
    t0 = time.perf_counter()
    if not isinstance(matrix, SweepMatrix):
        matrix = load_matrix(matrix)
    out = Path(out_dir)
    folder = variants_dir(out)
    folder.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(folder)
    tasks = build_tasks(matrix)
    done = stored_results(out)
    todo = [t for t in tasks if t.key not in done or (retry_failed and done[t.key]["status"] != "ok")]
    # the same pair may appear twice (explicit variant equal to a product one): run it once
    todo = list({t.key: t for t in todo}.values())
    n_skipped = len({t.key for t in tasks}) - len(todo)
    log.info("sweep %s: %d pairs, %d done before, %d to run", matrix.path, len(tasks), n_skipped, len(todo))

    n_workers = workers if workers is not None else matrix.workers
    n_workers = (os.cpu_count() or 1) if n_workers is None else n_workers
    n_workers = min(n_workers, max(sum(t.error is None for t in todo), 1)) if n_workers else 0
    finished = {"n": 0}
    bar = progress.Task("sweep variants", len(todo), progress.current_renderer())

    def on_done(outcome: dict) -> None:
        store_result(out, outcome)
        finished["n"] += 1
        row = outcome["result"]
        bar.advance(1, last=f"{Path(row['recording']).name} {row['variant']}: {row['status']}")
        log.info("sweep: [%d/%d] %s %s: %s%s", finished["n"], len(todo), Path(row["recording"]).name,
                 row["variant"], row["status"], f" ({row['error']})" if row.get("error") else "")

    executor = "local"
    try:
        for t in [t for t in todo if t.error is not None]:
            on_done(run_task(t))  # invalid configuration: reported without a worker
        todo_valid = [t for t in todo if t.error is None]
        if todo_valid:
            if scheduler:
                executor = "dask"
                info = _run_dask(todo_valid, scheduler, on_done)
                n_workers = info["dask_workers"]
            else:
                _run_local(todo_valid, n_workers, on_done)
    finally:
        bar.close()
    stored = stored_results(out)
    rows = [stored[k] for k in dict.fromkeys(t.key for t in tasks) if k in stored]
    table = results_table(rows, matrix.axis_names)
    csv_path, pq_path = write_tables(table, out)
    files = {"results_csv": csv_path, "results_parquet": pq_path}
    n_failed = int((table["status"] != "ok").sum()) if len(table) else 0
    return SweepOutcome(out_dir=out, table=table, n_tasks=len(tasks), n_run=len(todo), n_skipped=n_skipped,
                        n_failed=n_failed, wall_s=time.perf_counter() - t0, executor=executor,
                        workers=n_workers, files=files)
