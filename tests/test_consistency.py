"""Forward-filter and smoother consistency on the demo drive as users run it (issue 17 item 4, reduced size).

Default configuration (the datasheet figures), own static alignment (no truth start), the smoother
initialised from that forward run, and every seed a new simulated unit drawn around the datasheet (neither
is ever told the unit's values).  The full size is ``bench/bench_nees.py`` (docs/benchmarks.md).

Band: at a fixed epoch the NEES of a consistent estimator is chi-square with 9 dof; the mean over ``N``
independent runs of NEES/9 is ``chi2(9 N) / (9 N)``, 95 % band ``[chi2.ppf(0.025, 9 N), chi2.ppf(0.975,
9 N)] / (9 N)``.  The test statistic averages that Monte-Carlo mean over ``K`` epochs of the same runs; its
variance is at most one epoch's (the epochs of a run are positively correlated), so the one-epoch band is a
conservative 95 % band for it.  The smoother's NEES uses its full 9x9 navigation covariance per keyframe
(``SmoothedResult.nav_covariance``, cross terms included), at the keyframe nearest each epoch.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from bins500_graph.config import load_config
from bins500_graph.evaluation.metrics import navigation_errors, nees_per_dof, trajectory_nees_per_dof
from bins500_graph.filter.forward import run_forward
from bins500_graph.prefilter.stage import clean_imu
from bins500_graph.sim.simulate import simulate
from bins500_graph.smoother import smooth
from bins500_graph.smoother.initial import forward_initial

SEEDS = tuple(range(300, 306))
EPOCHS_S = (450.0, 600.0, 750.0, 890.0)  # after the 300 s standstill (alignment)


def _at(t, values, epochs):
    return [values[np.argmin(np.abs(t - te))] for te in epochs]


@pytest.fixture(scope="module")
def monte_carlo():
    """Per seed: the forward NEES/dof and the smoothed NEES/dof at EPOCHS_S (default configuration)."""
    fwd_rows, sm_rows = [], []
    for seed in SEEDS:
        rec = simulate("demo", duration_s=900.0, align_s=300.0, imu_rate_hz=100.0, seed=seed)
        cfg = load_config()
        imu = clean_imu(rec, None, cfg)
        res = run_forward(rec, cfg, imu=imu)  # the default configuration, static alignment
        assert res.t_nav_start_s <= 300.0
        nees = nees_per_dof(res, rec.truth)
        fwd_rows.append(_at(res.epochs.index.to_numpy(float)[:len(nees)], nees, EPOCHS_S))
        sm = smooth(rec, imu, forward_initial(res), cfg)
        assert sm.info["solver"]["ok"]
        nees = trajectory_nees_per_dof(sm.trajectory, sm.nav_covariance, rec.truth)
        sm_rows.append(_at(navigation_errors(sm.trajectory, rec.truth).index.to_numpy(float), nees, EPOCHS_S))
    return np.array(fwd_rows), np.array(sm_rows)


def _check_band(per_epoch, what):
    n = len(per_epoch)
    lo, hi = chi2.ppf(0.025, 9 * n) / (9 * n), chi2.ppf(0.975, 9 * n) / (9 * n)
    means = np.mean(per_epoch, axis=0)
    stat = float(np.mean(means))
    print(f"{what}: MC mean NEES/dof per epoch {np.round(means, 3)}, averaged {stat:.3f}, 95 % band [{lo:.3f}, {hi:.3f}]")
    assert lo <= stat <= hi, (what, stat, lo, hi, means)


@pytest.mark.xdist_group("nees_mc")
def test_forward_monte_carlo_nees_inside_the_95_percent_band_default_configuration(monte_carlo):
    _check_band(monte_carlo[0], "forward")


@pytest.mark.xdist_group("nees_mc")
def test_smoother_monte_carlo_nees_inside_the_95_percent_band_default_configuration(monte_carlo):
    """Measured 1.19 (band [0.659, 1.411]) with the default smoother.bias_model filter; with the former
    default near_constant 1.59 (vertical velocity z RMS 2.0: the smoother was told the biases do not move
    while the unit's wander)."""
    _check_band(monte_carlo[1], "smoother")
