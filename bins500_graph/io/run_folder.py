"""The run folder ``RUN/``: the one module that knows its file names and formats.

Every command that computes something writes a run folder; the report, ``bins500 export``, the
identification of a bias history and the tests read it back through this module.  Tables are Apache
Parquet (time series indexed by ``t_s``, SI, the column lists of :mod:`bins500_graph.base.tables`),
dictionaries are JSON (numpy-safe, NaN -> null, :func:`bins500_graph.base.files.to_json`); every file is
written to a temporary name beside its target and moved into place (:func:`~bins500_graph.base.files.atomic_path`),
so a crash never leaves a partial file, and ``summary.json`` is written last: its presence means the run
completed.

Layout::

    summary.json                        :func:`build_summary` / :func:`write_summary` (schema: SUMMARY_SCHEMA_PATH)
    forward_trajectory.parquet          output-rate trajectory: NAV_COLUMNS, TRAJECTORY_SD_COLUMNS, mode
    forward_epochs.parquet              the same at every GNSS epoch (after the update), gnss_used
    forward_sensor_errors.parquet       residual sensor-error estimates over time (SI) and their sigma
    forward_innovations.parquet         one row per measurement: t_s, kind, nis, dof, status, inflation, nu_0..nu_2,
                                        z_*, sd_z_*, ln_det_s
    forward_modes.parquet               mode timeline: t_start_s, t_end_s, mode
    forward_flags.parquet               flagged segments (FLAG_COLUMNS; docs/reliability.md)
    forward_nav_cov.parquet             navigation-error covariance at the epochs: upper triangle cov_<a>__<b>
                                        over pos_n..att_d (m, m/s, rad)
    forward_info.json                   alignment, state set, update counts, final sensor errors, flag counts, clock
    smoothed_trajectory.parquet         keyframes: NAV_COLUMNS, TRAJECTORY_SD_COLUMNS, EULER_SD_COLUMNS
    smoothed_bias.parquet               residual biases at the keyframes (SI) and their sigma
    smoothed_calibration.parquet        the smoother's calibration corrections: estimate, sd, prior_sd (+ SI)
    smoothed_calibration_covariance.parquet   their covariance (SI), rows and columns by parameter
    smoothed_residuals.parquet          whitened residuals, long: kind, r_0..r_k
    smoothed_flags.parquet              flagged segments of the smoothed run
    solver_log.parquet                  the smoother's Levenberg-Marquardt iterations
    smoothed_info.json                  counts, timings, chi-square per factor type, solver verdict, flag counts
    calibration.parquet                 ``bins500 calibrate``: per parameter factory, refined, sd, gate verdict
    evaluate_outages.json               ``bins500 evaluate``: every outage window and its error, per length
    info.json                           ``bins500 demo``: what the recording holds (``bins500 info --json``)
    report.html, trajectory.mcap        ``bins500 report``

``summary.json`` keys (DESIGN.md, "The CLI contract"; SI units in the names, null where not
applicable): ``recording``, ``timing_s`` (one entry per stage of :data:`STAGES` and ``total``),
``peak_rss_mb``, ``forward``, ``smoothed``, ``calibration``, ``consistency``, ``calibration_gain``,
``predicted``, ``reference``, ``flags``, ``provenance``, plus the command's own keys.  The JSON Schema
(draft 2020-12) ships as package data; :func:`validate_summary` checks a summary against it (the
``jsonschema`` package, a development dependency: the commands do not validate at run time).

References
----------
Apache Parquet format specification (https://parquet.apache.org/docs/).
JSON Schema, draft 2020-12 (https://json-schema.org/draft/2020-12/json-schema-core).
"""

from __future__ import annotations

import json
import os
import platform
import resource
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np
import pandas as pd

from bins500_graph._version import __version__
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.files import atomic_path, file_sha256, to_json, write_json
from bins500_graph.base.tables import TRAJECTORY_SD_COLUMNS

