"""What the outage protocol reuses between its runs gives the results of the runs it replaces.

- Forward: a masked run from a snapshot of the aided run at its first outage
  (``ForwardRun.run_aided`` / ``run_pattern``) against ``run_forward(gnss_mask=...)`` from ``t = 0``:
  bit for bit, both error models, on a drive with an IMU gap.
- Smoother: the vectorised linearisation of the IMU and GNSS factors (``smoother.batch``) against
  gtsam's own linearisation of the same graph (its Python factors called one by one); the masked
  linearizer against a graph built with the mask; a masked solve from the aided solution against a
  solve of the graph rebuilt with the mask from the masked forward run.
- The parallel protocol (forked workers) against the sequential one, and the joint posterior the gate
  uses (the smoother's own marginals) against the graph rebuilt at the solution.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import gtsam

from bins500_graph.calibration.file import calibration_for
from bins500_graph.config import load_config
from bins500_graph.config.smoother import SmootherSettings
from bins500_graph.evaluation.outage import gnss_mask, outage_windows
from bins500_graph.filter.driver import run_patterns
from bins500_graph.filter.forward import run_forward
from bins500_graph.prefilter.stage import clean_imu

pytestmark = pytest.mark.xdist_group("protocol_reuse")


@pytest.fixture(scope="module")
def gap_drive(drive_factory):
    """A 300 s figure-eight at 100 Hz with a 0.5 s IMU gap during the navigation (the gap walk resumes)."""
    from bins500_graph.io.validate import validate_recording

    rec = drive_factory("figure8", duration_s=300.0, align_s=60.0, imu_rate_hz=100.0, seed=5)
    t = rec.imu.index.to_numpy()
    imu = rec.imu[~((t > 200.0) & (t <= 200.5 + 1e-9))]
    return validate_recording(dataclasses.replace(rec, imu=imu.copy()))


def _patterns(rec, t_nav_start):
    t_gnss = rec.gnss.index.to_numpy(float)
    t_end = float(rec.imu.index[-1])
    out = []
    for outage in (20.0, 40.0):
        for frac in (0.0, 1.0 / 3.0, 2.0 / 3.0):
            w = outage_windows(t_nav_start, t_end, outage, 3 * outage, shift_s=frac * 3 * outage)
            out.append((gnss_mask(t_gnss, w), w[0][0]))
    return out


def _assert_same_result(a, b):
    for name in ("trajectory", "epochs", "sensor_errors", "innovations", "modes", "flags"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and x.equals(y), name
    assert np.array_equal(a.nav_cov, b.nav_cov)
    assert a.final_sensor_errors == b.final_sensor_errors
    strip = lambda info: {k: v for k, v in info.items() if k != "timing_s"}  # noqa: E731
    assert repr(strip(a.info)) == repr(strip(b.info))


@pytest.mark.parametrize("model", ["phi", "bins500-17"])
def test_forward_patterns_from_snapshots_equal_runs_from_the_start(gap_drive, model):
    rec = gap_drive
    cfg = load_config(overrides={"filter": {"model": model}})
    imu = clean_imu(rec, calibration_for(rec, None), cfg)
    aided = run_forward(rec, cfg, None, imu=imu)
    assert aided.info["imu_gaps_inflated"] == 1
    patterns = _patterns(rec, aided.t_nav_start_s)
    # the gap at 200 s falls after some patterns' first outage and before others'
    assert min(t for _, t in patterns) < 200.0 < max(t for _, t in patterns)
    results = run_patterns(rec, cfg, None, patterns, imu=imu)
    _assert_same_result(results[0], aided)
    for (mask, _), res in zip(patterns, results[1:]):
        _assert_same_result(res, run_forward(rec, cfg, None, gnss_mask=mask, imu=imu))


@pytest.fixture(scope="module")
def demo_short(drive_factory):
    rec = drive_factory("demo", duration_s=660.0, align_s=120.0, imu_rate_hz=100.0, seed=11)
    cfg = load_config()
    cal = calibration_for(rec, None)
    imu = clean_imu(rec, cal, cfg)
    fwd = run_forward(rec, cfg, cal, imu=imu)
    return rec, cfg, cal, imu, fwd


def _linear_systems(sg, linearizer, values):
    from bins500_graph.smoother.solver import KeyLayout, whitened_system

    layout = KeyLayout.from_values(values)
    A0, b0 = whitened_system(sg.graph, values, layout)
    A1, b1 = linearizer.system(values, layout)
    return (A0.T @ A0).toarray(), A0.T @ b0, b0 @ b0, (A1.T @ A1).toarray(), A1.T @ b1, b1 @ b1


@pytest.mark.parametrize("kernel,states", [("huber", "scale_misalign"), ("cauchy", "scale"), ("none", "none")])
def test_batched_linearisation_is_gtsams(demo_short, kernel, states):
    from bins500_graph.smoother.batch import BatchedLinearizer
    from bins500_graph.smoother.graph import build_graph
    from bins500_graph.smoother.initial import forward_initial

    rec, _, cal, imu, fwd = demo_short
    # a low robust threshold so that the kernels reweight many GNSS factors at the forward solution
    cfg = load_config(overrides={"smoother": {"gnss": {"robust_kernel": kernel, "robust_threshold": 0.5},
                                              "calibration_states": states}})
    sg = build_graph(rec, imu, forward_initial(fwd), SmootherSettings.from_config(cfg), cal)
    lin = BatchedLinearizer(sg.graph, sg.keepalive, sg.batch)
    assert len(sg.batch.positions) > 0.5 * sg.graph.size()  # most factors go the vectorised way
    H0, g0, bb0, H1, g1, bb1 = _linear_systems(sg, lin, sg.values)
    # relative to the largest entry: the sums run in another order (1e-16 relative each)
    assert np.max(np.abs(H1 - H0)) <= 1e-12 * np.max(np.abs(H0))
    assert np.max(np.abs(g1 - g0)) <= 1e-12 * np.max(np.abs(g0))
    assert bb1 == pytest.approx(bb0, rel=1e-12)
    assert lin.error(sg.values) == pytest.approx(sg.graph.error(sg.values), rel=1e-12)
    # the residual tables the result reports: as gtsam's unwhitenedError whitened by the base noise
    e_gt = np.array([np.asarray(sg.keepalive[p].noiseModel().noise().whiten(
        sg.keepalive[p].unwhitenedError(sg.values)) if kernel != "none" else sg.keepalive[p].noiseModel().whiten(
        sg.keepalive[p].unwhitenedError(sg.values))) for p, t in enumerate(sg.factor_types) if t == "gnss_position"])
    np.testing.assert_allclose(lin.whitened_residuals(sg.values)["gnss_position"], e_gt, rtol=1e-12, atol=1e-12)


def test_masked_linearizer_is_the_graph_built_with_the_mask(demo_short):
    from bins500_graph.smoother.batch import BatchedLinearizer
    from bins500_graph.smoother.graph import build_graph
    from bins500_graph.smoother.initial import forward_initial

    rec, cfg, cal, imu, fwd = demo_short
    st = SmootherSettings.from_config(cfg)
    init = forward_initial(fwd)
    mask, _ = _patterns(rec, fwd.t_nav_start_s)[1]
    full = build_graph(rec, imu, init, st, cal)
    masked = build_graph(rec, imu, init, st, cal, gnss_mask=mask)
    assert masked.graph.size() < full.graph.size()
    lin = BatchedLinearizer(full.graph, full.keepalive, full.batch).masked(mask)
    H0, g0, bb0, H1, g1, bb1 = _linear_systems(masked, lin, masked.values)
    assert np.max(np.abs(H1 - H0)) <= 1e-12 * np.max(np.abs(H0))
    assert np.max(np.abs(g1 - g0)) <= 1e-12 * np.max(np.abs(g0))
    assert lin.error(masked.values) == pytest.approx(masked.graph.error(masked.values), rel=1e-12)


def test_masked_solve_from_the_aided_solution_reaches_the_masked_minimum(demo_short):
    """The resolver's solution against the graph rebuilt with the mask and solved from the masked forward
    run: the same minimum up to where the build reads the initial values (gravitation at the initial
    mid-points, the epoch snapped by the initial velocity).  Measured here: 0.2 mm horizontally at most
    inside the outages and 0.5 mm over the drive, the positions' own sigma being 2-15 cm."""
    from bins500_graph.base.earth import radii
    from bins500_graph.smoother import smooth, smooth_with_resolver
    from bins500_graph.smoother.initial import forward_initial

    rec, cfg, cal, imu, fwd = demo_short
    mask, _ = _patterns(rec, fwd.t_nav_start_s)[1]
    _, resolver = smooth_with_resolver(rec, imu, forward_initial(fwd), cfg, cal)
    new = resolver.solve(mask)
    assert new.solver["ok"] and 1 <= new.solver["iterations"] <= 6, new.solver
    old = smooth(rec, imu, forward_initial(run_forward(rec, cfg, cal, gnss_mask=mask, imu=imu)), cfg, cal,
                 gnss_mask=mask)
    a, b = new.trajectory, old.trajectory
    assert np.array_equal(a.index.to_numpy(), b.index.to_numpy())
    R_n, R_e = radii(a["lat"].to_numpy())
    dn = (a["lat"].to_numpy() - b["lat"].to_numpy()) * R_n
    de = (a["lon"].to_numpy() - b["lon"].to_numpy()) * R_e * np.cos(a["lat"].to_numpy())
    # 5 mm: 10x the measured 0.5 mm, far below the 2-15 cm sigma of the positions
    assert np.max(np.hypot(dn, de)) < 5e-3


