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
3. The median says nothing about the tails: a filter whose median NIS is right can still lose its
   aiding in the hard stretches of a drive (a MEMS unit in a tight turn), reject the consistent fixes that
   follow and re-initialise.  ``s`` from step 2 is therefore checked by a forward pass at ``s``; when that
   pass re-initialised from GNSS (the divergence protection of :mod:`bins500_graph.filter.recovery`), the
   next grid value above it (3, 10, 30) is taken until a pass keeps its lock.  A re-initialisation whose
   run of rejections starts at a jump of the GNSS solution itself (a fix step its own velocities do not
   explain, :func:`bins500_graph.io.importers.gnss.position_jumps`: an RTK ambiguity fixed anew) is the
   fixes' inconsistency, not the filter's, and does not count against the lock.
4. The rejected GNSS updates of the chosen pass (the run's own: the same configuration) are classified
   in the ``tune`` block's ``rejections``: within :data:`JUMP_WINDOW_S` after a jump of the solution
   (the fixes are inconsistent; the gate is right to hold them off until it re-initialises); a rejected
   position fix that its own velocities dispute, from the GNSS table alone
   (:func:`bins500_graph.io.importers.gnss.doppler_track_check`: the fix against the track its velocities
   integrate, referenced to the fixes 4-8 epochs away, beyond the chi-square(3) quantile of
   ``filter.robust.gate_inflate_prob`` under the stated sigmas: an excursion of the solution too short or
   too smooth to be a jump); or otherwise (the filter was inconsistent: its covariance did not cover its
   error).  Every rejection not after a jump lists that check as its evidence (``evidence``).
5. A GNSS velocity that is a mean over a window (:mod:`bins500_graph.prefilter.velocity_window`) where neither
   the configuration nor the installation states one: on the chosen pass, the velocity innovations are
   seen through windows of 1 and 2 median GNSS intervals (an interval mean; an interval mean resampled
   between two log rows by the velocity-lag repair) with the IMU's velocity change over the window; the
   window whose innovation RMS is at least :data:`~bins500_graph.io.importers.gnss.LAG_MIN_RMS_RATIO` times
   below the velocity-at-the-epoch one (the lag repair's criterion) is taken for the filter and the smoother
   (``filter.gnss.vel_window_s``, ``smoother.gnss.vel_window_s``), and the lock check of step 3 runs again
   from the chosen scale with it (its pass is the one reported).
"""

from __future__ import annotations

import copy
import logging
import math
from typing import Any, Mapping

import numpy as np
from scipy.special import chdtri  # scipy.stats costs half a second to import

from bins500_graph.base.errors import Bins500Error
from bins500_graph.filter.forward import run_forward
from bins500_graph.base.earth import gravity_normal
from bins500_graph.base.transform import rpy_to_R
from bins500_graph.io.importers.gnss import LAG_MIN_RMS_RATIO, align_velocity, doppler_track_check, position_jumps
from bins500_graph.prefilter.stage import clean_imu
from bins500_graph.prefilter.velocity_window import vel_window_s, velocity_window_offset

log = logging.getLogger(__name__)

SCALE_GRID = (1.0, 3.0, 10.0)
#: the lock check (step 3 of the module docstring) goes up this grid at most
LOCK_GRID = (3.0, 10.0, 30.0)
#: a run of rejections that starts this long after a jump of the GNSS solution at most, or a rejection
#: this long after it, is the jump's (the protection re-initialises after 8 rejections: 2 s at 4 Hz)
JUMP_WINDOW_S = 3.0
NOISE_KEYS = ("gyro_arw_deg_rth", "accel_vrw_mps_rth")
#: candidate windows of a GNSS velocity in median GNSS intervals (step 5 of the module docstring)
WINDOW_INTERVALS = (1.0, 2.0)


def check_tune(tune: str | None) -> None:
    """Refuse an unknown ``--tune`` value (one line, exit 2)."""
    if tune is None:
        return
    from bins500_graph.identify.tune import TUNE_CHOICES  # identify (scipy.stats) only when a run tunes

    if tune not in TUNE_CHOICES:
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
    return float(np.median(inn["nis"].to_numpy(float) / chdtri(inn["dof"].to_numpy(float), 0.5)))


def _after(t: np.ndarray, jumps: np.ndarray, window_s: float) -> np.ndarray:
    """For each time in ``t``: is there a jump in ``[t - window_s, t]``?"""
    t = np.asarray(t, float)
    if not len(jumps):
        return np.zeros(len(t), bool)
    i = np.searchsorted(jumps, t, side="right") - 1
    return (i >= 0) & (t - jumps[np.maximum(i, 0)] <= window_s)


def classify_rejections(result, jumps: np.ndarray, gnss_table=None, inflate_prob: float = 0.999) -> dict[str, Any]:
    """Step 4 of the module docstring on a forward result: rejected GNSS updates after a jump of the
    solution, position fixes their own velocities dispute (with ``gnss_table``, the recording's GNSS table;
    beyond the chi-square(3) ``inflate_prob`` quantile), and otherwise (the filter's), the jumps, the
    re-initialisations and the evidence of each rejection not after a jump."""
    inn = result.innovations
    gnss = inn[inn["kind"].astype(str).str.startswith("gnss")]
    rej = gnss[gnss["status"].astype(str) == "rejected"]
    t_rej = rej["t_s"].to_numpy(float)
    by_jump = _after(t_rej, jumps, JUMP_WINDOW_S)
    is_pos = rej["kind"].astype(str).to_numpy() == "gnss_pos"
    by_track = np.zeros(len(rej), bool)
    evidence: list[dict] = []
    limit = float(chdtri(3.0, 1.0 - inflate_prob))
    if gnss_table is not None and len(gnss_table) and (~by_jump).any():
        checks = doppler_track_check(gnss_table, t_rej[~by_jump])
        for i, c in zip(np.flatnonzero(~by_jump), checks):
            by_track[i] = is_pos[i] and np.isfinite(c["nis"]) and c["nis"] > limit
            evidence.append({**c, "t_s": round(float(t_rej[i]), 3), "kind": str(rej["kind"].iloc[i]),
                             "class": "gnss_inconsistent" if by_track[i] else "filter_inconsistent"})
    other = ~by_jump & ~by_track
    events = result.info.get("reinit", [])
    ev_jump = _after(np.array([e["t_from_s"] for e in events], float), jumps, 0.5)
    return {"gnss_updates": len(gnss), "gnss_rejected": len(rej),
            "rejected_after_gnss_jump": int(by_jump.sum()),
            "rejected_gnss_inconsistent": int(by_track.sum()),
            "rejected_gnss_inconsistent_t_s": [round(float(t), 3) for t in t_rej[by_track][:20]],
            "rejected_filter_inconsistent": int(other.sum()),
            "rejected_filter_inconsistent_t_s": [round(float(t), 3) for t in t_rej[other][:20]],
            "gnss_jumps_t_s": [round(float(t), 3) for t in jumps[:20]],
            "reinit": len(events), "reinit_after_gnss_jump": int(ev_jump.sum()),
            "window_s": JUMP_WINDOW_S, "track_nis_limit": round(limit, 2),
            "evidence": evidence[:20]}


def _pass(rec, cfg, calibration, s: float, jumps: np.ndarray) -> dict[str, Any]:
    """One forward pass with the white noise x ``s``: median NIS ratio, re-initialisations, rejections."""
    res = run_forward(rec, _scaled(cfg, s), calibration)
    r = median_nis_ratio(res)
    c = classify_rejections(res, jumps, getattr(rec, "gnss", None), float(cfg["filter"]["robust"]["gate_inflate_prob"]))
    out = {"scale": s, "median_nis_ratio": r, "reinit": c["reinit"],
           "reinit_after_gnss_jump": c["reinit_after_gnss_jump"], "gnss_rejected": c["gnss_rejected"],
           "gnss_updates": c["gnss_updates"], "rejections": c, "_result": res}
    log.info("--tune auto: noise x%g: median NIS / chi2 median %.3g, %d re-initialisations (%d after a jump of the "
             "GNSS solution), %d of %d GNSS updates rejected", s, r, out["reinit"], out["reinit_after_gnss_jump"],
             out["gnss_rejected"], out["gnss_updates"])
    return out


def _locked(p: dict) -> bool:
    return p["reinit"] - p["reinit_after_gnss_jump"] == 0


def _median_scale(passes: list[dict]) -> float:
    """Step 2 of the module docstring on the grid passes."""
    ok = [p for p in passes if np.isfinite(p["median_nis_ratio"]) and p["median_nis_ratio"] > 0]
    if not ok or ok[0]["median_nis_ratio"] <= 1.0:
        return 1.0
    for a, b in zip(ok, ok[1:]):
        if b["median_nis_ratio"] <= 1.0:  # log-log interpolation between the bracketing passes
            la, lb = math.log(a["median_nis_ratio"]), math.log(b["median_nis_ratio"])
            x = math.log(a["scale"]) + (0.0 - la) * (math.log(b["scale"]) - math.log(a["scale"])) / (lb - la)
            return float(min(max(math.exp(x), 1.0), SCALE_GRID[-1]))
    return SCALE_GRID[-1]


def gnss_jumps(rec) -> np.ndarray:
    """:func:`~bins500_graph.io.importers.gnss.position_jumps` of the recording's GNSS table (none without one)."""
    gnss = getattr(rec, "gnss", None)
    return position_jumps(gnss) if gnss is not None and len(gnss) else np.zeros(0)


def motion_noise_scale(rec, cfg: Mapping[str, Any], calibration=None,
                       jumps: np.ndarray | None = None) -> tuple[float, list[dict]]:
    """``(s, passes)``: the white-noise scale that makes the GNSS innovations consistent and keeps the
    filter locked on its aiding (steps 2 and 3 of the module docstring; ``jumps``: :func:`gnss_jumps` when
    the caller has them).  The chosen pass is the one whose ``rejections`` the caller reports (``passes[-1]``
    when it was run last, else by scale)."""
    jumps = gnss_jumps(rec) if jumps is None else jumps
    passes = []
    for s in SCALE_GRID:
        passes.append(_pass(rec, cfg, calibration, s, jumps))
        r = passes[-1]["median_nis_ratio"]
        if np.isfinite(r) and r <= 1.0:
            break
    return _lock(rec, cfg, calibration, _median_scale(passes), jumps, passes, {p["scale"]: p for p in passes})


def _lock(rec, cfg, calibration, s: float, jumps: np.ndarray, passes: list[dict], done: dict) -> tuple[float, list[dict]]:
    """Step 3 of the module docstring from scale ``s`` (``done``: the passes of this configuration by scale)."""
    for cand in [s] + [g for g in LOCK_GRID if g > s]:
        if cand not in done:
            done[cand] = _pass(rec, cfg, calibration, cand, jumps)
            done[cand]["check"] = "lock"
            passes.append(done[cand])
        if _locked(done[cand]):
            return cand, passes
    log.warning("--tune auto: the forward filter re-initialised at every noise scale up to x%g", LOCK_GRID[-1])
    return LOCK_GRID[-1], passes


def velocity_window_fit(result, imu, gnss) -> dict[str, Any] | None:
    """Step 5 of the module docstring on a forward ``result``: ``{"rms_mps": {window: RMS}, "window_s"}``
    (``window_s`` 0: no window fits clearly better), None without velocity updates."""
    inn = result.innovations
    vel = inn[inn["kind"].astype(str) == "gnss_vel"]
    z = vel[["z_0", "z_1", "z_2"]].to_numpy(float)
    ok = np.isfinite(z).all(axis=1)
    tr = result.trajectory
    if ok.sum() < 10 or len(tr) < 2 or len(gnss) < 3:
        return None
    tg, z = vel["t_s"].to_numpy(float)[ok], z[ok]
    tt = tr.index.to_numpy(float)
    k = np.clip(np.searchsorted(tt, tg), 1, len(tt) - 1)
    k = np.where(np.abs(tt[k - 1] - tg) < np.abs(tt[k] - tg), k - 1, k)  # the output row at the epoch
    R_nb = rpy_to_R(*(tr[c].to_numpy(float)[k] for c in ("roll", "pitch", "heading")))
    g_down = gravity_normal(tr["lat"].to_numpy(float)[k], tr["h"].to_numpy(float)[k])[1]
    t, dt, _, dv = imu.arrays()
    step = float(np.median(np.diff(gnss.index.to_numpy(float))))
    rms = {0.0: float(np.sqrt(np.mean(np.sum(z ** 2, axis=1))))}
    for m in WINDOW_INTERVALS:
        off = velocity_window_offset(t, dt, dv, tg, R_nb, g_down, m * step)
        rms[m * step] = float(np.sqrt(np.mean(np.sum((z + off) ** 2, axis=1))))
    best = min(rms, key=rms.get)
    chosen = best if best > 0.0 and rms[0.0] >= LAG_MIN_RMS_RATIO * rms[best] else 0.0
    return {"rms_mps": {f"{w:.3g}": round(v, 5) for w, v in rms.items()}, "window_s": chosen}


def apply_tune(rec, cfg: Mapping[str, Any], calibration=None) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """``(configuration, tune block)``: tuned when ``filter.tune`` is ``auto`` (the block None otherwise).

    The standstills are read from the prefilter stage's output with ``calibration`` (None: the
    recording's factory snapshot), as the run will see them.
    """
    if cfg["filter"].get("tune", "none") != "auto":
        return dict(cfg), None
    from bins500_graph.identify.tune import auto_tune

    imu = clean_imu(rec, calibration, cfg)
    tuned, block = auto_tune(rec, imu, cfg)
    if block["status"] != "tuned" or rec.gnss is None or not len(rec.gnss):
        return tuned, block
    lagging = align_velocity(rec.gnss, quiet=True)[1]
    if lagging:  # a recording imported before the velocity-lag repair: said, not silently changed
        msg = lagging[0]["message"].split(";")[0]
        block["reasons"].append(f"{msg}: not repaired in this recording; import it again (docs/importers.md)")
        log.warning("--tune auto: %s: not repaired in this recording; import it again (docs/importers.md)", msg)
    jumps = gnss_jumps(rec)
    s, passes = motion_noise_scale(rec, tuned, calibration, jumps)
    chosen = next(p for p in passes if p["scale"] == s)
    stated = cfg["filter"]["gnss"].get("vel_window_s")
    if stated is None and vel_window_s(None, rec.meta.installation) == 0.0:
        fit = velocity_window_fit(chosen["_result"], imu, rec.gnss)
        if fit is not None:
            block["velocity_window"] = fit
        if fit is not None and fit["window_s"] > 0.0:
            tuned = copy.deepcopy(dict(tuned))
            for section in ("filter", "smoother"):
                tuned[section]["gnss"]["vel_window_s"] = fit["window_s"]
                block["identified"][f"{section}.gnss.vel_window_s"] = {"configured": None,
                                                                        "identified": fit["window_s"]}
            block["reasons"].append(f"GNSS velocity a mean over {fit['window_s']:.3g} s (velocity innovation RMS "
                                    f"{fit['rms_mps']['0']:.3g} m/s at the epoch, "
                                    f"{min(fit['rms_mps'].values()):.3g} m/s through the window)")
            log.info("--tune auto: %s", block["reasons"][-1])
            windowed: list[dict] = []
            s, windowed = _lock(rec, tuned, calibration, s, jumps, windowed, {})
            for p in windowed:
                p["vel_window_s"] = fit["window_s"]
            passes += windowed
            chosen = next(p for p in windowed if p["scale"] == s)
    for p in passes:
        p.pop("_result", None)
        if p is not chosen:
            p.pop("rejections")
    block["motion"] = {"rule": "white noise x s >= 1 so that the median GNSS NIS equals the chi-square median "
                               "(grid 1, 3, 10, log-log interpolation), then up the grid 3, 10, 30 until a "
                               "forward pass needs no re-initialisation but after a jump of the GNSS solution",
                       "passes": passes, "scale": s}
    block["rejections"] = chosen.pop("rejections")
    if s != 1.0:
        tuned = _scaled(tuned, s)
        for k in NOISE_KEYS:
            entry = block["identified"].setdefault(f"filter.noise.{k}", {"configured": cfg["filter"]["noise"][k]})
            entry["standstill"] = entry.get("identified", cfg["filter"]["noise"][k])
            entry["identified"] = tuned["filter"]["noise"][k]
        block["reasons"].append(f"GNSS innovations inconsistent with the standstill noise: white noise x{s:.3g}")
    return tuned, block
