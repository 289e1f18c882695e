"""Files: atomic writes, hashing, the JSON encoding of result structures.

Files are written to a temporary name in the same folder and moved into place with ``os.replace``, so
a crash never leaves a partial file.  What a run folder holds (its file names, ``summary.json``) is
:mod:`bins500_graph.io.run_folder`'s.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from bins500_graph.base.errors import Bins500Error


def file_sha256(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(chunk), b""):
                digest.update(block)
    except OSError as exc:
        raise Bins500Error(f"cannot read file ({exc.strerror})", path) from None
    return digest.hexdigest()


def sha256_in_background(path: str | os.PathLike) -> Callable[[], str]:
    """Start :func:`file_sha256` of ``path`` in a thread; returns the call that waits for the hex digest (and
    raises what the hashing raised).  ``hashlib`` releases the GIL on large blocks, so a command hashes its
    recording on another core while it reads and processes it (the recording block of ``summary.json``)."""
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="bins500-sha256")
    future = pool.submit(file_sha256, path)
    pool.shutdown(wait=False)
    return future.result


_UMASK = os.umask(0)  # read once at import (single-threaded then): os.umask can only be read by setting it
os.umask(_UMASK)


@contextmanager
def atomic_path(path: str | os.PathLike, *, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; move it into place only if the block succeeds.

    Raises :class:`Bins500Error` (exit code 3) when ``path`` exists and ``overwrite`` is False.
    """
    target = Path(path)
    if target.exists() and not overwrite:
        raise Bins500Error("exists; refusing to overwrite it (use --force)", target, exit_code=3)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        if tmp.exists():  # mkstemp creates 0600: give the result the mode a plain open() would
            os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_bytes(path: str | os.PathLike, data: bytes, *, overwrite: bool = True) -> Path:
    """Write bytes atomically."""
    with atomic_path(path, overwrite=overwrite) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str, *, overwrite: bool = True) -> Path:
    """Write UTF-8 text atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"), overwrite=overwrite)


def _jsonable(obj: Any) -> Any:
    """Numpy scalars/arrays to plain Python; non-finite floats to None (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        value = float(obj)
        return value if math.isfinite(value) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def to_json(obj: Any) -> str:
    """Canonical JSON text of a result structure (numpy-safe, NaN -> null)."""
    return json.dumps(_jsonable(obj), indent=2, sort_keys=False, allow_nan=False)


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write a JSON file atomically."""
    return atomic_write_text(path, to_json(obj) + "\n")
