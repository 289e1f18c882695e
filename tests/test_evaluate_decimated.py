"""The smoothed outage metric against GNSS on a decimated drive: the cut-out fixes are matched to the
smoother's keyframes with the interval the smoother navigates on.

A 1 kHz drive is navigated at 100 Hz (``strapdown.imu_rate_hz``), so the smoother's keyframes sit on the
10 ms samples of the decimated increments; its GNSS fixes come every 1.003 s, on the 1 ms grid of the raw
samples but off the 10 ms grid.  Each fix has its keyframe within half a decimated interval (5 ms), and
the metric must compare every cut-out fix there.  Matching with half the *raw* interval (0.5 ms, floored
at ``KEYFRAME_MATCH_S`` = 1 ms) kept only the fixes that happen to fall within 1 ms of the 10 ms grid
(about a third) and measured the outage maxima on them alone.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

OUTAGE_S, PERIOD_S = 30.0, 90.0
RAW_HZ, DECIMATED_HZ = 1000.0, 100.0
GNSS_PERIOD_S = 1.003  # on the raw 1 ms grid, off the decimated 10 ms grid
MATCH_SLACK_S = 1e-6  # the protocol's slack on half an interval


@pytest.fixture(scope="module")
def decimated_run():
    from bins500_graph.config import load_config
    from bins500_graph.evaluation.protocol import evaluate
    from bins500_graph.sim.simulate import simulate

    rec = simulate("demo", duration_s=420.0, align_s=120.0, imu_rate_hz=RAW_HZ, gnss_rate_hz=1.0 / GNSS_PERIOD_S,
                   seed=6)  # a seed without GNSS outliers: the reference fixes are good ones
    rec = dataclasses.replace(rec, truth=None)  # the GNSS fixes are the reference
    cfg = load_config(overrides={"strapdown.imu_rate_hz": DECIMATED_HZ})
    res = evaluate(rec, cfg, None, outage_s=OUTAGE_S, period_s=PERIOD_S, smoothed=True)
    return rec, cfg, res


def test_every_cut_out_fix_is_compared_on_a_decimated_drive(decimated_run):
    """First pattern recomputed: forward + smoother with its mask, then the maximum error over *every* fix
    inside each window (the protocol's GNSS error, :func:`~bins500_graph.evaluation.metrics.gnss_errors`)."""
    from bins500_graph.calibration.file import calibration_from_dict
    from bins500_graph.evaluation.metrics import gnss_errors
    from bins500_graph.filter.forward import run_forward
    from bins500_graph.prefilter.stage import clean_imu
    from bins500_graph.smoother import smooth, smooth_with_resolver
    from bins500_graph.smoother.initial import forward_initial

    rec, cfg, res = decimated_run
    assert res["reference"] == "gnss"
    details = res["details"][f"{OUTAGE_S:g}"]
    assert details["smoothed"]["errors"] == []
    windows = [tuple(w) for w in details["windows"]]
    first = windows[0][0]
    pattern = [w for w in windows if abs(((w[0] - first) / PERIOD_S) - round((w[0] - first) / PERIOD_S)) < 1e-9]
    n = len(pattern)
    assert n >= 2 and windows[:n] == pattern

    factory = calibration_from_dict(rec.meta.factory_calibration)
    imu = clean_imu(rec, factory, cfg)
    assert imu.interval_s == pytest.approx(1.0 / DECIMATED_HZ, rel=1e-9)
    assert imu.recorded_interval_s == pytest.approx(1.0 / RAW_HZ, rel=1e-9)
    t_gnss = rec.gnss.index.to_numpy(float)
    inside = np.zeros(len(t_gnss), bool)
    for a, b in pattern:
        inside |= (t_gnss > a) & (t_gnss <= b)
    fwd = run_forward(rec, cfg, factory, gnss_mask=~inside, imu=imu)
    sm = smooth(rec, imu, forward_initial(fwd), cfg, factory, gnss_mask=~inside)

    # the drive does what it is meant to: every cut-out fix has a keyframe within half a decimated interval,
    # most of them further than half a raw interval (and than KEYFRAME_MATCH_S) from it
    t_kf = sm.trajectory.index.to_numpy(float)
    t_cut = t_gnss[inside]
    j = np.clip(np.searchsorted(t_kf, t_cut), 1, len(t_kf) - 1)
    to_keyframe = np.minimum(np.abs(t_kf[j] - t_cut), np.abs(t_kf[j - 1] - t_cut))
    assert np.all(to_keyframe <= 0.5 * imu.interval_s + MATCH_SLACK_S)
    assert np.mean(to_keyframe > max(1e-3, 0.5 * imu.recorded_interval_s + MATCH_SLACK_S)) > 0.5

    def maxima(traj):
        err = gnss_errors(traj, rec.gnss.loc[inside], rec.meta.installation.lever_imu_to_ant_b)["pos_h"]
        t_err = err.index.to_numpy(float)
        return [float(err.to_numpy()[(t_err > a) & (t_err <= b)].max()) for a, b in pattern]

    # the protocol solves the masked graph from the aided smoother's solution (docs/evaluation.md): the same
    # solve here, then every fix inside each window compared
    _, resolver = smooth_with_resolver(rec, imu, forward_initial(run_forward(rec, cfg, factory, imu=imu)), cfg,
                                       factory)
    masked = resolver.solve(~inside).trajectory
    assert np.array_equal(masked.index.to_numpy(float), t_kf)
    np.testing.assert_allclose(details["smoothed"]["max_h_error_m"][:n], maxima(masked), rtol=1e-9, atol=1e-12)
    # and the graph rebuilt from the masked forward run reaches the same minimum: measured 0.15 mm at most
    # on these maxima of 1-2 m (the fixes' own noise is decimetres); 1 mm bound
    np.testing.assert_allclose(details["smoothed"]["max_h_error_m"][:n], maxima(sm.trajectory), rtol=0, atol=1e-3)
