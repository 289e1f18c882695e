"""The BINS-500 17-state wander-azimuth model: mechanization against exact simulator truth (also at
89.5 deg latitude), F / observation / NED-map Jacobians against finite differences of the
mechanization, the unit-quaternion constraints on P, and the acceptance comparison with the phi model
(demo drive; a straight drive near the pole).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from bins500_graph.base import earth
from bins500_graph.evaluation.protocol import evaluate
from bins500_graph.evaluation.metrics import navigation_errors
from bins500_graph.filter.sensors import MODEL_SIZE, drift_vector, layout_index
from bins500_graph.filter.wander17 import error_model as b17
from bins500_graph.filter.wander17 import measurements as obs17
from bins500_graph.filter.wander17.model import Wander17Model
from bins500_graph.strapdown import wander as W
from bins500_graph.config.filter import FilterSettings
from bins500_graph.base.tables import DTHETA_COLUMNS, DV_COLUMNS
from bins500_graph.sim.simulate import simulate
from bins500_graph.base.transform import quat_to_R, quat_to_rotvec, R_to_quat, R_to_rpy, rpy_to_quat
import pandas as pd

# 400 s of exact increments at 45 and 89.5 deg, measured 2026-12-18: horizontal 0.015 mm, vertical 1.6e-6 m,
# velocity 9.8e-9 m/s, attitude 2.5e-10 rad; bounds ~10x (attitude 4x)
ATOL_POS_M = 1.5e-4
ATOL_POS_D_M = 1.6e-5
ATOL_VEL_MPS = 1e-7
ATOL_ATT_RAD = 1e-9
JAC_RTOL = 2e-2  # finite difference of the mechanization over 0.1 s against expm(F T)

rng_seed = 20260601


def _ned_rows(nav13_rows):
    out = np.zeros((len(nav13_rows), 10))
    for k, nav in enumerate(nav13_rows):
        W.ned_from_wander(nav, out[k])
    return out


def _traj(t, rows):
    r, p, h = R_to_rpy(quat_to_R(rows[:, 6:10]))
    return pd.DataFrame({"lat": rows[:, 0], "lon": rows[:, 1], "h": rows[:, 2], "vel_n": rows[:, 3],
                         "vel_e": rows[:, 4], "vel_d": rows[:, 5], "roll": r, "pitch": p, "heading": h},
                        index=pd.Index(np.asarray(t, float), name="t_s"))


@pytest.mark.parametrize("lat_deg", [45.0, 89.5])
def test_wander_mechanization_exact_on_ideal_drive(lat_deg):
    rec = simulate("straight", duration_s=400.0, align_s=60.0, imu_rate_hz=100.0, ideal=True,
                   origin_lla_deg=(lat_deg, 10.0, 100.0))
    imu, tr = rec.imu, rec.truth
    t, dt = imu.index.to_numpy(), imu["dt"].to_numpy()
    dth = np.ascontiguousarray(imu[list(DTHETA_COLUMNS)].to_numpy())
    dv = np.ascontiguousarray(imu[list(DV_COLUMNS)].to_numpy())
    r0 = tr.iloc[0]
    nav = W.wander_from_ned(r0.lat, r0.lon, r0.h, [r0.vel_n, r0.vel_e, r0.vel_d],
                            rpy_to_quat(r0.roll, r0.pitch, r0.heading))
    hist_t, hist_v, acc = np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(3)
    rows, times = [], []
    for k in range(0, len(t), 100):
        k1 = min(k + 100, len(t))
        W.mechanize(nav, dth[k:k1], dv[k:k1], dt[k:k1], 1, hist_t, hist_v, acc)
        hist_t[:], hist_v[:] = dth[k1 - 2:k1], dv[k1 - 2:k1]
        rows.append(nav.copy())
        times.append(t[k1 - 1])
    err = navigation_errors(_traj(times, _ned_rows(rows)), tr)
    assert err["pos_h"].abs().max() < ATOL_POS_M
    assert err["pos_d"].abs().max() < ATOL_POS_D_M
    assert err[["vel_n", "vel_e", "vel_d"]].abs().to_numpy().max() < ATOL_VEL_MPS
    assert err[["att_n", "att_e", "att_d"]].abs().to_numpy().max() < ATOL_ATT_RAD


# --------------------------------------------------------------------------------------------------
# Jacobians against finite differences of the mechanization

def _state(lat_deg, wander_deg=25.0):
    nav = W.wander_from_ned(np.radians(lat_deg), 0.3, 150.0, [12.0, -7.0, 0.4], rpy_to_quat(0.05, -0.03, 1.1))
    # rotate w about zeta by a wander angle (any wander angle is a valid frame)
    a = np.radians(wander_deg)
    R_ew = quat_to_R(nav[W.WQ1])
    Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    nav[W.WQ1] = R_to_quat(R_ew @ Rz)
    nav[W.WVEL] = Rz.T @ nav[W.WVEL]
    nav[W.WTHETA] = 0.37
    return nav


def _perturb(nav, d):
    """Apply error coordinates d = [dv(3), eps0(3), eps1(3), dh] to a wander state (computed = true + d)."""
    from bins500_graph.base.transform import quat_multiply, rotvec_to_quat

    out = nav.copy()
    out[W.WVEL] += d[0:3]
    out[W.WQ0] = quat_multiply(nav[W.WQ0], rotvec_to_quat(d[3:6]))
    out[W.WQ1] = quat_multiply(nav[W.WQ1], rotvec_to_quat(d[6:9]))
    out[W.WH] += d[9]
    return out


def _nav_diff(a, b):
    """[dv, dq0, dq1, dh] (12,) of state a minus b."""
    return np.concatenate([a[W.WVEL] - b[W.WVEL], a[W.WQ0] - b[W.WQ0], a[W.WQ1] - b[W.WQ1], [a[W.WH] - b[W.WH]]])


def _G(nav):
    G = np.zeros((12, 10))
    G[0:3, 0:3] = np.eye(3)
    G[3:7, 3:6] = 0.5 * b17.xi_of(nav[W.WQ0])
    G[7:11, 6:9] = 0.5 * b17.xi_of(nav[W.WQ1])
    G[11, 9] = 1.0
    return G


@pytest.mark.parametrize("lat_deg", [30.0, 89.5])
def test_system_matrix_matches_mechanization(lat_deg):
    nav0 = _state(lat_deg)
    n_s, dt_s = 20, 0.005
    omega_b = np.array([0.05, -0.02, 0.2])
    f_b = np.array([0.5, -0.3, -9.6])
    dt = np.full(n_s, dt_s)
    dth = np.tile(omega_b * dt_s, (n_s, 1))
    dv = np.tile(f_b * dt_s, (n_s, 1))
    hist_t, hist_v = np.tile(omega_b * dt_s, (2, 1)), np.tile(f_b * dt_s, (2, 1))

    def run(nav, dth_, dv_):
        x = nav.copy()
        W.mechanize(x, dth_, dv_, dt, 1, hist_t, hist_v, np.zeros(3))
        return x

    lay = b17.layout17("scale21")
    st = FilterSettings.from_config(None)
    F = np.zeros((lay.size, lay.size))
    b17.fill_F17(F, nav0, omega_b, f_b, layout_index(lay), lay.mg_pairs, lay.ma_pairs, np.zeros(10))
    T = n_s * dt_s
    Phi = expm(F * T)
    ref = run(nav0, dth, dv)
    scales = np.array([1e-3] * 3 + [1e-6] * 3 + [1e-8] * 3 + [1.0])
    G = _G(nav0)
    for k in range(10):
        d = np.zeros(10)
        d[k] = scales[k]
        fd = _nav_diff(run(_perturb(nav0, d), dth, dv), ref)
        x0 = np.zeros(lay.size)
        x0[:12] = G @ d
        lin = (Phi @ x0)[:12]
        assert np.linalg.norm(fd - lin) <= JAC_RTOL * np.linalg.norm(lin) + 1e-12, (k, fd, lin)
    # sensor columns: compensated = true + residual
    for block, size in (("bg", 1e-5), ("ba", 1e-3), ("sg", 1e-3), ("sa", 1e-3)):
        for c in range(3):
            x0 = np.zeros(lay.size)
            x0[lay[block].start + c] = size
            e = np.zeros(3)
            e[c] = size
            dth_p, dv_p = dth.copy(), dv.copy()
            if block == "bg":
                dth_p += e * dt_s
            elif block == "ba":
                dv_p += e * dt_s
            elif block == "sg":
                dth_p += e * dth
            else:
                dv_p += e * dv
            fd = _nav_diff(run(nav0, dth_p, dv_p), ref)
            lin = (Phi @ x0)[:12]
            assert np.linalg.norm(fd - lin) <= JAC_RTOL * np.linalg.norm(lin) + 1e-12, (block, c, fd, lin)
    assert drift_vector(st.drift).shape == (MODEL_SIZE,)


def _ned_errors(nav_c, nav_t):
    a, b = np.zeros(10), np.zeros(10)
    W.ned_from_wander(nav_c, a)
    W.ned_from_wander(nav_t, b)
    dn, de = earth.horizontal_error_wgs84(a[0], a[1], b[0], b[1], b[2])
    R_c, R_t = quat_to_R(a[6:10]), quat_to_R(b[6:10])
    phi = quat_to_rotvec(R_to_quat(R_t @ R_c.T))
    return np.concatenate([[dn, de, -(a[2] - b[2])], a[3:6] - b[3:6], phi])


@pytest.mark.parametrize("lat_deg", [30.0, 89.5])
def test_ned_map_matches_finite_difference(lat_deg):
    nav = _state(lat_deg)
    Je = b17.eps_map(nav)
    scales = np.array([1e-3] * 3 + [1e-6] * 3 + [1e-8] * 3 + [1e-2])
    for k in range(10):
        d = np.zeros(10)
        d[k] = scales[k]
        fd = _ned_errors(_perturb(nav, d), nav)
        lin = Je @ d
        # floors: float resolution of lat/lon differences (~1e-9 m), velocities, rotation vectors
        floor = np.array([1e-8] * 3 + [1e-11] * 3 + [1e-13] * 3)
        assert np.all(np.abs(fd - lin) <= 1e-3 * np.abs(lin) + 1e-4 * np.abs(lin).max() + floor), (k, fd, lin)
    # the quaternion form: J G = Je
    assert np.allclose(b17.ned_map(nav) @ _G(nav), Je, rtol=1e-10, atol=1e-12 * np.abs(Je).max())


@pytest.mark.parametrize("lat_deg", [30.0, 89.5])
def test_observation_jacobians(lat_deg):
    nav = _state(lat_deg)
    lay = b17.layout17("nav15")
    n = lay.size
    G = _G(nav)
    ref_ned = np.zeros(10)
    W.ned_from_wander(nav, ref_ned)
    lever = np.array([0.8, -0.3, -1.2])
    omega_b = np.array([0.01, 0.02, 0.15])
    scales = np.array([1e-3] * 3 + [1e-6] * 3 + [1e-8] * 3 + [1e-2])

    def check(fun, H, floor):
        z0 = fun(nav)
        for k in range(10):
            d = np.zeros(10)
            d[k] = scales[k]
            fd = fun(_perturb(nav, d)) - z0
            lin = H[:, :12] @ (G @ d)
            # 5e-3: H leaves out d(R_bw omega_ie)/d(attitude) x lever (1e-4 m/s per rad) in (5)
            assert np.allclose(fd, lin, rtol=2e-3, atol=5e-3 * np.abs(lin).max() + floor), (k, fd, lin)

    # a reference near the state: H is the first-order term (the product of the residual and a
    # rotation of w is second order and dropped, as in the filter)
    ref_pos = ref_ned[:3] + np.array([1e-10, -2e-10, 0.003])
    pos = lambda x: obs17.obs_position(x, *ref_pos, n, lay, lever, 0.0, np.ones(3))[0]  # noqa: E731
    # floor: a normal-vector difference at double precision times the Earth radius (~1e-9 m)
    check(pos, obs17.obs_position(nav, *ref_pos, n, lay, lever, 0.0, np.ones(3))[1], 2e-9)
    v_meas = ref_ned[3:6] + 0.01
    vel = lambda x: obs17.obs_gnss_velocity(x, v_meas, np.ones(3), omega_b, n, lay, lever)[0]  # noqa: E731
    check(vel, obs17.obs_gnss_velocity(nav, v_meas, np.ones(3), omega_b, n, lay, lever)[1], 1e-13)
    # position observation in metres equals the NED horizontal error rotated into w
    ref_pos = ref_ned[:3] + np.array([1e-6, -2e-6, 3.0])
    z = obs17.obs_position(nav, *ref_pos, n, lay)[0]
    dn, de = earth.horizontal_error_wgs84(ref_ned[0], ref_ned[1], ref_pos[0], ref_pos[1], ref_pos[2])
    R_gw = W.R_gw_of(nav)
    assert np.allclose(R_gw[:2, :2] @ z[:2], [de, dn], atol=1e-4)


def test_earth_rate_observation_is_zero_for_exact_standstill():
    rec = simulate("static", duration_s=30.0, align_s=30.0, imu_rate_hz=100.0, ideal=True,
                   origin_lla_deg=(60.0, 30.0, 50.0))
    imu, r0 = rec.imu, rec.truth.iloc[0]
    nav = W.wander_from_ned(r0.lat, r0.lon, r0.h, [0, 0, 0], rpy_to_quat(r0.roll, r0.pitch, r0.heading))
    dth = np.ascontiguousarray(imu[list(DTHETA_COLUMNS)].to_numpy())
    dv = np.ascontiguousarray(imu[list(DV_COLUMNS)].to_numpy())
    acc = np.zeros(3)
    W.mechanize(nav, dth, dv, imu["dt"].to_numpy(), 1, np.zeros((2, 3)), np.zeros((2, 3)), acc)
    T = float(imu["dt"].sum())
    lay = b17.layout17("nav15")
    z, H, R = obs17.obs_earth_rate(nav, acc, T, lay.size, lay, 1e-6)
    assert np.all(np.abs(z) < 1e-9 * T)
    assert np.abs(nav[W.WVEL]).max() < 1e-6


# --------------------------------------------------------------------------------------------------
# the covariance on the tangent space of the unit-quaternion constraints

def test_covariance_stays_on_tangent_space_and_psd():
    rec = simulate("figure8", duration_s=200.0, align_s=100.0, imu_rate_hz=100.0, seed=3)
    st = FilterSettings.from_config({"filter": {"state_set": "scale21"}})
    lay = b17.layout17("scale21")
    imu = rec.imu
    t, dt = imu.index.to_numpy(), imu["dt"].to_numpy()
    dth = np.ascontiguousarray(imu[list(DTHETA_COLUMNS)].to_numpy())
    dv = np.ascontiguousarray(imu[list(DV_COLUMNS)].to_numpy())
    flt = Wander17Model(st, lay, t, dt, dth, dv)
    r0 = rec.truth.iloc[0]
    nav10 = np.concatenate([[r0.lat, r0.lon, r0.h], [0, 0, 0], rpy_to_quat(r0.roll, r0.pitch, r0.heading)])
    sd = np.concatenate([[0.1] * 3, [0.01] * 3, [1e-3, 1e-3, 1e-2], [1e-6] * 3, [1e-3] * 3, [1e-4] * 6])
    flt.set_from_ned(nav10, np.diag(sd ** 2))
    # the requested NED covariance is reproduced
    assert np.allclose(np.sqrt(np.diag(flt.P_ned)), sd, rtol=1e-9)
    flt.run_to(len(t))
    P = flt.P
    for block in ("q0", "q1"):
        q = flt.nav[W.WQ0 if block == "q0" else W.WQ1]
        Pq = P[lay[block], lay[block]]
        assert abs(q @ Pq @ q) < 1e-12 * np.trace(Pq)
        assert np.abs(P[lay[block], :].T @ q).max() < 1e-9 * np.sqrt(np.trace(Pq)) * np.sqrt(np.max(np.diag(P)))
    assert np.linalg.eigvalsh(P).min() > -1e-12 * np.abs(np.diag(P)).max()
    assert abs(np.linalg.norm(flt.nav[W.WQ0]) - 1.0) < 1e-12


# --------------------------------------------------------------------------------------------------
# acceptance

def test_gap_variance_added_in_phi_coordinates_stays_on_tangent_space():
    """``Wander17Model.add_nav_variance`` raises the NED-equivalent covariance (``phi_cov``, whose map is
    checked against finite differences above) by exactly the given diagonal, keeps ``q . dq = 0``."""
    from bins500_graph.prefilter.gaps import gap_nav_sd

    st = FilterSettings.from_config({"filter": {"state_set": "nav15"}})
    lay = b17.layout17("nav15")
    rng = np.random.default_rng(rng_seed)
    t = np.arange(1, 11) * 0.01
    flt = Wander17Model(st, lay, t, np.full(10, 0.01), np.zeros((10, 3)), np.zeros((10, 3)))
    nav10 = np.concatenate([[np.radians(55.0), np.radians(37.0), 150.0], [8.0, -5.0, 0.2],
                            rpy_to_quat(0.02, -0.01, 2.0)])
    A = rng.normal(size=(lay.size - 3, lay.size - 3)) * 1e-2
    flt.set_from_ned(nav10, A @ A.T + np.eye(lay.size - 3) * 1e-4)
    before = flt.P_ned
    var9 = gap_nav_sd(np.hypot(8.0, 5.0), 1.0) ** 2
    flt.add_nav_variance(var9)
    d = flt.P_ned - before
    expect = np.zeros_like(d)
    expect[:9, :9] = np.diag(var9)
    np.testing.assert_allclose(d, expect, atol=1e-9 * np.max(var9))
    for off, q in ((b17.Q0, flt.nav[W.WQ0]), (b17.Q1, flt.nav[W.WQ1])):
        Pq = flt.P[off:off + 4, off:off + 4]
        assert abs(q @ Pq @ q) < 1e-12 * np.trace(flt.P)
    assert np.min(np.linalg.eigvalsh(flt.P)) > -1e-12 * np.trace(flt.P)


@pytest.fixture(scope="module")
def demo(drive_factory):
    return drive_factory("demo", imu_rate_hz=200.0, seed=1)


@pytest.mark.parametrize("state_set", ["nav15", "scale_misalign27"])
def test_demo_outage_metric_and_sensor_errors_match_phi_model(demo, state_set):
    runs = {}
    for model in ("phi", "bins500-17"):
        runs[model] = evaluate(demo, {"filter": {"state_set": state_set, "model": model}}, None, 60, 180)
    m_phi = runs["phi"]["forward"]["outage"]["60"]
    m_17 = runs["bins500-17"]["forward"]["outage"]["60"]
    assert abs(m_17 - m_phi) <= 0.2 * m_phi, (m_17, m_phi)
    assert runs["bins500-17"]["result"].info["model"] == "bins500-17"
    e_phi = runs["phi"]["result"].final_sensor_errors
    e_17 = runs["bins500-17"]["result"].final_sensor_errors
    for name, v in e_phi.items():
        if not v["estimated"]:
            continue
        w = e_17[name]
        assert w["estimated"]
        assert abs(w["estimate"] - v["estimate"]) <= np.hypot(w["sd"], v["sd"]), (name, w, v)
    # same trajectory columns
    assert list(runs["bins500-17"]["result"].trajectory.columns) == list(runs["phi"]["result"].trajectory.columns)


@pytest.fixture(scope="module", params=[0, 3])
def pole_drive(request, drive_factory):
    """Straight drive at 89.5 deg; seeds 0 and 3 leave the fine alignment 117 and -132 deg off in heading."""
    seed = request.param
    return seed, drive_factory("straight", origin_lla_deg=(89.5, 0.0, 100.0), imu_rate_hz=100.0, duration_s=1200.0,
                               seed=seed)


def test_near_pole_straight_drive(record_property, pole_drive):
    """At 89.5 deg the 17-state model navigates within the 2 m acceptance; the phi model is recorded.

    Gyrocompassing sees ``Omega cos(lat) = 0.13 deg/h`` there: the fine-alignment heading is wrong by
    radians, and the 17-state run re-initialises it from the GNSS course (applied at the end of fine
    alignment, with the drift the wrong heading put into the gyro biases taken out again). The phi
    model has no such step and diverges on both seeds (docs/bins500-17-state.md, bench/bench_pole.py):
    its outcome is recorded, not asserted.
    """
    from bins500_graph.calibration.file import calibration_from_dict, flat_parameters
    from bins500_graph.base.units import DPH_TO_RPS

    seed, rec = pole_drive
    out = {}
    for state_set, model in (("scale_misalign27", "bins500-17"), ("nav15", "bins500-17"), ("scale_misalign27", "phi")):
        key = f"{model}/{state_set}"
        try:
            r = evaluate(rec, {"filter": {"state_set": state_set, "model": model}}, None, 60, 180)
            out[key] = {"outage_60_m": r["forward"]["outage"]["60"], "pos_rms_h_m": r["forward"]["pos_rms_h_m"],
                        "heading_rms_deg": r["forward"]["heading_rms_deg"], "result": r["result"]}
        except Exception as exc:  # the phi model may fail near the pole: record it
            out[key] = {"error": repr(exc)}
        record_property(f"pole_seed{seed}_{key}", {k: v for k, v in out[key].items() if k != "result"})
    print(f"near-pole straight drive, seed {seed}: "
          f"{ {k: {n: v for n, v in o.items() if n != 'result'} for k, o in out.items()} }")
    for key in ("bins500-17/scale_misalign27", "bins500-17/nav15"):
        assert out[key]["outage_60_m"] <= 2.0, (key, out[key])
        assert out[key]["heading_rms_deg"] < 0.1, (key, out[key])
    res = out["bins500-17/scale_misalign27"]["result"]
    reinit = res.info["alignment"]["heading_reinit"]
    assert reinit["t_applied_s"] == res.info["alignment"]["fine"]["t_end_s"] < reinit["t_s"]
    # the gyro drift after the re-initialisation agrees with the truth (before the fix it was 0.16-0.21
    # deg/h off with a sigma of 0.02: the Earth rate seen with the wrong heading)
    truth = flat_parameters(calibration_from_dict(rec.meta.true_sensor_errors["residual"]))
    row = res.sensor_errors.loc[res.sensor_errors.index <= reinit["t_s"]].iloc[-1]
    for ax in "xy":
        name = f"gyro_bias_{ax}"
        err = row[name] / DPH_TO_RPS - truth[f"{name}_dph"]
        sd = row[f"sd_{name}"] / DPH_TO_RPS
        assert abs(err) < 4 * sd + 0.01, (name, err, sd)
