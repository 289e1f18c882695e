"""Writing a recording as MCAP, atomically.

Tables are cut into batch messages (about 0.1 s of IMU, 1 s of the others), written in log-time
order into lz4-compressed chunks with chunk, data-section and summary CRCs.  The results of
:func:`bins500_graph.io.validate.inspect_recording` go into the ``statistics`` metadata record.  The
file is written to a temporary file in the same folder, then renamed (no-clobber unless asked), and
never modified after.

References
----------
Foxglove (2022). MCAP file format specification, https://mcap.dev/spec (records, CRCs, summary).
ROS 2 design, "Interface definition" (``.msg`` syntax), https://design.ros2.org/articles/interface_definition.html.
"""

from __future__ import annotations

import logging
import os
import secrets
from pathlib import Path

import numpy as np
import pandas as pd

from bins500_graph._version import __version__
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import (GNSS_COLUMNS, IMU_COLUMNS, ODOMETER_COLUMNS, REFERENCE_COLUMNS,
                                       TEMPERATURE_COLUMNS, TRUTH_COLUMNS, TRUTH_GM_COLUMNS, Recording, check_columns)
from bins500_graph.io.mcap.cdr import BatchType
from bins500_graph.io.mcap.foxglove_view import ViewChannel, foxglove_views
from bins500_graph.io.mcap.metadata import meta_records
from bins500_graph.io.mcap.schema import (GNSS_BATCH, GNSS_FIELDS, IMU_BATCH_S, IMU_INCREMENT_BATCH,
                                          IMU_INCREMENT_FIELDS, IMU_RATE_BATCH, IMU_RATE_FIELDS, MESSAGE_ENCODING,
                                          ODOMETER_BATCH, ODOMETER_FIELDS, TOPIC_ODOMETER,
                                          PROFILE, REFERENCE_BATCH, REFERENCE_FIELDS, SCHEMA_ENCODING, TOPIC_REFERENCE, SLOW_BATCH_S, TEMPERATURE_BATCH,
                                          TEMPERATURE_FIELDS, TOPIC_GNSS, TOPIC_IMU, TOPIC_TEMPERATURE, TOPIC_TRUTH,
                                          TOPIC_TRUTH_SENSOR, TRUTH_BATCH, TRUTH_FIELDS, TRUTH_SENSOR_BATCH,
                                          TRUTH_SENSOR_FIELDS, columns_to_file, rates_to_increments)
from bins500_graph.io.validate import inspect_recording

log = logging.getLogger(__name__)

CHUNK_SIZE = 4 * 1024 * 1024  # [bytes] uncompressed MCAP chunk target
COMPRESSION = "lz4"  # see docs/recording-format.md, "Compression"

S_TO_NS = 1_000_000_000


def _table_t_ns(df: pd.DataFrame, t0_ns: int, what: str) -> np.ndarray:
    """Absolute int64 ns times of a table indexed by ``t_s`` (epoch ``attrs["t0_ns"]``)."""
    t_s = df.index.to_numpy(dtype=np.float64)
    if not np.all(np.isfinite(t_s)):
        raise Bins500Error(f"cannot write the {what} table: non-finite times")
    epoch = int(df.attrs.get("t0_ns", t0_ns))
    t_ns = np.rint(t_s * 1e9).astype(np.int64) + np.int64(epoch)
    if len(t_ns) and t_ns.min() < 0:
        raise Bins500Error(f"cannot write the {what} table: times before the MCAP epoch (t0_ns + t_s < 0)")
    return t_ns


def _batch_bounds(t_ns: np.ndarray, window_s: float) -> np.ndarray:
    """Start indices of the batches (plus the end): one batch per ``window_s`` of time."""
    if len(t_ns) == 0:
        return np.zeros(1, dtype=np.int64)
    bins = (t_ns - t_ns[0]) // int(window_s * S_TO_NS)
    starts = np.flatnonzero(np.diff(bins) != 0) + 1
    return np.concatenate(([0], starts, [len(t_ns)])).astype(np.int64)


