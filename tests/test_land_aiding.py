"""Land-vehicle aiding: the non-holonomic constraint, the odometer, zero angular rate.

Jacobians of every new measurement kind in both error models against finite differences of ``z``
(the state moved by a closed-loop correction; the gyro-bias column through the compensated rate).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from bins500_graph.base.transform import rpy_to_R, rpy_to_quat
from bins500_graph.config.filter import FilterSettings
from bins500_graph.filter.driver import ERROR_MODELS
from bins500_graph.filter.protocol import NonHolonomic, OdometerSpeed, ZeroAngularRate

AIDING = ("mount", "odo", "lever")
R_VB = rpy_to_R(0.01, -0.12, 0.09)  # a mounting with a few degrees of boresight (as the rtklib drive's)
LEVER_REF_B = np.array([-1.3, 0.1, 0.6])
OMEGA_B = np.array([0.02, -0.03, 0.25])  # a turn [rad/s]


def _moving_model(name: str, state_set: str = "scale21", heading: float = 0.6):
    st = FilterSettings.from_config({"filter": {"model": name, "state_set": state_set}})
    t = np.arange(1, 21) * 0.01
    model = ERROR_MODELS[name].for_run(st, t, np.full(20, 0.01), np.zeros((20, 3)), np.zeros((20, 3)), AIDING)
    R_nv = rpy_to_R(0.02, 0.03, heading)
    R_nb = R_nv @ R_VB
    vel_n = R_nv @ np.array([12.0, 0.3, -0.1])
    from bins500_graph.base.transform import R_to_quat

    nav = np.concatenate([[np.radians(48.0), np.radians(11.0), 420.0], vel_n, R_to_quat(R_nb)])
    model.set_from_ned(nav, np.eye(model.ned_layout.size) * 1e-4)
    model.k = 20
    model.comp.mount = np.array([0.004, -0.006])
    model.comp.odo_scale = 0.012
    model.comp.ref_lever = np.array([0.05, -0.02, 0.1])  # the estimated correction of the reference point [m]
    return model


def _tangent(model, dx: np.ndarray) -> np.ndarray:
    """``dx`` with the quaternion blocks of the 17-state model on their tangent space."""
    lay = model.layout
    from bins500_graph.strapdown import wander as W

    for block, sl in (("q0", W.WQ0), ("q1", W.WQ1)):
        if lay.has(block):
            q = model.nav[sl]
            dq = dx[lay[block]]
            dx[lay[block]] = dq - (q @ dq) * q
    return dx


def _quaternion_indices(lay) -> list[int]:
    return [i for b in ("q0", "q1") if lay.has(b) for i in range(lay[b].start, lay[b].stop)]


def _fd_columns(model, make_obs, eps: float):
    """Finite-difference response of ``z`` to each error-state direction (the bias through the rate; the
    quaternion blocks, constrained to their tangent space, are left NaN)."""
    rows = model.measure(make_obs(OMEGA_B))
    lay, n = model.layout, model.n
    fd = np.full_like(rows.H, np.nan)
    quat = _quaternion_indices(lay)
    for i in range(n):
        if i in quat:
            continue
        if lay["bg"].start <= i < lay["bg"].stop:
            d = np.zeros(3)
            d[i - lay["bg"].start] = eps
            fd[:, i] = (model.measure(make_obs(OMEGA_B + d)).z - rows.z) / eps
            continue
        dx = np.zeros(n)
        dx[i] = eps
        snap = model.snapshot()
        model.inject(dx)
        z1 = model.measure(make_obs(OMEGA_B)).z
        model.restore(snap)
        # a correction removes dx from the error: z moves by -H dx
        fd[:, i] = -(z1 - rows.z) / eps
    return rows, fd


@pytest.mark.parametrize("name", sorted(ERROR_MODELS))
@pytest.mark.parametrize("kind", ["nhc", "odometer", "zaru"])
def test_land_measurement_jacobians_match_finite_differences(name, kind):
    model = _moving_model(name)
    if kind == "nhc":
        def make(w):
            return NonHolonomic(R_VB, LEVER_REF_B, w, np.array([0.1, 0.1]))
    elif kind == "odometer":
        def make(w):
            return OdometerSpeed(11.5, 0.05, R_VB, LEVER_REF_B, w)
    else:
        def make(w):
            return ZeroAngularRate(w, 1e-4)
    eps = 1e-6
    rows, fd = _fd_columns(model, make, eps)
    H = rows.H
    lay = model.layout
    quat = _quaternion_indices(lay)
    other = [i for i in range(model.n) if i not in quat]
    scale = np.abs(H).max()
    np.testing.assert_allclose(fd[:, other], H[:, other], rtol=2e-4, atol=2e-4 * scale)
    # quaternion blocks: random tangent directions, H dx against the finite difference
    rng = np.random.default_rng(4)
    for _ in range(6):
        dx = np.zeros(model.n)
        dx[quat] = rng.standard_normal(len(quat)) * eps
        dx = _tangent(model, dx)
        snap = model.snapshot()
        z0 = model.measure(make(OMEGA_B)).z
        model.inject(dx)
        z1 = model.measure(make(OMEGA_B)).z
        model.restore(snap)
        np.testing.assert_allclose(-(z1 - z0), H @ dx, rtol=1e-3, atol=1e-3 * np.abs(H @ dx).max() + 1e-12)
    # the land-vehicle columns are there and carry the expected physics
    if kind == "nhc":
        v_fwd = model.measure(OdometerSpeed(0.0, 1.0, R_VB, LEVER_REF_B, OMEGA_B)).z[0] / (1 + model.comp.odo_scale)
        # yaw boresight turns forward speed into lateral velocity, pitch into vertical
        np.testing.assert_allclose(H[0, lay["mount"].start + 1], -v_fwd, rtol=0.05)
        np.testing.assert_allclose(H[1, lay["mount"].start], v_fwd, rtol=0.05)
    if kind == "odometer":
        assert H[0, lay["odo"].start] < -10.0
    if kind == "zaru":
        np.testing.assert_allclose(H[:, lay["bg"]], np.eye(3))


# ---- the smoother's land factors: Jacobians against central differences on the manifold


@pytest.mark.parametrize("kind", ["nhc", "odometer"])
def test_smoother_land_factor_jacobians_match_finite_differences(kind):
    import gtsam

    from bins500_graph.smoother.factors.land_factors import make_land_velocity_factor

    rng = np.random.default_rng(7)
    R_eb = gtsam.Rot3.Expmap(rng.standard_normal(3))
    v_e = R_eb.matrix() @ (R_VB.T @ np.array([12.0, 0.4, -0.2]))
    dim = 2 if kind == "nhc" else 1
    noise = gtsam.noiseModel.Unit.Create(dim)
    keys = dict(mount_key=2, scale_key=3 if kind == "odometer" else None)
    f = make_land_velocity_factor(kind, 0, 1, R_VB, LEVER_REF_B, OMEGA_B, noise, speed_mps=11.7, **keys)
    vals = gtsam.Values()
    vals.insert(0, gtsam.Pose3(R_eb, np.array([2.8e6, 2.2e6, 5.3e6])))
    vals.insert(1, v_e)
    vals.insert(2, np.array([0.01, -0.02]))
    if kind == "odometer":
        vals.insert(3, np.array([0.015]))
    lin = f.linearize(vals)
    A, b = lin.jacobian()
    r0 = f.unwhitenedError(vals)
    np.testing.assert_allclose(-b, r0, atol=1e-12)
    dims = [6, 3, 2] + ([1] if kind == "odometer" else [])
    fd = np.zeros_like(A)
    col, eps = 0, 1e-6
    for key, d in enumerate(dims):
        for i in range(d):
            dx = np.zeros(d)
            dx[i] = eps
            out = []
            for sgn in (1.0, -1.0):
                v2 = gtsam.Values(vals)
                if key == 0:
                    v2.update(0, vals.atPose3(0).retract(sgn * dx))
                else:
                    v2.update(key, vals.atVector(key) + sgn * dx)
                out.append(f.unwhitenedError(v2))
            fd[:, col] = (out[0] - out[1]) / (2 * eps)
            col += 1
    np.testing.assert_allclose(A, fd, rtol=1e-5, atol=1e-6)
    # without rotation and mounting correction the residual is the vehicle-frame velocity put in
    f0 = make_land_velocity_factor(kind, 0, 1, R_VB, LEVER_REF_B, np.zeros(3), noise, speed_mps=11.7)
    expect = np.array([0.4, -0.2]) if kind == "nhc" else np.array([12.0 - 11.7])
    np.testing.assert_allclose(f0.unwhitenedError(vals), expect, atol=1e-9)


# ---- standstills anywhere in the drive: the detector against the simulator's truth, the flag table

STOP_DRIVE = dict(duration_s=420.0, align_s=120.0, imu_rate_hz=100.0, seed=2, odometer=True)


def _true_stops(rec, min_s: float = 4.0) -> list[tuple[float, float]]:
    tr = rec.truth
    t = tr.index.to_numpy(float)
    speed = np.linalg.norm(tr[["vel_n", "vel_e", "vel_d"]].to_numpy(float), axis=1)
    still = speed < 1e-3
    edges = np.diff(np.concatenate([[0], still.astype(np.int8), [0]]))
    a, b = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [(t[i], t[j - 1]) for i, j in zip(a, b) if t[j - 1] - t[i] >= min_s]


def test_standstill_detector_finds_the_true_stops(drive_factory):
    from bins500_graph.prefilter.stage import clean_imu

    rec = drive_factory("demo", **STOP_DRIVE)
    segs = clean_imu(rec).standstills[["start_s", "end_s"]].to_numpy(float)
    stops = _true_stops(rec)
    assert len(stops) >= 2  # the alignment standstill and at least one stop in the drive
    tr = rec.truth
    t_tr = tr.index.to_numpy(float)
    speed = np.linalg.norm(tr[["vel_n", "vel_e", "vel_d"]].to_numpy(float), axis=1)
    for a, b in segs:  # no false standstill: the truth stands still throughout each segment
        inside = (t_tr >= a) & (t_tr <= b)
        assert speed[inside].max() < 0.02, (a, b, speed[inside].max())
    for a, b in stops:  # every true stop of 4 s or more is found, covering most of it
        cover = sum(max(0.0, min(b, s1) - max(a, s0)) for s0, s1 in segs)
        assert cover >= 0.6 * (b - a), (a, b, cover)


def test_standstill_window_statistics_equal_the_cumulative_sum_formulation():
    """The detector's one-pass kernel against the numpy formulation it replaced (cumulative sums of the
    samples and of their squares, differences W apart): the same bits, on irregular intervals."""
    from bins500_graph.prefilter.standstill import window_statistics

    rng = np.random.default_rng(11)
    n, W = 5003, 37
    dt = 0.01 + 1e-3 * rng.random(n)
    dtheta = (rng.normal(0.0, 1e-3, (n, 3)) + [1e-4, 0.0, 3e-4]) * dt[:, None]
    dv = (rng.normal(0.0, 0.05, (n, 3)) + [0.3, -0.1, -9.8]) * dt[:, None]

    def reference(x):
        c1 = np.concatenate([np.zeros((1, 3)), np.cumsum(x, axis=0)])
        c2 = np.concatenate([[0.0], np.cumsum(np.sum(x * x, axis=1))])
        s1, s2 = c1[W:] - c1[:-W], c2[W:] - c2[:-W]
        return np.maximum(s2 - np.sum(s1 * s1, axis=1) / W, 0.0), s1 / W

    S_a, S_w, a_mag, w_mean = window_statistics(dt, np.ascontiguousarray(dtheta.T), np.ascontiguousarray(dv.T), W)
    (S_a_ref, a_mean_ref), (S_w_ref, w_mean_ref) = reference(dv / dt[:, None]), reference(dtheta / dt[:, None])
    assert S_a.shape == S_w.shape == a_mag.shape == (n - W + 1,) and w_mean.shape == (n - W + 1, 3)
    np.testing.assert_array_equal(S_a, S_a_ref)
    np.testing.assert_array_equal(S_w, S_w_ref)
    np.testing.assert_array_equal(a_mag, np.linalg.norm(a_mean_ref, axis=1))
    np.testing.assert_array_equal(w_mean, w_mean_ref)


def test_standstills_are_flagged_and_updated(drive_factory):
    from bins500_graph.filter.forward import run_forward

    rec = drive_factory("demo", **STOP_DRIVE)
    res = run_forward(rec, None)
    la = res.info["land_aiding"]
    assert la["nhc"] and la["odometer"] and la["standstill"]  # a land vehicle with a wheel-speed table
    assert la["counts"]["zupt_used"] > 0 and la["counts"]["zaru_used"] > 0
    flags = res.flags
    notes = flags[(flags["kind"] == "standstill") & (flags["severity"] == "note")]
    # one note per standstill used (standstills closer than the merge gap share a row and count it)
    assert int(notes["count"].sum()) == la["standstills_used"] >= 2
    # the odometer scale-factor state finds the simulator's own scale error
    true_scale = rec.meta.true_sensor_errors["odometer"]["scale_error_ppm"] * 1e-6
    est = res.sensor_errors["odometer_scale"].to_numpy(float)[-1]
    sd = res.sensor_errors["sd_odometer_scale"].to_numpy(float)[-1] if "sd_odometer_scale" in res.sensor_errors \
        else np.nan
    assert abs(est - true_scale) < max(1e-3, 3 * sd if np.isfinite(sd) else 0.0), (est, true_scale, sd)


# ---- acceptance (issue 16): a simulated land drive, 60 s outages, NHC off / on / with the odometer

#: the filter told the simulator preset's own noise and error magnitudes (a lab figure: the mems preset's
#: ARW 0.15 deg/rth, VRW 0.06 m/s/rth, bias and scale priors near its residual ranges)
MEMS_FILTER = {"state_set": "scale21", "noise": {"gyro_arw_deg_rth": 0.15, "accel_vrw_mps_rth": 0.06},
               "drift_model": {"gyro_bias_diffusion_dph_per_rth": 0.1, "accel_bias_diffusion_mg_per_rth": 0.005},
               "prior": {"gyro_bias_sd_dph": 7.0, "accel_bias_sd_mg": 1.4, "gyro_scale_sd_ppm": 700.0,
                         "accel_scale_sd_ppm": 700.0}}
OUTAGES = [(90.0, 150.0), (200.0, 260.0), (310.0, 370.0), (400.0, 460.0)]  # 60 s each [s]


def _outage_maxima(rec, config) -> np.ndarray:
    """Forward run with the GNSS fixes inside ``OUTAGES`` removed: the largest horizontal error against
    truth inside each outage [m]."""
    from bins500_graph.base.earth import radii
    from bins500_graph.filter.forward import run_forward

    t_g = rec.gnss.index.to_numpy(float)
    mask = np.ones(len(t_g), bool)
    for a, b in OUTAGES:
        mask &= ~((t_g > a) & (t_g < b))
    res = run_forward(rec, config, gnss_mask=mask)
    tr = res.trajectory
    t = tr.index.to_numpy(float)
    truth = rec.truth
    tt = truth.index.to_numpy(float)
    lat_t, lon_t = (np.interp(t, tt, truth[c].to_numpy(float)) for c in ("lat", "lon"))
    R_n, R_e = radii(lat_t)
    dn = (tr["lat"].to_numpy(float) - lat_t) * R_n
    de = (tr["lon"].to_numpy(float) - lon_t) * R_e * np.cos(lat_t)
    err = np.hypot(dn, de)
    return np.array([err[(t >= a) & (t <= b)].max() for a, b in OUTAGES]), res.info["land_aiding"]


def test_nhc_and_odometer_shrink_the_60s_outage_error(drive_factory):
    """Same drive, same seed: the non-holonomic constraint cuts the RMS of the outage maxima by at least 30 %,
    the odometer by a further 30 % (issue 16 acceptance, reduced to one pattern of three 60 s outages on a
    360 s sine drive of the mems preset, in-motion alignment)."""
    rec = drive_factory("demo", duration_s=480.0, align_s=30.0, imu_rate_hz=100.0, sensor="mems", seed=1,
                        odometer=True)
    off, la_off = _outage_maxima(rec, {"filter": {**MEMS_FILTER, "nhc": {"enabled": False},
                                                  "odometer": {"enabled": False}}})
    nhc, la_nhc = _outage_maxima(rec, {"filter": {**MEMS_FILTER, "odometer": {"enabled": False}}})
    odo, la_odo = _outage_maxima(rec, {"filter": MEMS_FILTER})
    rms = {k: float(np.sqrt(np.mean(v ** 2))) for k, v in (("off", off), ("nhc", nhc), ("odo", odo))}
    print("60 s outage RMS of maxima [m]:", rms)
    assert not la_off["nhc"] and la_nhc["nhc"] and la_odo["nhc"] and la_odo["odometer"]  # auto: land vehicle
    assert rms["nhc"] <= 0.7 * rms["off"], rms
    assert rms["odo"] <= 0.7 * rms["nhc"], rms


def test_smoother_takes_the_land_factors_and_flags_the_standstills(drive_factory):
    from bins500_graph.filter.forward import run_forward
    from bins500_graph.prefilter.stage import clean_imu
    from bins500_graph.smoother import smooth
    from bins500_graph.smoother.initial import forward_initial

    rec = drive_factory("demo", **STOP_DRIVE)
    imu = clean_imu(rec)
    fwd = run_forward(rec, None, imu=imu)
    initial = forward_initial(fwd)
    assert "mount_pitch" in initial.attrs and "odometer_scale" in initial.attrs  # the forward run's final estimates
    sm = smooth(rec, imu, initial, None)
    land = sm.info["land"]
    assert land["nhc"] and land["odometer"] and land["n_nhc"] > 100 and land["n_odometer"] > 100
    assert land["n_standstills"] >= 1 and land["n_zero_velocity"] > 0
    notes = sm.flags[(sm.flags["kind"] == "standstill") & (sm.flags["severity"] == "note")]
    assert int(notes["count"].sum()) == land["n_standstills"]
    # the smoothed reference point moves along the vehicle's x axis: its lateral velocity (the IMU's plus the
    # yaw rate times the reference point's x lever, -1.3 m) at the NHC's noise or below
    tr = sm.trajectory
    R_nb = rpy_to_R(tr["roll"].to_numpy(), tr["pitch"].to_numpy(), tr["heading"].to_numpy())
    v_b = np.einsum("kji,kj->ki", R_nb, tr[["vel_n", "vel_e", "vel_d"]].to_numpy())
    R_vb = np.asarray(rec.meta.installation.R_vb)
    v_v = v_b @ R_vb.T
    yaw_rate = np.gradient(np.unwrap(tr["heading"].to_numpy()), tr.index.to_numpy(float))
    l_v = R_vb @ np.asarray(rec.meta.installation.lever_imu_to_vehicle_ref_b)
    lateral_ref = v_v[:, 1] + yaw_rate * l_v[0]
    moving = v_v[:, 0] > 3.0
    assert np.sqrt(np.mean(lateral_ref[moving] ** 2)) < 0.05


def test_unknown_reference_point_is_estimated(drive_factory):
    """A land drive whose recording does not give the vehicle reference point (a user's installation file
    without ``vehicle_ref``): the filter estimates the lever arm from the IMU to it (``lever`` states, prior
    2 m), and the yaw-rate term of the lateral velocity makes its forward component observable.  Simulator
    truth: the preset's -1.3 m (rear axle behind the IMU)."""
    from bins500_graph.filter.forward import run_forward

    rec = drive_factory("demo", duration_s=480.0, align_s=30.0, imu_rate_hz=100.0, seed=1)
    inst = rec.meta.installation
    truth = np.asarray(inst.lever_imu_to_vehicle_ref_b, float)
    unknown = dataclasses.replace(rec, meta=dataclasses.replace(
        rec.meta, installation=dataclasses.replace(inst, lever_imu_to_vehicle_ref_b=None)))
    res = run_forward(unknown, None)
    land = res.info["land_aiding"]
    assert land["reference_point_estimated"] and "lever" in land["state_blocks"]
    se = res.sensor_errors
    est = np.array([se[f"ref_lever_{a}"].iloc[-1] for a in "xyz"])
    sd = np.array([se[f"sd_ref_lever_{a}"].iloc[-1] for a in "xyz"])
    # measured 2026-12-18: x -1.298 +- 0.036 m (truth -1.3); y and z stay near their prior (1.08 m: a car
    # hardly rolls or pitches)
    assert sd[0] < 0.1 and abs(est[0] - truth[0]) < 3.0 * sd[0], (est, sd)
    assert np.all(np.abs(est - truth) < 3.0 * sd), (est, sd, truth)


