"""bins500 plan ROUTE.csv (issue 20): a bare trajectory, smoothed and its kinematics derived, plans like the
simulator profile it was written from; bad route files get one line naming the file (exit code 2)."""

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

gtsam = pytest.importorskip("gtsam")

from bins500_graph.base import earth  # noqa: E402
from bins500_graph.base.errors import Bins500Error  # noqa: E402
from bins500_graph.base.transform import rpy_to_R  # noqa: E402
from bins500_graph.calibration.file import demo_factory_path, load_demo_factory  # noqa: E402
from bins500_graph.calibration.planner import plan_route, route_from_csv, simulate_route  # noqa: E402
from bins500_graph.config import load_config  # noqa: E402
from bins500_graph.sim.route import read_route_csv  # noqa: E402
from conftest import read_valid_summary  # noqa: E402

pytestmark = pytest.mark.xdist_group("plan")

# the CSV route's predicted sds against the profile's, largest deviation measured: figure8 (course) 0.4 %,
# hills (local frame) 0.9 %, straight 1.1 %, spin (heading column) 1.6 %; the bound is the brief's "a few %"
SD_REL_TOL = 0.03


def truth_csv(rec, path, *, local: bool = False, heading: bool = False, t_offset_s: float = 1000.0):
    """The simulator's truth trajectory as a route CSV (times shifted: any start is allowed): the path of
    the vehicle's reference point (the truth is the IMU origin's; the reference point is its lever away)."""
    tr = rec.truth
    t = tr.index.to_numpy(float)
    df = pd.DataFrame({"time_s": t + t_offset_s})
    lat, lon, h = tr["lat"].to_numpy(), tr["lon"].to_numpy(), tr["h"].to_numpy()
    ref_b = rec.meta.installation.lever_imu_to_vehicle_ref_b
    if ref_b is not None:
        d_n = rpy_to_R(tr["roll"].to_numpy(), tr["pitch"].to_numpy(), tr["heading"].to_numpy()) @ np.asarray(ref_b)
        r_m, r_n = earth.radii(lat)
        lat, lon, h = (lat + d_n[:, 0] / (r_m + h), lon + d_n[:, 1] / ((r_n + h) * np.cos(lat)), h - d_n[:, 2])
    if local:
        # the curvilinear frame at the first row (the format's definition of north_m/east_m/up_m)
        r_m, r_n = earth.radii(lat[0])
        df["north_m"] = (lat - lat[0]) * (r_m + h[0])
        df["east_m"] = (lon - lon[0]) * (r_n + h[0]) * np.cos(lat[0])
        df["up_m"] = h - h[0]
    else:
        df["lat_deg"], df["lon_deg"], df["height_m"] = np.degrees(lat), np.degrees(lon), h
    if heading:
        df["heading_deg"] = np.degrees(tr["heading"].to_numpy())
    df.to_csv(path, index=False, float_format="%.10f")
    return (float(np.degrees(lat[0])), float(np.degrees(lon[0])), float(h[0]))


def compare(a, b):
    est = [n for n in a.index if np.isfinite(a.loc[n, "sd"])]
    ratio = b.loc[est, "sd"].to_numpy(float) / a.loc[est, "sd"].to_numpy(float)
    return est, ratio, float(np.mean(a.loc[est, "observable"].to_numpy(bool) == b.loc[est, "observable"].to_numpy(bool)))


