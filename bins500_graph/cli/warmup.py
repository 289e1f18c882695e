"""Compile the numba kernels of the demo's path once, at install time: ``python -m bins500_graph.cli.warmup``.

Every hot loop is compiled by numba with ``cache=True``; the first run on a fresh install compiles them
and later runs load them from the cache (``__pycache__`` beside the sources, or ``NUMBA_CACHE_DIR``).
``make install`` (and so ``make demo`` on a fresh clone) runs this module after ``pip install`` so that
the compilation happens there, with a line per kernel, rather than silently inside the user's first
command.

What it compiles: :data:`KERNELS`, every kernel the demo's commands (``calibrate``, ``evaluate`` with the
smoother) call from Python, each with the one signature those calls have (the argument types of a
recording read from MCAP).  Kernels called only from other kernels are compiled inside their callers.
Nothing is simulated or run: each entry is ``dispatcher.compile(signature)``, the kernels spread over
the machine's cores (``--workers``; one process each, numba compiles one function at a time per
process), largest first.  On Linux the worker processes are forked after this process has compiled
:func:`_slice_assignments`: numba's slice assignment from an array carries a shape-mismatch error whose
message formatting (numba's string support) costs about 3.5 s of CPU to compile, once per process and
uncached (numba's own helpers are not cached, only the kernels that link them), and every worker needs it;
compiled once before the fork, the workers inherit it (no kernel's code changes: each links the same helper).
``tests/test_warmup.py`` runs the demo's commands on a short drive and checks that every signature they
dispatch is in the table, so the table cannot fall behind the code silently.
``--check`` afterwards runs that short drive here and reports how many kernels it still had to compile
(0 when the table is complete).  ``--all`` adds the bins500-17 error model (``forward --model bins500-17``).

References
----------
numba documentation, "Notes on caching" (``cache=True``, ``NUMBA_CACHE_DIR``) and "Dispatcher objects"
(``compile(signature)``).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import logging
import multiprocessing
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from numba import njit, types as nt

# argument types: C-contiguous arrays (``r``: read-only, as a recording read from MCAP hands them over)
F1, F2, F3 = (nt.Array(nt.float64, n, "C") for n in (1, 2, 3))
F1r, F2r = (nt.Array(nt.float64, n, "C", readonly=True) for n in (1, 2))
I1, I2 = nt.Array(nt.int64, 1, "C"), nt.Array(nt.int64, 2, "C")
B1 = nt.Array(nt.boolean, 1, "C")
i8, f8, b1 = nt.int64, nt.float64, nt.boolean

#: (model, module under bins500_graph, function, argument types, compile CPU [s] measured cold in a forked worker:
#: the order; phi: session 7, loaded 2-core machine, mean of two warm-ups)
KERNELS: tuple[tuple[str, str, str, tuple, float], ...] = (
    ("phi", "smoother.batch", "_imu_rows", (I1, F3, F2, F2, F2, F1, F3, F2, F2, F3, F1, F2, F2, F3, F1, b1), 11.7),
    ("phi", "filter.phi.kernels", "propagate_segment",
     (F1, F2, F2, F2, F2, F1r, i8, i8, F2, F1, F2, F1, F2, F2, I1, I2, I2, F1, i8, i8, F1, F2, F2, F2, F2, i8, I1,
      F2, F2, i8), 8.6),
    ("phi", "smoother.preintegration", "_preintegrate_kernel", (F1r, F2, F2, I1, I1, I1, I1, f8, f8, b1), 6.1),
    ("phi", "smoother.covariance", "_factor_kernel", (F3, F3, F3, f8), 1.8),
    ("phi", "prefilter.spikes", "spikes_two_sided", (F1, F1, B1, I1, F1, F1, i8, f8, i8, b1, I1, F1), 2.5),
    ("phi", "smoother.batch", "_gnss_rows", (I1, F3, F2, F2, F2, F3, b1), 0.9),
    ("phi", "smoother.batch", "_land_rows", (I1, F3, F2, F2, F2, F1, F3, i8), 1.0),
    ("phi", "prefilter.predictor", "residuals_and_blocks", (F1, B1, I1, F1, i8, i8), 1.4),
    ("phi", "smoother.covariance", "_marginal_kernel", (F3, F3), 1.15),
    ("phi", "smoother.covariance", "_chain_solve_kernel", (F3, F3, F2), 0.8),
    ("phi", "prefilter.calibrate", "calibrate_triad", (F2, F1, F1, F1r, F1r, F1r, F1r, F2r), 0.4),
    ("phi", "smoother.covariance", "_blocks_from_jacobian", (I1, I1, F1, i8, i8), 0.3),
    ("phi", "smoother.batch", "_csr_rows", (I1, i8, i8, i8, F3, I1, I1, F1, i8, i8), 0.2),
    ("phi", "filter.phi.error_model", "fill_Qc", (F2, I1, I2, I2, F1), 0.4),
    ("phi", "prefilter.integrity", "stuck_runs", (F1, i8, F1, i8, f8, f8, I1, I1), 0.2),
    ("phi", "prefilter.spikes", "tail_count", (F1, F1, i8, f8), 0.15),
    ("phi", "prefilter.standstill", "window_statistics", (F1r, F2r, F2r, i8), 0.4),
    ("phi", "filter.phi.measurements", "vehicle_velocity_kernel", (F1, F2, F1, F1, i8, i8, i8, i8, i8), 0.65),
    ("phi", "filter.kernels", "mounted_R_vb", (F2, f8, f8), 0.3),
    ("phi", "filter.ekf_kernels", "gated_joseph", (F2, F1, F2, F2, f8, f8, b1, F1, F1), 6.1),
    ("phi", "filter.phi.kernels", "inject_nav", (F1, F1, i8, i8, i8), 0.2),
    ("phi", "filter.phi.kernels", "quat_to_R_normalised", (F1,), 0.1),
    ("phi", "filter.phi.measurements", "gnss_pos_kernel", (F1, F2, F1, f8, f8, f8, f8, F1, i8, i8, i8), 0.3),
    ("phi", "filter.phi.measurements", "gnss_vel_kernel", (F1, F2, F1, F1, F1, f8, F1, i8, i8, i8, i8), 1.05),
    ("phi", "filter.ekf_kernels", "nonfinite_code", (F1, F2, F1, F1, F2, F2, F1, F1, f8), 0.1),
    ("phi", "filter.clock", "sensitivity_step", (F2, F2, F2, F1, f8, b1, F1, f8), 0.5),
    ("phi", "filter.sensors", "inject_compensation", (F1, F1, F1, F2, F2, F1, F1, f8, I1, I2, I2, i8), 0.6),
    ("bins500-17", "filter.wander17.kernels", "propagate_segment17",
     (F1, F2, F2, F2, F2, F1r, i8, i8, F2, F1, F2, F1, F2, F2, F2, I1, I2, I2, F1, i8, i8, F1, F2, F2, i8, I1, F2,
      F2, i8), 10.0),
    ("bins500-17", "filter.wander17.error_model", "project_tangent", (F2, F1), 0.5),
    ("bins500-17", "filter.wander17.error_model", "eps_map", (F1,), 0.3),
    ("bins500-17", "filter.wander17.error_model", "ned_map", (F1,), 0.3),
    ("bins500-17", "filter.wander17.error_model", "skew3", (F1,), 0.1),
    ("bins500-17", "filter.wander17.error_model", "xi_of", (F1,), 0.1),
    ("bins500-17", "strapdown.kernels", "quat_to_R_nb", (F1,), 0.1),
    ("bins500-17", "strapdown.wander", "R_eg_enu", (f8, f8), 0.2),
    ("bins500-17", "strapdown.wander", "R_gw_of", (F1,), 0.2),
    ("bins500-17", "strapdown.wander", "geometry", (F1,), 0.2),
    ("bins500-17", "strapdown.wander", "ned_from_wander", (F1, F1), 0.2),
)


def dispatcher(index: int):
    """The numba dispatcher of ``KERNELS[index]``."""
    _, module, name, _, _ = KERNELS[index]
    return getattr(importlib.import_module(f"bins500_graph.{module}"), name)


def _compile_one(index: int) -> tuple[int, float, bool]:
    """Compile (or load from the cache) one table entry; ``(index, CPU seconds, compiled here)``."""
    disp = dispatcher(index)
    misses = sum(disp.stats.cache_misses.values())
    t0 = time.process_time()
    disp.compile(KERNELS[index][3])
    return index, time.process_time() - t0, sum(disp.stats.cache_misses.values()) > misses


@njit  # not cached: compiled in the parent so that the forked workers inherit numba's helpers it uses
def _slice_assignments(a, A, n):
    """Slice assignments from a 1-D and a 2-D array (numba's shape check and its error message, which every
    kernel with such an assignment links); the sum of the results."""
    v = np.zeros(n)
    v[0:3] = a
    M = np.zeros((n, n))
    M[0:3, 0:3] = A
    return v.sum() + M.sum()


def compile_shared_helpers() -> float:
    """Compile :func:`_slice_assignments` in this process (before forking the workers); CPU seconds."""
    t0 = time.process_time()
    _slice_assignments.compile((F1, F2, i8))
    return time.process_time() - t0


def compile_kernels(models: tuple[str, ...] = ("phi",), workers: int | None = None) -> float:
    """Compile the table's kernels of ``models`` over ``workers`` processes; returns the wall time [s]."""
    todo = sorted((i for i, k in enumerate(KERNELS) if k[0] in models), key=lambda i: -KERNELS[i][4])
    workers = max(1, min(workers or os.cpu_count() or 1, len(todo)))
    clock = time.perf_counter()
    print(f"bins500: compiling {len(todo)} numba kernels once on {workers} process(es) "
          "(later runs load them from the cache)", flush=True)
    # fork where it is the platform's safe default (Linux); elsewhere spawned workers compile the helpers each
    fork = workers > 1 and sys.platform.startswith("linux")
    if fork:
        print(f"  numba's slice-assignment helpers (shared by the workers): {compile_shared_helpers():.1f} s CPU",
              flush=True)

    def report(n: int, result: tuple[int, float, bool]) -> None:
        i, cpu, compiled = result
        _, module, name, _, _ = KERNELS[i]
        what = "compiled" if compiled else "cached"
        print(f"  [{n:2d}/{len(todo)}] {module}.{name}: {what}, {cpu:.1f} s CPU "
              f"(total {time.perf_counter() - clock:.0f} s)", flush=True)

    if workers == 1:
        for n, i in enumerate(todo, 1):
            report(n, _compile_one(i))
    else:
        with multiprocessing.get_context("fork" if fork else "spawn").Pool(workers) as pool:
            for n, result in enumerate(pool.imap_unordered(_compile_one, todo), 1):
                report(n, result)
    total = time.perf_counter() - clock
    print(f"bins500: kernels ready in {total:.0f} s", flush=True)
    return total


