"""The :class:`~bins500_graph.filter.result.ForwardResult` of a run: trajectory, epochs, sensor errors,
innovations, the mode table, fault flags and the clock diagnostic, in the NED coordinates every error
model reports (``sd_pos_n .. sd_att_d``, ``nav_cov``).

References
----------
Groves, P. D. (2013), section 17.3 (integrity monitoring: innovation-based fault flags).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from bins500_graph.base.flags import build_flags, flag_counts
from bins500_graph.base.tables import Recording
from bins500_graph.base.transform import R_to_rpy, quat_to_R
from bins500_graph.base.units import MPS2_TO_MG, RAD_TO_ARCSEC, RAD_TO_DEG, RPS_TO_DPH, UNIT_TO_PPM
from bins500_graph.filter.clock import clock_offset_diagnostic
from bins500_graph.filter.ekf import ConsistencyMonitor
from bins500_graph.filter.protocol import ErrorModel
from bins500_graph.filter.result import ForwardResult
from bins500_graph.filter.sensors import COMP_NAMES
from bins500_graph.filter.state import NAV_ERROR_SIZE, StateLayout
from bins500_graph.filter.update import INNOVATION_COLUMNS, Recorder
from bins500_graph.prefilter.stage import CleanImu
from bins500_graph.strapdown.ned import NAV_H, NAV_LAT, NAV_LON, NAV_Q, NAV_SIZE, NAV_VEL


# --------------------------------------------------------------------------------------------------
# the mode table

def navigation_modes(modes: list[tuple[float, str]], t_nav_start: float, used_times: list[float], t_end: float,
                     max_gap_s: float) -> pd.DataFrame:
    """The mode table: the alignment ``modes``, then ``ins_gnss`` from ``t_nav_start`` and
    ``ins_autonomous`` wherever the used GNSS epochs are more than ``max_gap_s`` apart."""
    points = [t_nav_start] + [tu for tu in used_times if tu > t_nav_start]
    modes = modes + [(t_nav_start, "ins_gnss")]
    for t_a, t_b in zip(points, points[1:] + [t_end]):
        if t_b - t_a > max_gap_s:
            modes.append((t_a + 1e-6, "ins_autonomous"))
            if t_b < t_end:
                modes.append((t_b, "ins_gnss"))
    return mode_table(modes, t_end)


def mode_table(modes: list[tuple[float, str]], t_end: float) -> pd.DataFrame:
    """Rows ``t_start_s, t_end_s, mode`` of ``(t_start, mode)`` events (consecutive equal modes merged)."""
    modes = sorted(modes, key=lambda m: m[0])
    rows = []
    for k, (t0, mode) in enumerate(modes):
        t1 = modes[k + 1][0] if k + 1 < len(modes) else t_end
        if rows and rows[-1]["mode"] == mode:
            rows[-1]["t_end_s"] = t1
            continue
        if t1 > t0 or k + 1 == len(modes):
            rows.append({"t_start_s": t0, "t_end_s": t1, "mode": mode})
    return pd.DataFrame(rows, columns=["t_start_s", "t_end_s", "mode"])


def mode_at(mode_df: pd.DataFrame, t_s: np.ndarray) -> np.ndarray:
    """The mode (object array) at each time ``t_s`` (k,) [s]."""
    out = np.full(len(t_s), "", dtype=object)
    for row in mode_df.itertuples():
        out[(t_s >= row.t_start_s) & (t_s <= row.t_end_s)] = row.mode
    return out


# --------------------------------------------------------------------------------------------------
# tables

def human_name(name: str) -> tuple[str, float]:
    """Flat human-unit name and the SI -> human factor of a compensation component."""
    if name.startswith("mount"):
        return name + "_deg", RAD_TO_DEG
    if name.startswith("ref_lever"):
        return name + "_m", 1.0
    if name.startswith("gyro_bias"):
        return name + "_dph", RPS_TO_DPH
    if name.startswith("accel_bias"):
        return name + "_mg", MPS2_TO_MG
    if "scale" in name:
        return name + "_ppm", UNIT_TO_PPM
    return name + "_arcsec", RAD_TO_ARCSEC


def state_of_comp(lay: StateLayout) -> dict[str, int]:
    """Compensation component name -> state index (for its sigma) in ``lay``."""
    out = {}
    for a, ax in enumerate("xyz"):
        out[f"gyro_bias_{ax}"] = lay["bg"].start + a
        out[f"accel_bias_{ax}"] = lay["ba"].start + a
        if lay.has("sg"):
            out[f"gyro_scale_{ax}"] = lay["sg"].start + a
            out[f"accel_scale_{ax}"] = lay["sa"].start + a
    for block, triad, names in (("mg", "gyro", lay.mg_names), ("ma", "accel", lay.ma_names)):
        for k, nm in enumerate(names):
            out[f"{triad}_misalign_{nm}"] = lay[block].start + k
    if lay.has("mount"):
        out["mount_pitch"], out["mount_yaw"] = lay["mount"].start, lay["mount"].start + 1
    if lay.has("odo"):
        out["odometer_scale"] = lay["odo"].start
    if lay.has("lever"):
        for a, ax in enumerate("xyz"):
            out[f"ref_lever_{ax}"] = lay["lever"].start + a
    return out


def nav_table(t_s: np.ndarray, nav: np.ndarray, sd: np.ndarray, lay: StateLayout) -> pd.DataFrame:
    """Trajectory table of NED states ``nav`` (k, NAV_SIZE) with the navigation sigmas ``sd_<label>``."""
    roll, pitch, heading = R_to_rpy(quat_to_R(nav[:, NAV_Q])) if len(nav) else (np.zeros(0),) * 3
    vel = nav[:, NAV_VEL]
    df = pd.DataFrame({"lat": nav[:, NAV_LAT], "lon": nav[:, NAV_LON], "h": nav[:, NAV_H], "vel_n": vel[:, 0],
                       "vel_e": vel[:, 1], "vel_d": vel[:, 2], "roll": roll, "pitch": pitch, "heading": heading},
                      index=pd.Index(t_s, name="t_s"))
    for k, label in enumerate(lay.labels[:NAV_ERROR_SIZE]):
        df[f"sd_{label}"] = sd[:, k]
    return df


class EpochLog:
    """The state after each GNSS epoch in the NED coordinates (the ``epochs`` table and ``nav_cov``)."""

    def __init__(self):
        self.t: list[float] = []
        self.nav: list[np.ndarray] = []
        self.sd: list[np.ndarray] = []
        self.used: list[bool] = []
        self.cov: list[np.ndarray] = []

    def record(self, t_s: float, model: ErrorModel, used: bool) -> None:
        P = model.P_ned
        self.t.append(t_s)
        self.nav.append(model.nav_ned())
        self.sd.append(np.sqrt(np.maximum(np.diag(P), 0.0)))
        self.used.append(used)
        self.cov.append(P[:NAV_ERROR_SIZE, :NAV_ERROR_SIZE].copy())


# --------------------------------------------------------------------------------------------------
# the result

def assemble(model: ErrorModel, rec: Recording, clean: CleanImu, mode_df: pd.DataFrame, recorder: Recorder,
             epochs: EpochLog, info: dict, t_nav_start: float, monitor: ConsistencyMonitor,
             clock_rows: list, standstills: np.ndarray | None = None) -> ForwardResult:
    """The :class:`ForwardResult` of a finished run of ``model`` (its outputs in the NED coordinates);
    ``standstills`` (k, 2) [s]: the standstills the run used (``standstill`` notes in the flag table)."""
    lay, t = model.ned_layout, model.t
    n_out = model.n_out
    sd = model.out_sd[:n_out]
    t_out = t[model.out_idx[:n_out]]
    traj = nav_table(t_out, model.out_nav[:n_out], sd, lay)
    traj["mode"] = mode_at(mode_df, t_out)
    # sensor errors over time: compensation in force after each output row
    comp = np.zeros((n_out, len(COMP_NAMES)))
    rows = model.comp_rows + [(n_out, model.comp.vector())]
    for (r0, c0), (r1, _) in zip(rows[:-1], rows[1:]):
        comp[r0:r1] = c0
    s_idx = state_of_comp(lay)
    sens = pd.DataFrame(comp, columns=list(COMP_NAMES), index=pd.Index(t_out, name="t_s"))
    for name, i in s_idx.items():
        sens[f"sd_{name}"] = sd[:, i]
    final = {}
    sd_final = np.sqrt(np.maximum(np.diag(model.P_ned), 0.0))
    comp_final = model.comp.vector()
    for k, name in enumerate(COMP_NAMES):
        human, factor = human_name(name)
        i = s_idx.get(name)
        final[human] = {"estimate": float(comp_final[k] * factor),
                        "sd": float(sd_final[i] * factor) if i is not None else None,
                        "estimated": i is not None}
    ep = nav_table(np.asarray(epochs.t, float), np.asarray(epochs.nav).reshape(-1, NAV_SIZE),
                   np.asarray(epochs.sd).reshape(-1, lay.size), lay)
    ep["gnss_used"] = np.asarray(epochs.used, bool)
    innov = pd.DataFrame(recorder.innov, columns=list(INNOVATION_COLUMNS))
    counts = innov.groupby(["kind", "status"]).size().to_dict() if len(innov) else {}
    info = dict(info)
    dt_nom = clean.recorded_interval_s or float(np.median(np.diff(t)))
    clock_info, clock_windows = clock_offset_diagnostic(clock_rows)
    info["clock"] = clock_info
    g_dt = float(np.median(np.diff(innov.loc[innov["kind"] == "gnss_pos", "t_s"].to_numpy(float)))) \
        if np.sum(innov["kind"] == "gnss_pos") > 1 else 1.0
    flags = build_flags(t_end_s=float(t[-1]), dt_nom_s=float(dt_nom), prefilter_faults=clean.faults,
                        repairs=(rec.meta.source or {}).get("repairs"), innovations=innov,
                        monitor_events=monitor.events, monitor_span_s=g_dt / max(monitor.alpha, 1e-9),
                        clock_windows=clock_windows, events=recorder.flags, standstills=standstills)
    info["flags"] = flag_counts(flags)
    info.update({"t_nav_start_s": t_nav_start,
                 "update_counts": {f"{k}:{s}": int(v) for (k, s), v in counts.items()},
                 "monitor_events": [list(e) for e in monitor.events],
                 "t0_ns": int(rec.imu.attrs.get("t0_ns", rec.meta.t0_ns)), "time_system": rec.meta.time_system})
    return ForwardResult(trajectory=traj, epochs=ep, sensor_errors=sens, innovations=innov, modes=mode_df,
                         nav_cov=np.asarray(epochs.cov).reshape(-1, NAV_ERROR_SIZE, NAV_ERROR_SIZE),
                         final_sensor_errors=final, info=info, flags=flags)
