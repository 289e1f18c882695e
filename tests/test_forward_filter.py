"""The forward filter: error model against a numerical Jacobian of the mechanization, the robust
update, and runs on simulated drives against simulator truth (consistency, sensor errors, outliers,
outages)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.stats import chi2

from bins500_graph.base import earth
from bins500_graph.filter.phi import error_model as em
from bins500_graph.filter.ekf import RobustUpdater
from bins500_graph.filter.state import STATE_SETS, layout
from bins500_graph.base.transform import rpy_to_R, skew


# ---------------------------------------------------------------- state layouts

def test_state_sets_sizes_and_names():
    sizes = {name: layout(name).size for name in STATE_SETS}
    assert sizes == {"nav15": 15, "scale21": 21, "scale_misalign27": 27, "scale_zmisalign29": 29, "misalign27": 27, "full33": 33}
    lay = layout("full33")
    assert len(set(lay.labels)) == lay.size
    assert lay.labels[lay["att"].start + 2] == "att_d"
    assert lay.labels[lay["mg"].start + 1] == "mg_xz"
    assert tuple(layout("scale_zmisalign29").mg_pairs[0]) == (0, 2)


# ---------------------------------------------------------------- F against a numerical Jacobian

def _nav_rates(lat, lon, h, v, R, omega_b, f_b):
    """Continuous-time local-level mechanization (independent numpy implementation)."""
    r_m, r_n = earth.radii(lat)
    w_ie = np.array(earth.earth_rate_n(lat), float)
    w_en = np.array(earth.transport_rate_n(lat, h, v[0], v[1]), float)
    g_n, g_d = earth.gravity_normal(lat, h)
    dlat = v[0] / (r_m + h)
    dlon = v[1] / ((r_n + h) * np.cos(lat))
    dh = -v[2]
    dv = R @ f_b - np.cross(2 * w_ie + w_en, v) + np.array([g_n, 0.0, g_d])
    dR = R @ skew(omega_b) - skew(w_ie + w_en) @ R
    return dlat, dlon, dh, dv, dR


def _error_rate(x, lay, lat, lon, h, v, R, omega_b, f_b, model):
    """d/dt of the error state for a computed state = true state perturbed by x (phi convention)."""
    r_m, r_n = earth.radii(lat)
    p, dvel, phi = x[lay["pos"]], x[lay["vel"]], x[lay["att"]]
    lat_c = lat + p[0] / (r_m + h)
    lon_c = lon + p[1] / ((r_n + h) * np.cos(lat))
    h_c = h - p[2]
    v_c = v + dvel
    R_c = expm(-skew(phi)) @ R
    E_g, E_a = np.zeros((3, 3)), np.zeros((3, 3))
    if lay.has("sg"):
        E_g += np.diag(x[lay["sg"]])
        E_a += np.diag(x[lay["sa"]])
    for block, E, pairs in (("mg", E_g, lay.mg_pairs), ("ma", E_a, lay.ma_pairs)):
        if lay.has(block):
            for (i, j), val in zip(pairs, x[lay[block]]):
                E[i, j] += val
    omega_c = omega_b + x[lay["bg"]] + E_g @ omega_b
    f_c = f_b + x[lay["ba"]] + E_a @ f_b
    t = _nav_rates(lat, lon, h, v, R, omega_b, f_b)
    c = _nav_rates(lat_c, lon_c, h_c, v_c, R_c, omega_c, f_c)
    out = np.zeros(lay.size)
    out[lay["pos"]] = [(c[0] - t[0]) * (r_m + h), (c[1] - t[1]) * (r_n + h) * np.cos(lat), -(c[2] - t[2])]
    out[lay["vel"]] = c[3] - t[3]
    dPhi = -(c[4] @ R.T + R_c @ t[4].T)
    out[lay["att"]] = 0.5 * np.array([dPhi[2, 1] - dPhi[1, 2], dPhi[0, 2] - dPhi[2, 0], dPhi[1, 0] - dPhi[0, 1]])
    out[lay["bg"]] = -model[em.MD_BETA_G] * x[lay["bg"]]
    out[lay["ba"]] = -model[em.MD_BETA_A] * x[lay["ba"]]
    return out


@pytest.mark.parametrize("state_set", ["nav15", "full33"])
def test_system_matrix_matches_numerical_jacobian(state_set):
    lay = layout(state_set)
    lat, lon, h = np.radians(56.0), np.radians(37.0), 250.0
    v = np.array([8.0, -5.0, 0.3])
    R = rpy_to_R(0.05, -0.03, 2.0)
    omega_b = np.array([0.01, -0.02, 0.3])
    f_b = np.array([1.0, -0.5, -9.7])
    model = np.zeros(em.MODEL_SIZE)
    model[em.MD_BETA_G] = 1e-3
    model[em.MD_BETA_A] = 2e-3
    q = np.concatenate([R_to_q(R)])
    nav = np.concatenate([[lat, lon, h], v, q])
    F = em.system_matrix(lay, nav, omega_b, f_b, model)
    steps = np.full(lay.size, 1e-6)
    steps[lay["pos"]] = 1.0
    steps[lay["vel"]] = 1e-2
    F_num = np.zeros_like(F)
    for j in range(lay.size):
        e = np.zeros(lay.size)
        e[j] = steps[j]
        F_num[:, j] = (_error_rate(e, lay, lat, lon, h, v, R, omega_b, f_b, model)
                       - _error_rate(-e, lay, lat, lon, h, v, R, omega_b, f_b, model)) / (2 * steps[j])
    # F drops terms of order v / R (~2e-6 per metre of position error); everything else must agree
    scale = np.maximum(np.abs(F_num).max(axis=0), 1e-12)
    rel = np.abs(F - F_num) / scale
    pos_cols = lay["pos"]
    assert np.all(np.abs(F - F_num)[:, pos_cols] < 5e-6)
    other = np.ones(lay.size, bool)
    other[pos_cols] = False
    assert np.max(rel[:, other]) < 1e-4, np.unravel_index(np.argmax(rel[:, other]), rel[:, other].shape)


def R_to_q(R):
    from bins500_graph.base.transform import R_to_quat

    return R_to_quat(R)


# ---------------------------------------------------------------- robust update

def test_joseph_update_equals_standard_form_and_gates():
    rng = np.random.default_rng(0)
    n = 6
    A = rng.normal(size=(n, n))
    P0 = A @ A.T + n * np.eye(n)
    H = rng.normal(size=(2, n))
    R = np.diag([0.5, 0.7])
    z = np.array([0.3, -0.2])
    upd = RobustUpdater(0.999, 0.999999, np.zeros(n), np.full(n, np.inf))
    P = P0.copy()
    out = upd.update(P, z, H, R, "test")
    S = H @ P0 @ H.T + R
    K = P0 @ H.T @ np.linalg.inv(S)
    assert out.status == "accepted"
    assert np.allclose(out.dx, K @ z)
    assert np.allclose(P, P0 - K @ H @ P0, atol=1e-10)
    assert out.nis == pytest.approx(z @ np.linalg.solve(S, z))
    # a 100-sigma outlier is rejected and leaves P unchanged
    P = P0.copy()
    big = 100.0 * np.sqrt(np.diag(S))
    out = upd.update(P, big, H, R, "test")
    assert out.status == "rejected" and out.dx is None and np.array_equal(P, P0)
    # between the gates: R inflated by NIS / gate, so the normalised correction shrinks
    g_inf, g_rej = upd.gates(2)
    mid = np.linalg.cholesky(S) @ np.array([np.sqrt(0.5 * (g_inf + g_rej)), 0.0])
    out = upd.update(P0.copy(), mid, H, R, "test")
    assert out.status == "inflated" and out.inflation > 1.0


# ---------------------------------------------------------------- runs on simulated drives

@pytest.fixture(scope="module")
def figure8(drive_factory):
    return drive_factory("figure8", duration_s=700.0, align_s=60.0, imu_rate_hz=100.0, seed=21)


def test_ideal_drive_from_truth_stays_on_truth():
    from bins500_graph.evaluation.metrics import navigation_errors
    from bins500_graph.filter.forward import run_forward
    from bins500_graph.sim.simulate import simulate

    rec = simulate("figure8", duration_s=300.0, align_s=30.0, imu_rate_hz=100.0, seed=2, ideal=True)
    res = run_forward(rec, {"filter": {"state_set": "nav15"}}, init="truth")
    err = navigation_errors(res.trajectory, rec.truth)
    # measured 2026-12-18: 0.44 mm, 4.0e-5 m/s, 1.1e-5 deg over 300 s (bounds ~10x)
    assert err["pos_h"].max() < 4e-3
    assert err["vel_h"].max() < 4e-4
    assert np.degrees(np.abs(err["heading"]).max()) < 1e-4


def test_forward_from_truth_consistent_and_sensor_errors_within_3_sigma(figure8):
    from bins500_graph.calibration.file import calibration_from_dict, flat_parameters
    from bins500_graph.evaluation.metrics import forward_metrics, navigation_errors
    from bins500_graph.filter.forward import run_forward

    rec = figure8
    res = run_forward(rec, {"filter": {"state_set": "full33"}}, init="truth")
    truth = flat_parameters(calibration_from_dict(rec.meta.true_sensor_errors["residual"]))
    for name, value in res.final_sensor_errors.items():
        if value["estimated"] and name in truth:
            assert abs(value["estimate"] - truth[name]) < 3.0 * value["sd"], (name, value, truth[name])
    err = navigation_errors(res.trajectory, rec.truth)
    tr = res.trajectory.loc[err.index]
    for comp in ("pos_n", "pos_e", "vel_n", "vel_e", "att_d"):
        ratio = err[comp] / tr[f"sd_{comp}"]
        assert np.sqrt(np.mean(ratio ** 2)) < 1.5, comp
    inn = res.innovations
    for kind in ("gnss_pos", "gnss_vel"):
        nu = inn.loc[(inn["kind"] == kind) & (inn["status"] != "rejected"), ["nu_0", "nu_1", "nu_2"]].to_numpy()
        assert np.sqrt(np.mean(nu ** 2)) < 3.0
    m = forward_metrics(res, rec)
    assert m["reference"] == "truth" and m["pos_rms_h_m"] < 0.5


def test_multipath_outliers_rejected_and_solution_within_sigma(figure8):
    from bins500_graph.evaluation.metrics import navigation_errors
    from bins500_graph.filter.forward import run_forward

    rec = figure8
    outliers = rec.meta.true_sensor_errors["gnss_outliers"]
    res = run_forward(rec, {"filter": {"state_set": "scale21"}}, init="truth")
    inn = res.innovations[res.innovations["kind"] == "gnss_pos"]
    err = navigation_errors(res.epochs, rec.truth)
    for o in outliers:
        if o["size_m"] < 5.0:
            continue
        row = inn.iloc[np.argmin(np.abs(inn["t_s"].to_numpy() - o["t_s"]))]
        assert row["status"] in ("rejected", "inflated")
        k = np.argmin(np.abs(err.index.to_numpy() - o["t_s"]))
        sd = res.epochs.iloc[k][["sd_pos_n", "sd_pos_e"]].to_numpy()
        assert np.all(np.abs(err.iloc[k][["pos_n", "pos_e"]].to_numpy()) < 3 * sd + 0.05)


def test_gnss_mask_gives_autonomous_mode_and_bounded_drift(figure8, tmp_path):
    import pandas as pd

    from bins500_graph.evaluation.metrics import navigation_errors
    from bins500_graph.filter.forward import run_forward

    rec = figure8
    t_g = rec.gnss.index.to_numpy()
    mask = ~((t_g > 400.0) & (t_g <= 460.0))
    res = run_forward(rec, {"filter": {"state_set": "scale21", "output_rate_hz": 5.0}}, init="truth", gnss_mask=mask)
    modes = res.modes
    auto = modes[modes["mode"] == "ins_autonomous"]
    assert any((r.t_start_s <= 401.0) and (r.t_end_s >= 459.0) for r in auto.itertuples())
    err = navigation_errors(res.trajectory, rec.truth)
    inside = (err.index > 400) & (err.index <= 460)
    assert err.loc[inside, "pos_h"].max() < 2.0  # measured 2026-12-18: 0.64 m after 60 s without GNSS
    # the estimated sigma covers the drift
    sd_h = np.hypot(res.trajectory.loc[err.index[inside], "sd_pos_n"], res.trajectory.loc[err.index[inside], "sd_pos_e"])
    assert np.all(err.loc[inside, "pos_h"].to_numpy() < 3.5 * sd_h.to_numpy() + 0.1)
    assert np.median(np.diff(res.trajectory.index.to_numpy())) == pytest.approx(0.2, abs=1e-6)
    files = res.save(tmp_path)
    assert {p.name for p in files} >= {"forward_trajectory.parquet", "forward_info.json", "forward_modes.parquet"}
    back = pd.read_parquet(tmp_path / "forward_trajectory.parquet")
    assert len(back) == len(res.trajectory) and "sd_att_d" in back.columns


@pytest.mark.slow
def test_monte_carlo_nees_inside_95_percent_band():
    """20 seeds of a short drive: the mean NEES (per dof) at fixed epochs lies in the chi-square band."""
    from bins500_graph.evaluation.metrics import nees_per_dof
    from bins500_graph.filter.forward import run_forward
    from bins500_graph.sim.simulate import simulate

    n_runs, dof = 20, 9
    epochs = (150.0, 250.0, 350.0)
    values = {t: [] for t in epochs}
    for seed in range(n_runs):
        rec = simulate("figure8", duration_s=360.0, align_s=30.0, imu_rate_hz=100.0, seed=100 + seed)
        res = run_forward(rec, {"filter": {"state_set": "full33"}}, init="truth")
        nees = nees_per_dof(res, rec.truth)
        t = res.epochs.index.to_numpy()
        for te in epochs:
            values[te].append(nees[np.argmin(np.abs(t - te))])
    lo = chi2.ppf(0.025, n_runs * dof) / (n_runs * dof)
    hi = chi2.ppf(0.975, n_runs * dof) / (n_runs * dof)
    means = {te: float(np.mean(v)) for te, v in values.items()}
    print(f"MC mean NEES per dof {means}, 95 % band [{lo:.3f}, {hi:.3f}]")
    for te, m in means.items():
        assert lo <= m <= hi, (te, m, lo, hi, means)
