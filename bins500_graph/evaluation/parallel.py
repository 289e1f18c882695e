"""Running independent tasks of one evaluation on the machine's cores (worker processes by ``fork``).

The outage protocol's masked runs share large state that cannot be pickled: the recording, the
forward run with its snapshots and the smoother's graph with Python factors (DESIGN.md pitfall 2).
The worker processes are therefore forked *after* that state exists and inherit it; only the task
(an index) goes to a worker and only small results (per-outage maxima) come back.  Tasks are handed
out in list order, so the tasks any one worker runs are a subsequence of the list (the forward
patterns rely on that: they must run in the order of decreasing snapshot time within a process).

Where ``fork`` is not available (Windows, macOS default), inside a daemonic process (a sweep's
pool or Dask worker, which may not have children) or with one worker, the tasks run here in order.

References
----------
Python documentation, ``multiprocessing``: contexts and start methods (``fork``).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
from typing import Any, Callable, Sequence

log = logging.getLogger(__name__)

_JOB: Callable[[Any], Any] | None = None  # the function the forked workers call (inherited, not pickled)


def available_cores() -> int:
    """Cores this process may run on (``sched_getaffinity``, else ``os.cpu_count``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def can_fork() -> bool:
    """Whether worker processes can be forked here (``fork`` start method, not inside a daemon)."""
    return "fork" in mp.get_all_start_methods() and not mp.current_process().daemon


def workers_for(requested: int | None, n_tasks: int) -> int:
    """Worker processes to use: ``requested`` (None or 0: every available core), at most ``n_tasks``,
    1 where forking is not possible."""
    n = available_cores() if not requested else int(requested)
    if n < 0:
        raise ValueError(f"workers must be >= 0, got {requested}")
    n = min(n, max(n_tasks, 1))
    return n if n > 1 and can_fork() else 1


def _call(task):
    return _JOB(task)  # type: ignore[misc]


def run_tasks(job: Callable[[Any], Any], tasks: Sequence[Any], workers: int,
              done: Callable[[Any], None] | None = None) -> list[Any]:
    """``[job(t) for t in tasks]``, on ``workers`` forked processes when more than one.

    ``job`` and everything it reads are inherited by the workers (set before they fork); results
    must be picklable.  A task's exception is raised here.  ``done(result)`` is called here as each
    result arrives (in task order), e.g. to advance a progress bar.
    """
    global _JOB
    out: list[Any] = []
    if workers <= 1 or len(tasks) <= 1:
        for t in tasks:
            out.append(job(t))
            if done is not None:
                done(out[-1])
        return out
    _JOB = job
    try:
        with mp.get_context("fork").Pool(workers) as pool:
            for res in pool.imap(_call, tasks, chunksize=1):
                out.append(res)
                if done is not None:
                    done(res)
        return out
    finally:
        _JOB = None