def _write_mcap(stream, tables: list[tuple[str, BatchType, np.ndarray, dict[str, np.ndarray], float]],
                metadata: list[tuple[str, dict[str, str]]], views: list[ViewChannel] = ()) -> None:
    """Write the MCAP container; ``tables``: (topic, type, t_ns, file columns, batch_s); ``views``: the
    Foxglove view channels (:mod:`.foxglove_view`), one message per payload."""
    from mcap.writer import CompressionType, Writer

    compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                   "": CompressionType.NONE}[COMPRESSION]
    writer = Writer(stream, chunk_size=CHUNK_SIZE, compression=compression, enable_crcs=True,
                    enable_data_crcs=True)
    writer.start(profile=PROFILE, library=f"bins500-graph {__version__}")
    plan_times, plan_table, plan_start, plan_stop = [], [], [], []
    channel_ids = []
    for k, (topic, btype, t_ns, _, batch_s) in enumerate(tables):
        schema_id = writer.register_schema(btype.name, SCHEMA_ENCODING, btype.definition().encode())
        channel_ids.append(writer.register_channel(topic, MESSAGE_ENCODING, schema_id,
                                                   {"batch_s": f"{batch_s:g}"}))
        bounds = _batch_bounds(t_ns, batch_s)
        plan_times.append(t_ns[bounds[:-1]])
        plan_table.append(np.full(len(bounds) - 1, k))
        plan_start.append(bounds[:-1])
        plan_stop.append(bounds[1:])
    for k, view in enumerate(views, start=len(tables)):
        schema_id = writer.register_schema(view.schema_name, view.schema_encoding, view.schema_data)
        channel_ids.append(writer.register_channel(view.topic, view.message_encoding, schema_id, {"view": "foxglove"}))
        plan_times.append(view.log_time_ns)
        plan_table.append(np.full(len(view.payloads), k))
        plan_start.append(np.arange(len(view.payloads)))
        plan_stop.append(np.arange(len(view.payloads)) + 1)
    log_time = np.concatenate(plan_times)
    order = np.argsort(log_time, kind="stable")  # messages of all channels in log-time order
    table_of = np.concatenate(plan_table)[order]
    start_of = np.concatenate(plan_start)[order]
    stop_of = np.concatenate(plan_stop)[order]
    log_time = log_time[order]
    sequence = [0] * (len(tables) + len(views))
    for k, i0, i1, t in zip(table_of.tolist(), start_of.tolist(), stop_of.tolist(), log_time.tolist()):
        if k >= len(tables):
            writer.add_message(channel_ids[k], log_time=t, data=views[k - len(tables)].payloads[i0], publish_time=t,
                               sequence=sequence[k])
            sequence[k] += 1
            continue
        _, btype, t_ns, columns, _ = tables[k]
        payload_cols = {name: arr[i0:i1] for name, arr in columns.items()}
        payload_cols["t_ns"] = t_ns[i0:i1]
        writer.add_message(channel_ids[k], log_time=t, data=btype.encode(payload_cols),
                           publish_time=t, sequence=sequence[k])
        sequence[k] += 1
    for name, data in metadata:
        writer.add_metadata(name, data)
    writer.finish()


