"""The compiled numeric cores of the forward filter's update path against the numpy code they replace
(a second implementation): the gated Joseph update (``filter.ekf_kernels``), the phi model's injection and
rotation matrix (``filter.phi.kernels``), the compensation injection (``filter.sensors``)."""

from __future__ import annotations

import numpy as np
import pytest

from bins500_graph.filter.ekf import RobustUpdater


def _case(rng, n=33, m=3, scale_z=1.0):
    A = rng.normal(size=(n, n)) * np.logspace(-6, 2, n)
    P = A @ A.T
    H = np.zeros((m, n))
    H[:, :3] = np.eye(3)[:m]
    H[:, 6:9] = rng.normal(size=(m, 3))
    H[:, 9:12] = rng.normal(size=(m, 3)) * 1e-3
    R = np.diag(rng.uniform(0.1, 2.0, m))
    S = H @ P @ H.T + R
    z = np.linalg.cholesky(S) @ rng.normal(size=m) * scale_z
    return P, z, H, R


def _updaters(n):
    var_min = np.full(n, 1e-14)
    var_max = np.full(n, np.inf)
    var_max[:3] = 50.0 ** 2  # the position bound: some cases clamp
    return (RobustUpdater(0.99, 0.99999, var_min, var_max, 2), RobustUpdater(0.99, 0.99999, var_min, var_max, 2))


def _same(a, b):
    assert (a.status, a.dof) == (b.status, b.dof)
    for x, y in ((a.nis, b.nis), (a.inflation, b.inflation), (a.ln_det, b.ln_det)):
        assert x == y or (np.isnan(x) and np.isnan(y))
    np.testing.assert_array_equal(a.S_diag, b.S_diag)
    if b.dx is None:
        assert a.dx is None and a.gain is None
    else:
        np.testing.assert_array_equal(a.dx, b.dx)
        np.testing.assert_array_equal(a.gain, b.gain)
        assert a.gain.shape == b.gain.shape and a.gain.flags.f_contiguous == b.gain.flags.f_contiguous


@pytest.mark.parametrize("robust", [True, False])
def test_gated_joseph_repeats_the_numpy_reference(robust):
    """Accepted, inflated, rejected and (after max_rej rejections) forced updates, 2 and 3 rows, some with the
    diagonal clamp active: the same outcome and covariance as the numpy reference, to the bit."""
    rng = np.random.default_rng(18)
    statuses = set()
    fast, ref = _updaters(33)
    for trial in range(120):
        m = 2 + trial % 2
        scale_z = (1.0, 3.0, 30.0)[trial % 3]
        P, z, H, R = _case(rng, m=m, scale_z=scale_z)
        P_fast, P_ref = P.copy(), P.copy()
        a = fast.update(P_fast, z, H, R, f"k{m}", robust)
        b = ref.update_reference(P_ref, z, H, R, f"k{m}", robust)
        _same(a, b)
        np.testing.assert_array_equal(P_fast, P_ref)
        statuses.add(a.status)
    assert statuses == ({"accepted", "inflated", "rejected"} if robust else {"accepted"})


def test_gated_joseph_clamps_like_the_reference():
    """A prior far beyond the bounds: the rescaled rows and columns and the floor on a zero variance."""
    rng = np.random.default_rng(3)
    P, z, H, R = _case(rng)
    P[:3, :] *= 1e3
    P[:, :3] *= 1e3
    P[20, :] = P[:, 20] = 0.0
    fast, ref = _updaters(33)
    P_fast, P_ref = P.copy(), P.copy()
    _same(fast.update(P_fast, z, H, R, "x"), ref.update_reference(P_ref, z, H, R, "x"))
    np.testing.assert_array_equal(P_fast, P_ref)
    assert P_fast[20, 20] == 1e-14 and np.max(np.diag(P_fast)[:3]) <= 50.0 ** 2 * (1 + 1e-12)


@pytest.mark.parametrize("bad", ["nan_z", "nan_H", "inf_R", "not_pd"])
def test_what_the_kernel_does_not_handle_goes_through_the_reference(bad):
    rng = np.random.default_rng(5)
    P, z, H, R = _case(rng)
    if bad == "nan_z":
        z[1] = np.nan
    elif bad == "nan_H":
        H[0, 7] = np.nan
    elif bad == "inf_R":
        R[2, 2] = np.inf
    else:
        R = -np.eye(3) * 1e9  # S not positive definite
    fast, ref = _updaters(33)
    P_fast, P_ref = P.copy(), P.copy()
    a = fast.update(P_fast, z, H, R, "x")
    _same(a, ref.update_reference(P_ref, z, H, R, "x"))
    assert a.status == "rejected" and np.isnan(a.nis)
    np.testing.assert_array_equal(P_fast, P)


