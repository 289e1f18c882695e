"""Joint calibration over several drives of one unit (issue 20): the linear algebra against a second
implementation, and the acceptance on three simulated drives at temperatures 20 degC apart."""

import numpy as np
import pytest

gtsam = pytest.importorskip("gtsam")

from bins500_graph.base.files import file_sha256  # noqa: E402
from bins500_graph.calibration.file import demo_factory_path, load_calibration, load_demo_factory  # noqa: E402
from bins500_graph.calibration.joint import DriveContribution, combine_drives  # noqa: E402
from bins500_graph.calibration.posterior import BIAS_NAMES  # noqa: E402
from bins500_graph.config import load_config  # noqa: E402
from bins500_graph.config.smoother import SmootherSettings  # noqa: E402
from bins500_graph.io.mcap import write_recording  # noqa: E402
from bins500_graph.sim.simulate import simulate  # noqa: E402
from conftest import read_valid_summary  # noqa: E402

N_SIGMA = 3.0
# reduced size of the acceptance (issue 20 names 1 kHz, 30-min drives): 100 Hz and 10-20 min drives
IMU_RATE_HZ = 100.0
DRIVES = (("demo", {"duration_s": 1200.0}, -20.0, 11), ("figure8", {"duration_s": 600.0}, 0.0, 12),
          ("straight", {"duration_s": 900.0, "align_s": 300.0}, 20.0, 13))
UNIT_SEED = 7


# ------------------------------------------------------------------------------------------------
# the joint normal equations against stacked square-root-information least squares


def _sqrt_rows(info):
    w, V = np.linalg.eigh(info)
    keep = w > 1e-12 * w.max()
    return (V[:, keep] * np.sqrt(w[keep])).T


def test_combine_drives_equals_stacked_least_squares():
    """Drives that see (bias, 2 corrections) with random information; the unit's bias, its thermal
    coefficient, the corrections, the scale's thermal coefficient and per-drive turn-on biases solved by
    combine_drives equal the weighted least squares of the stacked whitened rows (lstsq, another algorithm)."""
    rng = np.random.default_rng(3)
    factory = load_demo_factory()
    cfg = load_config(None, {"smoother": {"calibration_output": {"gyro_bias_repeatability_dph": 0.02,
                                                                 "accel_bias_repeatability_mg": 0.01}}})
    settings = SmootherSettings.from_config(cfg)
    names = BIAS_NAMES + ("gyro_scale_z_ppm", "accel_misalign_xy_arcsec")
    n = len(names)
    dT = [-20.0, 0.5, 19.0]
    drives = []
    for d in range(3):
        A = rng.normal(size=(n + 4, n)) * rng.uniform(0.1, 30.0, n)
        info = A.T @ A
        x_hat = rng.normal(size=n)
        drives.append(DriveContribution(label=f"d{d}", names=names, information=info, vector=info @ x_hat,
                                        temp_delta_c=dT[d], duration_s=600.0 * (d + 1)))
    bias_prior = np.full(6, 0.2)
    calib_prior = np.array([100.0, 30.0])
    sol = combine_drives(drives, factory, settings, bias_prior_sd=bias_prior, calibration_prior_sd=calib_prior)
    p = len(sol.names)
    assert sol.names[:n] == names and "gyro_scale_temp_z_ppm_per_c" in sol.names and \
        "accel_bias_temp_z_mg_per_c" in sol.names
    # stacked problem: z = [theta, e_1, e_2, e_3]; rows of each drive: R_d (J_d z - x_hat_d)
    rows, rhs = [], []
    nz = p + 18
    for d, drv in enumerate(drives):
        J = np.zeros((n, nz))
        J[:, :n] = np.eye(n)
        for i in range(6):
            J[i, sol.names.index(BIAS_NAMES[i].replace("_bias_", "_bias_temp_").replace("_dph", "_dph_per_c")
                                 .replace("_mg", "_mg_per_c"))] = dT[d]
            J[i, p + 6 * d + i] = 1.0
        J[6, sol.names.index("gyro_scale_temp_z_ppm_per_c")] = dT[d]
        R = _sqrt_rows(drv.information)
        x_hat = np.linalg.solve(drv.information, drv.vector)
        rows.append(R @ J)
        rhs.append(R @ x_hat)
    rows.append(np.diag(np.r_[1.0 / sol.prior_sd, np.zeros(18)])[:p])
    rhs.append(np.zeros(p))
    for d in range(3):
        E = np.zeros((6, nz))
        E[:, p + 6 * d: p + 6 * d + 6] = np.diag(1.0 / sol.turn_on_sd[d])
        rows.append(E)
        rhs.append(np.zeros(6))
    M, y = np.vstack(rows), np.concatenate(rhs)
    z, *_ = np.linalg.lstsq(M, y, rcond=None)
    cov = np.linalg.inv(M.T @ M)
    np.testing.assert_allclose(sol.estimate, z[:p], rtol=1e-7, atol=1e-9 * np.abs(z[:p]).max())
    np.testing.assert_allclose(np.sqrt(np.diag(sol.covariance)), np.sqrt(np.diag(cov[:p, :p])), rtol=1e-7)
    np.testing.assert_allclose(sol.turn_on, z[p:].reshape(3, 6), rtol=1e-6, atol=1e-9)


