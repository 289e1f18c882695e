"""Forward-filter consistency on the demo drive as users run it (issue 17 item 4, reduced size).

Default configuration (the datasheet figures), own static alignment (no truth start), and every seed a
new simulated unit drawn around the datasheet (the filter is never told the unit's values).  The full
size is ``bench/bench_nees.py`` (docs/benchmarks.md).

Band: at a fixed epoch the NEES of a consistent filter is chi-square with 9 dof; the mean over ``N``
independent runs of NEES/9 is ``chi2(9 N) / (9 N)``, 95 % band ``[chi2.ppf(0.025, 9 N), chi2.ppf(0.975,
9 N)] / (9 N)``.  The test statistic averages that Monte-Carlo mean over ``K`` epochs of the same runs; its
variance is at most one epoch's (the epochs of a run are positively correlated), so the one-epoch band is a
conservative 95 % band for it.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from bins500_graph.evaluation.metrics import nees_per_dof
from bins500_graph.filter.forward import run_forward
from bins500_graph.sim.simulate import simulate

SEEDS = tuple(range(300, 306))
EPOCHS_S = (450.0, 600.0, 750.0, 890.0)  # after the 300 s standstill (alignment)


@pytest.mark.xdist_group("nees_mc")
def test_forward_monte_carlo_nees_inside_the_95_percent_band_default_configuration():
    per_epoch = []
    for seed in SEEDS:
        rec = simulate("demo", duration_s=900.0, align_s=300.0, imu_rate_hz=100.0, seed=seed)
        res = run_forward(rec, None)  # the default configuration, static alignment
        assert res.t_nav_start_s <= 300.0
        nees = nees_per_dof(res, rec.truth)
        t = res.epochs.index.to_numpy(float)[:len(nees)]
        per_epoch.append([nees[np.argmin(np.abs(t - te))] for te in EPOCHS_S])
    n = len(SEEDS)
    lo, hi = chi2.ppf(0.025, 9 * n) / (9 * n), chi2.ppf(0.975, 9 * n) / (9 * n)
    means = np.mean(per_epoch, axis=0)
    stat = float(np.mean(means))
    print(f"MC mean NEES/dof per epoch {np.round(means, 3)}, averaged {stat:.3f}, 95 % band [{lo:.3f}, {hi:.3f}]")
    assert lo <= stat <= hi, (stat, lo, hi, means)
