"""Hand-written numpy CDR codec for the recording's batch message types.

Every message type of a bins500 recording is a struct whose fields are all sequences of one
primitive type (``int64[] t_ns``, ``float64[] dtheta_rad``, ...).  Such a struct serialises in CDR
(XCDR1, little endian, the ROS 2 default) as::

    00 01 00 00                      encapsulation header (CDR_LE), not counted for alignment
    for each field:
        pad to 4, uint32 count        sequence length (elements)
        pad to sizeof(element)        alignment is relative to the byte after the header
        count * element               the elements, little endian

so a batch decodes with one ``np.frombuffer`` per field (no per-sample work), and encodes with one
``tobytes`` per field.  The layout is the one ROS 2 (Fast-CDR) and ``mcap_ros2`` produce and read;
``tests/test_io_mcap.py`` decodes our messages with ``mcap_ros2.decoder.DecoderFactory`` to pin it.

References
----------
Object Management Group (2002). Common Object Request Broker Architecture (CORBA), version 3.0,
chapter 15.3 "CDR Transfer Syntax" (alignment rules of primitive types and sequences).
ROS 2 design, "Interface definition" (https://design.ros2.org/articles/interface_definition.html).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

CDR_LE_HEADER = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")

# ROS 2 primitive type -> little-endian numpy dtype
ROS_DTYPES = {
    "int64": np.dtype("<i8"),
    "float64": np.dtype("<f8"),
    "int32": np.dtype("<i4"),
    "uint32": np.dtype("<u4"),
    "int16": np.dtype("<i2"),
    "uint16": np.dtype("<u2"),
    "int8": np.dtype("i1"),
    "uint8": np.dtype("u1"),
    "float32": np.dtype("<f4"),
}


class CdrError(ValueError):
    """A payload that does not decode as the declared batch type."""


@dataclass(frozen=True)
class BatchType:
    """A ROS 2 message type made of primitive sequences only.

    Parameters
    ----------
    name : str
        ``package/msg/Type``.
    fields : tuple of (ros_type, field_name, comment)
        In serialisation order.
    doc : str
        Comment lines put at the top of the ``.msg`` definition.
    constants : tuple of str
        Constant lines (``uint8 FIX_NONE=0``) put after the doc.
    """

    name: str
    fields: tuple[tuple[str, str, str], ...]
    doc: str = ""
    constants: tuple[str, ...] = ()

    @property
    def field_names(self) -> tuple[str, ...]:
        return tuple(f[1] for f in self.fields)

    def definition(self) -> str:
        """The ``ros2msg`` schema text (what goes into the MCAP Schema record)."""
        lines = [f"# {line}" if line else "#" for line in self.doc.strip().splitlines()]
        lines += list(self.constants)
        width = max(len(f"{t}[] {n}") for t, n, _ in self.fields)
        for ros_type, name, comment in self.fields:
            decl = f"{ros_type}[] {name}"
            lines.append(f"{decl:<{width}}  # {comment}" if comment else decl)
        return "\n".join(lines) + "\n"

    def encode(self, columns: dict[str, np.ndarray]) -> bytes:
        """Serialise one message; ``columns[name]`` is a 1-D array (flattened where n*3)."""
        parts = [CDR_LE_HEADER]
        pos = 0  # offset after the encapsulation header
        for ros_type, name, _ in self.fields:
            dtype = ROS_DTYPES[ros_type]
            arr = np.ascontiguousarray(columns[name], dtype=dtype).reshape(-1)
            pad = -pos % 4
            if pad:
                parts.append(b"\x00" * pad)
                pos += pad
            parts.append(_U32.pack(arr.size))
            pos += 4
            pad = -pos % dtype.itemsize
            if pad and arr.size:
                parts.append(b"\x00" * pad)
                pos += pad
            data = arr.tobytes()
            parts.append(data)
            pos += len(data)
        return b"".join(parts)

    def __post_init__(self):
        # every field with 8-byte elements: each sequence is one 8-byte word (count + padding)
        # followed by its elements, so the body decodes as one array of words
        object.__setattr__(self, "all_8_byte", all(ROS_DTYPES[t].itemsize == 8 for t, _, _ in self.fields))
        object.__setattr__(self, "_dtypes", tuple((ROS_DTYPES[t], n) for t, n, _ in self.fields))

    def decode(self, buf, start: int = 0, end: int | None = None) -> dict[str, np.ndarray]:
        """Deserialise one message from ``buf[start:end]`` without copying the samples.

        Returns read-only views into ``buf`` (1-D arrays, one per field).
        """
        end = len(buf) if end is None else end
        if end - start < 4 or buf[start] != 0 or buf[start + 1] != 1:
            raise CdrError(f"{self.name}: not a little-endian CDR payload")
        if self.all_8_byte and (end - start - 4) % 8 == 0:
            # fast path: the body is a run of 8-byte words, [count|pad] then the elements, per field
            words = np.frombuffer(buf, dtype="<u8", count=(end - start - 4) // 8, offset=start + 4)
            out = {}
            i, nwords = 0, len(words)
            for dtype, name in self._dtypes:
                if i >= nwords:
                    raise CdrError(f"{self.name}: payload ends inside field {name}")
                count = int(words[i]) & 0xFFFFFFFF
                stop = i + 1 + count
                if stop > nwords:
                    raise CdrError(f"{self.name}: field {name} claims {count} elements beyond the payload")
                out[name] = words[i + 1:stop].view(dtype)
                i = stop
            return out
        return self._decode_general(buf, start, end)

    def decode_run(self, buf, starts: np.ndarray, length: int) -> dict[str, np.ndarray] | None:
        """Deserialise ``len(starts)`` messages of ``length`` bytes each, at ``buf[starts[i]:]``, at once.

        The messages are concatenated field by field (message order), as :meth:`decode` of each one
        followed by a concatenation would give.  Returns None when the run is not one uniform layout of
        8-byte fields (another element type, a header that is not CDR_LE, sequence counts that differ
        between the messages or run past the payload): the caller decodes those one by one, and
        :meth:`decode` says what is wrong with a damaged one.
        """
        n = len(starts)
        if not self.all_8_byte or n == 0 or length < 4 or (length - 4) % 8:
            return None
        with memoryview(buf) as view:  # one copy of the payloads, each a zero-copy slice of the chunk
            rows = np.frombuffer(b"".join([view[s:s + length] for s in starts.tolist()]),
                                 dtype=np.uint8).reshape(n, length)
        if np.any(rows[:, 0] != 0) or np.any(rows[:, 1] != 1):
            return None
        words = np.ascontiguousarray(rows[:, 4:]).view("<u8")  # (n, words per message)
        out = {}
        i, nwords = 0, words.shape[1]
        for dtype, name in self._dtypes:
            if i >= nwords:
                return None
            counts = words[:, i] & np.uint64(0xFFFFFFFF)
            count = int(counts[0])
            stop = i + 1 + count
            if stop > nwords or np.any(counts != counts[0]):
                return None
            out[name] = words[:, i + 1:stop].view(dtype).reshape(-1)
            i = stop
        return out

    def _decode_general(self, buf, start: int, end: int) -> dict[str, np.ndarray]:
        base = start + 4
        pos = base
        out = {}
        for ros_type, name, _ in self.fields:
            dtype = ROS_DTYPES[ros_type]
            pos += -(pos - base) % 4
            if pos + 4 > end:
                raise CdrError(f"{self.name}: payload ends inside field {name}")
            (count,) = _U32.unpack_from(buf, pos)
            pos += 4
            if count:
                pos += -(pos - base) % dtype.itemsize
            stop = pos + count * dtype.itemsize
            if stop > end:
                raise CdrError(f"{self.name}: field {name} claims {count} elements beyond the payload")
            out[name] = np.frombuffer(buf, dtype=dtype, count=count, offset=pos)
            pos = stop
        return out
