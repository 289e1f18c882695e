"""What runs in a worker process: the caches shared by its tasks, and one task.

Work shared between variants is done once per worker: the decoded recording (keyed by its sha256),
the calibration, and the prefilter stage's value (:class:`~bins500_graph.prefilter.stage.CleanImu`,
keyed by recording sha256 + prefilter section hash + calibration hash + IMU rate) are cached
in-process.  The variant then runs :func:`bins500_graph.evaluation.protocol.evaluate` on the recording
with that value (``imu=``), which is exactly the plain pipeline's computation: the fault table and
the calibration travel with the increments.
"""

from __future__ import annotations

import io
import logging
import os
import socket
import threading
import time
from collections import OrderedDict
from dataclasses import replace
from typing import Any

import numpy as np

from bins500_graph.base.errors import Bins500Error
from bins500_graph.calibration.file import calibration_from_dict, load_calibration
from bins500_graph.calibration.model import Calibration
from bins500_graph.evaluation.outage import gnss_mask, outage_windows, windows_with_gnss
from bins500_graph.io.mcap import read_recording
from bins500_graph.sweep.analysis import finite_or_none, metrics_of
from bins500_graph.sweep.matrix import Variant
from bins500_graph.sweep.store import RESULT_SCHEMA, TRAJECTORY_FILES, load_result
from bins500_graph.sweep.tasks import Task, prefilter_key
from bins500_graph.evaluation.protocol import evaluate
from bins500_graph.filter.forward import run_forward
from bins500_graph.prefilter.stage import clean_imu, decimate

log = logging.getLogger(__name__)

CACHE_MAX_ENTRIES = 6  # prefilter stage values kept per worker (a 1 h 1 kHz table is ~200 MB)


class WorkerCache:
    """Per-process caches of decoded recordings, calibrations and prefilter stage values (LRU)."""

    def __init__(self, max_entries: int = CACHE_MAX_ENTRIES):
        self.lock = threading.Lock()
        self.recordings: OrderedDict[str, Any] = OrderedDict()
        self.calibrations: dict[str, Any] = {}
        self.clean: OrderedDict[tuple, Any] = OrderedDict()
        self.max_entries = max_entries
        self.hits = 0
        self.misses = 0

    def recording(self, path: str, sha: str):
        """The decoded recording (the last two are kept)."""
        with self.lock:
            if sha in self.recordings:
                self.recordings.move_to_end(sha)
                return self.recordings[sha]
        rec = read_recording(path)
        with self.lock:
            self.recordings[sha] = rec
            while len(self.recordings) > 2:
                self.recordings.popitem(last=False)
        return rec

    def calibration(self, task: Task, rec) -> Calibration:
        """The task's calibration file, else the recording's factory snapshot, else the identity."""
        with self.lock:
            if task.calibration_sha256 in self.calibrations:
                return self.calibrations[task.calibration_sha256]
        if task.calibration is not None:
            cal = load_calibration(task.calibration)
        elif rec.meta.factory_calibration:
            cal = calibration_from_dict(rec.meta.factory_calibration, path=task.recording)
        else:
            log.warning("%s carries no factory calibration; the prefilter applies none", task.recording)
            cal = Calibration()
        with self.lock:
            self.calibrations[task.calibration_sha256] = cal
        return cal

    def _get(self, key: tuple):
        with self.lock:
            if key in self.clean:
                self.clean.move_to_end(key)
                return self.clean[key]
        return None

    def _put(self, key: tuple, value) -> None:
        with self.lock:
            self.clean[key] = value
            while len(self.clean) > self.max_entries:
                self.clean.popitem(last=False)

    def clean_imu(self, task: Task, rec, cal: Calibration) -> tuple[Any, bool, float]:
        """The prefilter stage's value for this task: ``(CleanImu, cached, seconds spent)``.

        Two levels, the two steps of :func:`~bins500_graph.prefilter.stage.clean_imu`: the prefiltered
        increments at the recorded rate (key: recording, prefilter section, calibration), and their
        decimation to ``strapdown.imu_rate_hz`` (the fault table, calibration and recorded interval
        are those of the first level).
        """

        rate = task.config["strapdown"]["imu_rate_hz"]
        native_key = (task.recording_sha256, prefilter_key(task), task.calibration_sha256)
        key = (*native_key, rate)
        hit = self._get(key)
        if hit is not None:
            self.hits += 1
            return hit, True, 0.0
        t0 = time.perf_counter()
        native = self._get((*native_key, None))
        if native is None:
            native = clean_imu(rec, cal, {"prefilter": task.config.get("prefilter")})
            self._put((*native_key, None), native)
        clean = replace(native, imu=decimate(native.imu, float(rate))) if rate else native
        self._put(key, clean)
        self.misses += 1
        return clean, False, time.perf_counter() - t0


_CACHE = WorkerCache()


def _parquet_bytes(df) -> bytes:
    buf = io.BytesIO()
    df.to_parquet(buf)
    return buf.getvalue()


