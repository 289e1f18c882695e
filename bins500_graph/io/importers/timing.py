"""The IMU's time base against the GNSS fixes', from the recording alone: the yaw rate against the course rate.

A logging PC that stamps the IMU (the rtklib drive: its IMU times come through the PC's tick and a
publisher's logging-delay constant) can sit tens of milliseconds off the GNSS time of the fixes; at 30 deg/s
of yaw rate every 10 ms is 0.3 deg of heading that no filter state describes.  :func:`course_rate_offset`
measures it without a filter: the IMU's rotation rate about the mean specific-force direction (the vertical
of a car that is level on average) integrated to an angle, differenced over each GNSS interval, against the
change of the GNSS course over the same interval (speed above ``min_speed_mps``), in windows; the shift of the
IMU time that fits best in each window (grid, then a parabola).  Used as a check by the tests and
``docs/real-data.md``; the importer does not change the time tags with it (the installation's
``imu_time_offset_s`` does, where it is measured so).

Not only the clocks: the course of an antenna a distance ``d`` ahead of the vehicle's non-sliding point (a
car's rear axle) leads the yaw by about ``d / v`` in a turn (its lateral velocity ``omega d``); on a simulated
car with the antenna 0.5 m ahead of the IMU that reads as +0.17 s with no clock error
(``tests/test_import_timing.py``).  A shift measured this way is a clock offset plus that lead: a change of
the IMU time tags moves it one to one, its absolute value needs the lead known or small.
"""

from __future__ import annotations

import numpy as np

#: shifts scanned [s] (+- and step) and the window length [s]
SCAN_S, STEP_S, WINDOW_S = 0.4, 0.005, 60.0


def course_rate_offset(rec, *, min_speed_mps: float = 3.0, window_s: float = WINDOW_S,
                       min_intervals: int = 40) -> dict:
    """``{"shift_s", "windows": [{"t_start_s", "shift_s", "n"}]}``: the shift ``d`` of the IMU time tags
    (IMU time = GNSS time + ``d`` for the same motion: a positive ``d`` means the IMU is stamped late) that
    best fits the IMU yaw rate to the GNSS course rate, the median over the windows with at least
    ``min_intervals`` GNSS intervals of motion.  Needs GNSS velocity."""
    imu = rec.imu
    t = imu.index.to_numpy(float)
    dt = imu["dt"].to_numpy(float)
    w = imu[["dtheta_x", "dtheta_y", "dtheta_z"]].to_numpy(float)
    f = imu[["dv_x", "dv_y", "dv_z"]].to_numpy(float)
    down = -f.sum(axis=0) / np.linalg.norm(f.sum(axis=0))
    angle = np.concatenate([[0.0], np.cumsum(w[1:] @ down)])  # at the sample times (increment ends)
    g = rec.gnss
    tg = g.index.to_numpy(float)
    vn, ve = g["vel_n"].to_numpy(float), g["vel_e"].to_numpy(float)
    speed = np.hypot(vn, ve)
    course = np.unwrap(np.where(np.isfinite(vn + ve), np.arctan2(ve, vn), 0.0))
    rate = np.diff(course) / np.diff(tg)
    moving = (speed[1:] > min_speed_mps) & (speed[:-1] > min_speed_mps) & np.isfinite(vn[1:] + vn[:-1])
    tm = 0.5 * (tg[1:] + tg[:-1])
    shifts = np.arange(-SCAN_S, SCAN_S + 0.5 * STEP_S, STEP_S)
    imu_rate = np.array([np.diff(np.interp(tg + s, t, angle)) / np.diff(tg) for s in shifts])
    windows = []
    for a in np.arange(tg[0], tg[-1], window_s):
        m = moving & (tm >= a) & (tm < a + window_s)
        if m.sum() < min_intervals:
            continue
        cost = np.mean((imu_rate[:, m] - rate[m]) ** 2, axis=1)
        i = int(np.argmin(cost))
        s = float(shifts[i])
        if 0 < i < len(shifts) - 1:
            y0, y1, y2 = cost[i - 1:i + 2]
            if y0 - 2 * y1 + y2 > 0:
                s += float(0.5 * (y0 - y2) / (y0 - 2 * y1 + y2) * STEP_S)
        windows.append({"t_start_s": float(a), "shift_s": s, "n": int(m.sum())})
    shift = float(np.median([x["shift_s"] for x in windows])) if windows else float("nan")
    return {"shift_s": shift, "windows": windows}


__all__ = ["course_rate_offset"]
