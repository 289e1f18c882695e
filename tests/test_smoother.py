"""Batch smoother end to end on simulated drives, and its linear algebra against dense references."""

import dataclasses

import numpy as np
import pandas as pd
import pytest
import scipy.sparse as sp

import gtsam  # a core dependency: a broken install fails here, never skips

from bins500_graph.calibration.file import calibration_from_dict  # noqa: E402
from bins500_graph.base.errors import Bins500Error  # noqa: E402
from bins500_graph.prefilter.stage import CleanImu, clean_imu  # noqa: E402
from bins500_graph.sim.simulate import simulate  # noqa: E402
from bins500_graph.smoother import smooth  # noqa: E402
from bins500_graph.smoother.calibration_state import CalibrationState  # noqa: E402
from bins500_graph.smoother.covariance import BLOCK, ChainArrowSystem, chain_arrow_marginals  # noqa: E402
from bins500_graph.base.tables import EULER_SD_COLUMNS, NAV_COLUMNS, TRAJECTORY_SD_COLUMNS  # noqa: E402
from bins500_graph.base.transform import R_to_rpy, lla_to_ned, rpy_to_R, wrap_angle  # noqa: E402
from bins500_graph.smoother.result import attitude_sd  # noqa: E402
from bins500_graph.base.units import RPS_TO_DPH  # noqa: E402

IMU_RATE_HZ = 100.0  # tests run at 100 Hz to stay fast
# ideal straight drive from a perturbed truth, measured 2026-12-18: position 0.074 mm, attitude 1.0e-7 rad,
# gyro bias 1.2e-6 deg/h, final/initial graph error 3e-13
ATOL_IDEAL_POS_M = 7.5e-4
ATOL_IDEAL_ATT_RAD = 1e-6
ATOL_IDEAL_GYRO_BIAS_DPH = 1.5e-5
HORIZONTAL_GYRO_BIAS_TOL_DPH = 0.02  # the acceptance target of the straight drive


# ------------------------------------------------------------------------------------------------
# linear algebra


def _random_chain_arrow(rng, N=7, nc=4):
    n = BLOCK * N + nc
    J_rows = []
    for k in range(N):
        # factors between k and k+1 and the calibration, plus unary factors
        A = np.zeros((40, n))
        A[:, BLOCK * k:BLOCK * (k + 1)] = rng.standard_normal((40, BLOCK))
        if k + 1 < N:
            A[:, BLOCK * (k + 1):BLOCK * (k + 2)] = rng.standard_normal((40, BLOCK))
        A[:, BLOCK * N:] = rng.standard_normal((40, nc))
        # factors of very different weight (FOG rotation 1e6 against metres) and state scales
        A *= 10.0 ** rng.uniform(0, 6)
        A *= 10.0 ** rng.uniform(-1, 2, size=n)
        J_rows.append(A)
    J = np.vstack(J_rows)
    return J.T @ J, J


def test_chain_arrow_marginals_equal_dense_inverse():
    rng = np.random.default_rng(0)
    H, J = _random_chain_arrow(rng)
    N, nc = 7, 4
    marg = chain_arrow_marginals(sp.csr_matrix(H), N, nc)
    from_jacobian = ChainArrowSystem(None, N, nc, jacobian=sp.csr_matrix(J)).marginals()
    assert np.allclose(from_jacobian.keyframe, marg.keyframe, rtol=1e-9, atol=0)
    assert np.allclose(from_jacobian.calibration, marg.calibration, rtol=1e-9, atol=0)
    # dense reference on the Jacobi-scaled matrix (the raw one has condition ~1e14)
    d = 1.0 / np.sqrt(np.diag(H))
    Hinv = d[:, None] * np.linalg.inv(d[:, None] * H * d[None, :]) * d[None, :]
    for k in range(N):
        blk = Hinv[BLOCK * k:BLOCK * (k + 1), BLOCK * k:BLOCK * (k + 1)]
        assert np.allclose(marg.keyframe[k], blk, rtol=1e-6, atol=1e-9 * np.abs(blk).max())
        cross = Hinv[BLOCK * k:BLOCK * (k + 1), BLOCK * N:]
        assert np.allclose(marg.keyframe_calibration[k], cross, rtol=1e-6, atol=1e-9 * np.abs(cross).max())
    assert np.allclose(marg.calibration, Hinv[BLOCK * N:, BLOCK * N:], rtol=1e-8)


