"""First-run compilation: the install step's numba warm-up from an empty cache, CPU and wall.

Usage::

    nice -n 10 .venv/bin/python bench/bench_warmup.py [--workers N]

Runs ``python -m bins500_graph.cli.warmup`` with ``NUMBA_CACHE_DIR`` set to an empty temporary folder
(what a fresh clone's ``make install`` pays), then the same command again on that cache (every kernel
loads) and ``--check`` (the demo's commands on a short drive, which must compile nothing).  CPU time is
user + system of the command and its worker processes (``getrusage(RUSAGE_CHILDREN)``); on a shared
machine it is the steadier figure, the wall time is what a user waits on an idle one.

Writes ``bench/out/warmup.md`` and ``bench/out/warmup.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path
from _machine import machine  # noqa: E402 (bench/ is on sys.path)

HERE = Path(__file__).resolve().parent
OUT = HERE / "out"


def run(args: list[str], cache: Path) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "bins500_graph.cli.warmup"] + args, env=env, capture_output=True,
                          text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"warmup {' '.join(args)} failed: {proc.stdout[-2000:]} {proc.stderr[-2000:]}")
    return {"args": args, "wall_s": wall, "cpu_s": (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime),
            "peak_rss_mb": r1.ru_maxrss / 1024.0, "stdout": proc.stdout}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args()
    load0 = os.getloadavg()[0]
    extra = [] if args.workers is None else ["--workers", str(args.workers)]
    with tempfile.TemporaryDirectory(prefix="bins500-bench-warmup-") as tmp:
        cache = Path(tmp)
        cold = run(extra, cache)
        warm = run(extra, cache)
        check = run(extra + ["--check"], cache)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "warmup.json").write_text(json.dumps({"cold": cold, "warm": warm, "check": check}, indent=2) + "\n")
    last = [ln for ln in check["stdout"].splitlines() if ln.startswith("bins500: check")]
    lines = [
        "# First run: numba warm-up from an empty cache",
        "",
        f"- date: {datetime.now(timezone.utc):%Y-%m-%dT%H:%M:%S}+00:00",
        f"- machine: {machine()}; load average (1 min) {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end",
        f"- command: `python bench/bench_warmup.py {' '.join(extra)}`: `NUMBA_CACHE_DIR=EMPTY python -m "
        "bins500_graph.cli.warmup` (what `make install` runs), again on that cache, then with `--check`",
        "",
        "| run | CPU [s] (user + system, workers included) | wall [s] |",
        "| --- | ---: | ---: |",
        f"| cold cache (compiles) | {cold['cpu_s']:.1f} | {cold['wall_s']:.1f} |",
        f"| warm cache (loads) | {warm['cpu_s']:.1f} | {warm['wall_s']:.1f} |",
        f"| `--check` (loads, then the demo's commands on a 420 s drive) | {check['cpu_s']:.1f} | {check['wall_s']:.1f} |",
        "",
        f"Check: {last[0][len('bins500: '):] if last else 'no result line'}.",
        "",
        "Per kernel (cold run; CPU of the compilation in its worker process):",
        "",
        "```",
        *[ln for ln in cold["stdout"].splitlines() if ln.startswith("  [")],
        "```",
    ]
    (OUT / "warmup.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT / 'warmup.md'}")


if __name__ == "__main__":
    main()
