"""Reading a recording into memory: every message decoded into preallocated columns, chunk by chunk.

Messages decode with one ``np.frombuffer`` per field (:mod:`bins500_graph.io.mcap.cdr`), so reading
costs a few microseconds per message, not per sample; the IMU block becomes its DataFrame without
another copy.  The recording is then checked (and repaired where documented) by
:func:`bins500_graph.io.validate.validate_recording`.

References
----------
Foxglove (2022). MCAP file format specification, https://mcap.dev/spec (records, CRCs, summary).
ROS 2 design, "Interface definition" (``.msg`` syntax), https://design.ros2.org/articles/interface_definition.html.
"""

from __future__ import annotations

import json
import logging
import zlib

import numpy as np

from bins500_graph.base import progress
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import GNSS_COLUMNS, IMU_COLUMNS, TRUTH_GM_COLUMNS, Recording, empty_gnss
from bins500_graph.io.mcap import cdr
from bins500_graph.io.mcap.cdr import BatchType
from bins500_graph.io.mcap.container import (OP_CHUNK, OP_MESSAGE, U16, U32, U64, Container, channel_type,
                                             open_container)
from bins500_graph.io.mcap.foxglove_view import FOXGLOVE_TOPICS
from bins500_graph.io.mcap.metadata import meta_from_records
from bins500_graph.io.mcap.schema import (GNSS_BATCH, GNSS_FIELDS, IMU_INCREMENT_BATCH, IMU_INCREMENT_FIELDS,
                                          IMU_RATE_BATCH, IMU_RATE_FIELDS, ODOMETER_BATCH, ODOMETER_FIELDS,
                                          REFERENCE_BATCH, REFERENCE_FIELDS, TEMPERATURE_BATCH, TEMPERATURE_FIELDS,
                                          TOPIC_ODOMETER, TOPIC_REFERENCE,
                                          TOPIC_GNSS, TOPIC_IMU, TOPIC_TEMPERATURE, TOPIC_TRUTH, TOPIC_TRUTH_SENSOR,
                                          TRUTH_BATCH, TRUTH_FIELDS, TRUTH_SENSOR_BATCH, TRUTH_SENSOR_FIELDS,
                                          fields_to_table, frame_from_block, rates_to_increments, t_s_from_ns)
from bins500_graph.io.validate import validate_recording

log = logging.getLogger(__name__)


def read_recording(path, *, truth: bool = True, validate: bool = True) -> Recording:
    """Read a recording into memory (SI, increments), verifying and validating it.

    Parameters
    ----------
    path : str or os.PathLike
    truth : bool
        Decode the truth trajectory (simulated drives); ``False`` skips it (``rec.truth is None``).
    validate : bool
        Run :func:`~bins500_graph.io.validate.validate_recording` (checks and documented repairs).

    Returns
    -------
    Recording

    Raises
    ------
    Bins500Error
        One line naming the file: not MCAP, truncated, corrupt, no IMU channel, or refused by the
        checks.
    """
    c = open_container(path)
    try:
        rec = _decode(c, truth)
    except Bins500Error:
        raise
    except Exception as exc:  # noqa: BLE001 - damaged payloads despite matching CRCs
        raise Bins500Error(f"corrupt recording ({type(exc).__name__}: {exc})", c.path) from None
    finally:
        c.close()
    return validate_recording(rec, c.path) if validate else rec