def test_chain_arrow_damped_solve_equals_dense():
    rng = np.random.default_rng(1)
    H, _ = _random_chain_arrow(rng)
    g = rng.standard_normal(H.shape[0])
    system = ChainArrowSystem(sp.csr_matrix(H), 7, 4)
    for lam in (0.0, 1e-3, 10.0):
        x = system.solve(g, lam)
        d = 1.0 / np.sqrt(np.diag(H))
        Hs = d[:, None] * H * d[None, :]
        ref = d * np.linalg.solve(Hs + lam * np.eye(len(d)), d * g)
        assert np.allclose(x, ref, rtol=1e-7, atol=1e-12 * np.abs(ref).max())


def test_chain_arrow_rejects_other_structures():
    H = sp.identity(2 * BLOCK, format="csr").tolil()
    H[0, BLOCK + 1] = H[BLOCK + 1, 0] = 0.1
    ChainArrowSystem(H.tocsr(), 2, 0)  # neighbours: fine
    H3 = sp.identity(3 * BLOCK, format="lil")
    H3[0, 2 * BLOCK] = H3[2 * BLOCK, 0] = 0.1
    with pytest.raises(Bins500Error):
        ChainArrowSystem(H3.tocsr(), 3, 0)


# ------------------------------------------------------------------------------------------------
# end to end


def _calibrated(rec, calibration):
    return clean_imu(rec, calibration, None)


def _perturbed_truth(rec):
    init = rec.truth.copy()
    init["heading"] = init["heading"] + 2e-3
    init["roll"] = init["roll"] - 5e-4
    init["lat"] = init["lat"] + 3e-7  # 2 m
    init["vel_e"] = init["vel_e"] + 0.1
    return init


def _truth_at(rec, t):
    return rec.truth.reindex(pd.Index(t), method="nearest", tolerance=1e-6)


@pytest.fixture(scope="module")
def ideal_straight(drive_factory):
    rec = drive_factory("straight", duration_s=420.0, align_s=120.0, imu_rate_hz=IMU_RATE_HZ, gnss_rate_hz=1.0,
                   seed=2, ideal=True)
    fac = calibration_from_dict(rec.meta.factory_calibration)
    res = smooth(rec, _calibrated(rec, fac), _perturbed_truth(rec), {"calibration_states": "scale"}, fac)
    return rec, res


def test_ideal_drive_recovers_truth_and_solver_iterated(ideal_straight):
    rec, res = ideal_straight
    log = res.solver_log
    assert res.info["solver"]["ok"]
    assert res.info["solver"]["iterations"] >= 2
    assert log["error"].iloc[-1] < 1e-10 * log["error"].iloc[0]
    tr = _truth_at(rec, res.trajectory.index.to_numpy())
    ned = lla_to_ned(res.trajectory["lat"].to_numpy(), res.trajectory["lon"].to_numpy(),
                     res.trajectory["h"].to_numpy(), tr["lat"].iloc[0], tr["lon"].iloc[0], tr["h"].iloc[0])
    ned_t = lla_to_ned(tr["lat"].to_numpy(), tr["lon"].to_numpy(), tr["h"].to_numpy(),
                       tr["lat"].iloc[0], tr["lon"].iloc[0], tr["h"].iloc[0])
    assert np.abs(ned - ned_t).max() < ATOL_IDEAL_POS_M
    for c in ("roll", "pitch", "heading"):
        assert np.abs(wrap_angle(res.trajectory[c] - tr[c])).max() < ATOL_IDEAL_ATT_RAD
    gyro = res.bias[["gyro_bias_x", "gyro_bias_y", "gyro_bias_z"]].to_numpy() * RPS_TO_DPH
    assert np.abs(gyro).max() < ATOL_IDEAL_GYRO_BIAS_DPH


