"""``--tune auto``: the filter's noise identified from the drive's own standstills before the run.

The defaults are datasheet figures of the BINS-500 class (``docs/sensor-defaults.md``); a drive from
another unit (a MEMS unit on a car, a tactical unit on a UAV) is far from them.  :func:`auto_tune`
runs the identification machinery (:func:`~bins500_graph.identify.run.identify`) on the drive's
standstills, on the path a real user gets (**no truth attitude**, even when the recording holds
truth), and writes what the standstills say into the configuration:

* ``filter.noise``: ARW and VRW, the Allan white-noise read-off (RMS over the axes,
  :func:`~bins500_graph.identify.emit.model_config`);
* ``filter.drift_model`` (and the smoother's ``bias``): only where the standstills bound the drift
  density (``model_config(require_bounded=True)``; a few seconds of standstill never do);
* ``filter.prior`` and ``smoother.prior`` bias sigmas, only when the standstill *contradicts* them.
  At rest the mean rate is ``b + R_bn Omega_ie``, so ``|b| >= |mean rate| - Omega_ie``; the mean
  specific force is ``b + f_true`` with ``|f_true| = g``, so ``|b| >= ||mean f| - g|``.  When that lower
  bound (less three sigma of the mean and, for the accelerometers, ``gravity_margin_mg`` of normal
  gravity against the local field) exceeds the configured sigma, the sigma becomes the upper bound
  ``|mean rate| + Omega_ie`` (gyro) or twice the lower bound (accelerometer, whose direction the
  magnitude does not give).  A unit that matches its datasheet keeps the datasheet priors.

What is identified and why is returned as the ``tune`` block (the commands write it into
``summary.json``).  The detector is made for short stops (``TuneSettings``): a car drive may stand for
only its first seconds; below ``min_standstill_s`` in total nothing is changed and the block says so.
"""

from __future__ import annotations

import copy
import logging
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from bins500_graph.base.earth import OMEGA_IE, gravity_normal
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.units import MPS2_TO_MG, RPS_TO_DPH
from bins500_graph.config import validate_config
from bins500_graph.identify.emit import model_config
from bins500_graph.identify.run import identify
from bins500_graph.identify.standstill import AXES, DetectorConfig
from bins500_graph.prefilter.stage import CleanImu

log = logging.getLogger(__name__)

TUNE_CHOICES = ("none", "auto")


@dataclass(frozen=True)
class TuneSettings:
    """Detector and margins of :func:`auto_tune` (SI unless the name says otherwise).

    ``window_s``, ``trim_s``, ``min_standstill_s``, ``max_mean_rate_rps``: the standstill detector
    (:class:`~bins500_graph.identify.standstill.DetectorConfig`) for short stops and for units whose
    gyro bias is far above the identify default of 2e-3 rad/s (a MEMS unit: up to about 1 deg/s; the
    variance criteria and the GNSS speed still decide);
    ``gravity_margin_mg``: normal gravity against the local field (anomalies and deflection, a few
    tenths of a mg on land) before an accelerometer bias bound counts; ``n_sigma``: how far beyond the
    noise of the mean a bound must lie.
    """

    window_s: float = 0.25
    trim_s: float = 0.25
    min_standstill_s: float = 1.0
    max_mean_rate_rps: float = 0.02
    gravity_margin_mg: float = 0.5
    n_sigma: float = 3.0


def _segment_means(imu, segments) -> list[dict]:
    t = imu.index.to_numpy(float)
    out = []
    for a, b in zip(segments.start_s, segments.end_s):
        i0, i1 = np.searchsorted(t, [a, b])
        if i1 - i0 < 10:
            continue
        dt = imu["dt"].to_numpy(float)[i0:i1]
        T = float(dt.sum())
        w = np.array([imu[f"dtheta_{x}"].to_numpy(float)[i0:i1].sum() for x in AXES]) / T
        f = np.array([imu[f"dv_{x}"].to_numpy(float)[i0:i1].sum() for x in AXES]) / T
        out.append({"start_s": float(a), "end_s": float(b), "T_s": T, "omega_b": w, "f_b": f})
    return out


def bias_bounds(means: list[dict], arw_rad_rts: float, vrw_mps_rts: float, lat: float, h: float,
                settings: TuneSettings = TuneSettings()) -> dict[str, float]:
    """Lower and upper bounds of the bias magnitudes the standstills prove (module docstring).

    Returns ``gyro_lo, gyro_hi`` [rad/s] and ``accel_lo`` [m/s^2], the largest over the segments
    (0 when none is proven beyond the noise of the mean).
    """
    _, g = gravity_normal(lat, h)
    g_lo = g_hi = a_lo = 0.0
    for m in means:
        sd_w = arw_rad_rts / math.sqrt(m["T_s"])
        sd_f = vrw_mps_rts / math.sqrt(m["T_s"])
        w = float(np.linalg.norm(m["omega_b"]))
        g_lo = max(g_lo, w - OMEGA_IE - settings.n_sigma * sd_w)
        g_hi = max(g_hi, w + OMEGA_IE + settings.n_sigma * sd_w)
        a_lo = max(a_lo, abs(float(np.linalg.norm(m["f_b"])) - g) - settings.n_sigma * sd_f
                   - settings.gravity_margin_mg / MPS2_TO_MG)
    return {"gyro_lo": max(g_lo, 0.0), "gyro_hi": g_hi, "accel_lo": max(a_lo, 0.0)}