def test_cholesky_kernel_is_numpys():
    """The compiled lower Cholesky factor is numpy's (LAPACK potrf) to the bit, over scales and sizes 1-3."""
    from bins500_graph.filter.ekf_kernels import cholesky_lower

    rng = np.random.default_rng(7)
    for trial in range(3000):
        m = 1 + trial % 3
        B = rng.normal(size=(m, m)) * 10 ** rng.uniform(-3, 3, (m, 1))
        A = B @ B.T + np.diag(rng.uniform(0.01, 1.0, m))
        ok, L = cholesky_lower(A)
        assert ok
        np.testing.assert_array_equal(L, np.linalg.cholesky(A))
    assert not cholesky_lower(-np.eye(3))[0]


@pytest.mark.parametrize("state_set,aiding", [("full33", ("mount", "odo", "lever")), ("nav15", ()),
                                              ("scale_zmisalign29", ("mount",))])
def test_phi_injection_repeats_the_numpy_reference(state_set, aiding):
    """The compiled closed-loop correction (navigation state and sensor compensation) against the numpy
    one, to the bit; small and large attitude corrections, both quaternion signs."""
    from bins500_graph.filter.phi.model import PhiModel
    from bins500_graph.filter.sensors import Compensation, layout_index
    from bins500_graph.filter.state import layout

    rng = np.random.default_rng(11)
    lay = layout(state_set, aiding)
    models = []
    for _ in range(2):
        m = PhiModel.__new__(PhiModel)
        m.layout, m.index, m.comp = lay, layout_index(lay), Compensation()
        m.nav = np.zeros(10)
        models.append(m)
    fast, ref = models
    nav0 = np.array([0.9, -2.1, 120.0, 10.0, -3.0, 0.2, 0.6, -0.5, 0.4, 0.48])
    nav0[6:10] /= np.linalg.norm(nav0[6:10])
    fast.nav[:], ref.nav[:] = nav0, nav0
    for trial in range(200):
        dx = rng.normal(size=lay.size) * 10 ** rng.uniform(-9, -1, lay.size)
        if trial % 5 == 0:
            dx[lay["att"]] *= 1e-6  # the series branch of rotvec_to_quat
        if trial % 7 == 0:
            dx[lay["att"]] = rng.normal(size=3) * 2.0  # a large rotation: the sign flip
        fast.inject(dx)
        ref.inject_reference(dx)
        np.testing.assert_array_equal(fast.nav, ref.nav)
        np.testing.assert_array_equal(fast.comp.vector(), ref.comp.vector())
    assert fast.comp.odo_scale == ref.comp.odo_scale


def test_rotation_matrix_kernel_is_numpys():
    """``PhiModel.R_nb``'s compiled rotation matrix is ``base.transform.quat_to_R``'s, to the bit (unit and
    non-unit quaternions)."""
    from bins500_graph.base.transform import quat_to_R
    from bins500_graph.filter.phi.kernels import quat_to_R_normalised

    rng = np.random.default_rng(2)
    for i in range(2000):
        q = rng.normal(size=4) * 10 ** rng.uniform(-1, 1)
        if i % 2:
            q /= np.linalg.norm(q)
        np.testing.assert_array_equal(quat_to_R_normalised(q), quat_to_R(q))


def test_gnss_rows_kernels_repeat_the_numpy_reference():
    """The phi model's compiled GNSS position and velocity rows against their numpy reference, to the bit
    (latitudes to 80 deg, longitudes across the date line, lever arms, rates)."""
    from bins500_graph.filter.phi import measurements as ms
    from bins500_graph.filter.phi.model import PhiModel
    from bins500_graph.filter.protocol import GnssPosition, GnssVelocity
    from bins500_graph.filter.state import layout

    rng = np.random.default_rng(4)
    m = PhiModel.__new__(PhiModel)
    m.layout = layout("full33", ("mount",))
    m.n = m.layout.size
    m.t, m.dt, m.k = np.arange(10) * 1e-3, np.full(10, 1e-3), 7
    m.hist_dth = np.zeros((2, 3))
    for trial in range(300):
        q = rng.normal(size=4)
        m.nav = np.concatenate([[rng.uniform(-1.4, 1.4), rng.uniform(-np.pi, np.pi), rng.uniform(-50, 3000)],
                                rng.normal(size=3) * 20, q / np.linalg.norm(q)])
        m.hist_dth[1] = rng.normal(size=3) * 1e-3
        lever = rng.normal(size=3)
        sd = rng.uniform(0.01, 3, 3)
        fix = GnssPosition(m.nav[0] + rng.normal() * 1e-5, m.nav[1] + rng.normal() * 1e-5 + (trial % 2) * 2 * np.pi,
                           m.nav[2] + rng.normal(), sd, m.t[6] + 3e-4, lever)
        vel = GnssVelocity(m.nav[3:6] + rng.normal(size=3) * 0.1, sd, rng.normal(size=3), lever)
        for fast, ref, obs in ((ms.rows_gnss_pos, ms.rows_gnss_pos_reference, fix),
                               (ms.rows_gnss_vel, ms.rows_gnss_vel_reference, vel)):
            a, b = fast(m, obs), ref(m, obs)
            for x, y in ((a.z, b.z), (a.H, b.H), (a.R, b.R), (a.clock_u, b.clock_u)):
                np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("with_u", [True, False])