def test_result_tables_and_sigmas(ideal_straight):
    _, res = ideal_straight
    traj = res.trajectory
    assert list(traj.columns) == list(NAV_COLUMNS + TRAJECTORY_SD_COLUMNS + EULER_SD_COLUMNS)
    for col in TRAJECTORY_SD_COLUMNS + EULER_SD_COLUMNS:
        assert np.all(np.isfinite(traj[col])) and np.all(traj[col] > 0), col
    # a level drive: the NED heading-error sigma is the heading sigma, and a rotation about the
    # vertical keeps the sum of the two level variances
    assert np.abs(traj["pitch"]).max() < 0.02 and np.abs(traj["roll"]).max() < 0.02
    np.testing.assert_allclose(traj["sd_att_d"], traj["sd_heading"], rtol=1e-3)
    np.testing.assert_allclose(np.hypot(traj["sd_att_n"], traj["sd_att_e"]), np.hypot(traj["sd_roll"], traj["sd_pitch"]),
                               rtol=1e-3)
    assert np.all(np.diff(traj.index.to_numpy()) > 0)
    assert set(res.residuals) >= {"imu", "gnss_position", "gnss_velocity", "zero_velocity", "bias"}
    assert res.residuals["imu"].shape[1] == 9
    assert list(res.calibration.index) == list(CalibrationState.select("scale").names)
    assert np.all(res.calibration["sd"] <= res.calibration["prior_sd"] * (1 + 1e-9))
    cov = res.calibration_covariance
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)


def test_attitude_sigmas_level_case_equal_the_euler_ones():
    """Level attitude: the Euler-rate map is the heading rotation, so the Euler sigmas are the body-axis
    ones; with heading 0 the NED attitude-error sigmas are the same numbers, and for any heading the down
    component is the heading sigma."""
    rng = np.random.default_rng(4)
    A = rng.standard_normal((3, 3)) * 1e-3
    cov_b = np.stack([A @ A.T + 1e-8 * np.eye(3)] * 3)
    heading = np.array([0.0, 0.7, -2.5])
    zeros = np.zeros(3)
    sd_att, sd_eul = attitude_sd(rpy_to_R(zeros, zeros, heading), cov_b, zeros, zeros, heading)
    np.testing.assert_allclose(sd_eul, np.sqrt(np.diagonal(cov_b, axis1=1, axis2=2)), rtol=1e-12)
    np.testing.assert_allclose(sd_att[0], sd_eul[0], rtol=1e-12)
    np.testing.assert_allclose(sd_att[:, 2], sd_eul[:, 2], rtol=1e-12)
    np.testing.assert_allclose(np.hypot(sd_att[:, 0], sd_att[:, 1]), np.hypot(sd_eul[:, 0], sd_eul[:, 1]), rtol=1e-12)