# ---- regression (session 6): an aiding epoch a fraction of an IMU sample before a GNSS fix dropped the fix


@pytest.mark.parametrize("name", sorted(ERROR_MODELS))
def test_no_gnss_fix_is_dropped_behind_a_constraint_epoch(drive_factory, name):
    """The constraint epochs run at ``rate_hz`` (2 Hz when this was found) from the first GNSS update on; a receiver whose clock runs slow against
    the IMU's (here 0.1 ppm, the n380's SystemTov maps to GPS time at -18.3 ppm) puts every fix a little after
    one of them, on the same IMU sample.  The driver took the constraint there and then skipped the fix as
    "already reached": on the n380 drives every fix after the alignment (forward 0.2 -> 91.6 m), on the rtklib
    drive 512 of 2027.  Every fix inside the IMU span must give its position and velocity update."""
    from bins500_graph.filter.forward import run_forward

    rec = drive_factory("demo", duration_s=150.0, align_s=30.0, imu_rate_hz=100.0, sensor="mems", seed=1)
    g = rec.gnss.copy()
    t = g.index.to_numpy(float)
    g.index = pd.Index(t + 1e-7 * (t - t[0]), name=g.index.name)
    drifted = dataclasses.replace(rec, gnss=g)
    res = run_forward(drifted, {"filter": {"model": name}})
    kinds = res.innovations["kind"].value_counts()
    t_imu_end = float(rec.imu.index[-1])
    expected = int(((g.index > res.t_nav_start_s) & (g.index <= t_imu_end)).sum())
    assert res.info["land_aiding"]["nhc"] and kinds.get("nhc", 0) > 100
    assert kinds.get("gnss_pos", 0) == expected and kinds.get("gnss_vel", 0) == expected, (kinds, expected)
    assert len(res.epochs) == expected and "gnss_epochs_skipped" not in res.info
    # and the GNSS-aided solution stays on truth (every fix dropped: tens of metres after 100 s of NHC only)
    from bins500_graph.evaluation.metrics import navigation_errors

    err = navigation_errors(res.trajectory[res.trajectory.index > res.t_nav_start_s + 10.0], rec.truth)
    assert float(np.sqrt(np.mean(err["pos_h"] ** 2))) < 1.0