def test_clock_sensitivity_step_repeats_the_numpy_reference(with_u):
    """The clock diagnostic's compiled step (state sensitivity through the filter's gain, its rows and
    weights) against the numpy one, over a chain of updates, to the bit."""
    from bins500_graph.filter.clock import ClockSensitivity

    rng = np.random.default_rng(9)
    fast, ref = ClockSensitivity(33, 10.0), ClockSensitivity(33, 10.0)
    upd = RobustUpdater(0.99, 0.99999, np.full(33, 1e-14), np.full(33, np.inf))
    for trial in range(60):
        P, z, H, R = _case(rng, m=2 + trial % 2)
        out = upd.update(P, z, H, R, "x", robust=False)
        u = rng.normal(size=len(z)) if with_u else None
        fast.update(H, out, u, 10.0 + trial, z, out.S_diag)
        ref.update_reference(H, out, u, 10.0 + trial, z, out.S_diag)
        np.testing.assert_array_equal(fast.sig, ref.sig)
    assert len(fast.rows) == len(ref.rows) == (60 if with_u else 0)
    for a, b in zip(fast.rows, ref.rows):
        assert a[0] == b[0]
        for x, y in zip(a[1:], b[1:]):
            np.testing.assert_array_equal(x, y)


def test_nonfinite_part_names_the_part():
    from bins500_graph.filter.phi.model import PhiModel
    from bins500_graph.filter.recovery import nonfinite_part
    from bins500_graph.filter.sensors import Compensation

    m = PhiModel.__new__(PhiModel)
    m.nav, m.P, m.comp = np.ones(10), np.eye(33), Compensation()
    assert nonfinite_part(m) is None
    m.comp.E_a[1, 2] = np.inf
    assert nonfinite_part(m) == "sensor compensation"
    m.comp.E_a[1, 2], m.comp.odo_scale = 0.0, np.nan
    assert nonfinite_part(m) == "sensor compensation"
    m.P[3, 30] = np.nan
    assert nonfinite_part(m) == "covariance"
    m.nav[7] = -np.inf
    assert nonfinite_part(m) == "navigation state"


def test_compensation_inverse_is_lapacks_to_a_few_ulps():
    """``Compensation.inverses`` (the adjugate of ``I + E`` in Python floats, filter.sensors.inverse_3x3) against
    numpy's LAPACK inverse, for IMU-sized scale and misalignment errors up to a MEMS unit's 2 % / 1 deg and for a
    badly scaled matrix; a singular ``I + E`` gives non-finite elements, not a silent number."""
    from bins500_graph.filter.sensors import inverse_3x3

    rng = np.random.default_rng(5)
    worst = 0.0
    for scale in (1e-6, 1e-4, 2e-2):
        for _ in range(300):
            E = rng.normal(0.0, scale, (3, 3))
            ref = np.linalg.inv(np.eye(3) + E)
            worst = max(worst, float(np.max(np.abs(inverse_3x3(E) - ref))))
    assert worst <= 8 * np.finfo(float).eps, worst  # elements near 1: a few ulps
    E = np.diag([1e3, -0.5, 2.0]) + 1e-3
    np.testing.assert_allclose(inverse_3x3(E), np.linalg.inv(np.eye(3) + E), rtol=1e-12, atol=1e-15)
    assert not np.all(np.isfinite(inverse_3x3(-np.eye(3))))


def test_clock_sensitivity_propagation_is_the_third_order_series():
    """``ClockSensitivity.propagate`` (Horner, thin products) is ``(I + A + A^2/2 + A^3/6) sig`` with ``A = F dt``."""
    from bins500_graph.filter.clock import ClockSensitivity

    rng = np.random.default_rng(8)
    n = 33
    F = rng.normal(0.0, 0.3, (n, n))
    clock = ClockSensitivity(n, 0.0)
    clock.sig = rng.normal(size=(n, 2))
    sig0 = clock.sig.copy()
    clock.propagate(F, 1.0)
    clock.propagate(F, 1.25)
    A = F * 0.25
    expected = (np.eye(n) + A + A @ A / 2.0 + A @ A @ A / 6.0) @ sig0
    np.testing.assert_allclose(clock.sig, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