SUMMARY_FILE = "summary.json"
SUMMARY_SCHEMA_VERSION = 1
SUMMARY_SCHEMA_PATH = Path(__file__).resolve().parents[1] / "data" / "schema" / "summary.schema.json"

#: the result tables of a forward run, by name (``forward_<name>.parquet``)
FORWARD_TABLES = ("trajectory", "epochs", "sensor_errors", "innovations", "modes", "flags", "nav_cov")
#: the result tables of a smoothed run, by name (``smoothed_<name>.parquet``; ``solver_log.parquet``)
SMOOTHED_TABLES = ("trajectory", "bias", "calibration", "calibration_covariance", "residuals", "flags",
                   "solver_log")
#: the error-state names of ``forward_nav_cov.parquet``, in the order of ``ForwardResult.nav_cov``
NAV_COV_LABELS = tuple(c.removeprefix("sd_") for c in TRAJECTORY_SD_COLUMNS)
#: the stages of ``timing_s`` [s] (null where a stage did not run), in pipeline order; ``total`` follows
STAGES = ("read", "prefilter", "forward", "smoother", "posterior", "calibrate", "write", "report")

_FILE_NAMES = {("smoothed", "solver_log"): "solver_log.parquet"}
CALIBRATION_TABLE_FILE = "calibration.parquet"
PLAN_TABLE_FILE = "plan.parquet"  # bins500 plan: predicted sd and verdict per parameter
PLAN_MANOEUVRES_FILE = "plan_manoeuvres.parquet"  # bins500 plan: the candidate manoeuvres, best first
OUTAGE_DETAILS_FILE = "evaluate_outages.json"
RECORDING_INFO_FILE = "info.json"


# --------------------------------------------------------------------------------------------------
# tables and JSON files

def table_path(run_dir: str | os.PathLike, solution: str, name: str) -> Path:
    """Path of one result table: ``RUN/<solution>_<name>.parquet`` (``solution``: forward, smoothed)."""
    return Path(run_dir) / _FILE_NAMES.get((solution, name), f"{solution}_{name}.parquet")


def write_table(path: str | os.PathLike, df: pd.DataFrame) -> Path:
    """Write one DataFrame as Parquet, atomically (index and ``attrs`` kept)."""
    with atomic_path(path) as tmp:
        df.to_parquet(tmp)
    return Path(path)


def read_table(path: str | os.PathLike) -> pd.DataFrame | None:
    """Read one Parquet table; None when the file does not exist.

    Raises
    ------
    Bins500Error
        The file exists but is not a readable Parquet table.
    """
    path = Path(path)
    if not path.exists():
        return None
    try:
        return pd.read_parquet(path)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for a bad file
        raise Bins500Error(f"cannot read parquet table ({type(exc).__name__}: {exc})", path) from None


