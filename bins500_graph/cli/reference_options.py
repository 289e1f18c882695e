"""The reference-trajectory options shared by ``forward``, ``evaluate`` and ``import reference``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.units import DEG_TO_RAD


def parse_triple(text: str | None, what: str) -> tuple[float, float, float] | None:
    """``"X,Y,Z"`` as three floats (None when not given)."""
    if text is None:
        return None
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(np.isfinite(values)):
        raise Bins500Error(f"{what} must be three numbers X,Y,Z, not {text!r}")
    return values  # type: ignore[return-value]


@dataclass(frozen=True)
class ReferenceOptions:
    """``--reference FILE`` and its companions, as given on the command line."""

    path: Path | None = None
    fmt: str | None = None
    lever: str | None = None
    time_offset_s: float = 0.0
    topic: str | None = None
    origin: str | None = None

    def attach(self, rec):
        """``rec`` with the reference attached (unchanged when no ``--reference``)."""
        if self.path is None:
            return rec
        from bins500_graph.io.reference import attach_reference

        origin = parse_triple(self.origin, "--reference-origin")
        return attach_reference(rec, self.path, fmt=self.fmt,
                                lever_imu_to_ref_b=parse_triple(self.lever, "--reference-lever"),
                                time_offset_s=self.time_offset_s, topic=self.topic,
                                origin_lla=None if origin is None else
                                (origin[0] * DEG_TO_RAD, origin[1] * DEG_TO_RAD, origin[2]))


def reference_summary(rec) -> dict:
    """The summary's ``reference_trajectory`` key: what the recording's reference is (empty without one)."""
    if getattr(rec, "reference", None) is None:
        return {}
    return {"reference_trajectory": dict((rec.meta.source or {}).get("reference") or {"rows": len(rec.reference)})}