def write_recording(path, rec: Recording, *, overwrite: bool = False, foxglove: bool = True) -> Path:
    """Write a recording as MCAP, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Target ``.mcap`` file; its folder is created if missing.
    rec : Recording
        What to write (not validated beyond its columns: the checks' findings are stored in the
        ``statistics`` record, and readers refuse what the checks refuse).  ``meta.sensor.output ==
        "rates"`` writes rates ``increment / dt``.
    overwrite : bool
        Replace an existing file; otherwise an existing file is an error (exit code 3).
    foxglove : bool
        Also write the Foxglove view (:mod:`.foxglove_view`: GNSS as ``foxglove.LocationFix``, IMU means as
        ``foxglove.Vector3``), so that the recording opens on a map.

    Returns
    -------
    pathlib.Path
        The written file.
    """
    path = Path(path)
    if path.is_dir():
        raise Bins500Error("is a directory; give a .mcap file name", path, exit_code=2)
    if path.exists() and not overwrite:
        raise Bins500Error("exists; refusing to overwrite it (use --force)", path, exit_code=3)
    output = rec.meta.sensor.output
    if output not in ("increments", "rates"):
        raise Bins500Error(f"sensor.output must be 'increments' or 'rates', not {output!r}", path)
    check_columns(rec.imu, IMU_COLUMNS, "IMU", path)
    t0_ns = int(rec.meta.t0_ns)

    imu_t_ns = _table_t_ns(rec.imu, t0_ns, "IMU")
    if output == "increments":
        imu_columns = columns_to_file(rec.imu, IMU_INCREMENT_FIELDS)
        imu_type, as_read = IMU_INCREMENT_BATCH, rec
    else:
        dt = rec.imu["dt"].to_numpy(dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            imu_columns = {f.file: rec.imu[f.columns[0]].to_numpy(dtype=np.float64) / dt
                           for f in IMU_RATE_FIELDS}
        imu_type = IMU_RATE_BATCH
        as_read = rec.replace(imu=rates_to_increments(
            rec.imu.index.to_numpy(np.float64), imu_t_ns, [imu_columns[f.file] for f in IMU_RATE_FIELDS],
            rec.meta.sensor.imu_rate_hz, t0_ns))
    tables = [(TOPIC_IMU, imu_type, imu_t_ns, imu_columns, IMU_BATCH_S)]
    gnss_t_ns = None
    if len(rec.gnss):
        check_columns(rec.gnss, GNSS_COLUMNS, "GNSS", path)
        gnss_t_ns = _table_t_ns(rec.gnss, t0_ns, "GNSS")
        tables.append((TOPIC_GNSS, GNSS_BATCH, gnss_t_ns, columns_to_file(rec.gnss, GNSS_FIELDS), SLOW_BATCH_S))
    if rec.temperature is not None:
        check_columns(rec.temperature, TEMPERATURE_COLUMNS, "temperature", path)
        tables.append((TOPIC_TEMPERATURE, TEMPERATURE_BATCH, _table_t_ns(rec.temperature, t0_ns, "temperature"),
                       columns_to_file(rec.temperature, TEMPERATURE_FIELDS), SLOW_BATCH_S))
    if rec.odometer is not None:
        check_columns(rec.odometer, ODOMETER_COLUMNS, "odometer", path)
        tables.append((TOPIC_ODOMETER, ODOMETER_BATCH, _table_t_ns(rec.odometer, t0_ns, "odometer"),
                       columns_to_file(rec.odometer, ODOMETER_FIELDS), SLOW_BATCH_S))
    if rec.truth is not None:
        check_columns(rec.truth, TRUTH_COLUMNS, "truth", path)
        tables.append((TOPIC_TRUTH, TRUTH_BATCH, _table_t_ns(rec.truth, t0_ns, "truth"),
                       columns_to_file(rec.truth, TRUTH_FIELDS), SLOW_BATCH_S))
        if all(c in rec.truth.columns for c in TRUTH_GM_COLUMNS):
            tables.append((TOPIC_TRUTH_SENSOR, TRUTH_SENSOR_BATCH, _table_t_ns(rec.truth, t0_ns, "truth"),
                           columns_to_file(rec.truth, TRUTH_SENSOR_FIELDS), SLOW_BATCH_S))
    if rec.reference is not None:
        check_columns(rec.reference, REFERENCE_COLUMNS, "reference", path)
        tables.append((TOPIC_REFERENCE, REFERENCE_BATCH, _table_t_ns(rec.reference, t0_ns, "reference"),
                       columns_to_file(rec.reference, REFERENCE_FIELDS), SLOW_BATCH_S))

    statistics = inspect_recording(as_read)
    statistics["imu"].update(output=output, t_first_ns=int(imu_t_ns[0]) if len(imu_t_ns) else None,
                             t_last_ns=int(imu_t_ns[-1]) if len(imu_t_ns) else None)
    refused = [f["message"] for f in statistics["findings"] if f["severity"] == "error"]
    if refused:
        log.warning("%s: writing a recording that readers will refuse: %s", path, refused[0])
    metadata = meta_records(rec, statistics)
    views = foxglove_views(as_read, imu_t_ns, gnss_t_ns) if foxglove else []

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.part"
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        with os.fdopen(fd, "wb") as stream:
            _write_mcap(stream, tables, metadata, views)
            stream.flush()
            os.fsync(stream.fileno())
        _publish(tmp, path, overwrite)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    log.info("wrote %s (%d IMU samples)", path, len(imu_t_ns))
    return path


def _publish(tmp: Path, path: Path, overwrite: bool) -> None:
    """Move the finished temporary file onto ``path`` (no-clobber unless ``overwrite``)."""
    if overwrite:
        os.replace(tmp, path)
        return
    try:
        os.link(tmp, path)  # atomic and fails if path appeared meanwhile
    except FileExistsError:
        raise Bins500Error("exists; refusing to overwrite it (use --force)", path, exit_code=3) from None
    except OSError:  # file system without hard links
        if path.exists():
            raise Bins500Error("exists; refusing to overwrite it (use --force)", path, exit_code=3) from None
        os.replace(tmp, path)
        return
    os.unlink(tmp)