def read_json(path: str | os.PathLike) -> Any:
    """Read one JSON file (raises :class:`Bins500Error` naming the file when it is unreadable)."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise Bins500Error(f"cannot read JSON ({exc})", path) from None


def _save_tables(run_dir: Path, solution: str, tables: Mapping[str, pd.DataFrame | None],
                 allowed: tuple[str, ...]) -> list[Path]:
    unknown = set(tables) - set(allowed)
    if unknown:
        raise Bins500Error(f"unknown {solution} tables {sorted(unknown)} (known: {', '.join(allowed)})", run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    return [write_table(table_path(run_dir, solution, name), df) for name, df in tables.items() if df is not None]


def _load_tables(run_dir: Path, solution: str, names: tuple[str, ...]) -> dict[str, pd.DataFrame]:
    out = {}
    for name in names:
        df = read_table(table_path(run_dir, solution, name))
        if df is not None:
            out[name] = df
    return out


def covariance_table(t_s: np.ndarray, cov: np.ndarray, labels: tuple[str, ...] = NAV_COV_LABELS) -> pd.DataFrame:
    """A (k, n, n) covariance history as a table: index ``t_s``, the upper triangle ``cov_<a>__<b>``."""
    cov = np.asarray(cov, float).reshape(-1, len(labels), len(labels))
    rows, cols = np.triu_indices(len(labels))
    data = {f"cov_{labels[i]}__{labels[j]}": cov[:, i, j] for i, j in zip(rows, cols)}
    return pd.DataFrame(data, index=pd.Index(np.asarray(t_s, float), name="t_s"))


def covariance_from_table(df: pd.DataFrame, labels: tuple[str, ...] = NAV_COV_LABELS) -> np.ndarray:
    """Inverse of :func:`covariance_table`: (k, n, n), symmetric."""
    n = len(labels)
    out = np.zeros((len(df), n, n))
    for i, j in zip(*np.triu_indices(n)):
        values = df[f"cov_{labels[i]}__{labels[j]}"].to_numpy(float)
        out[:, i, j] = values
        out[:, j, i] = values
    return out


def residuals_table(residuals: Mapping[str, np.ndarray] | None) -> pd.DataFrame | None:
    """Whitened residuals per factor type as one long table: ``kind``, ``r_0..r_k`` (NaN-padded); None when empty."""
    parts = []
    for kind, r in (residuals or {}).items():
        r = np.asarray(r, float)
        r = r.reshape(len(r), -1) if r.ndim > 1 else r[:, None]
        df = pd.DataFrame(r, columns=[f"r_{i}" for i in range(r.shape[1])])
        df.insert(0, "kind", str(kind))
        parts.append(df)
    return pd.concat(parts, ignore_index=True) if parts else None


def residuals_from_table(df: pd.DataFrame | None) -> dict[str, np.ndarray]:
    """Inverse of :func:`residuals_table`: ``{kind: (k, dim)}`` (the NaN padding of a kind dropped)."""
    if df is None or len(df) == 0:
        return {}
    out = {}
    columns = [c for c in df.columns if c.startswith("r_")]
    for kind, g in df.groupby("kind", sort=False):
        values = g[columns].to_numpy(float)
        keep = ~np.all(np.isnan(values), axis=0)
        out[str(kind)] = values[:, keep]
    return out


def save_forward(run_dir: str | os.PathLike, tables: Mapping[str, pd.DataFrame | None],
                 info: Mapping[str, Any] | None = None) -> list[Path]:
    """Write a forward run's tables (names of :data:`FORWARD_TABLES`) and ``forward_info.json``.

    Tables given as None are skipped; ``info`` None writes no ``forward_info.json`` (the free-inertial
    replay has a trajectory only).  Returns the written paths.
    """
    run = Path(run_dir)
    written = _save_tables(run, "forward", tables, FORWARD_TABLES)
    if info is not None:
        written.append(write_json(run / "forward_info.json", dict(info)))
    return written


def load_forward(run_dir: str | os.PathLike) -> tuple[dict[str, pd.DataFrame], dict[str, Any]]:
    """``({name: table}, info)`` of a run folder's forward result (the tables that exist; info empty if absent)."""
    run = Path(run_dir)
    info_path = run / "forward_info.json"
    return _load_tables(run, "forward", FORWARD_TABLES), (read_json(info_path) if info_path.exists() else {})


def save_smoothed(run_dir: str | os.PathLike, tables: Mapping[str, pd.DataFrame | None],
                  info: Mapping[str, Any] | None = None) -> list[Path]:
    """Write a smoothed run's tables (names of :data:`SMOOTHED_TABLES`) and ``smoothed_info.json``."""
    run = Path(run_dir)
    written = _save_tables(run, "smoothed", tables, SMOOTHED_TABLES)
    if info is not None:
        written.append(write_json(run / "smoothed_info.json", dict(info)))
    return written


def load_smoothed(run_dir: str | os.PathLike) -> tuple[dict[str, pd.DataFrame], dict[str, Any]]:
    """``({name: table}, info)`` of a run folder's smoothed result (the tables that exist)."""
    run = Path(run_dir)
    info_path = run / "smoothed_info.json"
    return _load_tables(run, "smoothed", SMOOTHED_TABLES), (read_json(info_path) if info_path.exists() else {})