def test_a_second_fix_on_the_same_imu_sample_is_counted_and_warned(drive_factory, caplog):
    """The one GNSS fix the driver still skips, a second one on the IMU sample of the previous fix, is counted in
    ``info["gnss_epochs_skipped"]`` with a warning (never silent)."""
    import logging

    from bins500_graph.filter.forward import run_forward

    rec = drive_factory("demo", duration_s=150.0, align_s=30.0, imu_rate_hz=100.0, sensor="mems", seed=1)
    g = rec.gnss
    k = int(np.searchsorted(g.index.to_numpy(float), 100.0))
    extra = g.iloc[[k]].copy()
    extra.index = pd.Index([float(g.index[k]) + 1e-4], name=g.index.name)  # 0.1 ms later: the same 10 ms sample
    doubled = dataclasses.replace(rec, gnss=pd.concat([g, extra]).sort_index())
    with caplog.at_level(logging.WARNING, logger="bins500_graph.filter.driver"):
        res = run_forward(doubled, {"filter": {"nhc": {"enabled": False}}})
    assert res.info["gnss_epochs_skipped"] == 1
    assert "1 GNSS fixes fell on the IMU sample of an earlier fix" in caplog.text


def test_correlation_time_widens_the_constraint_sigma_by_the_independent_updates(drive_factory):
    """``filter.nhc.correlation_time_s`` tau: a violation correlated over tau gives one independent value per
    2 tau, so updates ``dt`` apart carry the sigma ``sd sqrt(max(1, 2 tau / dt))`` (the information per second
    of updates ``2 tau`` apart, whatever the rate).  Checked on the factor and on the innovation sigmas the
    filter records: sqrt(S) >= sqrt(R) for every constraint update, so at 10 Hz with tau 0.25 s no sigma is
    below 0.1 sqrt(5) m/s, while without tau they are (the covariance part of S is a few cm/s)."""
    from bins500_graph.config import load_config
    from bins500_graph.config.filter import NhcSettings
    from bins500_graph.filter.forward import run_forward

    n = FilterSettings.from_config(load_config(overrides={"filter": {"nhc": {"correlation_time_s": 0.25}}})).nhc
    assert isinstance(n, NhcSettings)
    assert n.sd_scale(0.1) == pytest.approx(np.sqrt(5.0)) and n.sd_scale(0.5) == 1.0 and n.sd_scale(1.0) == 1.0
    assert dataclasses.replace(n, correlation_time_s=0.0).sd_scale(0.01) == 1.0
    rec = drive_factory("demo", duration_s=150.0, align_s=30.0, imu_rate_hz=100.0, sensor="mems", seed=1)
    sd_min = {}
    for tau in (0.0, 0.25):
        res = run_forward(rec, {"filter": {"nhc": {"rate_hz": 10.0, "correlation_time_s": tau}}})
        nhc = res.innovations[res.innovations["kind"] == "nhc"]
        assert len(nhc) > 500
        sd_min[tau] = float(nhc[["sd_z_0", "sd_z_1"]].to_numpy(float).min())
    assert sd_min[0.25] >= 0.1 * np.sqrt(5.0) * (1 - 1e-9), sd_min
    assert sd_min[0.0] < 0.15, sd_min


