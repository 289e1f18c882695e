"""A GNSS velocity that is a mean over a window (prefilter.velocity_window): the IMU's velocity change over the window,
the installation key that states it, and the case of the real rtklib drive reproduced on a simulated drive:
velocity updates rejected at shocks while the filter is consistent (issue 16)."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import InstallationMeta
from bins500_graph.base.transform import rpy_to_R
from bins500_graph.prefilter.velocity_window import vel_window_s, velocity_window_offset

G = 9.80


def _imu(acc_n: np.ndarray, R_nb: np.ndarray, rate_hz: float = 100.0):
    """IMU samples (t at each interval's end, dt, dv_b) of a body at attitude R_nb whose acceleration (NED,
    gravity excluded) is ``acc_n`` (N, 3) per interval: specific force = R_bn (a - g_n)."""
    n = len(acc_n)
    dt = np.full(n, 1.0 / rate_hz)
    t = np.arange(1, n + 1) / rate_hz
    f_n = acc_n - np.array([0.0, 0.0, G])
    return t, dt, (f_n @ R_nb) * dt[:, None]  # rows: R_nb^T f_n


def test_window_mean_is_the_velocity_under_constant_acceleration():
    """A centred window mean of a linear velocity is the velocity at the epoch: offset 0 whatever the
    attitude (the gravity and the rotation undone), at an epoch on or between samples."""
    R = rpy_to_R(0.1, -0.2, 2.5)
    t, dt, dv = _imu(np.tile([2.0, -1.5, 0.7], (2000, 1)), R)
    off = velocity_window_offset(t, dt, dv, np.array([5.0, 7.003, 12.4567]), R, G, 0.5)
    np.testing.assert_allclose(off, 0.0, atol=1e-12)


def test_window_mean_of_a_quadratic_and_of_an_oscillation_match_their_integrals():
    """v = c tau^2 about the epoch: the mean over [-w/2, w/2] is c w^2 / 12 (midpoint rule of 25 points:
    within 0.2 %); a 2.5 Hz oscillation v = A cos(2 pi f tau): A sinc(f w) - A, analytic."""
    R = rpy_to_R(0.0, 0.0, 1.0)
    t0, c, w = 10.0, 3.0, 0.5
    n = 2000
    tm = (np.arange(n) + 0.5) / 100.0  # interval midpoints: the exact mean acceleration of a quadratic
    acc = np.zeros((n, 3))
    acc[:, 0] = 2.0 * c * (tm - t0)
    t, dt, dv = _imu(acc, R)
    off = velocity_window_offset(t, dt, dv, np.array([t0]), R, G, w)[0]
    assert off[0] == pytest.approx(c * w ** 2 / 12.0, rel=2e-3)
    np.testing.assert_allclose(off[1:], 0.0, atol=1e-12)
    A, f = 0.3, 2.5  # v_d = A cos(2 pi f (t - t0)): the velocity increments over each interval, exactly
    ends = np.arange(0, n + 1) / 100.0
    v = A * np.cos(2 * np.pi * f * (ends - t0))
    acc = np.zeros((n, 3))
    acc[:, 2] = np.diff(v) * 100.0
    t, dt, dv = _imu(acc, R)
    off = velocity_window_offset(t, dt, dv, np.array([t0]), R, G, w)[0]
    expected = A * np.sinc(f * w) - A  # numpy sinc(x) = sin(pi x) / (pi x)
    assert off[2] == pytest.approx(expected, rel=5e-3)
    assert abs(off[2]) > 0.25  # most of the swing: what an update at the epoch would take for an error


def test_window_comes_from_the_configuration_else_the_installation():
    inst = InstallationMeta(gnss_vel_window_s=0.5)
    assert vel_window_s(None, inst) == 0.5
    assert vel_window_s(0.0, inst) == 0.0
    assert vel_window_s(None, InstallationMeta()) == 0.0
    assert np.all(velocity_window_offset(np.arange(5.0), np.ones(5), np.zeros((5, 3)), np.array([2.0]),
                                         np.eye(3), G, 0.0) == 0.0)


def test_installation_states_the_window_and_the_recording_keeps_it(tmp_path, drive_factory):
    from bins500_graph.io.importers.installation import load_installation
    from bins500_graph.io.mcap import read_recording, write_recording

    text = ("schema_version: 1\nvehicle: land\nimu_mounting: {rpy_deg: [0, 0, 0]}\n"
            "lever_arms_m: {imu: [0, 0, 0], gnss_antenna: [0, 0, -1]}\n"
            "time: {imu_time_offset_s: -0.1, gnss_vel_window_s: %s}\n")
    path = tmp_path / "inst.yaml"
    path.write_text(text % "0.5")
    inst = load_installation(path)
    assert inst.gnss_vel_window_s == 0.5 and inst.meta().gnss_vel_window_s == 0.5
    assert inst.provenance()["gnss_vel_window_s"] == 0.5
    path.write_text(text % "-0.1")
    with pytest.raises(Bins500Error, match="gnss_vel_window_s"):
        load_installation(path)
    rec = drive_factory("figure8", duration_s=130.0, align_s=60.0, imu_rate_hz=100.0, seed=3)
    rec = dataclasses.replace(rec, meta=dataclasses.replace(
        rec.meta, installation=dataclasses.replace(rec.meta.installation, gnss_vel_window_s=0.5)))
    write_recording(tmp_path / "r.mcap", rec)
    assert read_recording(tmp_path / "r.mcap").meta.installation.gnss_vel_window_s == 0.5


#: a burst of a 2.5 Hz along-track oscillation: raised-cosine steps of 0.2 s, +-amp m/s^2 (sums to 0)
BURST_STEPS = (1.0, -2.0, 2.0, -2.0, 2.0, -2.0, 1.0)


@functools.lru_cache(maxsize=2)
def bumpy_drive(window_s: float):
    """A MEMS figure-8 at 4 Hz RTK-like GNSS with a burst of body oscillation every 8 s from 80 s (a car over
    a washboard stretch: +-5 m/s^2 at 2.5 Hz for 1.4 s, a +-0.3 m/s velocity swing), whose GNSS velocity is
    the mean over 0.5 s about its epoch (as the rtklib drive's after the velocity-lag repair), the
    simulator's multipath outliers removed (every fix consistent); the installation states ``window_s``."""
    from bins500_graph.sim.profiles import RampSignal, build_profile
    from bins500_graph.sim.simulate import simulate

    prof = build_profile("figure8", duration_s=180.0, align_s=60.0, seed=7)
    acc = prof.accel
    own = list(zip(acc.start_s, acc.length_s, acc.delta))
    steps = []
    for tb in np.arange(80.0, 175.0, 8.0):
        burst = [(tb + 0.2 * j, 0.2, 5.0 * d) for j, d in enumerate(BURST_STEPS)]
        if all(b[0] + b[1] <= s or b[0] >= s + L for b in burst for s, L, _ in own):
            steps += burst
    assert len(steps) >= 7 * 8  # most bursts fit between the profile's own transitions
    allv = sorted(own + steps)
    prof = dataclasses.replace(prof, accel=RampSignal(*(np.array([a[i] for a in allv]) for i in range(3))))
    rec = simulate(prof, imu_rate_hz=100.0, gnss_rate_hz=4.0, seed=7, sensor="mems", truth_rate_hz=200.0)
    bad = [o["t_s"] for o in rec.meta.true_sensor_errors["gnss_outliers"]]
    g = rec.gnss.drop(index=[t for t in rec.gnss.index if any(abs(t - b) < 1e-6 for b in bad)]).copy()
    tt, tg = rec.truth.index.to_numpy(float), g.index.to_numpy(float)
    taus = -0.25 + (np.arange(50) + 0.5) * 0.01
    for c in ("vel_n", "vel_e", "vel_d"):  # the receiver's noise kept, its epoch value replaced by the mean
        v = rec.truth[c].to_numpy(float)
        g[c] = g[c].to_numpy(float) + np.mean([np.interp(tg + x, tt, v) for x in taus], axis=0) - np.interp(tg, tt, v)
    inst = dataclasses.replace(rec.meta.installation, gnss_vel_window_s=window_s)
    bursts = np.array(sorted({round(s[0], 6) for s in steps[::len(BURST_STEPS)]}))
    return dataclasses.replace(rec, gnss=g, meta=dataclasses.replace(rec.meta, installation=inst)), bursts


def test_tune_auto_keeps_every_velocity_at_the_shocks_with_the_window_stated_or_identified():
    """Issue 16, the rtklib case at reduced size: the same drive and GNSS data, the default configuration plus
    ``--tune auto``.  With the velocity taken for the velocity at its epoch (``filter.gnss.vel_window_s: 0``),
    the tuned filter rejects updates in the bursts (all counted as the filter's inconsistency, 25 measured);
    with the installation stating the 0.5 s window the filter compares like with like and rejects none, nor
    re-initialises; with nothing stated the tune identifies the 0.5 s window from the velocity innovations
    (step 5 of ``cli.commands.tuning``) and rejects none."""
    from bins500_graph.cli.commands.tuning import apply_tune
    from bins500_graph.config import load_config

    cfg = load_config(None, {"filter.tune": "auto"})
    rec, bursts = bumpy_drive(0.0)
    rej = apply_tune(rec, load_config(None, {"filter.tune": "auto", "filter.gnss.vel_window_s": 0.0}))[1]["rejections"]
    t_rej = np.array(rej["rejected_filter_inconsistent_t_s"])
    assert rej["rejected_filter_inconsistent"] >= 10 and rej["rejected_after_gnss_jump"] == 0
    in_burst = np.any((t_rej[:, None] >= bursts[None, :] - 0.3) & (t_rej[:, None] <= bursts[None, :] + 2.0), axis=1)
    assert in_burst.all()  # the rejections are the bursts'
    rec, _ = bumpy_drive(0.5)
    tuned, block = apply_tune(rec, cfg)
    rej = block["rejections"]
    assert rej["gnss_updates"] > 900 and rej["gnss_rejected"] == 0 and rej["reinit"] == 0
    assert "velocity_window" not in block and tuned["filter"]["gnss"]["vel_window_s"] is None  # stated: not fitted
    rec, _ = bumpy_drive(0.0)
    tuned, block = apply_tune(rec, cfg)
    fit = block["velocity_window"]
    assert fit["window_s"] == pytest.approx(0.5) and fit["rms_mps"]["0"] > 1.25 * fit["rms_mps"]["0.5"]
    assert tuned["filter"]["gnss"]["vel_window_s"] == tuned["smoother"]["gnss"]["vel_window_s"] == pytest.approx(0.5)
    rej = block["rejections"]
    assert rej["gnss_rejected"] == 0 and rej["reinit"] == 0


def test_smoother_takes_the_same_window():
    """The smoother's GNSS velocity factors take the same model (``smoother.gnss.vel_window_s``, default the
    installation's): on the bumpy drive its largest whitened velocity residual falls from 9.5 to 4.0 and the
    count above 3 from 66 to 27 of 716 (measured; bounds with margin)."""
    from bins500_graph.config import load_config
    from bins500_graph.filter.forward import run_forward
    from bins500_graph.prefilter.stage import clean_imu
    from bins500_graph.smoother import smooth
    from bins500_graph.smoother.initial import forward_initial

    cfg = load_config(None)
    worst, over = [], []
    for w in (0.0, 0.5):
        rec, _ = bumpy_drive(w)
        imu = clean_imu(rec, None, cfg)
        res = smooth(rec, imu, forward_initial(run_forward(rec, cfg, imu=imu)), cfg)
        n = np.linalg.norm(res.residuals["gnss_velocity"], axis=1)
        worst.append(n.max())
        over.append(int(np.sum(n > 3.0)))
    assert worst[1] < 0.6 * worst[0] and over[1] < 0.6 * over[0]