def save_calibration_table(run_dir: str | os.PathLike, table: pd.DataFrame) -> Path:
    """``calibration.parquet``: ``bins500 calibrate``'s per-parameter table (index ``parameter``)."""
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    return write_table(Path(run_dir) / CALIBRATION_TABLE_FILE, table)


def save_plan_tables(run_dir: str | os.PathLike, table: pd.DataFrame, manoeuvres: pd.DataFrame) -> list[Path]:
    """``plan.parquet`` (index ``parameter``) and ``plan_manoeuvres.parquet`` (index ``manoeuvre``) of ``bins500 plan``."""
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    return [write_table(Path(run_dir) / PLAN_TABLE_FILE, table),
            write_table(Path(run_dir) / PLAN_MANOEUVRES_FILE, manoeuvres)]


def load_plan_tables(run_dir: str | os.PathLike) -> tuple[pd.DataFrame | None, pd.DataFrame | None]:
    """``(plan, manoeuvres)`` tables of a plan run (None when absent)."""
    return read_table(Path(run_dir) / PLAN_TABLE_FILE), read_table(Path(run_dir) / PLAN_MANOEUVRES_FILE)


def load_calibration_table(run_dir: str | os.PathLike) -> pd.DataFrame | None:
    """``calibration.parquet`` of a calibrate run (None when absent)."""
    return read_table(Path(run_dir) / CALIBRATION_TABLE_FILE)


def save_outage_details(run_dir: str | os.PathLike, details: Mapping[str, Any]) -> Path:
    """``evaluate_outages.json``: the outage protocol's windows and errors per outage length."""
    return write_json(Path(run_dir) / OUTAGE_DETAILS_FILE, dict(details))


def load_outage_details(run_dir: str | os.PathLike) -> dict[str, Any] | None:
    """``evaluate_outages.json`` (None when absent)."""
    path = Path(run_dir) / OUTAGE_DETAILS_FILE
    return read_json(path) if path.exists() else None


def save_recording_info(run_dir: str | os.PathLike, info: Mapping[str, Any]) -> Path:
    """``info.json``: :func:`bins500_graph.io.mcap.info.read_info` of the run's recording."""
    return write_json(Path(run_dir) / RECORDING_INFO_FILE, dict(info))


SOLUTIONS = ("forward", "smoothed")


def load_trajectory(run_dir: str | os.PathLike, solution: str | None = None) -> tuple[str, pd.DataFrame]:
    """``(solution, trajectory)`` of a run folder: ``solution`` (forward, smoothed) or, when None, the
    smoothed trajectory where the run has one, else the forward one.

    Raises
    ------
    Bins500Error
        Not a run folder, an unknown solution, or the run has no such trajectory.
    """
    run = Path(run_dir)
    read_summary(run)  # a run folder, or the one-line error
    if solution is not None and solution not in SOLUTIONS:
        raise Bins500Error(f"unknown solution {solution!r} ({' or '.join(SOLUTIONS)})", run)
    for name in ((solution,) if solution else ("smoothed", "forward")):
        df = read_table(table_path(run, name, "trajectory"))
        if df is not None and len(df):
            return name, df
    raise Bins500Error(f"the run has no {solution or 'forward or smoothed'} trajectory", run)


def time_base(run_dir: str | os.PathLike) -> tuple[int, str]:
    """``(t0_ns, time_system)`` of a run's ``t_s``: ``forward_info.json``, else the smoothed trajectory's
    ``t0_ns`` and the recording named in ``summary.json`` (its metadata, no sample decoded); a run
    whose time system cannot be found is ``relative``."""
    run = Path(run_dir)
    info_path = run / "forward_info.json"
    info = read_json(info_path) if info_path.exists() else {}
    t0_ns, system = info.get("t0_ns"), info.get("time_system")
    if t0_ns is None:
        df = read_table(table_path(run, "smoothed", "trajectory"))
        t0_ns = None if df is None else df.attrs.get("t0_ns")
    if system is None or t0_ns is None:
        rec_path = (read_summary(run).get("recording") or {}).get("path")
        if rec_path and Path(rec_path).exists():
            from bins500_graph.io.mcap.info import read_info  # the container reader, only when needed

            rec_info = read_info(rec_path)
            t0_ns = rec_info["t0_ns"] if t0_ns is None else t0_ns
            system = system or rec_info["time_system"]
    return int(t0_ns or 0), str(system or "relative")


