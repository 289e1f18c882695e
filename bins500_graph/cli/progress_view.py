"""The CLI's progress renderer: rich progress bars on stderr, for :mod:`bins500_graph.base.progress`.

Installed by the CLI only when stderr is a terminal and ``--quiet`` is not given; output that is piped or
redirected (CI, ``2> log``) therefore carries no bars and no ANSI codes.  Bars are transient: they vanish
when their task ends, so the command's own lines stay as they were.
"""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn


class RichRenderer:
    """A :class:`bins500_graph.base.progress.Renderer` drawing one rich bar per running task."""

    def __init__(self, console: Console | None = None):
        self.console = console or Console(stderr=True)
        self.progress: Progress | None = None
        self.running = 0

    def _columns(self):
        return (TextColumn("[bold]{task.description}"), BarColumn(), TaskProgressColumn(), MofNCompleteColumn(),
                TimeElapsedColumn(), TextColumn("{task.fields[status]}"))

    def start(self, name: str, total: float | None) -> Any:
        if self.progress is None:
            self.progress = Progress(*self._columns(), console=self.console, transient=True)
            self.progress.start()
        self.running += 1
        return self.progress.add_task(name, total=total, status="")

    def update(self, handle: Any, advance: float, fields: dict[str, Any]) -> None:
        status = "  ".join(f"{k} {v}" for k, v in fields.items())
        if status:
            self.progress.update(handle, advance=advance, status=status)
        else:
            self.progress.update(handle, advance=advance)

    def stop(self, handle: Any) -> None:
        if self.progress is None:
            return
        self.progress.remove_task(handle)
        self.running -= 1
        if self.running == 0:
            self.progress.stop()
            self.progress = None