def test_parallel_protocol_equals_sequential(demo_short):
    from bins500_graph.evaluation.parallel import can_fork
    from bins500_graph.evaluation.protocol import evaluate

    rec, cfg, cal, imu, _ = demo_short
    if not can_fork():
        pytest.skip("no fork start method here: the protocol runs sequentially")
    one = evaluate(rec, cfg, cal, outage_s=30.0, period_s=90.0, smoothed=True, imu=imu, workers=1)
    two = evaluate(rec, cfg, cal, outage_s=30.0, period_s=90.0, smoothed=True, imu=imu, workers=2)
    assert one["workers"] == 1 and two["workers"] == 2
    d1, d2 = one["details"]["30"], two["details"]["30"]
    assert d1["windows"] == d2["windows"] and len(d1["windows"]) >= 9
    assert d1["max_h_error_m"] == d2["max_h_error_m"]
    assert d1["smoothed"]["max_h_error_m"] == d2["smoothed"]["max_h_error_m"]
    assert one["forward"] == two["forward"] and one["smoothed"] == two["smoothed"]
    assert set(two["timing_s"]) >= {"prefilter", "forward", "smoother", "forward_aided", "forward_patterns",
                                    "smoother_aided", "smoother_patterns", "patterns_wall"}


def test_posterior_from_the_smoothers_marginals_equals_the_rebuilt_graphs(demo_short):
    from bins500_graph.calibration.posterior import joint_posterior
    from bins500_graph.smoother import smooth
    from bins500_graph.smoother.initial import forward_initial

    rec, cfg, cal, imu, fwd = demo_short
    sm = smooth(rec, imu, forward_initial(fwd), cfg, cal)
    st = SmootherSettings.from_config(cfg)
    n1, c1 = joint_posterior(rec, imu, sm, st, cal)
    n2, c2 = joint_posterior(rec, imu, sm, st, cal, rebuild=True)
    assert n1 == n2 and len(n1) == 6 + len(sm.calibration)
    sd1, sd2 = np.sqrt(np.diag(c1)), np.sqrt(np.diag(c2))
    # the rebuilt graph reads the smoothed (not the forward) trajectory where the build reads initial
    # values: measured 3e-6 relative on the sigmas and correlations
    np.testing.assert_allclose(sd1, sd2, rtol=1e-4)
    np.testing.assert_allclose(c1 / np.outer(sd1, sd1), c2 / np.outer(sd2, sd2), atol=1e-4)
    np.testing.assert_allclose(np.sqrt(np.diag(c1))[6:] / sm.calibration["sd"].to_numpy(), 1.0, rtol=1e-12)


