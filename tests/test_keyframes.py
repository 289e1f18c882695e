"""Keyframe placement of the smoother (smoother.graph._keyframe_indices): the regular grid, every GNSS epoch,
and no IMU factor over a sliver of the interval next to a GNSS-epoch keyframe."""

import numpy as np

from bins500_graph.smoother.graph import MIN_KEYFRAME_GAP, _keyframe_indices


def test_gnss_epochs_are_keyframes_and_no_sliver_next_to_them():
    rng = np.random.default_rng(4)
    boundaries = np.arange(0.0, 60.0 + 5e-4, 0.001)  # 1 kHz IMU sample boundaries
    interval = 0.2
    # 4 Hz fixes offset from the grid by a drifting amount (a receiver clock against the IMU's): some fall
    # a few ms from a grid point
    t_gnss = np.arange(0.3, 59.7, 0.25) + 0.0101 + rng.uniform(-0.004, 0.004, 238)
    idx = _keyframe_indices(boundaries, interval, t_gnss)
    t_kf = boundaries[idx]
    assert np.all(np.diff(idx) > 0) and idx[0] == 0 and idx[-1] == len(boundaries) - 1
    # every fix has its own keyframe within half an IMU sample
    j = np.searchsorted(t_kf, t_gnss)
    near = np.minimum(np.abs(t_kf[np.clip(j, 0, len(t_kf) - 1)] - t_gnss),
                      np.abs(t_kf[np.clip(j - 1, 0, None)] - t_gnss))
    assert near.max() <= 0.0005 + 1e-12
    # no two keyframes closer than the gap, except where both are fixes (0.25 s apart here) or the start
    is_fix = np.isin(idx, np.searchsorted(boundaries, t_gnss) - 1) | np.isin(idx, np.searchsorted(boundaries, t_gnss))
    gaps = np.diff(t_kf)
    short = gaps < MIN_KEYFRAME_GAP * interval - 1e-9
    assert not np.any(short[1:] & ~(is_fix[1:-1] & is_fix[2:]))
    # the grid is kept where no fix is near: a gap grows by at most the left-out sliver, or is one between
    # two fixes
    assert gaps.max() <= max((1.0 + MIN_KEYFRAME_GAP) * interval, np.diff(t_gnss).max()) + 1e-3
    # without fixes: exactly the regular grid
    np.testing.assert_array_equal(_keyframe_indices(boundaries, interval, np.zeros(0)), np.arange(0, 60001, 200))
