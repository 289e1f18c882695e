"""bins500 plan (issue 20): the predicted calibration sigmas and verdicts against what calibrate reports
on a simulated drive of the route, and the manoeuvre ranking against the physics of observability."""

import numpy as np
import pytest

gtsam = pytest.importorskip("gtsam")

from bins500_graph.calibration.file import demo_factory_path, load_demo_factory  # noqa: E402
from bins500_graph.calibration.pipeline import calibrate  # noqa: E402
from bins500_graph.calibration.planner import MANOEUVRES, plan_route, simulate_route  # noqa: E402
from bins500_graph.config import load_config  # noqa: E402
from bins500_graph.sim.simulate import simulate  # noqa: E402
from conftest import read_valid_summary  # noqa: E402

pytestmark = pytest.mark.xdist_group("plan")

# issue 20: predicted sd within 30 % of calibrate's, verdicts agree for >= 90 % (measured on these
# routes: every sd within 0.1 %, every verdict equal; the bounds are the issue's)
SD_REL_TOL = 0.30
VERDICT_AGREEMENT = 0.90
# reduced size: short drives at 100 Hz for calibrate (the route planned at the planner's 50 Hz)
ROUTES = (("sine", {"duration_s": 600.0}, 21), ("spin", {"duration_s": 420.0}, 22),
          ("hills", {"duration_s": 420.0}, 23), ("static", {"duration_s": 600.0}, 24))


def compare(plan_table, calib_table):
    est = [n for n in calib_table.index if np.isfinite(calib_table.loc[n, "posterior_sd"])]
    ratio = plan_table.loc[est, "sd"].to_numpy(float) / calib_table.loc[est, "posterior_sd"].to_numpy(float)
    agree = float(np.mean(plan_table.loc[est, "observable"].to_numpy(bool)
                          == calib_table.loc[est, "observable"].to_numpy(bool)))
    return est, ratio, agree


@pytest.mark.parametrize("profile, kw, seed", ROUTES, ids=[r[0] for r in ROUTES])
def test_predicted_sd_matches_calibrate(profile, kw, seed):
    cfg = load_config()
    factory = load_demo_factory()
    rec = simulate(profile, imu_rate_hz=100.0, seed=seed, **kw)
    achieved = calibrate(rec, factory, cfg).table
    plan = plan_route(simulate_route(profile, seed=seed, **kw), factory, cfg, manoeuvres={})
    est, ratio, agree = compare(plan.table, achieved)
    assert len(est) == 24
    assert np.all(np.abs(ratio - 1.0) < SD_REL_TOL), dict(zip(est, ratio))
    assert agree >= VERDICT_AGREEMENT, agree
    # thermal coefficients: not estimated by one drive, predicted so
    assert not plan.table.loc["gyro_bias_temp_x_dph_per_c", "observable"]


def test_manoeuvres_follow_the_physics():
    """On a straight road the gyro z scale is not observable (no sustained yaw rate: sd ratio 1.00).
    Figure-eights turn the vehicle for minutes while GNSS velocity measures the heading: they shrink the
    gyro z scale sd most (measured 100 -> 61 ppm in 600 s) and rank first.  Turns in place rotate as
    much, but at standstill GNSS sees no heading: little gain (measured 98 ppm).  A stop adds no rotation
    (scale sds within 1 %).  Information only adds: no sd grows with a manoeuvre."""
    cfg = load_config()
    factory = load_demo_factory()
    route = simulate_route("straight", duration_s=900.0, align_s=300.0, seed=5)
    plan = plan_route(route, factory, cfg)
    base = {n: v.posterior_sd for n, v in plan.verdicts.items() if v.posterior_sd is not None}
    assert not plan.verdicts["gyro_scale_z_ppm"].observable
    assert plan.verdicts["gyro_scale_z_ppm"].sd_ratio > 0.95
    man = plan.manoeuvres
    assert set(man.index) == set(MANOEUVRES)
    assert man.index[0] == "figure8", man
    g = plan.gains
    assert g["figure8"]["gyro_scale_z_ppm"] < 0.75 * base["gyro_scale_z_ppm"]
    assert g["turn_in_place"]["gyro_scale_z_ppm"] > g["figure8"]["gyro_scale_z_ppm"]
    for p in base:
        if "_scale_" in p:
            assert g["stop"][p] > 0.99 * base[p], p
    for name, after in g.items():
        for p, sd in after.items():
            assert sd <= base[p] * (1.0 + 1e-9), (name, p)


def test_plan_command_writes_predicted(tmp_path):
    from bins500_graph.cli.commands.plan import run

    run(route=None, profile="figure8", duration=300.0, calib=demo_factory_path(), config=None, out=tmp_path / "run",
        manoeuvres=False)
    s = read_valid_summary(tmp_path / "run")
    assert s["command"] == "plan" and len(s["predicted"]) == 36
    assert set(s["predicted"]) == set(load_calibrate_names())
    assert s["predicted"]["gyro_bias_z_dph"]["observable"] and s["predicted"]["gyro_bias_z_dph"]["sd"] > 0
    assert s["predicted"]["gyro_bias_temp_x_dph_per_c"]["sd"] is None
    assert (tmp_path / "run" / "plan.parquet").is_file()


def load_calibrate_names():
    from bins500_graph.calibration.file import PARAMETER_NAMES

    return PARAMETER_NAMES


def test_calibrate_with_plan_reports_predicted_against_achieved(tmp_path):
    """bins500 plan --profile figure8, then bins500 calibrate --plan on a simulated drive of that route:
    the summary and the report carry the predicted sigma beside the achieved posterior sigma."""
    from bins500_graph.cli.commands.calibrate import run as calibrate_run
    from bins500_graph.cli.commands.plan import run as plan_run
    from bins500_graph.io.mcap import write_recording
    from bins500_graph.report import write_report

    kw = {"duration_s": 300.0}
    plan_run(route=None, profile="figure8", duration=kw["duration_s"], calib=demo_factory_path(), config=None,
             out=tmp_path / "plan", manoeuvres=False, seed=2)
    # the same route: plan's --profile takes the profile's default standstill, so does the drive
    rec = simulate("figure8", duration_s=kw["duration_s"], imu_rate_hz=100.0, seed=2)
    write_recording(tmp_path / "f8.mcap", rec)
    calibrate_run(recording=tmp_path / "f8.mcap", calib=demo_factory_path(), output=tmp_path / "refined.yaml",
                  config=None, force=False, out=tmp_path / "run", json_out=False, plan=tmp_path / "plan")
    s = read_valid_summary(tmp_path / "run")
    assert s["predicted"] == read_valid_summary(tmp_path / "plan")["predicted"]
    for name, e in s["calibration"].items():
        if e["posterior_sd"] is not None:
            assert abs(e["predicted_sd"] / e["posterior_sd"] - 1.0) < SD_REL_TOL, name
    html = write_report(tmp_path / "run", foxglove=False).html.read_text()
    assert "predicted σ (plan)" in html and "achieved posterior σ" in html
    # the figure of predicted against achieved sigma is drawn, not its placeholder (a figure that raises
    # makes write_report raise ReportFigureError)
    assert "The plan's predicted σ against the σ calibrate achieved" in html
    assert "bins500 calibrate --plan PLAN_RUN/" not in html
