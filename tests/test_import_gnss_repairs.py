"""GNSS repairs at import (CSV mapping): speed and course, rows cut at the ends, rows without a fix,
sample-and-hold logs, default sigmas by fix type; all recorded in ``meta.source``."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import FIX_RTK_FIXED, FIX_SINGLE
from bins500_graph.base.units import DEG_TO_RAD
from bins500_graph.cli.app import app
from bins500_graph.io.importers.csv import import_csv
from bins500_graph.io.importers.gnss import (GNSS_SIGMA_DEFAULTS, SPEED_COURSE_VEL_D_SD_MPS, hold_runs,
                                             is_sample_and_hold)

KMH_TO_MPS = 1.0 / 3.6
KNOT_TO_MPS = 1852.0 / 3600.0
N_IMU = 1000  # 10 s at 100 Hz
GNSS_RATE_HZ = 5.0
HOLD_RATE_HZ = 50.0


def _write_imu(folder: Path, n: int = N_IMU) -> list[str]:
    rng = np.random.default_rng(7)
    rows = ["t,gx,gy,gz,ax,ay,az"] + [
        f"{0.01 * (k + 1):.2f},{rng.normal(0, 1e-3):.6f},{rng.normal(0, 1e-3):.6f},{rng.normal(0, 1e-3):.6f},"
        f"{rng.normal(0, 0.01):.5f},{rng.normal(0, 0.01):.5f},{rng.normal(-9.81, 0.01):.5f}" for k in range(n)]
    (folder / "imu.csv").write_text("\n".join(rows) + "\n")
    return rows


def _gnss_5hz(n: int = 40):
    """A 5 Hz fix sequence: times, lat/lon [deg], h, speed [m/s], course [deg], fix code in the file."""
    t = 0.2 + np.arange(n) / GNSS_RATE_HZ
    lat = 55.0 + 1e-6 * np.arange(n) ** 1.5
    lon = 37.0 + 2e-6 * np.arange(n)
    h = 200.0 + 0.01 * np.arange(n)
    speed = 5.0 + 0.1 * np.arange(n)
    course = np.mod(30.0 + 10.0 * np.arange(n), 360.0)
    q = np.where(np.arange(n) % 7 == 3, 5, 1)  # mostly RTK fixed, some single
    return t, lat, lon, h, speed, course, q


def _mapping(**gnss_changes) -> dict:
    gnss = {"file": "gnss.csv", "time": {"column": "t", "unit": "s", "epoch": "relative"},
            "lat": {"column": "lat", "unit": "deg"}, "lon": {"column": "lon", "unit": "deg"},
            "height": {"column": "h", "unit": "m", "reference": "ellipsoid"},
            "fix": {"column": "q", "codes": {0: "none", 1: "rtk_fixed", 5: "single"}}}
    gnss.update(gnss_changes)
    return {"schema_version": 1,
            "imu": {"file": "imu.csv", "time": {"column": "t", "unit": "s", "epoch": "relative"},
                    "gyro": {"columns": ["gx", "gy", "gz"], "unit": "rad/s"},
                    "accel": {"columns": ["ax", "ay", "az"], "unit": "m/s^2"}},
            "gnss": gnss}


def _write(folder: Path, gnss_lines: list[str], mapping: dict | None = None) -> Path:
    _write_imu(folder)
    (folder / "gnss.csv").write_text("\n".join(gnss_lines) + "\n")
    path = folder / "map.yaml"
    path.write_text(yaml.safe_dump(mapping if mapping is not None else _mapping()))
    return path


def _gnss_lines(t, lat, lon, h, speed, course, q, *, speed_factor=1.0) -> list[str]:
    return ["t,lat,lon,h,spd,cog,q"] + [
        f"{ti:.3f},{a:.9f},{o:.9f},{hi:.3f},{float(s / speed_factor)!r},{float(c)!r},{qi}"
        for ti, a, o, hi, s, c, qi in zip(t, lat, lon, h, speed, course, q)]


# ------------------------------------------------------------------------------------ speed and course


@pytest.mark.parametrize("unit, factor", [("m/s", 1.0), ("km/h", KMH_TO_MPS), ("knots", KNOT_TO_MPS)])
def test_speed_and_course_map_to_ned_velocity(tmp_path, unit, factor):
    t, lat, lon, h, speed, course, q = _gnss_5hz()
    mapping = _mapping(speed={"column": "spd", "unit": unit}, course={"column": "cog", "unit": "deg"})
    rec = import_csv(_write(tmp_path, _gnss_lines(t, lat, lon, h, speed, course, q, speed_factor=factor),
                            mapping))
    g = rec.gnss
    speed_read = (speed / factor) * factor
    np.testing.assert_allclose(g["vel_n"].to_numpy(), speed_read * np.cos(course * DEG_TO_RAD), rtol=1e-14,
                               atol=1e-14)
    np.testing.assert_allclose(g["vel_e"].to_numpy(), speed_read * np.sin(course * DEG_TO_RAD), rtol=1e-14,
                               atol=1e-14)
    # course 90 deg is east, clockwise from north
    i90 = int(np.flatnonzero(course == 90.0)[0])
    assert abs(g["vel_n"].iloc[i90]) < 1e-12 and g["vel_e"].iloc[i90] > 0
    # no vertical velocity in the file: 0 with the documented sigma
    np.testing.assert_array_equal(g["vel_d"].to_numpy(), 0.0)
    np.testing.assert_array_equal(g["sd_vel_d"].to_numpy(), SPEED_COURSE_VEL_D_SD_MPS)
    np.testing.assert_array_equal(g["sd_vel_n"].to_numpy(),
                                  np.where(q == 1, GNSS_SIGMA_DEFAULTS[FIX_RTK_FIXED][2],
                                           GNSS_SIGMA_DEFAULTS[FIX_SINGLE][2]))
    assert any("speed [" + unit + "] and course" in n for n in rec.meta.source["notes"])


def test_speed_course_with_climb_and_errors(tmp_path):
    t, lat, lon, h, speed, course, q = _gnss_5hz()
    lines = _gnss_lines(t, lat, lon, h, speed, course, q)
    lines = [lines[0] + ",vup"] + [ln + f",{0.5 * (i % 3) - 0.5}" for i, ln in enumerate(lines[1:])]
    mapping = _mapping(speed={"column": "spd", "unit": "m/s"}, course={"column": "cog", "unit": "deg"},
                       climb={"column": "vup", "unit": "m/s"})
    rec = import_csv(_write(tmp_path, lines, mapping))
    np.testing.assert_array_equal(rec.gnss["vel_d"].to_numpy(), -(0.5 * (np.arange(len(t)) % 3) - 0.5))
    np.testing.assert_array_equal(rec.gnss["sd_vel_d"].to_numpy(),
                                  np.where(q == 1, GNSS_SIGMA_DEFAULTS[FIX_RTK_FIXED][3],
                                           GNSS_SIGMA_DEFAULTS[FIX_SINGLE][3]))
    for changes, phrase in [({"speed": {"column": "spd", "unit": "m/s"}}, "go together"),
                            ({"speed": {"column": "spd", "unit": "mph"}, "course": {"column": "cog", "unit": "deg"}},
                             "not one of"),
                            ({"speed": {"column": "spd", "unit": "m/s"}, "course": {"column": "cog", "unit": "deg"},
                              "velocity": {"columns": ["spd", "spd", "spd"], "unit": "m/s", "frame": "ned"}},
                             "not both")]:
        (tmp_path / "map.yaml").write_text(yaml.safe_dump(_mapping(**changes)))
        with pytest.raises(Bins500Error, match=phrase):
            import_csv(tmp_path / "map.yaml")


# --------------------------------------------------------------------------------- rows cut at the ends


def test_cut_first_and_last_rows_are_dropped_with_a_warning(tmp_path, caplog):
    t, lat, lon, h, speed, course, q = _gnss_5hz()
    gnss_lines = _gnss_lines(t, lat, lon, h, speed, course, q)
    path = _write(tmp_path, gnss_lines)
    imu_lines = (tmp_path / "imu.csv").read_text().splitlines()
    imu_lines[1] = imu_lines[1][-20:]  # the logger started mid-row: the tail of a row
    imu_lines[-1] = imu_lines[-1][:14]  # and stopped mid-row
    (tmp_path / "imu.csv").write_text("\n".join(imu_lines))  # (no final newline either)
    gnss_lines[1] = "0.2" + gnss_lines[1][5:].replace(".", "x", 1)  # right field count, but text
    gnss_lines[-1] = gnss_lines[-1][:9]
    (tmp_path / "gnss.csv").write_text("\n".join(gnss_lines) + "\n")
    with caplog.at_level(logging.WARNING):
        rec = import_csv(path)
    assert len(rec.imu) == N_IMU - 2 and len(rec.gnss) == len(t) - 2
    np.testing.assert_allclose(rec.imu.index.to_numpy()[:2], [0.0, 0.01], atol=1e-12)  # rows 2, 3 kept
    assert rec.meta.t0_ns == 20_000_000  # the first complete row's own time
    np.testing.assert_allclose(rec.gnss.index.to_numpy(), t[1:-1] - 0.02, atol=1e-9)
    text = caplog.text
    assert f"{tmp_path / 'imu.csv'}: line 2 dropped: it has 3 columns, expected 7" in text
    assert f"{tmp_path / 'imu.csv'}: line {N_IMU + 1} dropped: it has 2 columns, expected 7" in text
    assert f"{tmp_path / 'gnss.csv'}: line 2 dropped: column 'lat' is not a number" in text
    kinds = [(r["kind"], r["table"]) for r in rec.meta.source["repairs"]]
    assert kinds.count(("csv_row_cut", "imu")) == 2 and kinds.count(("csv_row_cut", "gnss")) == 2


def test_a_bad_row_in_the_middle_still_refuses_the_file(tmp_path):
    t, lat, lon, h, speed, course, q = _gnss_5hz()
    path = _write(tmp_path, _gnss_lines(t, lat, lon, h, speed, course, q))
    imu_lines = (tmp_path / "imu.csv").read_text().splitlines()
    imu_lines[500] = imu_lines[500][:14]
    (tmp_path / "imu.csv").write_text("\n".join(imu_lines) + "\n")
    out = tmp_path / "out.mcap"
    result = CliRunner().invoke(app, ["import", "csv", "--mapping", str(path), "-o", str(out)])
    text = result.output.strip()
    assert result.exit_code == 2 and len(text.splitlines()) == 1, text
    assert str(tmp_path / "imu.csv") in text and "line 501" in text and "NaN or missing" in text, text
    assert not out.exists()


# ----------------------------------------------------------------------------------- rows without a fix


def test_rows_without_a_fix_are_dropped_and_counted(tmp_path, caplog):
    t, lat, lon, h, speed, course, q = _gnss_5hz()
    lines = _gnss_lines(t, lat, lon, h, speed, course, q)
    empty = [3, 4, 5, 17]
    for i in empty:
        lines[1 + i] = f"{t[i]:.3f},,,,,,"
    lines[1 + 9] = lines[1 + 9].replace(f"{lat[9]:.9f}", "nan")
    lines[1 + 11] = lines[1 + 11][:-1] + "0"  # fix type none
    with caplog.at_level(logging.WARNING):
        rec = import_csv(_write(tmp_path, lines))
    dropped = sorted(empty + [9, 11])
    keep = np.setdiff1d(np.arange(len(t)), dropped)
    np.testing.assert_allclose(rec.gnss.index.to_numpy(), t[keep] - 0.01, atol=1e-9)
    rep = [r for r in rec.meta.source["repairs"] if r["kind"] == "gnss_no_fix_dropped"]
    assert len(rep) == 1 and rep[0]["count"] == 6
    assert "6 of 40 GNSS CSV rows without a fix dropped (5 with an empty or NaN position, 1 with fix type none)" \
        in rep[0]["message"]
    np.testing.assert_allclose(rep[0]["t_s"], t[dropped] - 0.01, atol=1e-9)
    assert "without a fix dropped" in caplog.text and str(tmp_path / "gnss.csv") in caplog.text
    # no sigma columns: every remaining fix has a finite default sigma, by fix type
    sd = rec.gnss[["sd_n", "sd_e", "sd_d"]].to_numpy()
    expected = np.where((q[keep] == 1)[:, None], [0.02, 0.02, 0.04], [2.5, 2.5, 5.0])
    np.testing.assert_array_equal(sd, expected)


def test_written_recording_keeps_the_repairs(tmp_path):
    from bins500_graph.io.mcap import read_recording

    t, lat, lon, h, speed, course, q = _gnss_5hz()
    lines = _gnss_lines(t, lat, lon, h, speed, course, q)
    lines[5] = f"{t[4]:.3f},,,,,,"
    path = _write(tmp_path, lines)
    out = tmp_path / "rec.mcap"
    result = CliRunner().invoke(app, ["import", "csv", "--mapping", str(path), "-o", str(out)])
    assert result.exit_code == 0, result.output
    rec = read_recording(out)
    kinds = [r["kind"] for r in rec.meta.source["repairs"]]
    assert "gnss_no_fix_dropped" in kinds and "gnss_sigma_default" in kinds
    assert np.isfinite(rec.gnss[["sd_n", "sd_e", "sd_d"]].to_numpy()).all()


# ------------------------------------------------------------------------------------ sample-and-hold


def test_sample_and_hold_log_is_reduced_to_the_fix_epochs(tmp_path, caplog):
    """A 50 Hz log built from a 5 Hz one by holding each fix (as autopilot CSV exports do)."""
    t5, lat, lon, h, speed, course, q = _gnss_5hz()
    t50 = 0.2 + np.arange(int((t5[-1] - 0.2) * HOLD_RATE_HZ) + 10) / HOLD_RATE_HZ
    held = np.searchsorted(t5, t50 + 1e-9, side="right") - 1  # the last fix at or before each row
    lines = _gnss_lines(t50, lat[held], lon[held], h[held], speed[held], course[held], q[held])
    with caplog.at_level(logging.WARNING):
        rec = import_csv(_write(tmp_path, lines))
    g = rec.gnss
    assert len(g) == len(t5)
    np.testing.assert_allclose(g.index.to_numpy(), t5 - 0.01, atol=1e-9)  # the time of each change
    np.testing.assert_allclose(g["lat"].to_numpy(), np.round(lat, 9) * DEG_TO_RAD, rtol=1e-15)
    rep = [r for r in rec.meta.source["repairs"] if r["kind"] == "gnss_sample_and_hold_reduced"]
    assert len(rep) == 1 and rep[0]["count"] == len(t50) - len(t5)
    assert f"GNSS CSV is sample-and-hold: {len(t50)} rows at 50.0 Hz repeat {len(t5)} fixes" in rep[0]["message"]
    assert "(5.00 Hz)" in rep[0]["message"]
    assert "sample-and-hold" in caplog.text
    assert rec.meta.gnss_rate_hz == pytest.approx(GNSS_RATE_HZ)


def test_static_hold_during_stops_is_not_reduced():
    """A receiver at its own rate that repeats its position only while standing still."""
    lengths = np.r_[np.ones(200, int), 50, np.ones(200, int), 30]
    assert not is_sample_and_hold(lengths)
    assert is_sample_and_hold(np.full(40, 10))
    import pandas as pd
    frame = pd.DataFrame({"lat": [1.0, 1.0, 2.0, 2.0, 2.0, 3.0], "lon": 0.0, "h": 0.0})
    starts, lengths = hold_runs(frame)
    np.testing.assert_array_equal(starts, [0, 2, 5])
    np.testing.assert_array_equal(lengths, [2, 3, 1])


def _manoeuvring_fixes(rate_hz=4.0, T=120.0, sd_pos=0.01, sd_vel=0.05, lag_s=0.0, seed=3):
    """Fixes of a car weaving and braking (exact kinematics): positions at the epochs with ``sd_pos``
    noise, velocities with ``sd_vel`` noise taken ``lag_s`` before their time tag."""
    import pandas as pd

    from bins500_graph.base.earth import radii

    rng = np.random.default_rng(seed)
    t = np.arange(0.0, T, 1.0 / rate_hz)

    def kin(tt):  # north/east position and velocity: 8 m/s, sinusoidal weave and speed changes
        n = 8.0 * tt + 6.0 * np.sin(0.4 * tt)
        e = 15.0 * np.sin(0.3 * tt)
        return n, e, 8.0 + 2.4 * np.cos(0.4 * tt), 4.5 * np.cos(0.3 * tt)

    n, e, _, _ = kin(t)
    _, _, vn, ve = kin(t - lag_s)
    lat0, lon0, h = 0.7, 0.2, 100.0
    r_n, r_e = radii(lat0)
    n = n + rng.normal(0, sd_pos, len(t))
    e = e + rng.normal(0, sd_pos, len(t))
    g = pd.DataFrame({"lat": lat0 + n / (r_n + h), "lon": lon0 + e / ((r_e + h) * np.cos(lat0)), "h": h,
                      "vel_n": vn + rng.normal(0, sd_vel, len(t)), "vel_e": ve + rng.normal(0, sd_vel, len(t)),
                      "vel_d": rng.normal(0, sd_vel, len(t)),
                      "sd_n": sd_pos, "sd_e": sd_pos, "sd_d": 2 * sd_pos,
                      "sd_vel_n": sd_vel, "sd_vel_e": sd_vel, "sd_vel_d": sd_vel,
                      "fix": FIX_RTK_FIXED, "num_sats": 20}, index=pd.Index(t, name="t_s"))
    return g, kin


def test_a_lagging_velocity_is_measured_from_the_positions_and_resampled():
    """Velocity 0.13 s late against RTK positions (the real rtklib drive's case): the lag comes back from
    the position differences alone, and the repaired velocity is the vehicle's at the position epochs."""
    from bins500_graph.io.importers.gnss import align_velocity, velocity_lag

    g, kin = _manoeuvring_fixes(lag_s=0.13)
    found = velocity_lag(g)
    assert found["lag_s"] == pytest.approx(0.13, abs=0.01)
    # measured 1.65: 0.08 m/s of position-difference noise in both
    assert found["rms_unshifted_mps"] > 1.5 * found["rms_mps"]
    out, repairs = align_velocity(g, path="x.pos")
    assert [r["kind"] for r in repairs] == ["gnss_velocity_lag"]
    assert "lags its positions by 0.1" in repairs[0]["message"]
    t = g.index.to_numpy()
    _, _, vn, ve = kin(t)
    ok = np.isfinite(out["vel_n"].to_numpy())
    assert ok[:-1].all() and not ok[-1]  # the last epoch would need a later one: no velocity
    err_after = np.hypot(out["vel_n"].to_numpy()[ok] - vn[ok], out["vel_e"].to_numpy()[ok] - ve[ok])
    err_before = np.hypot(g["vel_n"].to_numpy() - vn, g["vel_e"].to_numpy() - ve)
    assert np.sqrt(np.mean(err_after ** 2)) < 0.07 < np.sqrt(np.mean(err_before ** 2))  # 0.05 m/s noise
    g2, _ = _manoeuvring_fixes(lag_s=0.13)
    assert g.equals(g2)


@pytest.mark.parametrize("case", ["no lag", "single point"])
def test_a_velocity_is_left_alone_where_no_lag_is_shown(case):
    """No lag: nothing repaired.  Single-point positions (2.5 m at 1 Hz) cannot resolve a 0.13 s lag:
    nothing repaired either (a repair needs the positions to show it)."""
    from bins500_graph.io.importers.gnss import align_velocity

    g, _ = (_manoeuvring_fixes() if case == "no lag"
            else _manoeuvring_fixes(rate_hz=1.0, T=300.0, sd_pos=2.5, sd_vel=0.1, lag_s=0.13))
    out, repairs = align_velocity(g)
    assert repairs == [] and out is g


def test_a_jump_of_the_solution_is_found_from_the_gnss_table_alone():
    """A 15 cm step of RTK positions (1 cm sigma) that the velocities do not explain, as at a float-to-fixed
    change on the real drive: found at that epoch and nowhere else."""
    from bins500_graph.base.earth import radii
    from bins500_graph.io.importers.gnss import position_jumps

    g, _ = _manoeuvring_fixes()
    assert len(position_jumps(g)) == 0
    t = g.index.to_numpy()
    k = int(np.searchsorted(t, 60.0))
    r_n, _ = radii(0.7)
    g.iloc[k:, g.columns.get_loc("lat")] += 0.15 / (r_n + 100.0)
    assert position_jumps(g).tolist() == [t[k]]