# ------------------------------------------------------------------------------------------------
# acceptance (reduced size): three drives of one unit, 20 degC apart


@pytest.fixture(scope="module")
def joint_run(tmp_path_factory):
    from bins500_graph.cli.commands.calibrate_joint import run

    tmp = tmp_path_factory.mktemp("joint")
    paths = []
    for profile, kw, temp_offset, seed in DRIVES:
        rec = simulate(profile, imu_rate_hz=IMU_RATE_HZ, seed=seed, unit_seed=UNIT_SEED, temp_offset_c=temp_offset,
                       **kw)
        path = tmp / f"{profile}.mcap"
        write_recording(path, rec)
        paths.append(path)
    run(recordings=paths, calib=demo_factory_path(), output=tmp / "joint.yaml", config=None, force=False,
        out=tmp / "run", json_out=False)
    return tmp, paths, read_valid_summary(tmp / "run")


@pytest.mark.xdist_group("joint")
def test_joint_makes_new_parameters_observable_within_3_sigma(joint_run):
    """Issue 20: at least four parameters observable jointly that no single drive makes observable, each
    within 3 sigma of the simulator's truth (measured: 6, the three gyro bias thermal coefficients, two
    accelerometer bias thermal coefficients and the y accelerometer scale; largest |z| 1.3)."""
    _, _, s = joint_run
    cal = s["calibration"]
    gained = [n for n, e in cal.items() if e["observable"] and not e["observable_in"]]
    assert len(gained) >= 4, gained
    assert set(gained) == set(s["joint"]["gained"])
    assert {"gyro_bias_temp_x_dph_per_c", "gyro_bias_temp_y_dph_per_c", "gyro_bias_temp_z_dph_per_c"} <= set(gained)
    for name, e in cal.items():
        if e["observable"]:
            assert abs(e["refined"] - e["truth"]) < N_SIGMA * e["sd"], (name, e)
        else:
            assert e["refined"] == e["factory"], name
    # what every drive made observable alone stays observable jointly
    for d in s["drives"]:
        for name in d["observable"]:
            assert cal[name]["observable"], (d["label"], name)


@pytest.mark.xdist_group("joint")
def test_joint_provenance_lists_every_drive(joint_run):
    tmp, paths, s = joint_run
    assert [d["sha256"] for d in s["drives"]] == [file_sha256(p) for p in paths]
    temps = [d["temp_delta_c"] for d in s["drives"]]
    assert np.all(np.diff(temps) > 10.0), temps  # 20 degC apart in the preset law
    refined = load_calibration(tmp / "joint.yaml")
    prov = refined.provenance
    assert [r["sha256"] for r in prov["source_recordings"]] == [file_sha256(p) for p in paths]
    assert prov["parent_calibration_sha256"] == file_sha256(demo_factory_path())
    assert [d["label"] for d in prov["joint"]["drives"]] == [p.stem for p in paths]
    assert s["solver"]["ok"] and s["joint"]["n_drives"] == 3
    # the thermal coefficients written are factory + the joint correction
    t = s["calibration"]["gyro_bias_temp_x_dph_per_c"]
    assert refined.gyro.bias_temp[0] * 3600 * 180 / np.pi == pytest.approx(t["refined"], rel=1e-9)
    assert t["refined"] == pytest.approx(t["factory"] + t["correction"], rel=1e-9)


