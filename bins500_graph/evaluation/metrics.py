"""Accuracy and consistency metrics of a trajectory: errors against truth or GNSS, NEES, RMS.

Errors are *computed minus reference*: horizontal position error on WGS-84 radii (NED metres),
velocity, and the attitude error ``phi = rotvec(R_nb_true R_nb_computed^T)`` (the filter's phi
convention).  "vs truth" where the recording has truth, else "vs reference" where it carries a reference
trajectory (``Recording.reference``: another solution of the drive at the IMU point; the errors and NEES
use the components it has), else "vs GNSS": the solution carried to the antenna (lever arm) against the
GNSS fixes; ``reference`` in the summary says which (:func:`reference_of`).  NEES and NIS are reported
divided by their degrees of freedom (1 = consistent).

References
----------
Bar-Shalom, Y., Li, X. R., Kirubarajan, T. (2001). Estimation with Applications to Tracking and
Navigation, section 5.4 (NEES, NIS).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from bins500_graph.base import earth
from bins500_graph.base.tables import EULER_SD_COLUMNS, NAV_COLUMNS, TRAJECTORY_SD_COLUMNS, Recording
from bins500_graph.base.transform import R_to_quat, quat_to_rotvec, rpy_to_R, wrap_angle
from bins500_graph.evaluation.outage import rms

#: a reference sample farther than this many median intervals from a trajectory time does not give it an error
REFERENCE_GAP_FACTOR = 5.0
_ANGLES = ("roll", "heading")


def reference_of(rec: Recording) -> tuple[str, pd.DataFrame | None]:
    """What a recording's errors are computed against: ``("truth", truth)`` (simulated drives), else
    ``("reference", rec.reference)`` (an imported reference solution), else ``("gnss", None)``."""
    if rec.truth is not None and len(rec.truth):
        return "truth", rec.truth
    reference = getattr(rec, "reference", None)
    if reference is not None and len(reference):
        return "reference", reference
    return "gnss", None


def _interp_column(t_s: np.ndarray, table: pd.DataFrame, col: str) -> np.ndarray:
    """``table[col]`` at ``t_s`` by linear interpolation of its finite samples (angles unwrapped); NaN outside
    them and where the two samples around a time are more than REFERENCE_GAP_FACTOR median intervals apart."""
    tt = table.index.to_numpy(float)
    values = table[col].to_numpy(float)
    ok = np.isfinite(values)
    if ok.sum() < 2:
        return np.full(len(t_s), np.nan)
    tt, values = tt[ok], values[ok]
    if col in _ANGLES:
        values = np.unwrap(values)
    out = np.interp(t_s, tt, values)
    k = np.clip(np.searchsorted(tt, t_s), 1, len(tt) - 1)
    span = tt[k] - tt[k - 1]
    bad = (t_s < tt[0]) | (t_s > tt[-1]) | (span > REFERENCE_GAP_FACTOR * float(np.median(np.diff(tt))))
    out[bad] = np.nan
    return wrap_angle(out) if col in _ANGLES else out


def truth_at(truth: pd.DataFrame, t_s: np.ndarray) -> dict[str, np.ndarray]:
    """The NAV_COLUMNS of a truth or reference table at ``t_s`` (NaN where it has no value near a time)."""
    return {c: _interp_column(t_s, truth, c) for c in NAV_COLUMNS}


def navigation_errors(traj: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """Errors of a trajectory table against truth (or a reference), at the trajectory's times inside the
    span of its positions.

    Returns a DataFrame (index ``t_s``) with ``pos_n, pos_e, pos_d`` [m], ``vel_n, vel_e, vel_d``
    [m/s], ``att_n, att_e, att_d`` (phi) [rad], ``heading`` [rad], ``pos_h`` [m], ``vel_h`` [m/s];
    NaN where the reference has no such value near the time (a reference without velocity or attitude,
    a gap in it).
    """
    t = traj.index.to_numpy(float)
    tt = truth.index.to_numpy(float)
    sel = (t >= tt[0]) & (t <= tt[-1])
    t = t[sel]
    tr = traj.loc[sel]
    ref = truth_at(truth, t)
    d_n, d_e = earth.horizontal_error_wgs84(tr["lat"].to_numpy(), tr["lon"].to_numpy(), ref["lat"], ref["lon"],
                                            ref["h"])
    d_d = -(tr["h"].to_numpy() - ref["h"])
    R_c = rpy_to_R(tr["roll"].to_numpy(), tr["pitch"].to_numpy(), tr["heading"].to_numpy())
    att_ok = np.isfinite(ref["roll"]) & np.isfinite(ref["pitch"]) & np.isfinite(ref["heading"])
    phi = np.full((len(t), 3), np.nan)
    if att_ok.any():
        R_t = rpy_to_R(ref["roll"][att_ok], ref["pitch"][att_ok], ref["heading"][att_ok])
        phi[att_ok] = quat_to_rotvec(R_to_quat(np.einsum("kij,klj->kil", R_t, R_c[att_ok])))
    out = pd.DataFrame({"pos_n": d_n, "pos_e": d_e, "pos_d": d_d,
                        "vel_n": tr["vel_n"].to_numpy() - ref["vel_n"],
                        "vel_e": tr["vel_e"].to_numpy() - ref["vel_e"],
                        "vel_d": tr["vel_d"].to_numpy() - ref["vel_d"],
                        "att_n": phi[:, 0], "att_e": phi[:, 1], "att_d": phi[:, 2],
                        "heading": wrap_angle(tr["heading"].to_numpy() - ref["heading"])},
                       index=pd.Index(t, name="t_s"))
    out["pos_h"] = np.hypot(out["pos_n"], out["pos_e"])
    out["vel_h"] = np.hypot(out["vel_n"], out["vel_e"])
    return out[np.isfinite(out["pos_h"].to_numpy())]


def _rms_or_none(values, *, degrees: bool = False) -> float | None:
    """RMS of the finite values (in degrees when asked); None when there is none (the reference lacks them)."""
    v = np.asarray(values, float)
    if not np.isfinite(v).any():
        return None
    return float(np.degrees(rms(v))) if degrees else rms(v)


def gnss_errors(traj: pd.DataFrame, gnss: pd.DataFrame, lever_b: np.ndarray) -> pd.DataFrame:
    """Horizontal error [m] of the solution carried to the antenna against valid GNSS fixes.

    ``traj`` is sampled at (or interpolated to) the fix times; returns index ``t_s`` with ``pos_n,
    pos_e, pos_h``.
    """
    valid = gnss["fix"].to_numpy() > 0
    valid &= np.all(np.isfinite(gnss[["lat", "lon", "h"]].to_numpy()), axis=1)
    g = gnss.loc[valid]
    t = g.index.to_numpy(float)
    tt = traj.index.to_numpy(float)
    sel = (t >= tt[0]) & (t <= tt[-1])
    g, t = g.loc[sel], t[sel]
    lat = np.interp(t, tt, traj["lat"].to_numpy())
    lon = np.interp(t, tt, np.unwrap(traj["lon"].to_numpy()))
    h = np.interp(t, tt, traj["h"].to_numpy())
    R = rpy_to_R(np.interp(t, tt, traj["roll"].to_numpy()), np.interp(t, tt, traj["pitch"].to_numpy()),
                 np.interp(t, tt, np.unwrap(traj["heading"].to_numpy())))
    lever_n = R @ np.asarray(lever_b, float)
    d_n, d_e = earth.horizontal_error_wgs84(lat, lon, g["lat"].to_numpy(), g["lon"].to_numpy(), g["h"].to_numpy())
    d_n = d_n + lever_n[:, 0]
    d_e = d_e + lever_n[:, 1]
    return pd.DataFrame({"pos_n": d_n, "pos_e": d_e, "pos_h": np.hypot(d_n, d_e)}, index=pd.Index(t, name="t_s"))


NAV_ERROR_COLUMNS = ("pos_n", "pos_e", "pos_d", "vel_n", "vel_e", "vel_d", "att_n", "att_e", "att_d")


def nees_per_dof(result, truth: pd.DataFrame) -> np.ndarray:
    """NEES per degree of freedom of the navigation errors at the GNSS epochs of a forward result (k,).

    Against truth all nine errors (NED position, velocity, phi); against a reference the ones it has
    (a reference without velocity or attitude: the sub-block of the covariance).
    """
    return trajectory_nees_per_dof(result.epochs, result.nav_cov, truth)


def trajectory_nees_per_dof(traj: pd.DataFrame, nav_cov: np.ndarray, truth: pd.DataFrame) -> np.ndarray:
    """NEES per degree of freedom of a trajectory table (rows with the navigation errors' times) whose
    row ``k`` has the (9, 9) covariance ``nav_cov[k]`` (NED position, velocity, phi: the forward filter's
    epochs, or a smoothed trajectory with ``SmoothedResult.nav_covariance``); see :func:`nees_per_dof`."""
    if len(traj) == 0:
        return np.zeros(0)
    err = navigation_errors(traj, truth)
    keep = np.isin(traj.index.to_numpy(float), err.index.to_numpy(float))
    cov = np.asarray(nav_cov)[keep]
    e = err[list(NAV_ERROR_COLUMNS)].to_numpy()
    out = np.full(len(e), np.nan)
    for k in range(len(e)):
        use = np.isfinite(e[k])
        if not use.any():
            continue
        try:
            out[k] = float(e[k, use] @ np.linalg.solve(cov[k][np.ix_(use, use)], e[k, use])) / use.sum()
        except np.linalg.LinAlgError:
            pass
    return out


def forward_metrics(result, rec) -> dict[str, Any]:
    """Summary metrics of one forward run after the navigation start (vs truth, else vs the recording's
    reference trajectory, else vs GNSS; ``reference`` says which)."""
    t0 = result.t_nav_start_s
    traj = result.trajectory
    traj = traj[traj.index > t0]
    innov = result.innovations
    nis = innov.loc[innov["status"] != "rejected", ["nis", "dof"]]
    nis_mean = float(np.mean(nis["nis"] / nis["dof"])) if len(nis) else None
    reference, table = reference_of(rec)
    if table is not None:
        err = navigation_errors(traj, table)
        nees = nees_per_dof(result, table)
        t_ep = navigation_errors(result.epochs, table).index.to_numpy() if len(result.epochs) else np.zeros(0)
        nees = nees[t_ep[:len(nees)] > t0] if len(t_ep) == len(nees) else nees
        return {"reference": reference, "pos_rms_h_m": rms(err["pos_h"]), "vel_rms_h_mps": _rms_or_none(err["vel_h"]),
                "heading_rms_deg": _rms_or_none(err["heading"], degrees=True),
                "forward_nees_mean": float(np.nanmean(nees)) if np.isfinite(nees).any() else None,
                "nis_mean": nis_mean}
    err = gnss_errors(traj, rec.gnss, rec.meta.installation.lever_imu_to_ant_b)
    return {"reference": "gnss", "pos_rms_h_m": rms(err["pos_h"]), "vel_rms_h_mps": None, "heading_rms_deg": None,
            "forward_nees_mean": None, "nis_mean": nis_mean}


def clock_flags(forward_result) -> pd.DataFrame | None:
    """The forward run's GNSS time-offset flags (``source == "clock"``), for :func:`smooth`'s ``extra_flags``."""
    ff = getattr(forward_result, "flags", None)
    return None if ff is None or len(ff) == 0 else ff[ff["source"] == "clock"]



#: (error, sigma column) pairs of the smoothed NEES: NED position and velocity, and the Euler angles
#: (the errors of roll and pitch are taken as Euler-angle differences, so their sigmas are the Euler ones)
_NEES_COLUMNS = tuple(zip(("pos_n", "pos_e", "pos_d", "vel_n", "vel_e", "vel_d"), TRAJECTORY_SD_COLUMNS[:6])) + tuple(
    zip(("roll", "pitch", "heading"), EULER_SD_COLUMNS))


def smoothed_metrics(smoothed, rec: Recording, t_nav_start_s: float) -> dict[str, Any]:
    """Accuracy and consistency of the smoothed trajectory after ``t_nav_start_s``.

    Against truth (else the recording's reference trajectory): horizontal position/velocity RMS, heading
    RMS and the NEES per degree of freedom of the navigation errors (NED position, NED velocity, roll,
    pitch, heading; those the reference has) with the smoothed sigmas (diagonal: the result carries no
    cross-covariances).  Without either: the horizontal position against GNSS at the antenna.
    """
    traj = smoothed.trajectory
    traj = traj[traj.index.to_numpy(float) > t_nav_start_s]
    reference, table = reference_of(rec)
    if table is not None:
        err = navigation_errors(traj, table)
        t = err.index.to_numpy(float)
        sub = traj.loc[np.isin(traj.index.to_numpy(float), t)]
        e = {c: err[c].to_numpy(float) for c in ("pos_n", "pos_e", "pos_d", "vel_n", "vel_e", "vel_d", "heading")}
        e["roll"] = wrap_angle(sub["roll"].to_numpy(float) - _interp_column(t, table, "roll"))
        e["pitch"] = sub["pitch"].to_numpy(float) - _interp_column(t, table, "pitch")
        z2 = np.zeros(len(t))
        dof = np.zeros(len(t))
        for ec, sc in _NEES_COLUMNS:
            z = (e[ec] / sub[sc].to_numpy(float)) ** 2
            ok = np.isfinite(z)
            z2[ok] += z[ok]
            dof[ok] += 1
        with np.errstate(invalid="ignore", divide="ignore"):
            nees = np.where(dof > 0, z2 / dof, np.nan)
        return {"reference": reference, "pos_rms_h_m": rms(err["pos_h"]), "vel_rms_h_mps": _rms_or_none(err["vel_h"]),
                "heading_rms_deg": _rms_or_none(err["heading"], degrees=True), "outage": {},
                "smoothed_nees_mean": float(np.nanmean(nees)) if np.isfinite(nees).any() else None}
    err = gnss_errors(traj, rec.gnss, rec.meta.installation.lever_imu_to_ant_b)
    return {"reference": "gnss", "pos_rms_h_m": rms(err["pos_h"]), "vel_rms_h_mps": None, "heading_rms_deg": None,
            "outage": {}, "smoothed_nees_mean": None}
