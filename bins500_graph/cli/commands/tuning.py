"""``--tune auto`` for forward, evaluate and calibrate: the configuration tuned on the drive before the run.

:func:`bins500_graph.identify.tune.auto_tune` identifies the noise from the drive's standstills (no
truth attitude); the commands record its ``tune`` block in ``summary.json``.
"""

from __future__ import annotations

from typing import Any, Mapping

from bins500_graph.base.errors import Bins500Error
from bins500_graph.identify.tune import TUNE_CHOICES, auto_tune
from bins500_graph.prefilter.stage import clean_imu


def check_tune(tune: str | None) -> None:
    """Refuse an unknown ``--tune`` value (one line, exit 2)."""
    if tune is not None and tune not in TUNE_CHOICES:
        raise Bins500Error(f"unknown --tune {tune!r} ({' or '.join(TUNE_CHOICES)})")


def apply_tune(rec, cfg: Mapping[str, Any], calibration=None) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """``(configuration, tune block)``: tuned when ``filter.tune`` is ``auto`` (the block None otherwise).

    The standstills are read from the prefilter stage's output with ``calibration`` (None: the
    recording's factory snapshot), as the run will see them.
    """
    if cfg["filter"].get("tune", "none") != "auto":
        return dict(cfg), None
    return auto_tune(rec, clean_imu(rec, calibration, cfg), cfg)