def test_first_keyframe_block_from_the_smoothers_marginals_equals_the_rebuilt_graphs(demo_short):
    """calibrate takes both blocks (mid-drive and first keyframe) from the smoother; the rebuild is the check."""
    from bins500_graph.calibration.posterior import posterior_blocks, smoother_blocks
    from bins500_graph.smoother import smooth
    from bins500_graph.smoother.initial import forward_initial

    rec, cfg, cal, imu, fwd = demo_short
    sm = smooth(rec, imu, forward_initial(fwd), cfg, cal)
    st = SmootherSettings.from_config(cfg)
    n1, own = smoother_blocks(sm, st)
    n2, rebuilt = posterior_blocks(rec, imu, sm, st, cal)
    assert n1 == n2
    for label in ("mid", "first"):
        c1, c2 = own[label], rebuilt[label]
        sd1, sd2 = np.sqrt(np.diag(c1)), np.sqrt(np.diag(c2))
        # same tolerance as the mid-drive check above (measured 3e-6 there)
        np.testing.assert_allclose(sd1, sd2, rtol=1e-4)
        np.testing.assert_allclose(c1 / np.outer(sd1, sd1), c2 / np.outer(sd2, sd2), atol=1e-4)
    assert not np.array_equal(own["first"], own["mid"])  # two keyframes (near-equal on a short drive)
    import dataclasses

    assert smoother_blocks(dataclasses.replace(sm, bias_calibration_covariance_first=None), st) is None