def test_attitude_sigmas_match_sampled_perturbations():
    """A tilted attitude: perturb on the right (GTSAM's convention, R = R_hat Exp(delta_b)), and the sampled
    spread of the NED rotation vector and of the Euler angles gives the two sigma sets."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(5)
    roll, pitch, heading = np.array([0.3]), np.array([-0.4]), np.array([2.0])
    R_hat = rpy_to_R(roll, pitch, heading)
    A = rng.standard_normal((3, 3)) * 2e-3
    cov_b = A @ A.T
    sd_att, sd_eul = attitude_sd(R_hat, cov_b[None], roll, pitch, heading)
    delta_b = rng.multivariate_normal(np.zeros(3), cov_b, size=40_000)
    R = R_hat[0] @ Rotation.from_rotvec(delta_b).as_matrix()
    phi_n = Rotation.from_matrix(R @ R_hat[0].T).as_rotvec()
    rpy = np.column_stack(R_to_rpy(R))
    d_eul = wrap_angle(rpy - np.r_[roll, pitch, heading])
    np.testing.assert_allclose(phi_n.std(axis=0), sd_att[0], rtol=0.02)
    np.testing.assert_allclose(d_eul.std(axis=0), sd_eul[0], rtol=0.02)


def test_gnss_mask_removes_fixes(ideal_straight):
    rec, full = ideal_straight
    fac = calibration_from_dict(rec.meta.factory_calibration)
    mask = np.ones(len(rec.gnss), dtype=bool)
    t = rec.gnss.index.to_numpy()
    mask[(t > 200.0) & (t < 260.0)] = False
    res = smooth(rec, _calibrated(rec, fac), _perturbed_truth(rec), {"calibration_states": "none"}, fac,
                 gnss_mask=mask)
    assert res.info["n_gnss_position"] == full.info["n_gnss_position"] - int((~mask).sum())
    inside = (res.trajectory.index > 200.0) & (res.trajectory.index < 260.0)
    # position sigma grows inside the outage, and is the same as with GNSS far from it
    sd = res.trajectory["sd_pos_n"]
    assert sd.loc[230.0] > 1.2 * sd.loc[190.0]
    assert sd.loc[100.0] == pytest.approx(full.trajectory["sd_pos_n"].loc[100.0], rel=0.05)
    assert res.calibration.empty


def test_bad_inputs_raise():
    rec = simulate("straight", duration_s=200.0, align_s=60.0, imu_rate_hz=IMU_RATE_HZ, seed=1, ideal=True)
    fac = calibration_from_dict(rec.meta.factory_calibration)
    with pytest.raises(Bins500Error):
        smooth(rec, CleanImu.from_increments(rec.imu), rec.truth.drop(columns=["heading"]), {}, fac)
    with pytest.raises(Bins500Error):
        smooth(rec, CleanImu.from_increments(rec.imu), rec.truth, {}, fac, gnss_mask=np.ones(3, dtype=bool))
    with pytest.raises(Bins500Error):
        smooth(rec, CleanImu.from_increments(rec.imu), rec.truth, {"smoother": {"no_such_key_s": 1.0}}, fac)


def test_figure8_recovers_z_gyro_scale():
    """Ideal figure-8 drive, prefilter told a z-gyro scale 300 ppm off: the smoother finds it."""
    rec = simulate("figure8", duration_s=900.0, align_s=120.0, imu_rate_hz=IMU_RATE_HZ, gnss_rate_hz=1.0,
                   seed=5, ideal=True)
    fac = calibration_from_dict(rec.meta.factory_calibration)
    true = calibration_from_dict(rec.meta.true_sensor_errors["calibration"])
    g = fac.gyro
    wrong = dataclasses.replace(fac, gyro=dataclasses.replace(g, scale=g.scale + np.array([0.0, 0.0, 300e-6])),
                                sd={**fac.sd, "gyro_scale_z_ppm": 3000.0})
    res = smooth(rec, _calibrated(rec, wrong), _perturbed_truth(rec),
                 {"calibration_states": "custom", "calibration_custom": ["gyro_scale_z_ppm", "accel_scale_z_ppm"]},
                 wrong)
    cs = CalibrationState.select("custom", ["gyro_scale_z_ppm"])
    truth_ppm = cs.true_correction(true, wrong)[0] * cs.to_human[0]
    est = res.calibration.loc["gyro_scale_z_ppm"]
    assert truth_ppm == pytest.approx(-300.0, abs=1.0)
    assert est["sd"] < 0.1 * est["prior_sd"]
    assert abs(est["estimate"] - truth_ppm) < max(3 * est["sd"], 0.03 * abs(truth_ppm))


@pytest.fixture(scope="module")
def noisy_straight(drive_factory):
    rec = drive_factory("straight", duration_s=1800.0, imu_rate_hz=IMU_RATE_HZ, gnss_rate_hz=1.0, seed=3)
    fac = calibration_from_dict(rec.meta.factory_calibration)
    res = smooth(rec, _calibrated(rec, fac), _perturbed_truth(rec),
                 {"calibration_states": "scale_misalign", "gnss": {"robust_kernel": "cauchy"}}, fac)
    return rec, fac, res


def _true_residual_bias(rec, fac, t):
    true = calibration_from_dict(rec.meta.true_sensor_errors["calibration"])
    temp = np.interp(t, rec.temperature.index.to_numpy(), rec.temperature["temp_c"].to_numpy())
    out = {}
    for triad in ("gyro", "accel"):
        b = true.triad(triad).bias_at(temp) - fac.triad(triad).bias_at(temp)
        gm = np.stack([np.interp(t, rec.truth.index.to_numpy(), rec.truth[f"{triad}_gm_{a}"].to_numpy())
                       for a in "xyz"], axis=1)
        out[triad] = b + gm
    return out


def test_straight_drive_horizontal_gyro_bias(noisy_straight):
    """A smoother in a fixed tangent frame misses the cross-track bias by ~0.6 deg/h; ECEF does not."""
    rec, fac, res = noisy_straight
    t = res.bias.index.to_numpy()
    truth = _true_residual_bias(rec, fac, t)["gyro"]
    est = res.bias[["gyro_bias_x", "gyro_bias_y", "gyro_bias_z"]].to_numpy()
    sd = res.bias[["sd_gyro_bias_x", "sd_gyro_bias_y", "sd_gyro_bias_z"]].to_numpy()
    drive = t > 600.0  # after the alignment
    err_dph = np.sqrt(np.mean((est[drive] - truth[drive]) ** 2, axis=0)) * RPS_TO_DPH
    assert np.all(err_dph[:2] < HORIZONTAL_GYRO_BIAS_TOL_DPH), err_dph
    z = np.abs(est[drive, 2] - truth[drive, 2]) / sd[drive, 2]
    assert np.median(z) < 3.0


def test_straight_drive_consistency(noisy_straight):
    """z-scores of the attitude and of the six biases against the truth, both RMS and spread two-sided.

    Over one drive each component's error is nearly constant (std of z over time 0.02-0.7, measured), so
    the nine components are about nine draws, not thousands: for a consistent smoother the pooled RMS(z)
    is about sqrt(chi2(9) / 9) (95 %: 0.52 .. 1.45) and the median |z| about 0.674 (N(0, 1)); the bands
    below are those widened a little (measured with seed 3: RMS 1.10, median 0.86).  Sigmas 3x too small
    or 3x too large fail both."""
    rec, fac, res = noisy_straight
    t = res.trajectory.index.to_numpy()
    tr = _truth_at(rec, t)
    zs = []
    for c in ("roll", "pitch", "heading"):
        z = wrap_angle(res.trajectory[c].to_numpy() - tr[c].to_numpy()) / res.trajectory[f"sd_{c}"].to_numpy()
        zs.append(z[t > 600.0])
    tb = res.bias.index.to_numpy()
    truth = _true_residual_bias(rec, fac, tb)
    for triad in ("gyro", "accel"):
        est = res.bias[[f"{triad}_bias_{a}" for a in "xyz"]].to_numpy()
        sd = res.bias[[f"sd_{triad}_bias_{a}" for a in "xyz"]].to_numpy()
        zs.extend(((est - truth[triad]) / sd)[tb > 600.0].T)
    pooled = np.concatenate(zs)
    rms_z, med_z = float(np.sqrt(np.mean(pooled ** 2))), float(np.median(np.abs(pooled)))
    assert 0.5 < rms_z < 1.6, (rms_z, [float(np.sqrt(np.mean(z ** 2))) for z in zs])
    assert 0.674 / 2.2 < med_z < 0.674 * 2.0, med_z
    # GNSS whitened residuals close to unit variance away from outliers
    r = res.residuals["gnss_velocity"]
    assert 0.5 < np.median(r ** 2) / 0.455 < 2.0  # median of chi-square(1) = 0.455 (measured 1.04)
    assert res.info["timing"]["solve_s"] > 0