def test_n380_stoplight_drive_with_the_constraint_keeps_every_fix():
    """The real drive the defect was found on (onavdata HGuide n380, 156 s; skipped without onavdata): with the
    package defaults the installation's ``vehicle: land`` turns the constraint on, and every fix after the
    navigation start must still update; against the unit's own solution (a reference, not truth) the forward
    horizontal RMS from 30 s after the navigation start was 4.3 m with the fixes dropped, 0.18 m measured after
    the fix (bound 0.5 m: below the unit's own median position sigma, 0.72 m)."""
    from pathlib import Path

    from bins500_graph.base.earth import radii
    from bins500_graph.filter.forward import run_forward
    from bins500_graph.io.importers.onav import installed_drives, load_onav

    drives = installed_drives()
    name = "2021-03-29-automotive-stoplight-to-stoplight"
    if name not in drives:
        pytest.skip("onavdata is not installed (pip install onavdata==0.2.5)")
    inst = Path(__file__).resolve().parents[1] / "calib" / "installations" / "onav-n380-car.yaml"
    drive = load_onav(drives[name], installation=inst)
    rec, ref = drive.recording, drive.reference
    res = run_forward(rec, None)
    kinds = res.innovations["kind"].value_counts()
    t_g = rec.gnss.index.to_numpy(float)
    expected = int(((t_g > res.t_nav_start_s) & (t_g <= float(rec.imu.index[-1]))).sum())
    assert res.info["land_aiding"]["nhc"] and kinds.get("nhc", 0) > 50
    assert kinds.get("gnss_pos", 0) == expected > 50
    tr = res.trajectory[res.trajectory.index > res.t_nav_start_s + 30.0]
    t, tt = tr.index.to_numpy(float), ref.index.to_numpy(float)
    lat = np.interp(t, tt, ref["lat"].to_numpy(float))
    r_n, r_e = radii(lat)
    dn = (tr["lat"].to_numpy(float) - lat) * r_n
    de = (tr["lon"].to_numpy(float) - np.interp(t, tt, ref["lon"].to_numpy(float))) * r_e * np.cos(lat)
    assert float(np.sqrt(np.mean(dn ** 2 + de ** 2))) < 0.5