def test_csv_route_plans_like_its_profile(tmp_path):
    """figure8 written as lat/lon/height (heading from the course) and planned through the command: the
    sds and verdicts of plan --profile figure8 (the closed-form controls, an independent path to the IMU)."""
    from bins500_graph.cli.commands.plan import run

    cfg, factory = load_config(), load_demo_factory()
    route = simulate_route("figure8", duration_s=300.0, seed=3)
    truth_csv(route, tmp_path / "f8.csv")
    run(route=tmp_path / "f8.csv", profile=None, duration=None, calib=demo_factory_path(), config=None,
        out=tmp_path / "run", manoeuvres=False, seed=3)
    s = read_valid_summary(tmp_path / "run")
    csv = s["route"]["csv"]
    assert csv["align_s"] == pytest.approx(120.0, abs=1.5) and csv["heading"].startswith("course")
    assert csv["max_deviation_m"] < 2.0
    ref = plan_route(route, factory, cfg, manoeuvres={}).table
    got = pd.DataFrame(s["predicted"]).T
    got["sd"] = got["sd"].astype(float)
    est, ratio, agree = compare(ref, got)
    assert len(est) == 24
    assert np.all(np.abs(ratio - 1.0) < SD_REL_TOL), dict(zip(est, ratio))
    assert agree == 1.0


def test_local_csv_plans_like_its_profile(tmp_path):
    """hills (pitch, 8 % grade) as north/east/up about a given origin: the pitch from the up column."""
    cfg, factory = load_config(), load_demo_factory()
    route = simulate_route("hills", duration_s=420.0, seed=4)
    origin = truth_csv(route, tmp_path / "hills.csv", local=True)
    rec, info = route_from_csv(tmp_path / "hills.csv", seed=4, origin_lla_deg=origin)
    assert info["max_deviation_m"] < 2.0
    assert np.degrees(np.max(np.abs(rec.truth["pitch"]))) == pytest.approx(np.degrees(np.arctan(0.08)), abs=0.5)
    ref = plan_route(route, factory, cfg, manoeuvres={}).table
    got = plan_route(rec, factory, cfg, manoeuvres={}).table
    est, ratio, agree = compare(ref, got)
    assert np.all(np.abs(ratio - 1.0) < SD_REL_TOL), dict(zip(est, ratio))
    assert agree == 1.0


def test_heading_column_turns_the_vehicle_in_place(tmp_path):
    """spin (turns in place at standstill): the positions alone show no rotation, the heading column does.
    With it the plan is the profile's; without it the yaw-axis gyro bias is predicted like a stop's."""
    cfg, factory = load_config(), load_demo_factory()
    route = simulate_route("spin", duration_s=420.0, seed=5)
    truth_csv(route, tmp_path / "spin_h.csv", heading=True)
    truth_csv(route, tmp_path / "spin.csv")
    rec, info = route_from_csv(tmp_path / "spin_h.csv", seed=5)
    assert info["heading"] == "heading_deg column" and info["moving_fraction"] == 0.0
    ref = plan_route(route, factory, cfg, manoeuvres={}).table
    got = plan_route(rec, factory, cfg, manoeuvres={}).table
    est, ratio, agree = compare(ref, got)
    assert np.all(np.abs(ratio - 1.0) < SD_REL_TOL), dict(zip(est, ratio))
    assert agree == 1.0
    still, _ = route_from_csv(tmp_path / "spin.csv", seed=5)
    assert np.ptp(np.unwrap(still.truth["heading"].to_numpy())) < 1e-6
    assert np.ptp(np.unwrap(rec.truth["heading"].to_numpy())) > 6.0  # full turns, both ways
    flat = plan_route(still, factory, cfg, manoeuvres={}).table
    # turning in place rotates the horizontal gyro biases against the Earth rate: the spin separates them
    assert flat.loc["gyro_bias_y_dph", "sd"] > 1.5 * ref.loc["gyro_bias_y_dph", "sd"]


GOOD = "time_s,lat_deg,lon_deg,height_m\n" + "".join(f"{t},55.98,{37.18 + 1e-5 * t},200\n" for t in range(30))


