"""``--tune auto`` for forward, evaluate and calibrate: the configuration tuned on the drive before the run.

Two steps, both recorded in the ``tune`` block of ``summary.json``:

1. :func:`bins500_graph.identify.tune.auto_tune`: the noise identified from the drive's standstills (no
   truth attitude) and the bias priors a standstill contradicts.
2. :func:`motion_noise_scale`: a standstill shows the sensor noise at rest; driving adds vibration,
   g-sensitivity and time-tag jitter that no standstill shows.  The white-noise densities are scaled by
   ``s >= 1`` so that the GNSS innovations of a forward pass are consistent: the median NIS/dof of all
   GNSS updates (rejected ones included, so a gate cannot hide the mismatch) equals the chi-square median
   of its dof.  ``s`` is found on the grid 1, 3, 10 by log-log interpolation (clamped to [1, 10]); it
   is never below 1 (motion never removes noise).  Only with GNSS and only when step 1 tuned.
"""

from __future__ import annotations

import copy
import logging
import math
from typing import Any, Mapping

import numpy as np
from scipy.stats import chi2

from bins500_graph.base.errors import Bins500Error
from bins500_graph.filter.forward import run_forward
from bins500_graph.identify.tune import TUNE_CHOICES, auto_tune
from bins500_graph.prefilter.stage import clean_imu

log = logging.getLogger(__name__)

SCALE_GRID = (1.0, 3.0, 10.0)
NOISE_KEYS = ("gyro_arw_deg_rth", "accel_vrw_mps_rth")


def check_tune(tune: str | None) -> None:
    """Refuse an unknown ``--tune`` value (one line, exit 2)."""
    if tune is not None and tune not in TUNE_CHOICES:
        raise Bins500Error(f"unknown --tune {tune!r} ({' or '.join(TUNE_CHOICES)})")


def _scaled(cfg: Mapping[str, Any], s: float) -> dict[str, Any]:
    out = copy.deepcopy(dict(cfg))
    for k in NOISE_KEYS:
        out["filter"]["noise"][k] = cfg["filter"]["noise"][k] * s
    return out


def median_nis_ratio(result) -> float:
    """Median over the GNSS updates of ``NIS / chi2.median(dof)`` (1 for a consistent filter)."""
    inn = result.innovations
    inn = inn[inn["kind"].astype(str).str.startswith("gnss")]
    if not len(inn):
        return float("nan")
    return float(np.median(inn["nis"].to_numpy(float) / chi2.median(inn["dof"].to_numpy(float))))


def motion_noise_scale(rec, cfg: Mapping[str, Any], calibration=None) -> tuple[float, list[dict]]:
    """``(s, passes)``: the white-noise scale that makes the GNSS innovations consistent (module docstring)."""
    passes = []
    for s in SCALE_GRID:
        res = run_forward(rec, _scaled(cfg, s), calibration)
        r = median_nis_ratio(res)
        passes.append({"scale": s, "median_nis_ratio": r})
        log.info("--tune auto: noise x%g: median NIS / chi2 median %.3g", s, r)
        if np.isfinite(r) and r <= 1.0:
            break
    ok = [p for p in passes if np.isfinite(p["median_nis_ratio"]) and p["median_nis_ratio"] > 0]
    if not ok or ok[0]["median_nis_ratio"] <= 1.0:
        return 1.0, passes
    for a, b in zip(ok, ok[1:]):
        if b["median_nis_ratio"] <= 1.0:  # log-log interpolation between the bracketing passes
            la, lb = math.log(a["median_nis_ratio"]), math.log(b["median_nis_ratio"])
            x = math.log(a["scale"]) + (0.0 - la) * (math.log(b["scale"]) - math.log(a["scale"])) / (lb - la)
            return float(min(max(math.exp(x), 1.0), SCALE_GRID[-1])), passes
    return SCALE_GRID[-1], passes


def apply_tune(rec, cfg: Mapping[str, Any], calibration=None) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """``(configuration, tune block)``: tuned when ``filter.tune`` is ``auto`` (the block None otherwise).

    The standstills are read from the prefilter stage's output with ``calibration`` (None: the
    recording's factory snapshot), as the run will see them.
    """
    if cfg["filter"].get("tune", "none") != "auto":
        return dict(cfg), None
    tuned, block = auto_tune(rec, clean_imu(rec, calibration, cfg), cfg)
    if block["status"] != "tuned" or rec.gnss is None or not len(rec.gnss):
        return tuned, block
    s, passes = motion_noise_scale(rec, tuned, calibration)
    block["motion"] = {"rule": "white noise x s >= 1 so that the median GNSS NIS equals the chi-square median "
                               "(grid 1, 3, 10, log-log interpolation)", "passes": passes, "scale": s}
    if s != 1.0:
        tuned = _scaled(tuned, s)
        for k in NOISE_KEYS:
            entry = block["identified"].setdefault(f"filter.noise.{k}", {"configured": cfg["filter"]["noise"][k]})
            entry["standstill"] = entry.get("identified", cfg["filter"]["noise"][k])
            entry["identified"] = tuned["filter"]["noise"][k]
        block["reasons"].append(f"GNSS innovations inconsistent with the standstill noise: white noise x{s:.3g}")
    return tuned, block