def run_task(task: Task) -> dict[str, Any]:
    """Run one (recording, variant) pair; never raises for a failure of the variant itself.

    Returns a dict: ``result`` (the JSON-able row: identification, axis values, metrics, timing,
    status, error) and ``files`` (name -> bytes: the trajectory parquet files when kept,
    :data:`~bins500_graph.sweep.store.TRAJECTORY_FILES`).
    """

    wall0, cpu0 = time.perf_counter(), time.process_time()
    row: dict[str, Any] = {
        "schema": RESULT_SCHEMA, "key": task.key, "recording": task.recording,
        "recording_sha256": task.recording_sha256, "variant_hash": task.variant_hash,
        "variant": task.variant.label, "axes": task.variant.values, "smoothed": task.variant.smoothed,
        "calibration": task.calibration, "calibration_sha256": task.calibration_sha256,
        "outages": [list(o) for o in task.outages], "config": task.config,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }
    files: dict[str, bytes] = {}
    try:
        if task.error is not None:
            raise Bins500Error(task.error)
        rec = _CACHE.recording(task.recording, task.recording_sha256)
        cal = _CACHE.calibration(task, rec)
        clean, cached, prefilter_s = _CACHE.clean_imu(task, rec, cal)
        metrics: dict[str, Any] = {}
        result = None
        for length, period in task.outages:
            # one evaluate per outage length (each repeats the GNSS-aided base run; lengths are few);
            # the sweep spreads its variants over the cores, so the protocol runs in process here
            result = evaluate(rec, task.config, cal, outage_s=length, period_s=period,
                              smoothed=task.variant.smoothed, imu=clean, workers=1)
            for name, value in metrics_of(result, [(length, period)]).items():
                if metrics.get(name) is None:
                    metrics[name] = value
        base = result["result"]
        metrics["t_nav_start_s"] = finite_or_none(base.t_nav_start_s)
        metrics["n_states"] = base.info.get("n_states")
        metrics["imu_rate_used_hz"] = finite_or_none(base.info.get("imu_rate_hz"))
        row.update(metrics)
        row.update({"prefilter_cached": cached, "prefilter_s": prefilter_s, "status": "ok", "error": None})
        if task.keep_trajectory:
            files[TRAJECTORY_FILES["forward"]] = _parquet_bytes(base.trajectory)
            sm = result.get("smoothed_result")
            if sm is not None:
                files[TRAJECTORY_FILES["smoothed"]] = _parquet_bytes(sm.trajectory)
    except Exception as exc:  # noqa: BLE001 - one failed variant must not stop the sweep
        if not isinstance(exc, Bins500Error):
            log.exception("sweep: variant %s on %s failed", task.variant.label, task.recording)
        row.update({"status": "failed", "error": " ".join(f"{type(exc).__name__}: {exc}".split())})
    row["wall_s"] = time.perf_counter() - wall0
    row["cpu_s"] = time.process_time() - cpu0
    return {"result": row, "files": files}


def cache_stats() -> dict[str, int]:
    """Hits and misses of this process's prefilter cache (tests, benchmarks)."""
    return {"hits": _CACHE.hits, "misses": _CACHE.misses}


def outage_run_trajectory(out_dir: str | os.PathLike, key: str, outage_s: float, period_s: float):
    """Re-run one stored variant with the first outage pattern (shift 0).

    Used by the report's mis-tuning figure (the difference shows in the outages).

    Returns
    -------
    trajectory : DataFrame  the forward trajectory of that run (index ``t_s``)
    gnss : DataFrame  the usable GNSS fixes of the recording (index ``t_s``)
    windows : list of (start, end) [s]  the outage windows
    """

    row = load_result(out_dir, key)
    task = Task(key=key, recording=row["recording"], recording_sha256=row["recording_sha256"],
                calibration=row.get("calibration"), calibration_sha256=row.get("calibration_sha256") or "",
                variant=Variant(row["variant"], {}, {}, False), variant_hash=row["variant_hash"],
                config=row["config"], outages=((outage_s, period_s),), keep_trajectory=False)
    rec = _CACHE.recording(task.recording, task.recording_sha256)
    cal = _CACHE.calibration(task, rec)
    clean, _, _ = _CACHE.clean_imu(task, rec, cal)
    g = rec.gnss
    t_gnss = g.index.to_numpy(float)
    usable = (g["fix"].to_numpy() > 0) & np.all(np.isfinite(g[["lat", "lon", "h"]].to_numpy()), axis=1)
    # placed as the protocol places them (evaluation.protocol.outage_metric: up to the recording's end)
    windows = outage_windows(float(row.get("t_nav_start_s") or 0.0), float(rec.imu.index[-1]), outage_s, period_s)
    windows, _ = windows_with_gnss(windows, t_gnss, usable)
    res = run_forward(rec, row["config"], cal, gnss_mask=gnss_mask(t_gnss, windows) if windows else None, imu=clean)
    vel_ok = np.all(np.isfinite(g[["vel_n", "vel_e"]].to_numpy()), axis=1)
    return res.trajectory, g[usable & vel_ok], windows