def _edit(kind: str) -> tuple[str, str]:
    rows = GOOD.splitlines()
    if kind == "non_monotonic":
        rows[5], rows[6] = rows[6], rows[5]
        return "\n".join(rows), "not strictly increasing"
    if kind == "nan":
        rows[4] = "3,55.98,nan,200"
        return "\n".join(rows), "NaN"
    if kind == "too_short":
        return "\n".join(rows[:5]), "too short"
    if kind == "unknown_column":
        return "\n".join([rows[0] + ",speed"] + [r + ",1" for r in rows[1:]]), "unknown column(s) speed"
    if kind == "latitude":
        rows[3] = "2,95.0,37.18,200"
        return "\n".join(rows), "lat_deg out of range"
    if kind == "no_unit":
        return "\n".join(["time_s,lat,lon_deg,height_m"] + rows[1:]), "unknown column(s) lat"
    if kind == "both_frames":
        return "\n".join([rows[0] + ",north_m"] + [r + ",0" for r in rows[1:]]), "give one set"
    if kind == "missing":
        return "\n".join(["time_s,lat_deg,lon_deg"] + [r.rsplit(",", 1)[0] for r in rows[1:]]), "missing position"
    raise AssertionError(kind)


BAD = ("non_monotonic", "nan", "too_short", "unknown_column", "latitude", "no_unit", "both_frames", "missing")


@pytest.mark.parametrize("kind", BAD)
def test_bad_route_csv_is_refused_naming_the_file(tmp_path, kind):
    text, problem = _edit(kind)
    path = tmp_path / f"{kind}.csv"
    path.write_text(text + "\n")
    with pytest.raises(Bins500Error) as err:
        read_route_csv(path)
    assert str(err.value).startswith(str(path)) and problem in str(err.value)
    assert "\n" not in str(err.value) and err.value.exit_code == 2


def test_good_route_csv_reads_in_si(tmp_path):
    path = tmp_path / "good.csv"
    path.write_text(GOOD)
    r = read_route_csv(path)
    assert r.t_s[0] == 0.0 and r.lat[0] == pytest.approx(np.radians(55.98)) and r.heading is None


def test_plan_command_exit_code_on_a_bad_csv(tmp_path):
    text, _ = _edit("non_monotonic")
    path = tmp_path / "bad.csv"
    path.write_text(text)
    p = subprocess.run([sys.executable, "-m", "bins500_graph.cli.app", "plan", str(path), "--calib",
                        str(demo_factory_path()), "--out", str(tmp_path / "run")], capture_output=True, text=True)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(path) in lines[0] and "not strictly increasing" in lines[0]
    assert not (tmp_path / "run" / "summary.json").exists()


def test_local_csv_through_the_command_with_an_origin(tmp_path):
    """north/east/up rows placed at --origin (a stop, then 60 s at 5 m/s to the east): the route starts at
    the origin, moves east and aligns during the stop; a malformed --origin is refused (exit 2)."""
    t = np.arange(0.0, 120.0, 0.5)
    east = np.where(t < 60.0, 0.0, 5.0 * (t - 60.0) ** 2 / 20.0)
    east = np.where(t > 70.0, 5.0 * 10.0 / 2.0 + 5.0 * (t - 70.0), east)  # 0.5 m/s^2 to 5 m/s, then cruise
    pd.DataFrame({"time_s": t, "north_m": 0.0, "east_m": east, "up_m": 0.0}).to_csv(tmp_path / "r.csv", index=False)
    cli = [sys.executable, "-m", "bins500_graph.cli.app", "plan", str(tmp_path / "r.csv"), "--calib",
           str(demo_factory_path()), "--no-manoeuvres"]
    p = subprocess.run(cli + ["--origin", "10,20,5", "--out", str(tmp_path / "run")], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    csv = read_valid_summary(tmp_path / "run")["route"]["csv"]
    np.testing.assert_allclose(csv["origin_lla_deg"], [10.0, 20.0, 5.0], atol=1e-6)
    assert csv["align_s"] == pytest.approx(60.0, abs=1.5) and csv["max_speed_mps"] == pytest.approx(5.0, abs=0.05)
    p = subprocess.run(cli + ["--origin", "10,20", "--out", str(tmp_path / "bad")], capture_output=True, text=True)
    assert p.returncode == 2 and "--origin" in p.stderr
