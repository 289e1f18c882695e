"""Progress of long stages: a small reporter that library code calls and the CLI renders.

Library code says what it is doing and how far it is; it never prints::

    from bins500_graph.base import progress
    with progress.task("forward filter", total=n_epochs) as bar:
        for ...:
            bar.advance()                      # or bar.advance(1, error=f"{e:.3g}") for a status field

Without a renderer (the default: tests, notebooks, library users) every call is a few attribute look-ups
and nothing is shown.  The CLI installs a renderer (:func:`set_renderer`) when stderr is a terminal and
``--quiet`` is not given (``bins500_graph.cli.progress_view``: rich progress bars on stderr).  Tasks nest
(a protocol pattern's forward run inside the protocol's task); a renderer shows each as a line.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Any, Iterator, Protocol


class Renderer(Protocol):
    """What the CLI's renderer implements (handles are whatever ``start`` returns)."""

    def start(self, name: str, total: float | None) -> Any: ...

    def update(self, handle: Any, advance: float, fields: dict[str, Any]) -> None: ...

    def stop(self, handle: Any) -> None: ...


_renderer: Renderer | None = None


def set_renderer(renderer: Renderer | None) -> Renderer | None:
    """Install ``renderer`` (None: silent); returns the previous one."""
    global _renderer
    previous, _renderer = _renderer, renderer
    return previous


def current_renderer() -> Renderer | None:
    """The installed renderer (None: silent); for a :class:`Task` made without :func:`task`."""
    return _renderer


def active() -> bool:
    """True when a renderer shows progress (a caller may skip preparing expensive status text)."""
    return _renderer is not None


class Task:
    """One running task: :meth:`advance` it; status fields (``error=...``) go beside the bar."""

    __slots__ = ("name", "total", "done", "_handle", "_renderer")

    def __init__(self, name: str, total: float | None, renderer: Renderer | None):
        self.name, self.total, self.done = name, total, 0.0
        self._renderer = renderer
        self._handle = renderer.start(name, total) if renderer is not None else None

    def advance(self, n: float = 1.0, **fields: Any) -> None:
        """Count ``n`` more units done (and show ``fields``)."""
        self.done += n
        if self._renderer is not None:
            self._renderer.update(self._handle, n, fields)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.stop(self._handle)
            self._renderer = None


@contextmanager
def task(name: str, total: float | None = None) -> Iterator[Task]:
    """A task of ``total`` units (None: unknown) shown while the block runs."""
    t = Task(name, total, _renderer)
    try:
        yield t
    finally:
        t.close()
