"""``bins500 import reference``: a recording copied with a reference trajectory as its ``/reference`` channel.

The input recording is read (truth included), the reference loaded and carried to the IMU point
(:func:`bins500_graph.io.reference.attach_reference`) and a new recording written atomically; the input
is never modified.  ``docs/reference.md``.
"""

from __future__ import annotations

from pathlib import Path

import typer

from bins500_graph.io.importers.installation import check_output
from bins500_graph.io.mcap import read_recording, write_recording


def run(recording: Path, reference, output: Path, force: bool) -> Path:
    """Write ``output``: ``recording`` with ``reference`` (:class:`~bins500_graph.cli.reference_options.ReferenceOptions`)."""
    check_output(output, force, inputs=(recording, reference.path))
    rec = reference.attach(read_recording(recording))
    path = write_recording(output, rec, overwrite=force)
    src = rec.meta.source["reference"]
    typer.echo(f"wrote {path}: reference {src['source']}, {src['rows']} rows, {src['t_first_s']:.3f}-"
               f"{src['t_last_s']:.3f} s, columns {', '.join(src['columns'])}")
    return path