# ------------------------------------------------------------------------------------------------
# the demo's commands on a short drive (--check, and tests/test_warmup.py)

DURATION_S = 420.0  # 120 s standstill for the alignment, then 300 s of the demo's urban driving
ALIGN_S = 120.0


def run_short_drive(work: Path, *, duration_s: float = DURATION_S, imu_rate_hz: float | None = None,
                    all_models: bool = False) -> None:
    """``calibrate`` and ``evaluate`` (smoother, one outage length) on a short simulated demo drive written
    to and read from MCAP in ``work``, as ``bins500 demo`` calls them; ``all_models`` adds ``forward
    --model bins500-17``."""
    from bins500_graph.calibration.file import calibration_from_dict, save_calibration
    from bins500_graph.cli.commands import calibrate as calibrate_command, evaluate as evaluate_command
    from bins500_graph.cli.commands import forward as forward_command
    from bins500_graph.io.mcap import read_recording, write_recording
    from bins500_graph.sim.simulate import simulate

    logging.getLogger("bins500_graph").setLevel(logging.ERROR)
    rec_path = work / "warmup.mcap"
    kwargs = {} if imu_rate_hz is None else {"imu_rate_hz": imu_rate_hz}
    write_recording(rec_path, simulate("demo", duration_s=duration_s, align_s=ALIGN_S, seed=1, **kwargs),
                    overwrite=True)
    factory = work / "factory.yaml"
    save_calibration(calibration_from_dict(read_recording(rec_path).meta.factory_calibration), factory,
                     overwrite=True)
    _quiet(calibrate_command.run, recording=rec_path, calib=factory, output=work / "refined.yaml", config=None,
           force=True, out=work / "calibrate", json_out=False)
    _quiet(evaluate_command.run, recording=rec_path, calib=factory, config=None, model="phi", outage=30.0,
           period=90.0, out=work / "evaluate", smoother=True, quiet=True, workers=1)
    if all_models:
        _quiet(forward_command.run, recording=rec_path, config=None, calib=None, model="bins500-17", no_gnss=False,
               init=None, method=None, imu_rate=None, out=work / "forward17", json_out=False)