def test_batched_land_factors_are_gtsams(drive_factory):
    """The non-holonomic and odometer factors through the compiled family against gtsam's linearisation of
    the same CustomFactors (a land drive with a wheel-speed table: both kinds present)."""
    from bins500_graph.smoother.batch import BatchedLinearizer
    from bins500_graph.smoother.graph import build_graph
    from bins500_graph.smoother.initial import forward_initial

    rec = drive_factory("demo", duration_s=420.0, align_s=120.0, imu_rate_hz=100.0, seed=2, odometer=True)
    cfg = load_config()
    cal = calibration_for(rec, None)
    imu = clean_imu(rec, cal, cfg)
    fwd = run_forward(rec, cfg, cal, imu=imu)
    sg = build_graph(rec, imu, forward_initial(fwd), SmootherSettings.from_config(cfg), cal)
    lin = BatchedLinearizer(sg.graph, sg.keepalive, sg.batch)
    n_kind = {k: sum(t == k for t in sg.factor_types) for k in ("nhc", "odometer")}
    assert n_kind["nhc"] > 100 and n_kind["odometer"] > 100
    assert {k: len(v.kf) for k, v in lin.land.items()} == n_kind  # every one batched, none left to gtsam
    assert not set(sg.factor_types[p] for p in lin.rest_positions) & {"nhc", "odometer"}
    # away from the solution (positions and velocities perturbed) so that the Huber kernel reweights some
    values = gtsam.Values(sg.values)
    rng = np.random.default_rng(5)
    for k in range(lin.N):
        values.update(3 * k + 1, values.atVector(3 * k + 1) + rng.normal(0.0, 0.3, 3))
    H0, g0, bb0, H1, g1, bb1 = _linear_systems(sg, lin, values)
    assert np.max(np.abs(H1 - H0)) <= 1e-12 * np.max(np.abs(H0))
    assert np.max(np.abs(g1 - g0)) <= 1e-12 * np.max(np.abs(g0))
    assert bb1 == pytest.approx(bb0, rel=1e-12)
    assert lin.error(values) == pytest.approx(sg.graph.error(values), rel=1e-12)
    for kind in ("nhc", "odometer"):
        e_gt = np.array([np.asarray(sg.keepalive[p].noiseModel().noise().whiten(sg.keepalive[p].unwhitenedError(values)))
                         for p, t in enumerate(sg.factor_types) if t == kind])
        e_b = lin.whitened_residuals(values)[kind]
        np.testing.assert_allclose(e_b, e_gt, rtol=1e-12, atol=1e-12)
        assert np.mean(np.linalg.norm(e_b, axis=1) > lin.land_threshold) > 0.05  # the kernel reweights some


def test_keyframe_integrals_computed_beforehand_are_the_graphs_own(demo_short):
    """``calibrate`` preintegrates in a thread beside the forward filter (smoother.graph.keyframe_integrals):
    the graph built with them is the graph built without (the same IMU factors to the bit), and integrals of
    other keyframes (another interval) or of other settings (another noise) are not used."""
    from bins500_graph.smoother.graph import build_graph, keyframe_integrals
    from bins500_graph.smoother.initial import forward_initial

    rec, cfg, cal, imu, fwd = demo_short
    st = SmootherSettings.from_config(cfg)
    init = forward_initial(fwd)
    own = build_graph(rec, imu, init, st, cal)
    ki = keyframe_integrals(rec, imu, st)
    given = build_graph(rec, imu, init, st, cal, integrals=ki)
    other = keyframe_integrals(rec, imu, dataclasses.replace(st, keyframe_interval_s=2.0 * st.keyframe_interval_s))
    assert len(other.kf_idx) < len(ki.kf_idx)
    fallback = build_graph(rec, imu, init, st, cal, integrals=other)
    noisier = dataclasses.replace(st, noise=dataclasses.replace(st.noise, gyro_arw_rad_rts=3.0 * st.noise.gyro_arw_rad_rts))
    assert keyframe_integrals(rec, imu, noisier).inputs != ki.inputs  # another noise: not this graph's integrals
    refused = build_graph(rec, imu, init, st, cal, integrals=keyframe_integrals(rec, imu, noisier))
    for sg in (given, fallback, refused):
        assert sg.graph.size() == own.graph.size()
        assert sg.graph.error(sg.values) == own.graph.error(own.values)
    imu_factors = [p for p, t in enumerate(own.factor_types) if t == "imu"]
    for p in imu_factors[:: max(1, len(imu_factors) // 20)]:
        np.testing.assert_array_equal(given.keepalive[p].unwhitenedError(given.values),
                                      own.keepalive[p].unwhitenedError(own.values))