def auto_tune(rec, clean: CleanImu, config: Mapping[str, Any],
              settings: TuneSettings = TuneSettings()) -> tuple[dict[str, Any], dict[str, Any]]:
    """The configuration with the noise the drive's standstills identify, and the ``tune`` block.

    Parameters
    ----------
    rec : Recording  (its truth is never used)
    clean : CleanImu  the prefilter stage's value (the calibration the run applies)
    config : dict  the merged configuration the run would use

    Returns
    -------
    (dict, dict)
        The validated configuration (``filter.tune`` stays as given) and the block: ``status``
        (``tuned`` or ``unchanged``), ``segments``, ``standstill_s``, ``identified`` (the keys written,
        old and new values in the config's units), ``reasons``.
    """
    det = DetectorConfig(window_s=settings.window_s, trim_s=settings.trim_s, min_standstill_s=settings.min_standstill_s,
                         max_mean_rate_rps=settings.max_mean_rate_rps)
    blind = rec.replace(truth=None)  # the real-user path: no truth attitude in the zero offsets
    block: dict[str, Any] = {"method": "identify on the drive's standstills (no truth attitude), docs/identification.md",
                             "detector": {"window_s": det.window_s, "trim_s": det.trim_s,
                                          "min_standstill_s": det.min_standstill_s,
                                          "max_mean_rate_rps": det.max_mean_rate_rps},
                             "identified": {}, "reasons": []}
    try:
        result = identify(blind, clean, detector=det)
    except Bins500Error as exc:
        block.update(status="unchanged", segments=[], standstill_s=0.0)
        block["reasons"].append(f"no standstill: {exc}; the configured noise is kept")
        log.warning("--tune auto: %s; the configured noise is kept", exc)
        return copy.deepcopy(dict(config)), block
    segs = result.segments
    block["segments"] = [{"start_s": float(a), "end_s": float(b), "source": str(s)}
                         for a, b, s in zip(segs.start_s, segs.end_s, segs.source)]
    block["standstill_s"] = float((segs.end_s - segs.start_s).sum())
    ident = model_config(result.report, {"kind": "tune_auto"}, require_bounded=True)
    cfg = copy.deepcopy(dict(config))
    changed = block["identified"]

    def put(section: str, group: str, key: str, value: float) -> None:
        old = cfg[section][group][key]
        cfg[section][group][key] = float(value)
        changed[f"{section}.{group}.{key}"] = {"configured": old, "identified": float(value)}

    for key, value in ident["filter"]["noise"].items():
        put("filter", "noise", key, value)
    for key, value in ident["filter"]["drift_model"].items():
        if key != "drift_model_scale":
            put("filter", "drift_model", key, value)
    for key, value in ident.get("smoother", {}).get("bias", {}).items():
        put("smoother", "bias", key, value)
    block["reasons"].extend(ident["provenance"].get("drift_model_not_identified", []))
    # bias priors the standstill contradicts
    lat, h = _position(rec)
    noise = cfg["filter"]["noise"]
    bounds = bias_bounds(_segment_means(clean.imu, segs), noise["gyro_arw_deg_rth"] * math.radians(1.0) / 60.0,
                         noise["accel_vrw_mps_rth"] / 60.0, lat, h, settings)
    gyro_sd = cfg["filter"]["prior"]["gyro_bias_sd_dph"]
    if bounds["gyro_lo"] * RPS_TO_DPH > gyro_sd:
        new = bounds["gyro_hi"] * RPS_TO_DPH
        block["reasons"].append(f"standstill mean rate proves a gyro bias of at least {bounds['gyro_lo'] * RPS_TO_DPH:.4g} "
                                f"deg/h (configured sigma {gyro_sd:g}): sigma = |mean rate| + Earth rate = {new:.4g} deg/h")
        put("filter", "prior", "gyro_bias_sd_dph", new)
        put("smoother", "prior", "gyro_bias_sd_dph", max(new, cfg["smoother"]["prior"]["gyro_bias_sd_dph"]))
    accel_sd = cfg["filter"]["prior"]["accel_bias_sd_mg"]
    if bounds["accel_lo"] * MPS2_TO_MG > accel_sd:
        new = 2.0 * bounds["accel_lo"] * MPS2_TO_MG
        block["reasons"].append(f"standstill |f| differs from normal gravity by at least {bounds['accel_lo'] * MPS2_TO_MG:.4g} "
                                f"mg (configured sigma {accel_sd:g}): sigma = twice that = {new:.4g} mg")
        put("filter", "prior", "accel_bias_sd_mg", new)
        put("smoother", "prior", "accel_bias_sd_mg", max(new, cfg["smoother"]["prior"]["accel_bias_sd_mg"]))
    block["status"] = "tuned" if changed else "unchanged"
    for key, v in changed.items():
        log.info("--tune auto: %s %s -> %.4g", key, v["configured"], v["identified"])
    return validate_config(cfg, "--tune auto configuration"), block


def _position(rec) -> tuple[float, float]:
    """Latitude [rad] and height [m] of the first GNSS fix (the simulator's origin when there is none)."""
    g = rec.gnss
    if g is not None and len(g) and {"lat", "h"} <= set(g.columns):
        ok = np.isfinite(g["lat"].to_numpy(float)) & np.isfinite(g["h"].to_numpy(float))
        if ok.any():
            k = int(np.flatnonzero(ok)[0])
            return float(g["lat"].to_numpy(float)[k]), float(g["h"].to_numpy(float)[k])
    raise Bins500Error("--tune auto: no GNSS fix with a position (the gravity reference needs one)")