def _decode(c: Container, truth: bool) -> Recording:
    meta = meta_from_records(c.metadata, c.path)
    imu_ch = c.channel(TOPIC_IMU)
    if imu_ch is None:
        raise Bins500Error(f"no IMU channel '{TOPIC_IMU}' in the recording", c.path)
    imu_type = channel_type(c, imu_ch, (IMU_INCREMENT_BATCH, IMU_RATE_BATCH))
    wanted = {imu_ch.id: imu_type}
    optional = [(TOPIC_GNSS, GNSS_BATCH), (TOPIC_TEMPERATURE, TEMPERATURE_BATCH), (TOPIC_REFERENCE, REFERENCE_BATCH),
                (TOPIC_ODOMETER, ODOMETER_BATCH)]
    if truth:
        optional += [(TOPIC_TRUTH, TRUTH_BATCH), (TOPIC_TRUTH_SENSOR, TRUTH_SENSOR_BATCH)]
    present = {}
    for topic, btype in optional:
        ch = c.channel(topic)
        if ch is not None:
            wanted[ch.id] = channel_type(c, ch, (btype,))
            present[topic] = ch.id
    known = {TOPIC_IMU, TOPIC_GNSS, TOPIC_TEMPERATURE, TOPIC_TRUTH, TOPIC_TRUTH_SENSOR, TOPIC_REFERENCE, TOPIC_ODOMETER}
    for ch in c.summary.channels.values():
        if ch.topic not in known and ch.topic not in FOXGLOVE_TOPICS:
            log.debug("%s: ignoring unknown channel %s", c.path, ch.topic)
    expected = {IMU_INCREMENT_BATCH.name: "increments", IMU_RATE_BATCH.name: "rates"}[imu_type.name]
    if meta.sensor.output != expected:
        raise Bins500Error(f"sensor metadata says output={meta.sensor.output!r} but {TOPIC_IMU} holds "
                           f"{imu_type.name}", c.path)
    try:  # sample counts from the write-time statistics: capacity hints only
        counts = {k: int(v.get("count", 0)) for k, v in
                  json.loads(c.metadata.get("statistics", {}).get("json", "{}")).items() if isinstance(v, dict)}
    except (ValueError, TypeError, AttributeError, OverflowError):
        counts = {}
    # a hint, never trusted for memory: a sample takes at least 8 bytes (its t_ns) before compression,
    # so a count beyond the file's size is damage; the buffers grow when a file holds more
    max_hint = len(c.data) // 8
    counts = {k: min(max(v, 0), max_hint) for k, v in counts.items()}
    fields = IMU_INCREMENT_FIELDS if imu_type is IMU_INCREMENT_BATCH else IMU_RATE_FIELDS
    sinks = {imu_ch.id: _Sink(imu_type, counts.get("imu", 0), tuple(f.file for f in fields))}
    table_name = {TOPIC_GNSS: "gnss", TOPIC_TEMPERATURE: "temperature", TOPIC_TRUTH: "truth",
                  TOPIC_TRUTH_SENSOR: "truth", TOPIC_REFERENCE: "reference", TOPIC_ODOMETER: "odometer"}
    for topic, ch_id in present.items():
        sinks[ch_id] = _Sink(wanted[ch_id], counts.get(table_name[topic], 0))
    _collect_messages(c, sinks)
    t0 = meta.t0_ns

    cols, block = sinks[imu_ch.id].result()
    t_ns = cols["t_ns"]
    t_s = t_s_from_ns(t_ns, t0)
    if imu_type is IMU_INCREMENT_BATCH:
        imu = frame_from_block(t_s, block, IMU_COLUMNS, t0)  # block rows are the IMU columns, no copy
    else:
        imu = rates_to_increments(t_s, t_ns, list(block), meta.sensor.imu_rate_hz, t0)

    def table(topic, fields):
        if topic not in present:
            return None
        return fields_to_table(sinks[present[topic]].result()[0], fields, t0)

    gnss = table(TOPIC_GNSS, GNSS_FIELDS)
    if gnss is None:
        gnss = empty_gnss(t0)
    else:
        gnss = gnss[list(GNSS_COLUMNS)]
        gnss.attrs["t0_ns"] = int(t0)
    truth_table = table(TOPIC_TRUTH, TRUTH_FIELDS) if truth else None
    sensor_truth = table(TOPIC_TRUTH_SENSOR, TRUTH_SENSOR_FIELDS) if truth else None
    if truth_table is not None and sensor_truth is not None:
        if len(sensor_truth) != len(truth_table) or np.any(sensor_truth.index.to_numpy() != truth_table.index.to_numpy()):
            raise Bins500Error(f"{TOPIC_TRUTH_SENSOR} times differ from {TOPIC_TRUTH}", c.path)
        for col in TRUTH_GM_COLUMNS:
            truth_table[col] = sensor_truth[col].to_numpy()
    return Recording(imu=imu, gnss=gnss, meta=meta, truth=truth_table,
                     temperature=table(TOPIC_TEMPERATURE, TEMPERATURE_FIELDS),
                     reference=table(TOPIC_REFERENCE, REFERENCE_FIELDS),
                     odometer=table(TOPIC_ODOMETER, ODOMETER_FIELDS))


def _decompress(compression: str, payload, size: int) -> bytes:
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(payload)
    if compression == "":
        return payload  # a view into the mapped file
    raise ValueError(f"unsupported chunk compression {compression!r}")