@dataclass
class RunTables:
    """What a run folder holds, as read by :func:`load_run_tables`.

    Attributes
    ----------
    run_dir : Path
    summary : dict  ``summary.json``
    forward, smoothed : dict of str -> DataFrame  the tables of :data:`FORWARD_TABLES` / :data:`SMOOTHED_TABLES`
        that exist
    forward_info, smoothed_info : dict  ``forward_info.json`` / ``smoothed_info.json`` (empty when absent)
    calibration : DataFrame or None  ``calibration.parquet``
    outage_details : dict or None  ``evaluate_outages.json``
    """

    run_dir: Path
    summary: dict[str, Any]
    forward: dict[str, pd.DataFrame] = field(default_factory=dict)
    forward_info: dict[str, Any] = field(default_factory=dict)
    smoothed: dict[str, pd.DataFrame] = field(default_factory=dict)
    smoothed_info: dict[str, Any] = field(default_factory=dict)
    calibration: pd.DataFrame | None = None
    outage_details: dict[str, Any] | None = None


def load_run_tables(run_dir: str | os.PathLike) -> RunTables:
    """Read every table and JSON file of a run folder.

    Raises
    ------
    Bins500Error
        No folder, no ``summary.json``, or an unreadable file.
    """
    run = Path(run_dir)
    if not run.is_dir():
        raise Bins500Error("run folder does not exist", run)
    summary = read_summary(run)
    forward, forward_info = load_forward(run)
    smoothed, smoothed_info = load_smoothed(run)
    return RunTables(run_dir=run, summary=summary, forward=forward, forward_info=forward_info, smoothed=smoothed,
                     smoothed_info=smoothed_info, calibration=load_calibration_table(run),
                     outage_details=load_outage_details(run))


# --------------------------------------------------------------------------------------------------
# summary.json

