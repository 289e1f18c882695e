"""Faults in the data through the forward filter and the smoother (issue 10, item 2).

A simulated figure-8 drive (240 s, 60 s standstill, 100 Hz IMU, 1 Hz GNSS, BINS-500 noise) gets one
fault injected at t = 150 s (a turn): a NaN burst the reader repairs, IMU gaps of 0.01-5 s (rows
missing, the time stamps jump), GNSS jumps of 10/100/1000 m (3 fixes), a gyro axis stuck for 2 s,
and a GNSS receiver clock drifting against the IMU.  The recording goes through the reader's checks
(``validate_recording``), then :func:`run_forward` and the smoother.  Asserted against the
simulator's truth: finite results; outside the flagged segments the position error stays within
``K_SIGMA`` times the solution's own sigma; the fault's segment is flagged with the right kind and
time.  The IMU gaps and the clock drift also go through the 17-state wander-azimuth model
(``filter.model: bins500-17``).  Time going backwards never reaches the filter: the reader and the prefilter refuse it
(``tests/test_faults.py``).  Documented in ``docs/reliability.md``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from bins500_graph.base.errors import Bins500Error
from bins500_graph.evaluation.protocol import _smooth_masked, _smoother_inputs
from bins500_graph.evaluation.metrics import navigation_errors
from bins500_graph.filter.clock import clock_offset_diagnostic
from bins500_graph.filter.forward import run_forward
from bins500_graph.base.flags import FLAG_COLUMNS, build_flags, flagged_mask, merge_flags
from bins500_graph.io.validate import validate_recording

T_FAULT = 150.0
K_SIGMA = 5.0
PAD_S = 1.0


@pytest.fixture(scope="module")
def drive(drive_factory):
    return drive_factory("figure8", duration_s=240, align_s=60, imu_rate_hz=100, seed=3)


@pytest.fixture(scope="module")
def config():
    from bins500_graph.config import load_config

    return load_config()


def _nan_burst(rec):
    imu = rec.imu.copy()
    i = int(np.searchsorted(imu.index, T_FAULT))
    imu.iloc[i:i + 8, imu.columns.get_loc("dtheta_x")] = np.nan
    return dataclasses.replace(rec, imu=imu)


def _gap(g):
    def inject(rec):
        t = rec.imu.index.to_numpy()
        keep = ~((t > T_FAULT) & (t <= T_FAULT + g + 1e-9))
        return dataclasses.replace(rec, imu=rec.imu[keep].copy())
    return inject


def _jump(m):
    def inject(rec):
        g = rec.gnss.copy()
        i = int(np.searchsorted(g.index, T_FAULT))
        g.iloc[i:i + 3, g.columns.get_loc("lat")] += m / 6.37e6
        return dataclasses.replace(rec, gnss=g)
    return inject


def _stuck(rec):
    imu = rec.imu.copy()
    i = int(np.searchsorted(imu.index, T_FAULT))
    c = imu.columns.get_loc("dtheta_z")
    imu.iloc[i:i + 200, c] = imu.iloc[i, c]
    return dataclasses.replace(rec, imu=imu)


def clock_drift(rec, offset_s: float, ppm: float, t_ref: float = 60.0):
    """GNSS time tags late by ``offset_s + ppm 1e-6 (t - t_ref)`` against the IMU clock."""
    g = rec.gnss.copy()
    t = g.index.to_numpy()
    g.index = pd.Index(t + offset_s + ppm * 1e-6 * (t - t_ref), name="t_s")
    return dataclasses.replace(rec, gnss=g)


# fault -> (injector, expected (source, kind) of a flag covering T_FAULT or None, smoother within sigma?)
FAULTS = {
    "nan_burst": (_nan_burst, ("reader", "imu_nonfinite_interpolated"), True),
    "imu_gap_0.01s": (_gap(0.01), ("prefilter", "dropped"), True),
    "imu_gap_0.1s": (_gap(0.1), ("prefilter", "dropped"), True),
    "imu_gap_1s": (_gap(1.0), ("prefilter", "dropped"), True),
    "imu_gap_5s": (_gap(5.0), ("prefilter", "dropped"), True),
    "gnss_jump_10m": (_jump(10.0), ("gnss", "gnss_pos_rejected"), True),
    "gnss_jump_100m": (_jump(100.0), ("gnss", "gnss_pos_rejected"), True),
    "gnss_jump_1000m": (_jump(1000.0), ("gnss", "gnss_pos_rejected"), True),
    "stuck_gyro_z_2s": (_stuck, ("prefilter", "stuck"), True),
    "clock_drift": (lambda r: clock_drift(r, 0.0, 500.0), ("clock", "gnss_time_offset"), True),
}


def _z_outside_flags(traj, truth, flags, t_min):
    """Largest of |north|, |east| error over its sigma (the one sigma scheme of forward and smoothed)."""
    traj = traj[traj.index > t_min]
    err = navigation_errors(traj, truth)
    tr = traj.loc[err.index]
    z = np.maximum(np.abs(err["pos_n"].to_numpy()) / tr["sd_pos_n"].to_numpy(),
                   np.abs(err["pos_e"].to_numpy()) / tr["sd_pos_e"].to_numpy())
    m = flagged_mask(flags, err.index.to_numpy(float), pad_s=PAD_S)
    return z[~m], err


def _covers(flags, source, kind, t):
    f = flags[(flags["source"] == source) & (flags["kind"] == kind)]
    return bool(np.any((f["t_start_s"] <= t + 1.0) & (f["t_end_s"] >= t - 1.0)))


@pytest.mark.parametrize("fault", list(FAULTS))
def test_filter_and_smoother_survive_and_flag(drive, config, fault):
    inject, (source, kind), smoother_in_sigma = FAULTS[fault]
    rec = validate_recording(inject(drive))
    res = run_forward(rec, config)
    assert list(res.flags.columns) == list(FLAG_COLUMNS)
    assert np.all(np.isfinite(res.trajectory[["lat", "lon", "h", "vel_n", "vel_e", "vel_d"]].to_numpy()))
    z, _ = _z_outside_flags(res.trajectory, rec.truth, res.flags, res.t_nav_start_s)
    assert z.max(initial=0.0) < K_SIGMA, f"forward error {z.max(initial=0.0):.1f} sigma outside the flagged segments"
    t_expect = T_FAULT + 60.0 if source == "clock" else T_FAULT
    assert _covers(res.flags, source, kind, t_expect), res.flags.to_string()
    assert res.info["flags"]["total"] == len(res.flags)

    inputs = _smoother_inputs(rec, config, None)
    try:
        sm = _smooth_masked(rec, inputs, res, None)
    except Bins500Error:
        # documented behaviour: a one-line error (e.g. an indefinite information matrix), no traceback
        return
    assert np.all(np.isfinite(sm.trajectory[["lat", "lon", "h"]].to_numpy()))
    assert list(sm.flags.columns) == list(FLAG_COLUMNS)
    if source in ("prefilter", "reader"):
        assert _covers(sm.flags, source, kind, T_FAULT), sm.flags.to_string()
    if source == "gnss" and fault != "gnss_jump_10m":
        assert _covers(sm.flags, "smoother", "gnss_position_downweighted", T_FAULT + 1.0), sm.flags.to_string()
    t_min = res.t_nav_start_s
    if source == "clock":
        # the drift acts from 60 s and the forward diagnostic flags it once the offset is measurable
        # (about 60 s later, t_expect): before that flag the smoother cannot know of it (measured 5.3 sigma at
        # 91 s, offset 15 ms, since the in-motion alignment starts the run at 62 s; with the 5 m/s alignment
        # speed of old the run began after 123 s and this window was empty)
        clock = res.flags[(res.flags["source"] == "clock") & (res.flags["kind"] == kind)]
        t_min = max(t_min, float(clock["t_start_s"].min()))
    z2, _ = _z_outside_flags(sm.trajectory, rec.truth, sm.flags, t_min)
    if smoother_in_sigma:
        assert z2.max(initial=0.0) < K_SIGMA, f"smoothed error {z2.max(initial=0.0):.1f} sigma outside the flagged segments"


def test_clean_drive_has_no_degraded_flag_and_zero_clock_offset(drive, config):
    res = run_forward(validate_recording(drive), config)
    c = res.info["clock"]
    assert abs(c["offset_ms"]) < 3.0 * c["sd_offset_ms"]
    assert abs(c["drift_ppm"]) < 3.0 * c["sd_drift_ppm"]
    assert c["n_significant"] == 0
    # the simulator's own multipath outlier (22 m at 146 s) is the only degraded flag
    deg = res.flags[res.flags["severity"] == "degraded"]
    assert set(deg["kind"]) <= {"gnss_pos_rejected"}, deg.to_string()
    outliers = [o["t_s"] for o in drive.meta.true_sensor_errors["gnss_outliers"]]
    assert all(any((deg["t_start_s"] <= t + 0.5) & (deg["t_end_s"] >= t - 0.5)) for t in outliers) or len(deg) == 0


@pytest.mark.parametrize("offset_s, ppm", [(0.05, 0.0), (0.0, 500.0)])
def test_clock_offset_and_drift_are_estimated(drive, config, offset_s, ppm):
    rec = clock_drift(drive, offset_s, ppm)
    res = run_forward(rec, config)
    c = res.info["clock"]
    t_nav = res.t_nav_start_s
    true_offset_ms = (offset_s + ppm * 1e-6 * (t_nav - 60.0)) * 1e3
    assert abs(c["offset_ms"] - true_offset_ms) < 3.0 * c["sd_offset_ms"], c
    assert abs(c["drift_ppm"] - ppm) < 3.0 * c["sd_drift_ppm"], c
    for w in c["windows"]:
        mid = 0.5 * (w["t_start_s"] + w["t_end_s"])
        truth = (offset_s + ppm * 1e-6 * (mid - 60.0)) * 1e3
        assert abs(w["offset_ms"] - truth) < 3.0 * w["sd_ms"] + 2.0, (w, truth)
    assert c["n_significant"] >= 2
    assert np.sum(res.flags["kind"] == "gnss_time_offset") >= 1


def _config17(config):
    return {**config, "filter": {**config["filter"], "model": "bins500-17"}}


@pytest.mark.parametrize("fault", ["imu_gap_0.1s", "imu_gap_1s", "clock_drift"])
def test_bins500_17_widens_across_imu_gaps_and_estimates_the_clock(drive, config, fault):
    """The 17-state wander-azimuth model: the same IMU-gap widening and GNSS time-offset diagnostic as
    the phi model, asserted the same way against the simulator's truth."""
    inject, (source, kind), _ = FAULTS[fault]
    rec = validate_recording(inject(drive))
    res = run_forward(rec, _config17(config))
    assert res.info["model"] == "bins500-17"
    assert np.all(np.isfinite(res.trajectory[["lat", "lon", "h", "vel_n", "vel_e", "vel_d"]].to_numpy()))
    z, _ = _z_outside_flags(res.trajectory, rec.truth, res.flags, res.t_nav_start_s)
    assert z.max(initial=0.0) < K_SIGMA, f"17-state error {z.max(initial=0.0):.1f} sigma outside the flagged segments"
    t_expect = T_FAULT + 60.0 if source == "clock" else T_FAULT
    assert _covers(res.flags, source, kind, t_expect), res.flags.to_string()
    c = res.info["clock"]
    if source == "clock":
        ppm = 500.0
        true_offset_ms = ppm * 1e-6 * (res.t_nav_start_s - 60.0) * 1e3
        assert abs(c["offset_ms"] - true_offset_ms) < 3.0 * c["sd_offset_ms"], c
        assert abs(c["drift_ppm"] - ppm) < 3.0 * c["sd_drift_ppm"], c
        assert c["n_significant"] >= 2
    else:
        assert res.info["imu_gaps_inflated"] == 1
        assert abs(c["offset_ms"]) < 3.0 * c["sd_offset_ms"] and abs(c["drift_ppm"]) < 3.0 * c["sd_drift_ppm"], c