class _Sink:
    """Per-channel output columns filled message by message (chunk buffers are freed as we go).

    ``capacity`` is a hint (the sample count from the write-time statistics); the arrays grow if
    the file holds more.  ``block`` optionally receives the float fields as rows of one
    (n_fields, n) array, which becomes the IMU DataFrame without another copy.
    """

    def __init__(self, btype: BatchType, capacity: int, block_fields: tuple[str, ...] = ()):
        self.btype = btype
        self.n = 0
        self.capacity = max(int(capacity), 16)
        self.block_fields = block_fields
        self.block = np.empty((len(block_fields), self.capacity)) if block_fields else None
        self.columns = {name: np.empty(self.capacity, dtype=cdr.ROS_DTYPES[ros_type])
                        for ros_type, name, _ in btype.fields if name not in block_fields}
        self.targets = [(name, self.columns[name] if name in self.columns else None,
                         block_fields.index(name) if name in block_fields else -1)
                        for name in btype.field_names]

    def _grow(self, need: int) -> None:
        new_cap = max(need, 2 * self.capacity)
        for name in list(self.columns):
            grown = np.empty(new_cap, dtype=self.columns[name].dtype)
            grown[:self.n] = self.columns[name][:self.n]
            self.columns[name] = grown
        if self.block is not None:
            grown = np.empty((self.block.shape[0], new_cap))
            grown[:, :self.n] = self.block[:, :self.n]
            self.block = grown
        self.capacity = new_cap
        self.targets = [(name, self.columns.get(name), row) for name, _, row in self.targets]

    def add(self, fields: dict[str, np.ndarray]) -> None:
        m = len(fields["t_ns"])
        for name, arr in fields.items():
            if len(arr) != m:
                raise ValueError(f"{self.btype.name}: field {name} has {len(arr)} values for {m} samples")
        i, j = self.n, self.n + m
        if j > self.capacity:
            self._grow(j)
        block = self.block
        for name, column, row in self.targets:
            if row < 0:
                column[i:j] = fields[name]
            else:
                block[row, i:j] = fields[name]
        self.n = j

    def result(self) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
        cols = {name: arr[:self.n] for name, arr in self.columns.items()}
        return cols, (None if self.block is None else self.block[:, :self.n])


def _collect_messages(c: Container, sinks: dict[int, _Sink]) -> None:
    """Decode every message of the sinks' channels into them, chunk by chunk in file order."""
    data = c.data
    view = memoryview(data)
    chunks = sorted(c.summary.chunk_indexes, key=lambda ci: ci.chunk_start_offset)
    bar = progress.Task("read", len(chunks), progress.current_renderer())
    try:
        for ci in chunks:
            bar.advance()
            if ci.message_index_offsets and not any(ch in ci.message_index_offsets for ch in sinks):
                continue  # the chunk holds none of the wanted channels
            off = ci.chunk_start_offset
            if data[off] != OP_CHUNK:
                raise ValueError(f"no chunk record at offset {off}")
            # chunk body: start/end time u64 u64, uncompressed size u64, crc u32, compression, records
            pos = off + 9 + 16
            (size,) = U64.unpack_from(data, pos)
            (crc,) = U32.unpack_from(data, pos + 8)
            (clen,) = U32.unpack_from(data, pos + 12)
            compression = bytes(data[pos + 16:pos + 16 + clen]).decode()
            pos += 16 + clen
            (rlen,) = U64.unpack_from(data, pos)
            pos += 8
            buf = _decompress(compression, view[pos:pos + rlen], size)
            if len(buf) != size:
                raise ValueError("chunk decompressed to the wrong size")
            if not c.data_crc_checked and crc and zlib.crc32(buf) != crc:
                raise ValueError("chunk CRC mismatch")
            _walk_chunk(buf, sinks)
            del buf
    finally:
        bar.close()
        view.release()


def _walk_chunk(buf, sinks: dict[int, _Sink]) -> None:
    """Records of one chunk: opcode u8, length u64, body; messages go to their channel's sink.

    The walk only collects where each wanted message's payload lies; the payloads of a channel are then
    decoded a run of equal-length messages at a time (:meth:`~bins500_graph.io.mcap.cdr.BatchType.
    decode_run`), one by one where a run is not one uniform layout.
    """
    k, end = 0, len(buf)
    unpack_len, unpack_ch = U64.unpack_from, U16.unpack_from
    found: dict[int, tuple[list[int], list[int]]] = {ch: ([], []) for ch in sinks}
    while k < end:
        body = k + 9
        nxt = body + unpack_len(buf, k + 1)[0]
        if nxt > end:
            raise ValueError("record runs past the end of its chunk")
        if buf[k] == OP_MESSAGE:
            where = found.get(unpack_ch(buf, body)[0])
            if where is not None:  # message body: channel u16, sequence u32, log/publish time u64
                where[0].append(body + 22)
                where[1].append(nxt)
        k = nxt
    for ch, (starts, ends) in found.items():
        if starts:
            _decode_into(buf, sinks[ch], np.array(starts, np.int64), np.array(ends, np.int64))


def _decode_into(buf, sink: _Sink, starts: np.ndarray, ends: np.ndarray) -> None:
    """The messages at ``buf[starts[i]:ends[i]]`` into ``sink``, in order, a run of equal lengths at a time."""
    lengths = ends - starts
    cuts = [0, *(np.flatnonzero(np.diff(lengths)) + 1).tolist(), len(starts)]
    for a, b in zip(cuts[:-1], cuts[1:]):
        fields = sink.btype.decode_run(buf, starts[a:b], int(lengths[a]))
        if fields is not None:
            sink.add(fields)
            continue
        for s, e in zip(starts[a:b].tolist(), ends[a:b].tolist()):
            sink.add(sink.btype.decode(buf, s, e))