@pytest.mark.xdist_group("joint")
def test_existing_output_refused(joint_run):
    from bins500_graph.base.errors import Bins500Error
    from bins500_graph.cli.commands.calibrate_joint import run

    tmp, paths, _ = joint_run
    with pytest.raises(Bins500Error) as err:
        run(recordings=paths, calib=demo_factory_path(), output=tmp / "joint.yaml", config=None, force=False,
            out=tmp / "run2", json_out=False)
    assert err.value.exit_code == 3
    with pytest.raises(Bins500Error, match="twice"):
        run(recordings=[paths[0], paths[0]], calib=demo_factory_path(), output=tmp / "other.yaml", config=None,
            force=False, out=tmp / "run3", json_out=False)


@pytest.mark.xdist_group("joint")
def test_plan_of_each_drive_predicts_its_calibration(joint_run):
    """bins500 plan ROUTE.mcap on each drive (linearised at its truth, no solve) against the sigmas and
    verdicts calibrate reported on it (issue 20: within 30 %, >= 90 % of the verdicts; measured: within
    0.1 %, all verdicts equal)."""
    import pandas as pd

    from bins500_graph.cli.commands.plan import run

    tmp, paths, s = joint_run
    table = pd.read_parquet(tmp / "run" / "calibration.parquet")
    for path, d in zip(paths, s["drives"]):
        out = tmp / f"plan_{path.stem}"
        run(route=path, profile=None, duration=None, calib=demo_factory_path(), config=None, out=out,
            manoeuvres=False)
        pred = read_valid_summary(out)["predicted"]
        est = [n for n in table.index if np.isfinite(table.loc[n, f"posterior_sd_{d['label']}"])]
        assert len(est) == 24
        ratio = np.array([pred[n]["sd"] / table.loc[n, f"posterior_sd_{d['label']}"] for n in est])
        assert np.all(np.abs(ratio - 1.0) < 0.30), dict(zip(est, ratio))
        agree = np.mean([pred[n]["observable"] == (n in d["observable"]) for n in est])
        assert agree >= 0.90, (path.stem, agree)


def test_second_outer_iteration_moves_little():
    """Two short drives, two passes: the second pass (drives primed at the joint estimate, their estimates
    shifted back by the primed values) lands within a sigma of the first (measured on the acceptance drives:
    0.61 sigma at most) and keeps the gyro biases within 3 sigma of truth."""
    from bins500_graph.calibration.file import calibration_from_dict, flat_parameters
    from bins500_graph.calibration.joint import joint_calibrate

    recs = [simulate("figure8", duration_s=300.0, align_s=60.0, imu_rate_hz=50.0, seed=31, unit_seed=UNIT_SEED,
                     temp_offset_c=-10.0),
            simulate("straight", duration_s=400.0, align_s=120.0, imu_rate_hz=50.0, seed=32, unit_seed=UNIT_SEED,
                     temp_offset_c=10.0)]
    factory = calibration_from_dict(recs[0].meta.factory_calibration)
    truth = flat_parameters(calibration_from_dict(recs[0].meta.true_sensor_errors["calibration"]))
    jr = joint_calibrate(recs, factory, load_config(), outer_iterations=2)
    assert len(jr.info["outer_shift_sigma"]) == 1 and 0.0 < jr.info["outer_shift_sigma"][0] < 1.0
    for axis in "xyz":
        row = jr.table.loc[f"gyro_bias_{axis}_dph"]
        assert row["observable"] and abs(row["refined"] - truth[f"gyro_bias_{axis}_dph"]) < N_SIGMA * row["sd"]
