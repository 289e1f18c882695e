"""The smoother's land-vehicle factors: non-holonomic constraint, odometer, standstills anywhere in the drive.

:func:`add_land_factors` adds, to the graph :func:`bins500_graph.smoother.graph.build_graph` builds:

``nhc``
    at each keyframe where the vehicle moves forward (the forward solution's speed of the reference point
    above ``filter.nhc.min_speed_mps``, not reversing, past the first ``min_distance_m``, yaw rate and
    centripetal acceleration below a skid's), where ``filter.nhc.enabled`` is ``on`` or ``auto`` and the
    recording's vehicle is ``land``: zero lateral and vertical velocity of the reference point
    (:func:`~bins500_graph.smoother.factors.land_factors.make_land_velocity_factor`, Huber-robust with the
    GNSS factors' threshold; the filter's sigmas widened by ``filter.nhc.correlation_time_s`` at the keyframe
    spacing, :meth:`~bins500_graph.config.filter.NhcSettings.sd_scale`);
``odometer``
    at each keyframe within half an odometer interval of a wheel-speed sample (where the filter's
    ``odometer.enabled`` is ``on``, or ``auto`` and the recording has the table);
``zero_velocity``, ``zero_rotation``
    at the keyframes inside each standstill the prefilter stage found (:attr:`CleanImu.standstills`, the
    forward filter's segments) after the alignment standstill, unless the forward solution moves faster
    than ``filter.standstill.max_speed_mps`` there.

The residual mounting (pitch, heading) and the odometer scale factor are held at the forward run's final
estimates (``initial.attrs``, :func:`bins500_graph.smoother.initial.forward_initial`): the forward filter
estimates them as states over the whole drive; the smoother refines the trajectory with them fixed.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import pandas as pd

import gtsam

from bins500_graph.base.earth import OMEGA_IE
from bins500_graph.base.tables import Recording
from bins500_graph.config.smoother import SmootherSettings
from bins500_graph.prefilter.stage import CleanImu
from bins500_graph.smoother.batch import FactorBatch
from bins500_graph.smoother.factors.land_factors import make_land_velocity_factor, mounted
from bins500_graph.smoother.factors.zero_velocity_factor import make_zero_rotation_factor, make_zero_velocity_factor

__all__ = ["add_land_factors"]

KEYS_PER_KEYFRAME = 3  # as bins500_graph.smoother.graph: pose 3k, velocity 3k + 1, bias 3k + 2
RATE_WINDOW_S = 0.1  # the angular rate at a keyframe: the mean over this span [s]


def _switch(value: str, available: bool) -> bool:
    return available if value == "auto" else value == "on"


def _rates(imu: CleanImu, kf_idx: np.ndarray) -> np.ndarray:
    """Mean angular rate ``omega_ib_b`` (N, 3) [rad/s] over ``RATE_WINDOW_S`` around each keyframe boundary."""
    df = imu.imu
    dt = df["dt"].to_numpy(float)
    dth = df[["dtheta_x", "dtheta_y", "dtheta_z"]].to_numpy(float)
    cum_th = np.concatenate([np.zeros((1, 3)), np.cumsum(dth, axis=0)])
    cum_dt = np.concatenate([[0.0], np.cumsum(dt)])
    half = max(1, int(round(0.5 * RATE_WINDOW_S / imu.interval_s))) if imu.interval_s > 0 else 1
    lo = np.clip(kf_idx - half, 0, len(dt))
    hi = np.clip(kf_idx + half, 0, len(dt))
    hi = np.where(hi <= lo, np.minimum(lo + 1, len(dt)), hi)
    lo = np.where(hi <= lo, np.maximum(hi - 1, 0), lo)
    span = np.maximum(cum_dt[hi] - cum_dt[lo], 1e-12)
    return (cum_th[hi] - cum_th[lo]) / span[:, None]


def _huber(noise: gtsam.noiseModel.Base, threshold: float) -> gtsam.noiseModel.Base:
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(float(threshold)), noise)


def add_land_factors(add: Callable[[Any, str], int], rec: Recording, imu: CleanImu, initial: pd.DataFrame,
                     settings: SmootherSettings, t_kf: np.ndarray, kf_idx: np.ndarray, R_eb: np.ndarray,
                     v_e: np.ndarray, fine_s: float | None, batch: FactorBatch | None = None) -> dict[str, Any]:
    """Add the land-vehicle factors (module docstring) through ``add(factor, kind)``; returns their counts and
    the standstills that got factors (``standstill_segments_s``, the smoother's flag-table notes).

    ``R_eb`` (N, 3, 3), ``v_e`` (N, 3): the initial attitude and ECEF velocity at the keyframes ``t_kf`` (N,)
    (IMU boundaries ``kf_idx``); ``fine_s``: the alignment standstill from the start [s] (its own factors);
    ``batch``: where the non-holonomic and odometer factors are also kept as arrays (``add`` returns the graph
    position of a factor).
    """
    land = settings.land
    counts = {"n_nhc": 0, "n_odometer": 0, "n_zero_velocity": 0, "n_zero_rotation": 0, "n_standstills": 0,
              "standstill_segments_s": []}
    if land is None or len(t_kf) < 2:
        return counts
    inst = rec.meta.installation
    lever_ref = inst.lever_imu_to_vehicle_ref_b
    ref_known = lever_ref is not None
    lever_ref = np.zeros(3) if lever_ref is None else np.asarray(lever_ref, float)
    # the reference point unknown: the forward run's estimate of its lever arm, the sigmas widened by
    # |omega| times that estimate's sigma (else by |omega| unknown_ref_lever_m about the IMU origin)
    lever_sd = None
    if not ref_known and all(f"ref_lever_{a}" in initial.attrs for a in "xyz"):
        lever_ref = np.array([initial.attrs[f"ref_lever_{a}"] for a in "xyz"], float)
        lever_sd = float(np.sqrt(sum(initial.attrs.get(f"sd_ref_lever_{a}", 0.0) ** 2 for a in "xyz")))
        if not np.all(np.isfinite(lever_ref)) or not np.isfinite(lever_sd):
            lever_ref, lever_sd = np.zeros(3), None
    mount = np.array([initial.attrs.get("mount_pitch", 0.0), initial.attrs.get("mount_yaw", 0.0)], float)
    M = mounted(np.asarray(inst.R_vb, float), np.nan_to_num(mount))
    odo = rec.odometer
    fn, fo, fz = land.filter_nhc, land.filter_odometer, land.filter_standstill
    nhc_on = land.nhc and _switch(fn.enabled, inst.vehicle == "land")
    odo_on = land.odometer and odo is not None and len(odo) > 0 and _switch(fo.enabled, True)
    still = imu.standstills if land.standstill and fz.enabled else imu.standstills.iloc[0:0]
    counts.update({"nhc": bool(nhc_on), "odometer": bool(odo_on), "mount_rad": mount.tolist(),
                   "lever_imu_to_vehicle_ref_b_m": lever_ref.tolist(), "reference_point_known": bool(ref_known),
                   "odometer_scale": float(initial.attrs.get("odometer_scale", 0.0))})
    if not (nhc_on or odo_on or len(still)):
        return counts
    omega_ib = _rates(imu, np.asarray(kf_idx))
    omega_eb = omega_ib - np.einsum("kji,j->ki", R_eb, np.array([0.0, 0.0, OMEGA_IE]))
    rot_lever = np.cross(omega_eb, lever_ref)  # (N, 3): the land factors' own cross3(omega_eb[k], lever_ref)
    u = np.einsum("kji,kj->ki", R_eb, v_e) + rot_lever
    w_v = u @ M.T  # reference-point velocity in vehicle axes (N, 3)
    yaw_rate = omega_eb @ M.T[:, 2]
    speed = np.linalg.norm(v_e, axis=1)
    dist = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t_kf))])
    threshold = float(settings.gnss.robust_threshold)

    if nhc_on:
        moving = np.abs(w_v[:, 0]) >= fn.min_speed_mps
        moving &= ~((w_v[:, 0] < 0.0) & fn.reject_reversing)
        moving &= dist >= fn.min_distance_m
        moving &= np.abs(yaw_rate) <= fn.max_yaw_rate_rps
        moving &= np.abs(w_v[:, 0] * yaw_rate) <= fn.max_lateral_accel_mps2
        # the keyframes' spacing (half the two adjacent intervals) sets the widening of correlated violations
        spacing = np.gradient(t_kf) if len(t_kf) > 1 else np.zeros(len(t_kf))
        for k in np.flatnonzero(moving):
            sd = np.array([fn.sd_lateral_mps, fn.sd_vertical_mps]) * fn.sd_scale(float(spacing[k]))
            if not ref_known:
                lever_unc = fn.unknown_ref_lever_m if lever_sd is None else lever_sd
                sd = np.hypot(sd, float(np.linalg.norm(omega_ib[k])) * lever_unc)
            noise = _huber(gtsam.noiseModel.Diagonal.Sigmas(sd), threshold)
            factor = make_land_velocity_factor("nhc", KEYS_PER_KEYFRAME * k, KEYS_PER_KEYFRAME * k + 1, M, lever_ref,
                                               omega_eb[k], noise)
            position = add(factor, "nhc")
            if batch is not None:
                batch.add_land("nhc", position, factor, int(k), M, rot_lever[k], 0.0, threshold)
            counts["n_nhc"] += 1

    if odo_on:
        t_o = odo.index.to_numpy(float)
        sp = odo["speed_mps"].to_numpy(float)
        sd_o = odo["sd_mps"].to_numpy(float)
        sd_o = np.maximum(np.where(np.isfinite(sd_o) & (sd_o > 0), sd_o, fo.sd_mps), fo.sd_floor_mps)
        ok = np.isfinite(sp)
        t_o, sp, sd_o = t_o[ok], sp[ok], sd_o[ok]
        if len(t_o) > 1:
            half = 0.5 * float(np.median(np.diff(t_o)))
            j = np.clip(np.searchsorted(t_o, t_kf), 1, len(t_o) - 1)
            near = np.where(np.abs(t_o[j - 1] - t_kf) <= np.abs(t_o[j] - t_kf), j - 1, j)
            scale = 1.0 + float(initial.attrs.get("odometer_scale", 0.0))
            for k in np.flatnonzero(np.abs(t_o[near] - t_kf) <= half + 1e-9):
                # the sample's own speed moved to the keyframe by the forward solution's acceleration is
                # below the odometer noise at 10 Hz; the sample's time offset is not modelled
                s_k = float(np.interp(t_kf[k], t_o, sp))
                noise = _huber(gtsam.noiseModel.Isotropic.Sigma(1, float(sd_o[near[k]])), threshold)
                factor = make_land_velocity_factor("odometer", KEYS_PER_KEYFRAME * k, KEYS_PER_KEYFRAME * k + 1, M,
                                                   lever_ref, omega_eb[k], noise, speed_mps=s_k / scale)
                position = add(factor, "odometer")
                if batch is not None:
                    batch.add_land("odometer", position, factor, int(k), M, rot_lever[k], s_k / scale, threshold)
                counts["n_odometer"] += 1

    t_align_end = t_kf[0] + (float(fine_s) if fine_s else 0.0)
    for a, b in still[["start_s", "end_s"]].to_numpy(float):
        ks = np.flatnonzero((t_kf >= a) & (t_kf <= b) & (t_kf > t_align_end + 1e-9))
        ks = ks[speed[ks] <= fz.max_speed_mps]
        if not len(ks):
            continue
        counts["n_standstills"] += 1
        counts["standstill_segments_s"].append([float(a), float(b)])
        for k in ks:
            add(make_zero_velocity_factor(KEYS_PER_KEYFRAME * k + 1, fz.zupt_sd_mps), "zero_velocity")
            counts["n_zero_velocity"] += 1
        for k0, k1 in zip(ks[:-1], ks[1:]):
            if k1 == k0 + 1:
                add(make_zero_rotation_factor(KEYS_PER_KEYFRAME * k0, KEYS_PER_KEYFRAME * k1, land.zero_rotation_sd_rad),
                    "zero_rotation")
                counts["n_zero_rotation"] += 1
    return counts
