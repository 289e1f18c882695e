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
