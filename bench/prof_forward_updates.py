"""CPU of the forward filter and of its per-measurement update path on a recording (issue 18).

Usage::

    .venv/bin/python bench/prof_forward_updates.py REC.mcap [--repeat N]      # CPU only, no profiler
    .venv/bin/python bench/prof_forward_updates.py REC.mcap --profile [SORT]  # cProfile, top 40 by SORT

Reads the recording, runs the prefilter once and :func:`~bins500_graph.filter.forward.run_forward` once to
load the compiled kernels, then times ``--repeat`` further forward runs by ``time.process_time`` (CPU, not
wall: the machine is shared) and the CPU spent inside :func:`bins500_graph.filter.update.update` (the update
path of every measurement after the alignment, through a wrapper of the driver's and the land aiding's
references to it).  ``--profile``: one forward run under cProfile instead.  The figures of the update-path
subsection of ``docs/benchmarks.md`` (session 6, ``w6-fwd``) come from this script.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--profile", nargs="?", const="tottime", default=None, help="cProfile sort key")
    args = ap.parse_args()

    import bins500_graph.filter.aiding as aiding
    import bins500_graph.filter.driver as driver
    import bins500_graph.filter.update as upd
    from bins500_graph.calibration.file import calibration_for
    from bins500_graph.config import load_config
    from bins500_graph.filter.forward import run_forward
    from bins500_graph.io.mcap import read_recording
    from bins500_graph.prefilter.stage import clean_imu

    rec = read_recording(args.recording)
    cfg = load_config()
    cal = calibration_for(rec, None)
    imu = clean_imu(rec, cal, cfg)
    run_forward(rec, cfg, cal, imu=imu)  # compiled kernels loaded
    if args.profile:
        pr = cProfile.Profile(time.process_time)
        pr.enable()
        run_forward(rec, cfg, cal, imu=imu)
        pr.disable()
        pstats.Stats(pr).sort_stats(args.profile).print_stats(40)
        return
    spent = [0.0, 0]
    original = upd.update

    def timed(*a, **k):
        t0 = time.process_time()
        try:
            return original(*a, **k)
        finally:
            spent[0] += time.process_time() - t0
            spent[1] += 1

    driver.update = aiding.update = timed
    for _ in range(args.repeat):
        spent[:] = [0.0, 0]
        t0 = time.process_time()
        run_forward(rec, cfg, cal, imu=imu)
        total = time.process_time() - t0
        per = spent[0] / max(spent[1], 1) * 1e6
        print(f"forward cpu {total:.2f} s; update path cpu {spent[0]:.2f} s over {spent[1]} updates "
              f"({per:.0f} us each)", flush=True)


if __name__ == "__main__":
    main()
