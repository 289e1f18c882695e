"""Never a silent NaN (issue 16, item 5): missing GNSS sigmas at the filter, non-finite measurements,
a forward state that becomes non-finite, a filter locked out of its aiding by its own gate, a smoother
system that is not positive definite.  Each case gives a finite, flagged solution or a one-line error
with a non-zero exit code (``docs/reliability.md``, "Alignment at any speed and divergence protection").
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bins500_graph.base.tables import FIX_DGNSS, FIX_RTK_FIXED, FIX_SINGLE
from bins500_graph.config.filter import FilterSettings
from bins500_graph.filter.ekf import RobustUpdater
from bins500_graph.filter.inputs import default_sigmas, gnss_inputs
from bins500_graph.io.importers.gnss import GNSS_SIGMA_DEFAULTS

SD_COLUMNS = ("sd_n", "sd_e", "sd_d", "sd_vel_n", "sd_vel_e", "sd_vel_d")


def without_sigmas(rec, rows=slice(None)):
    """A copy of ``rec`` whose GNSS sigma columns are NaN in ``rows``."""
    g = rec.gnss.copy()
    for c in SD_COLUMNS:
        values = g[c].to_numpy(float).copy()
        values[rows] = np.nan
        g[c] = values
    return dataclasses.replace(rec, gnss=g)


def test_missing_gnss_sigmas_take_the_importers_defaults_by_fix_type(drive_factory):
    rec = drive_factory("figure8", duration_s=240.0, align_s=60.0, imu_rate_hz=100.0, seed=3)
    g = without_sigmas(rec, slice(0, 20)).gnss.copy()
    fix = g["fix"].to_numpy().copy()
    fix[:5], fix[5:10] = FIX_SINGLE, FIX_RTK_FIXED  # the rest: the simulator's dgnss
    g["fix"] = fix.astype(np.int8)
    g.iloc[3, g.columns.get_loc("sd_e")] = -1.0  # non-positive counts as missing
    gs = FilterSettings.from_config(None).gnss
    inp = gnss_inputs(g, None, gs)
    assert np.all(np.isfinite(inp.sd_pos_n)) and np.all(np.isfinite(inp.sd_vel_n))
    for code, rows in ((FIX_SINGLE, slice(0, 5)), (FIX_RTK_FIXED, slice(5, 10)), (FIX_DGNSS, slice(10, 20))):
        h, v, vh, vv = GNSS_SIGMA_DEFAULTS[code]
        np.testing.assert_array_equal(inp.sd_pos_n[rows], np.tile([h, h, v], (rows.stop - rows.start, 1)))
        np.testing.assert_array_equal(inp.sd_vel_n[rows], np.tile([vh, vh, vv], (rows.stop - rows.start, 1)))
    # rows with their own sigmas keep them
    np.testing.assert_array_equal(inp.sd_pos_n[20:], g[["sd_n", "sd_e", "sd_d"]].to_numpy()[20:])
    assert inp.sigma_defaults["position"] == 20 and inp.sigma_defaults["velocity"] == 20
    # an unknown code takes the single-point figures; the configured velocity default wins over the table
    np.testing.assert_array_equal(default_sigmas(np.array([7]), velocity=False)[0],
                                  [GNSS_SIGMA_DEFAULTS[FIX_SINGLE][0]] * 2 + [GNSS_SIGMA_DEFAULTS[FIX_SINGLE][1]])
    inp2 = gnss_inputs(g, None, dataclasses.replace(gs, vel_sd_default_mps=0.07))
    assert np.all(inp2.sd_vel_n[:20] == 0.07)


def test_a_non_finite_measurement_is_rejected_not_absorbed():
    n = 4
    P = np.eye(n)
    upd = RobustUpdater(0.999, 0.999999, np.full(n, 1e-12), np.full(n, 1e6))
    H = np.eye(2, n)
    for z, R in ((np.array([np.nan, 0.0]), np.eye(2)), (np.zeros(2), np.diag([np.nan, 1.0]))):
        out = upd.update(P, z, H, R, "gnss_pos")
        assert out.status == "rejected" and out.dx is None and np.isnan(out.nis)
        np.testing.assert_array_equal(P, np.eye(n))


def test_forward_filter_without_gnss_sigmas_is_finite_and_flagged(drive_factory):
    from bins500_graph.filter.forward import run_forward

    rec = without_sigmas(drive_factory("figure8", duration_s=240.0, align_s=60.0, imu_rate_hz=100.0, seed=3))
    res = run_forward(rec, {"filter": {"state_set": "nav15"}})
    nav = res.trajectory[["lat", "lon", "h", "vel_n", "vel_e", "vel_d", "heading"]].to_numpy()
    assert np.all(np.isfinite(nav))
    assert res.info["gnss_sigma_defaults"]["position"] == len(rec.gnss)
    flag = res.flags[res.flags["kind"] == "gnss_sigma_default"]
    assert len(flag) == 1 and flag["severity"].iloc[0] == "repair" and flag["source"].iloc[0] == "gnss"
    # the defaults are the dgnss ones (0.7 m) for a 0.5 m receiver: the filter stays close to truth
    from bins500_graph.evaluation.metrics import navigation_errors

    err = navigation_errors(res.trajectory, rec.truth)
    assert err.loc[err.index > res.t_nav_start_s + 30.0, "pos_h"].max() < 3.0


# ------------------------------------------------------------------------------------------------
# smoother: a system that is not positive definite


def _singular_chain(rng, N=6, bad=3):
    """A chain information matrix whose keyframes ``bad`` and 1 each have a state no factor touches (a zero
    row and column: an unconstrained state)."""
    from bins500_graph.smoother.covariance import BLOCK

    n = BLOCK * N
    rows = []
    for k in range(N):
        A = np.zeros((40, n))
        A[:, BLOCK * k:BLOCK * (k + 1)] = rng.standard_normal((40, BLOCK))
        if k + 1 < N:
            A[:, BLOCK * (k + 1):BLOCK * (k + 2)] = rng.standard_normal((40, BLOCK))
        rows.append(A)
    J = np.vstack(rows)
    J[:, BLOCK * bad + 4] = 0.0
    J[:, BLOCK * 1 + 2] = 0.0
    return J


def test_chain_system_not_positive_definite_is_regularised_and_listed():
    import scipy.sparse as sp

    from bins500_graph.base.errors import Bins500Error
    from bins500_graph.smoother.covariance import BLOCK, REG_MAX, ChainArrowSystem

    J = _singular_chain(np.random.default_rng(7))
    N = 6
    system = ChainArrowSystem(None, N, 0, jacobian=sp.csr_matrix(J))
    with pytest.raises(Bins500Error, match="not positive definite at keyframe"):
        system.factor(0.0)
    marg = ChainArrowSystem(None, N, 0, jacobian=sp.csr_matrix(J)).marginals(regularise=True)
    assert set(marg.regularised) == {1, 3}
    assert all(0.0 < v <= REG_MAX for v in marg.regularised.values())
    assert np.all(np.isfinite(marg.keyframe))
    # independent: the dense inverse of the scaled system with the listed priors added
    H = J.T @ J
    diag = np.diag(H).copy()
    diag[diag <= 0] = 1.0
    d = 1.0 / np.sqrt(diag)
    Hs = d[:, None] * H * d[None, :]
    for k, delta in marg.regularised.items():
        Hs[BLOCK * k:BLOCK * (k + 1), BLOCK * k:BLOCK * (k + 1)] += delta * np.eye(BLOCK)
    Hinv = d[:, None] * np.linalg.inv(Hs) * d[None, :]
    for k in range(N):
        blk = Hinv[BLOCK * k:BLOCK * (k + 1), BLOCK * k:BLOCK * (k + 1)]
        np.testing.assert_allclose(marg.keyframe[k], blk, rtol=1e-5, atol=1e-8 * np.abs(blk).max())
    # a positive definite system takes no prior
    J_ok = J.copy()
    for col in (BLOCK * 3 + 4, BLOCK * 1 + 2):
        k = col // BLOCK  # rows of the factor between keyframes k and k + 1
        J_ok[40 * k:40 * (k + 1), col] = np.random.default_rng(col).standard_normal(40)
    assert ChainArrowSystem(None, N, 0, jacobian=sp.csr_matrix(J_ok)).marginals(regularise=True).regularised == {}


def _singular_smoothing(drive_factory):
    """``(rec, smoothed)``: a 200 s straight drive smoothed from truth without GNSS, standstill factors or
    known position, its gauge priors 1e12 m: an information matrix singular to rounding."""
    pytest.importorskip("gtsam")
    from bins500_graph.calibration.file import calibration_from_dict
    from bins500_graph.prefilter.stage import clean_imu
    from bins500_graph.smoother import smooth

    rec = drive_factory("straight", duration_s=200.0, align_s=60.0, imu_rate_hz=100.0, gnss_rate_hz=1.0, seed=2)
    fac = calibration_from_dict(rec.meta.factory_calibration)
    cfg = {"calibration_states": "none", "gnss": {"use_position": False, "use_velocity": False},
           "alignment": {"zero_velocity": False, "zero_rotation": False, "known_position": False},
           "prior": {"initial_pos_sd_m": 1e12, "initial_vel_sd_mps": 1e12, "initial_att_sd_deg": 1e6}}
    return rec, smooth(rec, clean_imu(rec, fac, None), rec.truth, cfg, fac)


def test_smoother_on_a_singular_system_is_finite_and_flagged(drive_factory):
    """No GNSS, no standstill factors and gauge priors of 1e12 m: the position's only information is a
    prior 24 orders of magnitude below the IMU chain's, and the recursion's pivot at the last keyframe
    rounds to zero (before: "information matrix is not positive definite at keyframe 200", no result)."""
    rec, res = _singular_smoothing(drive_factory)
    assert res.info["solver"]["ok"] and res.info["solver"]["regularised"]
    assert np.all(np.isfinite(res.trajectory.to_numpy()))
    flags = res.flags[(res.flags["source"] == "smoother") & (res.flags["kind"] == "covariance_regularised")]
    assert len(flags) == len(res.info["solver"]["regularised"])
    assert set(flags["severity"]) == {"degraded"}
    # started from truth with no aiding: the smoothed path stays on it (the regularisation touches the
    # marginals only, not the solution)
    from bins500_graph.evaluation.metrics import navigation_errors

    err = navigation_errors(res.trajectory, rec.truth)
    assert err["pos_h"].max() < 5.0  # 200 s of free inertial at the simulator's noise; measured < 1 m


def test_smoother_keeps_its_solution_when_no_prior_mends_the_covariance(drive_factory, monkeypatch):
    """The same singular system with the regularising prior capped far below what it needs (a real drive,
    the rtklib one after its velocity-lag repair, needed 1 on a keyframe and 100 on the calibration block of
    the scaled system): the smoothed solution is kept with NaN sigmas and a ``covariance_failed`` flag
    instead of the run failing."""
    pytest.importorskip("gtsam")
    from bins500_graph.evaluation.metrics import navigation_errors
    from bins500_graph.smoother import covariance

    monkeypatch.setattr(covariance, "REG_MAX", 1e-30)
    rec, res = _singular_smoothing(drive_factory)
    assert res.info["solver"]["ok"] and "not positive definite" in res.info["solver"]["covariance_error"]
    nav = res.trajectory[["lat", "lon", "h", "vel_n", "vel_e", "vel_d", "roll", "pitch", "heading"]]
    assert np.all(np.isfinite(nav.to_numpy()))
    assert np.all(np.isnan(res.trajectory["sd_pos_n"].to_numpy()))
    assert res.bias_calibration_covariance is None
    flags = res.flags[(res.flags["source"] == "smoother") & (res.flags["kind"] == "covariance_failed")]
    assert len(flags) == 1 and set(flags["severity"]) == {"degraded"}
    assert navigation_errors(res.trajectory, rec.truth)["pos_h"].max() < 5.0  # the solution itself unchanged
