"""Errors of a run's trajectories for the report: against GNSS (the paper's circular error dS on the
Krasovsky ellipsoid), against truth, and the forward-minus-smoothed separation.

Forward-minus-smoothed separation: for a smoother built on the same model, the difference
``x_forward - x_smoothed`` has covariance ``P_forward - P_smoothed`` (Rauch, Tung and Striebel 1965;
the test of Bierman 1977, ch. X); the envelope drawn is ``3 sqrt(max(P_f - P_s, 0))`` per axis.

References
----------
Rauch, H. E., Tung, F., Striebel, C. T. (1965). Maximum likelihood estimates of linear dynamic
systems. AIAA Journal 3(8), 1445-1450.
Bierman, G. J. (1977). Factorization Methods for Discrete Sequential Estimation. Academic Press.
Chernodarov et al., Semi-natural testing of the BINS-500 software, section 3 (figures 4-19, the
circular error dS with the Krasovsky ellipsoid).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from bins500_graph.base import earth
from bins500_graph.base.transform import rpy_to_R, wrap_angle
from bins500_graph.evaluation.metrics import navigation_errors
from bins500_graph.report.data import RunData, valid_gnss


def interp_trajectory(traj: pd.DataFrame, t_s: np.ndarray) -> dict[str, np.ndarray]:
    """Linear interpolation of a trajectory's navigation columns at ``t_s`` (longitude and heading unwrapped)."""
    tt = traj.index.to_numpy(float)
    out = {c: np.interp(t_s, tt, traj[c].to_numpy(float)) for c in ("lat", "h", "roll", "pitch")}
    out["lon"] = np.interp(t_s, tt, np.unwrap(traj["lon"].to_numpy(float)))
    out["heading"] = np.interp(t_s, tt, np.unwrap(traj["heading"].to_numpy(float)))
    for c in ("vel_n", "vel_e", "vel_d"):
        if c in traj:
            out[c] = np.interp(t_s, tt, traj[c].to_numpy(float))
    return out


def antenna_position(traj: pd.DataFrame, t_s: np.ndarray, lever_b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Trajectory carried to the antenna (lat, lon [rad], h [m]) at times ``t_s`` (k,)."""
    p = interp_trajectory(traj, t_s)
    R_nb = rpy_to_R(p["roll"], p["pitch"], p["heading"])
    lever_n = R_nb @ np.asarray(lever_b, float)
    r_m, r_n = earth.radii(p["lat"])
    lat = p["lat"] + lever_n[:, 0] / (r_m + p["h"])
    lon = p["lon"] + lever_n[:, 1] / ((r_n + p["h"]) * np.cos(p["lat"]))
    return lat, lon, p["h"] - lever_n[:, 2]


def position_errors(data: RunData, traj: pd.DataFrame) -> dict[str, pd.Series]:
    """Position errors of one trajectory after navigation start.

    Returns ``{"dS_krasovsky_m": vs GNSS at the fix times (the paper's dS), "h_wgs84_m": WGS-84
    horizontal error vs truth or the reference trajectory (or vs GNSS without either), "reference":
    "truth"|"reference"|"gnss"}``; a missing
    reference gives empty series.
    """
    t_nav = data.t_nav_start_s
    out: dict[str, Any] = {"dS_krasovsky_m": pd.Series(dtype=float), "h_wgs84_m": pd.Series(dtype=float),
                           "reference": data.reference_name}
    if data.recording is None or len(traj) == 0:
        return out
    g = valid_gnss(data)
    tt = traj.index.to_numpy(float)
    t = g.index.to_numpy(float)
    sel = (t >= max(tt[0], t_nav if np.isfinite(t_nav) else -np.inf)) & (t <= tt[-1])
    g = g.loc[sel]
    t = t[sel]
    lever = data.recording.meta.installation.lever_imu_to_ant_b
    h_gnss = pd.Series(dtype=float)
    if len(t):
        lat, lon, _ = antenna_position(traj, t, lever)
        ds = earth.circular_error_krasovsky(lat, lon, g["lat"].to_numpy(float), g["lon"].to_numpy(float))
        out["dS_krasovsky_m"] = pd.Series(ds, index=pd.Index(t, name="t_s"))
        dn, de = earth.horizontal_error_wgs84(lat, lon, g["lat"].to_numpy(float), g["lon"].to_numpy(float),
                                              g["h"].to_numpy(float))
        h_gnss = pd.Series(np.hypot(dn, de), index=pd.Index(t, name="t_s"))
    if data.reference_table is not None:
        tr = traj[traj.index >= t_nav] if np.isfinite(t_nav) else traj
        err = navigation_errors(tr, data.reference_table)
        out["h_wgs84_m"] = err["pos_h"]
    else:
        out["h_wgs84_m"] = h_gnss
    return out


def truth_errors(data: RunData, traj: pd.DataFrame) -> pd.DataFrame | None:
    """:func:`bins500_graph.evaluation.metrics.navigation_errors` of a trajectory against truth (or the
    recording's reference trajectory); None without either."""
    if data.reference_table is None or len(traj) == 0:
        return None
    return navigation_errors(traj, data.reference_table)


def separation(data: RunData) -> pd.DataFrame | None:
    """Forward minus smoothed at the smoothed times: ``d_n, d_e, d_d`` [m], ``d_vel_n..d`` [m/s],
    ``d_heading`` [rad] and 1-sigma of the difference ``sd_d_*`` = sqrt(max(P_f - P_s, 0)).

    None when the run has no smoothed trajectory.
    """
    if not data.has_smoothed or "trajectory" not in data.forward:
        return None
    fw = data.forward["trajectory"]
    sm = data.smoothed["trajectory"]
    t = sm.index.to_numpy(float)
    tf = fw.index.to_numpy(float)
    sm = sm[(t >= tf[0]) & (t <= tf[-1])]
    t = sm.index.to_numpy(float)
    f = interp_trajectory(fw, t)
    dn, de = earth.horizontal_error_wgs84(f["lat"], f["lon"], sm["lat"].to_numpy(float), sm["lon"].to_numpy(float),
                                          sm["h"].to_numpy(float))
    out = pd.DataFrame({"d_n": dn, "d_e": de, "d_d": -(f["h"] - sm["h"].to_numpy(float))}, index=pd.Index(t, name="t_s"))
    for c in ("vel_n", "vel_e", "vel_d"):
        if c in f and c in sm:
            out[f"d_{c}"] = f[c] - sm[c].to_numpy(float)
    out["d_heading"] = wrap_angle(f["heading"] - sm["heading"].to_numpy(float))
    for axis in ("n", "e", "d"):
        col = f"sd_pos_{axis}"
        if col in fw and col in sm:
            var_f = np.interp(t, tf, fw[col].to_numpy(float) ** 2)
            var_s = sm[col].to_numpy(float) ** 2
            out[f"sd_d_{axis}"] = np.sqrt(np.maximum(var_f - np.nan_to_num(var_s, nan=0.0), 0.0))
    return out
