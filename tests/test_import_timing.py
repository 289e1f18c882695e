"""``io.importers.timing.course_rate_offset``: the IMU time base against the GNSS course rate, on a simulated
drive whose IMU time tags are shifted by a known amount (the simulator's clocks agree exactly).

The method also sees a kinematic lead: the course of an antenna ahead of the vehicle's non-sliding point leads
the yaw by about ``d / v`` in a turn (its lateral velocity ``omega d``).  On this simulated drive (antenna
0.5 m ahead of the IMU, the reference point behind it) that lead reads as +0.166 s with no clock error at all,
so the test checks the shift *relative* to the unshifted drive, which is what a time offset changes.
"""

from __future__ import annotations

import dataclasses

import pytest

from bins500_graph.io.importers.timing import course_rate_offset


def _fit(rec, shift_s):
    imu = rec.imu.copy()
    imu.index = imu.index + shift_s  # the IMU stamped late by shift_s
    return course_rate_offset(dataclasses.replace(rec, imu=imu), window_s=30.0, min_intervals=20)


@pytest.mark.parametrize("shift_s", [0.12, -0.07])
def test_a_known_imu_time_shift_is_measured(drive_factory, shift_s):
    rec = drive_factory("figure8", duration_s=180.0, align_s=60.0, imu_rate_hz=100.0, seed=7, sensor="mems")
    base, fit = _fit(rec, 0.0), _fit(rec, shift_s)
    assert len(fit["windows"]) >= 3
    assert 0.1 < base["shift_s"] < 0.25  # the kinematic lead of the module docstring (measured 0.166 s)
    # 1 Hz GNSS with 0.05 m/s velocity noise in the figure-8 turns: a few ms per 30 s window
    assert fit["shift_s"] - base["shift_s"] == pytest.approx(shift_s, abs=0.01)
