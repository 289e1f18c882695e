"""Compile the numba kernels of the demo's path once, at install time: ``python -m bins500_graph.cli.warmup``.

Every hot loop is compiled by numba with ``cache=True``; the first run on a fresh install compiles them
(about 100 s on a 2-core machine) and later runs load them from the cache (``__pycache__`` beside the
sources, or ``NUMBA_CACHE_DIR``).  ``make install`` (and so ``make demo`` on a fresh clone) runs this
module after ``pip install`` so that the compilation happens there, with a line per step, rather than
silently inside the user's first command.

What it runs, in a temporary folder: a short simulated ``demo`` drive (1 kHz IMU, as the demo),
``calibrate`` on it and ``evaluate`` with the smoother on one outage length; the argument types are the
demo's, so the compiled specialisations are the ones the demo loads.  The bins500-17 error model is
compiled with ``--all`` (``forward --model bins500-17``).

References
----------
numba documentation, "Notes on caching" (``cache=True``, ``NUMBA_CACHE_DIR``).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import logging
import sys
import tempfile
import time
from pathlib import Path

DURATION_S = 420.0  # 120 s standstill for the alignment, then 300 s of the demo's urban driving
ALIGN_S = 120.0


def _step(name: str, clock: float, fn, *args, **kwargs):
    print(f"  {name} ...", end="", flush=True)
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    print(f" {time.perf_counter() - t0:.0f} s (total {time.perf_counter() - clock:.0f} s)", flush=True)
    return out


def warm(all_models: bool = False) -> float:
    """Run the demo's stages on a short drive; returns the wall time [s]."""
    from bins500_graph.calibration.file import calibration_from_dict, save_calibration
    from bins500_graph.cli.commands import calibrate as calibrate_command, evaluate as evaluate_command
    from bins500_graph.cli.commands import forward as forward_command
    from bins500_graph.io.mcap import read_recording, write_recording
    from bins500_graph.sim.simulate import simulate

    logging.getLogger("bins500_graph").setLevel(logging.ERROR)
    clock = time.perf_counter()
    print("bins500: compiling the numba kernels once (later runs load them from the cache)", flush=True)
    with tempfile.TemporaryDirectory(prefix="bins500-warmup-") as tmp:
        work = Path(tmp)
        rec_path = work / "warmup.mcap"
        rec = _step("simulate a short drive", clock, simulate, "demo", duration_s=DURATION_S, align_s=ALIGN_S,
                    seed=1)
        write_recording(rec_path, rec, overwrite=True)
        factory = work / "factory.yaml"
        save_calibration(calibration_from_dict(read_recording(rec_path).meta.factory_calibration), factory,
                         overwrite=True)
        _step("calibrate (prefilter, forward filter, smoother)", clock, _quiet, calibrate_command.run,
              recording=rec_path, calib=factory, output=work / "refined.yaml", config=None, force=True,
              out=work / "calibrate", json_out=False)
        _step("evaluate (outage protocol, forward and smoothed)", clock, _quiet, evaluate_command.run,
              recording=rec_path, calib=factory, config=None, model="phi", outage=30.0, period=90.0,
              out=work / "evaluate", smoother=True, quiet=True, workers=1)
        if all_models:
            _step("forward, bins500-17 error model", clock, _quiet, forward_command.run,
                  recording=rec_path, config=None, calib=None, model="bins500-17", no_gnss=False, init=None,
                  method=None, imu_rate=None, out=work / "forward17", json_out=False)
    total = time.perf_counter() - clock
    print(f"bins500: kernels compiled in {total:.0f} s", flush=True)
    return total


def _quiet(fn, **kwargs):
    """Call a command's ``run`` with its printing sent nowhere."""
    with contextlib.redirect_stdout(io.StringIO()):
        return fn(**kwargs)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bins500_graph.cli.warmup", description=__doc__.splitlines()[0])
    parser.add_argument("--all", action="store_true", help="also the bins500-17 error model")
    args = parser.parse_args(argv)
    warm(args.all)
    return 0


if __name__ == "__main__":
    sys.exit(main())