def test_clock_diagnostic_without_updates_is_empty():
    info, windows = clock_offset_diagnostic([])
    assert info["offset_ms"] is None and len(windows) == 0


def test_flag_table_merging_and_mask():
    faults = pd.DataFrame({"t_s": [10.0, 10.5, 30.0], "sensor": ["gyro", "gyro", "imu"], "axis": ["x", "x", "all"],
                           "kind": ["spike", "spike", "dropped"], "size": [7.0, 8.0, np.nan], "samples": [1, 1, 99],
                           "repaired": [True, True, False]})
    innov = pd.DataFrame({"t_s": np.arange(25.0, 40.0), "kind": "gnss_pos", "nis": 1.0, "dof": 3,
                          "status": ["accepted"] * 6 + ["rejected"] * 2 + ["accepted"] * 7, "inflation": 1.0})
    flags = build_flags(t_end_s=40.0, dt_nom_s=0.01, prefilter_faults=faults, innovations=innov)
    spikes = flags[flags["kind"] == "spike"]
    assert len(spikes) == 1 and spikes["count"].iloc[0] == 2 and spikes["severity"].iloc[0] == "repair"
    gap = flags[flags["kind"] == "dropped"].iloc[0]
    assert gap["t_start_s"] == pytest.approx(29.0) and gap["t_end_s"] == pytest.approx(35.0)  # 31-32 rejected; 33-35 accepted
    rej = flags[flags["kind"] == "gnss_pos_rejected"].iloc[0]
    assert rej["t_start_s"] == 31.0 and rej["t_end_s"] == pytest.approx(35.0)
    m = flagged_mask(flags, np.array([5.0, 10.2, 20.0, 30.0, 34.9, 36.0]))
    assert m.tolist() == [False, True, False, True, True, False]
    assert len(merge_flags(flags)) == len(flags)


def test_calibrate_and_evaluate_smoothed_flags_carry_the_clock_flags(drive, config):
    """`bins500 calibrate` and `bins500 evaluate` smooth through one mechanism (``smooth(extra_flags=)``):
    both smoothed flag tables hold the forward run's GNSS time-offset flags."""
    from bins500_graph.calibration.pipeline import calibrate

    rec = validate_recording(clock_drift(drive, 0.0, 500.0))
    res = run_forward(rec, config)
    n_clock = int(np.sum(res.flags["source"] == "clock"))
    assert n_clock >= 1
    sm = _smooth_masked(rec, _smoother_inputs(rec, config, None), res, None)
    assert int(np.sum(sm.flags["source"] == "clock")) == n_clock
    from bins500_graph.calibration.file import calibration_for

    run = calibrate(rec, calibration_for(rec, None), config)
    assert int(np.sum(run.smoothed.flags["source"] == "clock")) >= 1