def peak_rss_mb() -> float:
    """Peak resident set size of this process [MB] (Linux ``ru_maxrss`` is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_provenance() -> dict[str, Any]:
    """Who/what/when of a run: software, python, platform, created_utc, argv."""
    return {
        "software": f"bins500-graph {__version__}",
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "argv": [str(a) for a in sys.argv],
    }


def recording_block(path: str | os.PathLike, rec, sha256: str | None = None) -> dict[str, Any]:
    """The ``recording`` block: ``{path, sha256, duration_s, imu_rate_hz, gnss_rate_hz}`` of a
    :class:`~bins500_graph.base.tables.Recording` read from ``path`` (``sha256``: its digest when the caller has
    it, :func:`~bins500_graph.base.files.sha256_in_background`)."""
    return {
        "path": str(path),
        "sha256": file_sha256(path) if sha256 is None else sha256,
        "duration_s": rec.duration_s,
        "imu_rate_hz": rec.imu_rate_hz,
        "gnss_rate_hz": rec.meta.gnss_rate_hz,
    }


def accuracy_block(metrics: Mapping[str, Any] | None, outage: Mapping[str, Any] | None = None,
                   **extra: Any) -> dict[str, Any]:
    """The ``forward`` / ``smoothed`` block: ``{pos_rms_h_m, vel_rms_h_mps, heading_rms_deg, outage}``.

    ``metrics`` may hold more (``reference``, NEES ...): only the accuracy keys are taken; ``outage``
    maps an outage length key (``"30"``) to the RMS of the maximum horizontal error [m]; ``extra``
    adds command-specific keys (the free-inertial replay's ``method``).
    """
    metrics = metrics or {}
    out = {k: metrics.get(k) for k in ("pos_rms_h_m", "vel_rms_h_mps", "heading_rms_deg")}
    out["outage"] = dict(outage if outage is not None else metrics.get("outage") or {})
    out.update(extra)
    return out


def consistency_block(forward_nees_mean: float | None = None, smoothed_nees_mean: float | None = None,
                      nis_mean: float | None = None) -> dict[str, Any]:
    """The ``consistency`` block (NEES and NIS per degree of freedom; 1 = consistent)."""
    return {"forward_nees_mean": forward_nees_mean, "smoothed_nees_mean": smoothed_nees_mean, "nis_mean": nis_mean}


def flags_block(forward: Mapping[str, Any] | None = None, smoothed: Mapping[str, Any] | None = None) -> dict:
    """The ``flags`` block: flag counts (:func:`bins500_graph.base.flags.flag_counts`) per solution."""
    return {"forward": forward, "smoothed": smoothed}


class StageTimer:
    """Wall time per stage for ``timing_s``: ``with timer("forward"): ...`` or ``timer.add("smoother", s)``.

    The clock of ``total`` starts when the timer is made (the command's start).
    """

    def __init__(self) -> None:
        self.stages: dict[str, float] = {}
        self._start = time.perf_counter()

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.add(stage, time.perf_counter() - t0)

    def add(self, stage: str, seconds: float | None) -> None:
        """Add ``seconds`` to ``stage`` (None records nothing: the stage did not run)."""
        if seconds is not None:
            self.stages[stage] = self.stages.get(stage, 0.0) + float(seconds)

    def take(self, stage: str, seconds: float | None, *, from_stage: str | None = None) -> None:
        """Add ``seconds`` to ``stage`` and subtract them from ``from_stage`` (a library's split of a
        block the command timed as one, e.g. the prefilter inside the forward filter's call)."""
        if seconds is None:
            return
        self.add(stage, seconds)
        if from_stage is not None and from_stage in self.stages:
            self.stages[from_stage] -= float(seconds)

    def timing_s(self) -> dict[str, float | None]:
        """``timing_s``: every stage of :data:`STAGES` (None when not run), other recorded stages, ``total``."""
        out: dict[str, float | None] = {s: self.stages.get(s) for s in STAGES}
        for stage, seconds in self.stages.items():
            out.setdefault(stage, seconds)
        out["total"] = time.perf_counter() - self._start
        return out


def _timing_block(timing: StageTimer | Mapping[str, float | None]) -> dict[str, float | None]:
    if isinstance(timing, StageTimer):
        return timing.timing_s()
    out: dict[str, float | None] = {s: timing.get(s) for s in STAGES}
    for stage, seconds in timing.items():
        out.setdefault(stage, seconds)
    if out.get("total") is None:
        out["total"] = float(sum(v for k, v in out.items() if k != "total" and v is not None))
    else:
        out["total"] = out.pop("total")
    return out


def build_summary(command: str, *, recording: Mapping[str, Any] | None, timing: StageTimer | Mapping[str, Any],
                  reference: str | None = None, forward: Mapping[str, Any] | None = None,
                  smoothed: Mapping[str, Any] | None = None, calibration: Mapping[str, Any] | None = None,
                  consistency: Mapping[str, Any] | None = None, flags: Mapping[str, Any] | None = None,
                  calibration_gain: Mapping[str, Any] | None = None, predicted: Mapping[str, Any] | None = None,
                  **extra: Any) -> dict[str, Any]:
    """The ``summary.json`` of one command (DESIGN.md keys, null where not applicable).

    Parameters
    ----------
    command : str  ``forward``, ``evaluate``, ``calibrate``, ``identify``, ``sweep`` ...
    recording : dict or None  :func:`recording_block`
    timing : StageTimer or dict  per-stage wall time [s] (``total`` measured now from a StageTimer)
    reference : ``"truth"`` or ``"gnss"``  what the errors are computed against
    forward, smoothed : dict  :func:`accuracy_block`
    calibration : dict  ``{param: {factory, refined, sd, truth, observable, ...}}``
    consistency : dict  :func:`consistency_block`
    flags : dict  :func:`flags_block`
    calibration_gain, predicted : dict  the demo's factory-against-refined outage metric; the plan's
        predicted calibration sigmas
    **extra
        The command's own keys (``config``, ``calibration_file``, ``solver``, ``identify`` ...); a key
        of the contract given here is refused.

    Returns
    -------
    dict  ready for :func:`write_summary`; ``peak_rss_mb`` and ``provenance`` taken now
    """
    contract = {"recording": dict(recording) if recording is not None else None, "reference": reference,
                "forward": forward, "smoothed": smoothed, "calibration": calibration, "consistency": consistency,
                "calibration_gain": calibration_gain, "predicted": predicted, "flags": flags,
                "timing_s": _timing_block(timing), "peak_rss_mb": peak_rss_mb()}
    clash = set(extra) & (set(contract) | {"command", "schema_version", "provenance"})
    if clash:
        raise Bins500Error(f"summary: {sorted(clash)} are contract keys; pass them by name")
    return {"command": command, "schema_version": SUMMARY_SCHEMA_VERSION, **contract, **extra,
            "provenance": run_provenance()}


def write_summary(run_dir: str | os.PathLike, summary: Mapping[str, Any]) -> Path:
    """Write ``RUN/summary.json`` atomically (the last file of a run); returns its path."""
    out = Path(run_dir)
    out.mkdir(parents=True, exist_ok=True)
    return write_json(out / SUMMARY_FILE, dict(summary))


def read_summary(run_dir: str | os.PathLike) -> dict[str, Any]:
    """``RUN/summary.json`` (raises :class:`Bins500Error` when the folder has none: not a run folder)."""
    path = Path(run_dir) / SUMMARY_FILE
    if not path.exists():
        raise Bins500Error("not a run folder: no summary.json", Path(run_dir))
    return read_json(path)


def record_stage_time(run_dir: str | os.PathLike, stage: str, seconds: float) -> Path:
    """Set ``timing_s[stage]`` of an existing ``summary.json`` (the report's time, measured after the
    command that wrote the summary); ``total`` stays the command's."""
    summary = read_summary(run_dir)
    timing = summary.get("timing_s")
    if not isinstance(timing, dict):
        timing = summary["timing_s"] = {}
    timing[stage] = float(seconds)
    if "total" in timing:  # keep total last
        timing["total"] = timing.pop("total")
    return write_summary(run_dir, summary)


def summary_text(summary: Mapping[str, Any]) -> str:
    """The JSON text of a summary, as written (``--json`` prints it)."""
    return to_json(dict(summary))


def summary_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of ``summary.json``, shipped as package data."""
    return json.loads(SUMMARY_SCHEMA_PATH.read_text())


def validate_summary(summary: Mapping[str, Any] | str | os.PathLike) -> dict[str, Any]:
    """Check a summary (a dict, or the path of a summary.json or of its run folder) against the schema.

    The dict is first put through the JSON encoding the writer uses (numpy to plain numbers, NaN to
    null), so what is checked is what :func:`write_summary` writes.  Needs the ``jsonschema`` package
    (the ``dev`` extra).

    Returns
    -------
    dict  the summary as JSON data

    Raises
    ------
    Bins500Error
        The summary breaks the schema (every violation listed, with its JSON path).
    """
    import jsonschema  # optional: the dev extra (tests); the commands do not validate at run time

    if isinstance(summary, Mapping):
        data = json.loads(to_json(dict(summary)))
        where: Path | None = None
    else:
        where = Path(summary)
        if where.is_dir():
            where = where / SUMMARY_FILE
        data = read_json(where)
    validator = jsonschema.Draft202012Validator(summary_schema())
    errors = sorted(validator.iter_errors(data), key=lambda e: list(e.absolute_path))
    if errors:
        lines = [f"{'/'.join(map(str, e.absolute_path)) or '<root>'}: {e.message[:200]}" for e in errors[:20]]
        raise Bins500Error("summary.json breaks its schema: " + "; ".join(lines), where)
    return data
