"""Robust prefilter: false alarms, spike detection and repair, stuck/dropped/non-finite/noise-level
faults, smoothing against filter theory, calibration against the forward sensor model."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import signal

from bins500_graph.calibration.file import load_demo_factory
from bins500_graph.base.errors import Bins500Error
from bins500_graph.prefilter.faults import FAULT_COLUMNS
from bins500_graph.prefilter.noise import detect_quantum
from bins500_graph.prefilter.predictor import predictor_weights
from bins500_graph.config.prefilter import PrefilterSettings
from bins500_graph.prefilter.robust import PrefilterResult, prefilter
from bins500_graph.prefilter.smoothing import butterworth_sos
from bins500_graph.base.tables import DTHETA_COLUMNS, DV_COLUMNS, IMU_COLUMNS, make_table
from bins500_graph.base.units import DEG_RTH_TO_RAD_RTS, MPS_RTH_TO_MPS_RTS

RATE_HZ = 1000.0
DT = 1.0 / RATE_HZ
SD_GYRO = 0.003 * DEG_RTH_TO_RAD_RTS * math.sqrt(DT)  # per-sample angle-increment sigma [rad]
SD_ACCEL = 0.01 * MPS_RTH_TO_MPS_RTS * math.sqrt(DT)  # per-sample velocity-increment sigma [m/s]
SD = {c: SD_GYRO for c in DTHETA_COLUMNS} | {c: SD_ACCEL for c in DV_COLUMNS}
NO_CAL = {"apply_calibration": False}


def car_like(n: int, seed: int, noise: bool = True):
    """Sum of slow sinusoids (< 2 Hz; 0.3 rad/s, 3 m/s^2) as increments, plus FOG-level white noise.

    Returns (imu table, noise-free increments dict, noisy increments dict).
    """
    rng = np.random.default_rng(seed)
    t_s = np.arange(1, n + 1) * DT
    truth, noisy = {}, {}
    for cols, amp in ((DTHETA_COLUMNS, 0.3), (DV_COLUMNS, 3.0)):
        for c in cols:
            rate = np.zeros(n)
            for f_hz in (0.03, 0.4, 1.1, 1.9):
                phase = rng.uniform(0, 2 * np.pi)
                # exact integral of amp/4 sin(w t + phase) over each interval
                w = 2 * np.pi * f_hz
                rate += amp / 4 / (w * DT) * (np.cos(w * (t_s - DT) + phase) - np.cos(w * t_s + phase))
            truth[c] = rate * DT
            noisy[c] = truth[c] + (rng.normal(0.0, SD[c], n) if noise else 0.0)
    cols = {"dt": np.full(n, DT)} | noisy
    return make_table(t_s, cols, 123), truth, noisy


@pytest.fixture(scope="module")
def clean_drive():
    return car_like(400_000, seed=7)  # 2.4 M sample-axes


PREDICTORS = pytest.mark.parametrize("predictor", [
    {},  # the default: two-sided interpolation from 4 samples on each side (replay)
    {"predictor": "causal", "predictor_half_window_samples": 8},  # real-time: the last 16 samples
], ids=["two_sided", "causal"])


@PREDICTORS
def test_false_alarms_on_clean_car_data(clean_drive, predictor):
    imu, truth, noisy = clean_drive
    res = prefilter(imu, None, NO_CAL | predictor)
    assert isinstance(res, PrefilterResult)
    sample_axes = len(imu) * 6
    assert sample_axes >= 2_000_000
    n_alarms = int((res.faults["kind"] != "dropped").sum())
    assert n_alarms <= 1e-5 * sample_axes, res.faults
    assert res.stats["false_alarm_rate_per_sample"] < 1e-5
    # nothing repaired but the (at most a few) false alarms: output equals input elsewhere
    flagged = np.isin(imu.index.to_numpy(), res.faults["t_s"].to_numpy())
    for c in DTHETA_COLUMNS + DV_COLUMNS:
        np.testing.assert_array_equal(res.imu[c].to_numpy()[~flagged], noisy[c][~flagged])
    # the robust noise estimate recovers the injected noise (the ARW / VRW)
    for name, sd in (("gyro_x", SD_GYRO), ("accel_z", SD_ACCEL)):
        assert res.stats["channels"][name]["noise_sd_per_sample"] == pytest.approx(sd, rel=0.05)
    assert 0.9 < res.stats["tail_ratio_3sigma"] < 1.1
    assert list(res.faults.columns) == list(FAULT_COLUMNS)


@PREDICTORS
def test_spikes_detected_and_repaired(clean_drive, predictor):
    imu, truth, noisy = clean_drive
    rng = np.random.default_rng(11)
    n = len(imu)
    bad = imu.copy()
    injected = {}
    for c in DTHETA_COLUMNS + DV_COLUMNS:
        # well separated positions (>= 20 samples apart), sizes 10..30 sigma, random sign
        idx = np.sort(rng.choice(np.arange(50, n - 50, 20), size=400, replace=False))
        size = rng.uniform(10.0, 30.0, idx.size) * rng.choice([-1.0, 1.0], idx.size)
        values = bad[c].to_numpy().copy()
        values[idx] += size * SD[c]
        bad[c] = values
        injected[c] = (idx, size)
    before = bad.copy()
    res = prefilter(bad, None, NO_CAL | predictor)
    pd.testing.assert_frame_equal(bad, before)  # input not mutated
    spikes = res.faults[res.faults["kind"] == "spike"]
    total, found, wrong = 0, 0, 0
    for c, (idx, size) in injected.items():
        sensor, axis = ("gyro", c[-1]) if c.startswith("dtheta") else ("accel", c[-1])
        mine = spikes[(spikes["sensor"] == sensor) & (spikes["axis"] == axis)]
        t_found = np.sort(mine["t_s"].to_numpy())
        t_inj = imu.index.to_numpy()[idx]
        pos = np.searchsorted(t_found, t_inj)
        hit = (pos < t_found.size) & (np.abs(t_found[np.minimum(pos, t_found.size - 1)] - t_inj) < 0.1 * DT)
        total += idx.size
        found += int(hit.sum())
        wrong += t_found.size - int(hit.sum())
        # reported size matches the injected size (in sigma)
        sizes = mine.set_index("t_s")["size"].reindex(t_inj[hit]).to_numpy()
        assert np.median(np.abs(sizes - np.abs(size[hit]))) < 1.5
        # repaired to the prediction: its error against the clean (noisy, spike-free) value is the
        # prediction error plus the sample's own noise, sigma sqrt(1 + sum w^2)
        repair_sd = math.sqrt(1.0 + res.stats["predictor"]["variance_factor"])
        err = (res.imu[c].to_numpy()[idx] - noisy[c][idx]) / SD[c]
        assert np.sqrt(np.mean(err ** 2)) < 1.25 * repair_sd
        assert np.mean(np.abs(err) < 2.5 * repair_sd) > 0.95
    assert found / total >= 0.99, (found, total)
    assert wrong <= 1e-5 * len(imu) * 6 + 2
    assert res.stats["faults"]["spike"] == found + wrong


def test_spike_cluster_and_two_sample_burst():
    imu, truth, noisy = car_like(20_000, seed=3)
    bad = imu.copy()
    v = bad["dtheta_z"].to_numpy().copy()
    v[5000] += 40 * SD_GYRO
    v[5002] -= 25 * SD_GYRO  # within the predictor window of the first
    v[9000:9002] += 30 * SD_GYRO  # two consecutive samples
    bad["dtheta_z"] = v
    res = prefilter(bad, None, NO_CAL)
    sp = res.faults[(res.faults["kind"] == "spike") & (res.faults["axis"] == "z")]
    t = imu.index.to_numpy()
    for k in (5000, 5002, 9000, 9001):
        assert np.any(np.abs(sp["t_s"].to_numpy() - t[k]) < 0.1 * DT), (k, sp)
    err = (res.imu["dtheta_z"].to_numpy() - noisy["dtheta_z"]) / SD_GYRO
    assert np.all(np.abs(err[[5000, 5002, 9000, 9001]]) < 4.0)


def test_stuck_dropped_nonfinite():
    imu, truth, noisy = car_like(30_000, seed=5)
    t = imu.index.to_numpy().copy()
    cols = {c: imu[c].to_numpy().copy() for c in IMU_COLUMNS}
    cols["dv_y"][12000:12040] = cols["dv_y"][12000]  # stuck for 40 samples
    cols["dtheta_x"][15000] = np.nan
    cols["dv_z"][15500:15503] = np.inf
    # a dt carrying two samples: merge samples 20000 and 20001
    merge = 20000
    for c in DTHETA_COLUMNS + DV_COLUMNS:
        cols[c][merge + 1] += cols[c][merge]
    cols["dt"][merge + 1] = 2 * DT
    keep = np.ones(len(t), bool)
    keep[merge] = False
    keep[25000:25003] = False  # three samples lost: a time gap with nominal dt
    table = make_table(t[keep], {c: cols[c][keep] for c in IMU_COLUMNS}, 123)
    res = prefilter(table, None, NO_CAL)
    f = res.faults
    stuck = f[f["kind"] == "stuck"]
    assert len(stuck) == 1 and stuck.iloc[0]["sensor"] == "accel" and stuck.iloc[0]["axis"] == "y"
    assert stuck.iloc[0]["samples"] == 40 and stuck.iloc[0]["t_s"] == pytest.approx(t[12000])
    dropped = f[f["kind"] == "dropped"].sort_values("t_s")
    assert len(dropped) == 2
    assert dropped.iloc[0]["t_s"] == pytest.approx(t[merge + 1]) and dropped.iloc[0]["samples"] == 1
    assert dropped.iloc[1]["t_s"] == pytest.approx(t[25003]) and dropped.iloc[1]["samples"] == 3
    nonfinite = f[f["kind"] == "nonfinite"]
    assert set(zip(nonfinite["sensor"], nonfinite["axis"], nonfinite["samples"])) == {("gyro", "x", 1),
                                                                                       ("accel", "z", 3)}
    assert np.isfinite(res.imu.to_numpy()).all()
    assert abs(res.imu["dtheta_x"].to_numpy()[15000] - truth["dtheta_x"][15000]) < 5 * SD_GYRO
    # the merged two-sample increment is not a spike, and is kept (its integral is right)
    assert res.stats["faults"]["spike"] == 0, f[f["kind"] == "spike"]
    np.testing.assert_allclose(res.imu["dv_x"].to_numpy()[merge], cols["dv_x"][merge + 1])


def test_noise_level_jump_flagged():
    imu, truth, noisy = car_like(60_000, seed=9)
    bad = imu.copy()
    rng = np.random.default_rng(1)
    v = bad["dv_x"].to_numpy().copy()
    v[40_000:45_000] += rng.normal(0, 5 * SD_ACCEL, 5000)  # vibration burst: level x 5
    bad["dv_x"] = v
    res = prefilter(bad, None, NO_CAL)
    lvl = res.faults[res.faults["kind"] == "noise_level"]
    assert len(lvl) >= 1
    assert set(lvl["sensor"] + "_" + lvl["axis"]) == {"accel_x"}
    assert lvl["t_s"].min() == pytest.approx(40.0, abs=1.01)
    assert lvl["size"].max() > 3.0
    # the adaptive threshold keeps false spikes away inside the burst
    assert res.stats["faults"]["spike"] <= 2


def test_quantised_signal_no_false_alarms():
    imu, truth, noisy = car_like(100_000, seed=13)
    bad = imu.copy()
    lsb = 4.0 * SD_GYRO  # LSB larger than the noise
    for c in DTHETA_COLUMNS:
        bad[c] = np.round(bad[c].to_numpy() / lsb) * lsb
    rng = np.random.default_rng(2)
    # at rest: Earth rate near an LSB boundary, noise well below the LSB (long runs are normal)
    still = make_table(imu.index.to_numpy(), {"dt": np.full(len(imu), DT)}
                       | {c: np.round((0.45 + rng.normal(0, 0.05, len(imu))) * np.r_[1.0, 2.0, 3.0][i])
                          * lsb for i, c in enumerate(DTHETA_COLUMNS)}
                       | {c: noisy[c] for c in DV_COLUMNS}, 0)
    zero = still.copy()
    for c in DTHETA_COLUMNS:
        zero[c] = 0.0  # exactly constant output and no noise: nothing contradicts it
    for table in (bad, still, zero):
        res = prefilter(table, None, NO_CAL)
        gyro = res.faults[res.faults["sensor"] == "gyro"]
        assert len(gyro) == 0, gyro
        if table is not zero:
            assert res.stats["channels"]["gyro_x"]["quantum"] == pytest.approx(lsb, rel=1e-9)
    assert detect_quantum(noisy["dtheta_x"]) == 0.0


def test_smoothing_noise_reduction_matches_theory():
    n = 200_000
    rng = np.random.default_rng(21)
    white = {c: 1e-4 + rng.normal(0, SD[c], n) for c in DTHETA_COLUMNS + DV_COLUMNS}
    table = make_table(np.arange(1, n + 1) * DT, {"dt": np.full(n, DT)} | white, 0)
    res = prefilter(table, None, NO_CAL | {"smoothing_order": 2, "smoothing_cutoff_hz": 50.0})
    sm = res.stats["smoothing"]
    # independent theory: (1/pi) integral_0^pi |H(e^jw)|^2 dw = sum h^2 (Parseval)
    sos = butterworth_sos(2, 50.0, RATE_HZ)
    w, h = signal.sosfreqz(sos, worN=1 << 16)
    parseval = np.trapezoid(np.abs(h) ** 2, w) / np.pi
    assert sm["noise_variance_ratio"] == pytest.approx(parseval, rel=1e-3)
    assert sm["noise_reduction_db"] == pytest.approx(-10 * np.log10(parseval), rel=1e-3)
    # measured on the data
    ratios = [np.var(res.imu[c].to_numpy()[1000:]) / np.var(white[c][1000:]) for c in white]
    assert np.mean(ratios) == pytest.approx(sm["noise_variance_ratio"], rel=0.03)
    # group delay at DC against scipy's group_delay of the transfer function
    b, a = signal.sos2tf(sos)
    _, gd = signal.group_delay((b, a), w=[1e-4])
    assert sm["group_delay_s"] == pytest.approx(gd[0] / RATE_HZ, rel=1e-3)
    # unit DC gain: the mean (bias) passes unchanged
    assert np.mean(res.imu["dtheta_x"].to_numpy()) == pytest.approx(1e-4, rel=1e-3)
    off = prefilter(table, None, NO_CAL)
    assert off.stats["smoothing"]["group_delay_s"] == 0.0


def test_calibration_applied_against_forward_model():
    n = 20_000
    imu_true, truth, _ = car_like(n, seed=17, noise=False)
    cal = load_demo_factory()
    t = imu_true.index.to_numpy()
    temp = make_table(t[::1000], {"temp_c": 20.0 + 10.0 * t[::1000] / t[-1]}, 123)
    temp_at = np.interp(t, temp.index.to_numpy(), temp["temp_c"].to_numpy())
    dt = imu_true["dt"].to_numpy()
    true_g = np.column_stack([truth[c] for c in DTHETA_COLUMNS])
    true_a = np.column_stack([truth[c] for c in DV_COLUMNS])
    raw_g = cal.gyro.raw_from_true(true_g, dt=dt, temp_c=temp_at)
    raw_a = cal.accel.raw_from_true(true_a, dt=dt, temp_c=temp_at)
    raw = make_table(t, {"dt": dt} | {c: raw_g[:, i] for i, c in enumerate(DTHETA_COLUMNS)}
                     | {c: raw_a[:, i] for i, c in enumerate(DV_COLUMNS)}, 123)
    res = prefilter(raw, cal, {}, temperature=temp)
    assert len(res.faults) == 0, res.faults  # ideal data: no spurious faults
    got_g = res.imu[list(DTHETA_COLUMNS)].to_numpy()
    got_a = res.imu[list(DV_COLUMNS)].to_numpy()
    np.testing.assert_allclose(got_g, true_g, rtol=0, atol=1e-12 * np.abs(true_g).max())
    np.testing.assert_allclose(got_a, true_a, rtol=0, atol=1e-12 * np.abs(true_a).max())
    assert res.imu.attrs["t0_ns"] == 123 and list(res.imu.columns) == list(IMU_COLUMNS)
    # no temperature table: T = temp_ref, i.e. the thermal terms vanish
    res_ref = prefilter(raw, cal, {})
    expected = cal.gyro.true_from_raw(raw_g, dt=dt)
    np.testing.assert_allclose(res_ref.imu[list(DTHETA_COLUMNS)].to_numpy(), expected, rtol=1e-12,
                               atol=1e-20)


def test_causal_predictor_and_config():
    imu, truth, noisy = car_like(100_000, seed=23)
    bad = imu.copy()
    v = bad["dv_z"].to_numpy().copy()
    v[[30_000, 60_000]] += 30 * SD_ACCEL
    bad["dv_z"] = v
    res = prefilter(bad, None, NO_CAL | {"predictor": "causal"})
    sp = res.faults[res.faults["kind"] == "spike"]
    assert len(sp) == 2 and set(sp["axis"]) == {"z"}
    offsets, weights = predictor_weights("causal", 4, 2)
    assert offsets.max() < 0 and weights.sum() == pytest.approx(1.0)
    offsets, weights = predictor_weights("two_sided", 4, 2)
    t = offsets.astype(float)
    assert np.dot(weights, t ** 3) == pytest.approx(0.0, abs=1e-9)  # exact for cubics by symmetry
    with pytest.raises(Bins500Error, match="prefilter.predictr"):
        PrefilterSettings.from_section({"predictr": "causal"})
    with pytest.raises(Bins500Error, match="prefilter.predictor"):
        PrefilterSettings.from_section({"predictor": "acausal"})
    assert PrefilterSettings.from_section({"spike_threshold_sigma": 6}).spike_threshold_sigma == 6.0
    with pytest.raises(Bins500Error, match="smoothing_cutoff_hz"):
        prefilter(imu, None, {"smoothing_order": 2, "smoothing_cutoff_hz": 800.0})


def test_heavy_tailed_noise_raises_the_threshold_and_keeps_real_spikes():
    """Residuals with a heavier tail than Gaussian (a low-cost unit in motion: vibration; the real rtklib
    drive has 5-10 times the Gaussian fraction beyond 3 sigma) flag hundreds of samples of genuine motion
    at the fixed 5.5 sigma (456 on that drive); the threshold from the channel's own tail
    (:func:`bins500_graph.prefilter.spikes.spike_threshold`) keeps the Gaussian false-alarm rate and still
    finds spikes far beyond the noise.  Laplace noise of the same variance: its tail beyond 5.5 sigma
    holds exp(-5.5 sqrt 2) = 4e-4 of the samples, 10,000 times the Gaussian 4e-8."""
    n = 100_000
    imu, _, _ = car_like(n, seed=12, noise=False)
    rng = np.random.default_rng(13)
    bad = imu.copy()
    for c in DTHETA_COLUMNS + DV_COLUMNS:
        bad[c] = bad[c].to_numpy() + rng.laplace(0.0, SD[c] / math.sqrt(2.0), n)
    idx = np.arange(500, n - 500, 5000)  # 20 spikes of 40 sigma on gyro x
    values = bad["dtheta_x"].to_numpy().copy()
    values[idx] += 40.0 * SD["dtheta_x"]
    bad["dtheta_x"] = values
    res = prefilter(bad, None, NO_CAL)
    spikes = res.faults[res.faults["kind"] == "spike"]
    ch = res.stats["channels"]
    # Laplace: f3 = exp(-3 sqrt 2) = 0.0144 (5.3 x Gaussian), tail slope 1 / sqrt 2 per sigma: threshold
    # 3 + ln(f3 / alpha) / sqrt 2 = 12.1 sigma (the MAD sigma of a Laplace is 0.98 of its sd)
    for name in ("gyro_y", "accel_z"):
        assert 4.0 < ch[name]["tail_ratio_3sigma"] < 8.0
        assert 10.0 < ch[name]["threshold_sigma"] < 15.0
    false = spikes[~((spikes["sensor"] == "gyro") & (spikes["axis"] == "x"))]
    assert len(false) <= 5  # fixed 5.5 sigma: about 4e-4 x 500,000 = 200
    t_inj = bad.index.to_numpy()[idx]
    found = spikes[(spikes["sensor"] == "gyro") & (spikes["axis"] == "x")]["t_s"].to_numpy()
    assert np.all(np.min(np.abs(found[None, :] - t_inj[:, None]), axis=1) < 0.1 * DT)
    # Gaussian noise keeps the configured threshold
    gauss = prefilter(car_like(n, seed=12)[0], None, NO_CAL)
    assert all(c["threshold_sigma"] == 5.5 for c in gauss.stats["channels"].values())