def _quiet(fn, **kwargs):
    """Call a command's ``run`` with its printing sent nowhere."""
    with contextlib.redirect_stdout(io.StringIO()):
        return fn(**kwargs)


def count_compilations(fn, *args, **kwargs) -> list[str]:
    """Run ``fn``; the kernels numba compiled meanwhile (outermost compilations, ``module.function``)."""
    from numba.core import event

    depth, names = [0], []

    class _Listener(event.Listener):
        def on_start(self, ev):
            if depth[0] == 0:
                names.append(f"{ev.data['dispatcher'].py_func.__module__}.{ev.data['dispatcher'].py_func.__name__}")
            depth[0] += 1

        def on_end(self, ev):
            depth[0] -= 1

    with event.install_listener("numba:compile", _Listener()):
        fn(*args, **kwargs)
    return names


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bins500_graph.cli.warmup", description=__doc__.splitlines()[0])
    parser.add_argument("--all", action="store_true", help="also the bins500-17 error model")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: one per core)")
    parser.add_argument("--check", action="store_true",
                        help="afterwards run the demo's commands on a short drive and report what they still compiled")
    args = parser.parse_args(argv)
    models = ("phi", "bins500-17") if args.all else ("phi",)
    compile_kernels(models, args.workers)
    if args.check:
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="bins500-warmup-") as tmp:
            names = count_compilations(run_short_drive, Path(tmp), all_models=args.all)
        print(f"bins500: check on a short drive ({time.perf_counter() - t0:.0f} s): "
              + (f"{len(names)} kernel(s) compiled: {', '.join(names)}" if names else "no kernel compiled"),
              flush=True)
        return 1 if names else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
