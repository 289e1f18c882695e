"""CSV importer: exact unit and time mapping against the values written, strict mapping, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from bins500_graph.cli.app import app
from bins500_graph.base.errors import Bins500Error
from bins500_graph.io.importers.csv import import_csv
from bins500_graph.base.tables import FIX_RTK_FIXED, FIX_RTK_FLOAT, FIX_SINGLE
from bins500_graph.base.units import DEG_TO_RAD, DPH_TO_RPS

G_STANDARD = 9.80665  # written out: the unit g is standard gravity
GPS_T0_S = 1_436_038_461  # a GPS time in 2025 [s since 1980-01-06]
N_IMU = 200
N_GNSS = 5


def _imu_data(seed=3):
    rng = np.random.default_rng(seed)
    t_ms = GPS_T0_S * 1000 + np.cumsum(rng.integers(9, 12, N_IMU)).astype(np.int64)
    gyro_dph = np.round(rng.normal(0.0, 100.0, (N_IMU, 3)), 3)
    acc_g = np.round(np.column_stack([rng.normal(0.0, 0.01, N_IMU), rng.normal(0.0, 0.01, N_IMU),
                                      rng.normal(-1.0, 0.01, N_IMU)]), 5)
    temp = np.round(rng.normal(30.0, 0.5, N_IMU), 2)
    return t_ms, gyro_dph, acc_g, temp


def _write(tmp_path: Path, mapping: dict, *, imu_header=True) -> Path:
    t_ms, gyro_dph, acc_g, temp = _imu_data()
    rows = [f"{t},{g[0]},{g[1]},{g[2]},{a[0]},{a[1]},{a[2]},{tc}" for t, g, a, tc in zip(t_ms, gyro_dph, acc_g, temp)]
    header = "time_ms,gx,gy,gz,ax,ay,az,temp\n" if imu_header else ""
    (tmp_path / "imu.csv").write_text(header + "\n".join(rows) + "\n")
    gnss_rows = ["t;lat;lon;alt;ve;vn;vu;se;sn;su;q;ns"]
    for i in range(N_GNSS):
        t = GPS_T0_S + 0.5 + 0.4 * i
        gnss_rows.append(f"{t:.3f};{40.0 + 1e-5 * i};{-105.0};{1600.0 + i};{1.0 + i};{2.0};{0.25};"
                         f"0.02;0.01;0.03;{[1, 2, 1, 5, 1][i]};{12 + i}")
    (tmp_path / "gnss.csv").write_text("\n".join(gnss_rows) + "\n")
    path = tmp_path / "map.yaml"
    path.write_text(yaml.safe_dump(mapping))
    return path


def _mapping(**changes):
    m = {
        "schema_version": 1,
        "sensor": {"model": "test IMU", "serial": "T-1"},
        "installation": {"imu_mounting": {"rpy_deg": [0.0, 0.0, 90.0]},
                         "lever_imu_to_ant_b_m": [0.1, 0.2, -0.3],
                         "time": {"imu_time_offset_s": 0.0}},
        "imu": {"file": "imu.csv", "header": True,
                "time": {"column": "time_ms", "unit": "ms", "epoch": "gps"},
                "gyro": {"columns": ["gx", "gy", "gz"], "unit": "deg/h"},
                "accel": {"columns": ["ax", "ay", "az"], "unit": "g"},
                "temperature": {"column": "temp", "unit": "degC"}},
        "gnss": {"file": "gnss.csv", "delimiter": ";",
                 "time": {"column": "t", "unit": "s", "epoch": "gps"},
                 "lat": {"column": "lat", "unit": "deg"}, "lon": {"column": "lon", "unit": "deg"},
                 "height": {"column": "alt", "unit": "m", "reference": "msl", "geoid_undulation_m": -17.0},
                 "velocity": {"columns": ["ve", "vn", "vu"], "unit": "m/s", "frame": "enu"},
                 "position_sd": {"columns": ["se", "sn", "su"], "unit": "m", "frame": "enu"},
                 "fix": {"column": "q", "codes": {1: "rtk_fixed", 2: "rtk_float", 5: "single"}},
                 "num_sats": {"column": "ns"}},
    }
    for dotted, value in changes.items():
        keys = dotted.split(".")
        node = m
        for k in keys[:-1]:
            node = node[k]
        if value is None:
            node.pop(keys[-1])
        else:
            node[keys[-1]] = value
    return m


def test_exact_unit_and_time_mapping(tmp_path):
    rec = import_csv(_write(tmp_path, _mapping()))
    t_ms, gyro_dph, acc_g, temp = _imu_data()
    t_s = ((t_ms - t_ms[0]) * 1_000_000) * 1e-9  # the importer's own exact path: int ns -> s
    assert rec.meta.t0_ns == int(t_ms[0]) * 1_000_000 and rec.meta.time_system == "gps"
    np.testing.assert_array_equal(rec.imu.index.to_numpy(), t_s)
    dt = rec.imu["dt"].to_numpy()
    np.testing.assert_array_equal(dt[1:], np.diff(t_s))
    assert dt[0] == np.median(np.diff(t_s))
    np.testing.assert_allclose(rec.imu[["dtheta_x", "dtheta_y", "dtheta_z"]].to_numpy(),
                               gyro_dph * (np.pi / 180.0 / 3600.0) * dt[:, None], rtol=1e-13)
    np.testing.assert_allclose(rec.imu[["dv_x", "dv_y", "dv_z"]].to_numpy(), acc_g * G_STANDARD * dt[:, None],
                               rtol=1e-13)
    np.testing.assert_array_equal(rec.temperature["temp_c"].to_numpy(), temp)
    assert rec.meta.sensor.output == "rates" and rec.meta.sensor.model == "test IMU"
    # GNSS: same epoch, ENU -> NED, MSL -> ellipsoid, fix codes
    g = rec.gnss
    np.testing.assert_allclose(g.index.to_numpy(), (GPS_T0_S * 1000 - t_ms[0]) * 1e-3 + 0.5 + 0.4 * np.arange(N_GNSS),
                               atol=1e-9)
    np.testing.assert_allclose(g["lat"].to_numpy(), (40.0 + 1e-5 * np.arange(N_GNSS)) * DEG_TO_RAD, rtol=1e-15)
    np.testing.assert_array_equal(g["h"].to_numpy(), 1600.0 + np.arange(N_GNSS) - 17.0)
    np.testing.assert_array_equal(g["vel_n"].to_numpy(), 2.0)
    np.testing.assert_array_equal(g["vel_e"].to_numpy(), 1.0 + np.arange(N_GNSS))
    np.testing.assert_array_equal(g["vel_d"].to_numpy(), -0.25)
    np.testing.assert_array_equal(g[["sd_n", "sd_e", "sd_d"]].to_numpy()[0], [0.01, 0.02, 0.03])
    # no velocity sigma column: the documented defaults by fix type (horizontal 0.1 m/s RTK, 0.3 single)
    np.testing.assert_array_equal(g["sd_vel_n"].to_numpy(), [0.1, 0.1, 0.1, 0.3, 0.1])
    np.testing.assert_array_equal(g["sd_vel_d"].to_numpy(), [0.2, 0.2, 0.2, 0.5, 0.2])
    assert [r["kind"] for r in rec.meta.source["repairs"]] == ["gnss_sigma_default"]
    assert "no velocity sigma for 5 of 5 fixes" in rec.meta.source["notes"][0]
    np.testing.assert_array_equal(g["fix"].to_numpy(), [FIX_RTK_FIXED, FIX_RTK_FLOAT, FIX_RTK_FIXED,
                                                        FIX_SINGLE, FIX_RTK_FIXED])
    np.testing.assert_array_equal(g["num_sats"].to_numpy(), 12 + np.arange(N_GNSS))
    # installation inline: yaw 90 deg mounting, lever given in IMU axes
    np.testing.assert_allclose(rec.meta.installation.R_vb, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_array_equal(rec.meta.installation.lever_imu_to_ant_b, [0.1, 0.2, -0.3])


def test_increments_by_index_without_header_and_relative_ns_time(tmp_path):
    t_ms, gyro_dph, acc_g, _ = _imu_data()
    t_ns = (t_ms - t_ms[0]) * 1_000_000 + 123  # relative, integer ns
    dth_rad = gyro_dph * DPH_TO_RPS * 0.01
    dv = acc_g * 9.80665 * 0.01
    rows = [f"{t} " + " ".join(repr(float(v)) for v in np.r_[a, b]) for t, a, b in zip(t_ns, dth_rad, dv)]
    (tmp_path / "inc.txt").write_text("# comment line\n" + "\n".join(rows) + "\n")
    mapping = {"imu": {"file": "inc.txt", "header": False, "delimiter": " ", "skip_rows": 1,
                       "time": {"column": 0, "unit": "ns", "epoch": "relative"},
                       "gyro": {"columns": [1, 2, 3], "unit": "rad"},
                       "accel": {"columns": [4, 5, 6], "unit": "m/s"}}}
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump(mapping))
    rec = import_csv(path)
    assert rec.meta.sensor.output == "increments" and rec.meta.time_system == "relative"
    assert rec.meta.t0_ns == 123 and len(rec.gnss) == 0
    np.testing.assert_array_equal(rec.imu.index.to_numpy(), (t_ns - 123) * 1e-9)
    np.testing.assert_array_equal(rec.imu[["dtheta_x", "dtheta_y", "dtheta_z"]].to_numpy(), dth_rad)
    np.testing.assert_array_equal(rec.imu[["dv_x", "dv_y", "dv_z"]].to_numpy(), dv)


def test_installation_path_and_cli_round_trip(tmp_path):
    from bins500_graph.io.mcap import read_recording

    (tmp_path / "inst.yaml").write_text("schema_version: 1\nlever_imu_to_ant_b_m: [1.0, 0.0, -1.0]\n"
                                        "time: {imu_time_offset_s: 0.5}\n")
    path = _write(tmp_path, _mapping(installation="inst.yaml"))
    out = tmp_path / "rec.mcap"
    result = CliRunner().invoke(app, ["import", "csv", "--mapping", str(path), "-o", str(out)])
    assert result.exit_code == 0, result.output
    rec = read_recording(out)
    t_ms = _imu_data()[0]
    assert rec.meta.t0_ns == int(t_ms[0]) * 1_000_000 + 500_000_000  # offset applied to IMU times
    np.testing.assert_allclose(rec.meta.installation.lever_imu_to_ant_b, [1.0, 0.0, -1.0])
    np.testing.assert_allclose(rec.gnss.index.to_numpy()[0], (GPS_T0_S * 1000 - t_ms[0]) * 1e-3, atol=1e-9)


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize("changes, phrase", [
    ({"imu.gyro.unit": None}, "imu.gyro has no unit"),
    ({"imu.gyro.unit": "deg/min"}, "not one of"),
    ({"imu.time.unit": None}, "imu.time has no unit"),
    ({"gnss.lat.unit": None}, "gnss.lat has no unit"),
    ({"imu.gyroscope": {"columns": ["gx", "gy", "gz"], "unit": "rad/s"}}, "unknown key"),
    ({"colour": "red"}, "unknown key"),
    ({"imu.gyro.columns": ["gx", "gy", "nope"]}, "no column 'nope'"),
    ({"gnss.time.epoch": "relative"}, "differs from imu.time.epoch"),
    ({"gnss.velocity.frame": "ecef"}, "frame must be one of"),
    ({"gnss.height.reference": "msl", "gnss.height.geoid_undulation_m": None}, "needs geoid_undulation_m"),
    ({"imu.accel.unit": "m/s^2"}, "look like g"),
])
def test_mapping_errors(tmp_path, changes, phrase):
    path = _write(tmp_path, _mapping(**changes))
    with pytest.raises(Bins500Error, match=phrase.replace("(", r"\(").replace("^", r"\^")):
        import_csv(path)


def _break_imu(tmp_path: Path, line: int, text: str) -> Path:
    path = _write(tmp_path, _mapping())
    lines = (tmp_path / "imu.csv").read_text().splitlines()
    lines[line] = text
    (tmp_path / "imu.csv").write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("case, phrase", [
    ("missing", "not found"), ("empty", "empty"), ("columns", "cannot read CSV"),
    ("non_numeric", "line 6: imu.gyro column 'gy' is not a number"), ("nan", "line 8: imu.accel column 'ax' is NaN"),
    ("backwards", "time does not increase at line 12"), ("accel_mps2", "look like m/s^2"),
    ("mapping_missing", "not found"), ("mapping_empty", "empty"),
])
def test_bad_input_through_cli(tmp_path, case, phrase):
    path = _write(tmp_path, _mapping())
    imu = tmp_path / "imu.csv"
    bad = imu
    lines = imu.read_text().splitlines()
    if case == "missing":
        imu.unlink()
    elif case == "empty":
        imu.write_text("")
    elif case == "columns":
        lines[3] = lines[3] + ",1.0,2.0"
    elif case == "non_numeric":
        lines[5] = lines[5].replace(lines[5].split(",")[2], "zz", 1)
    elif case == "nan":
        parts = lines[7].split(",")
        parts[4] = "nan"
        lines[7] = ",".join(parts)
    elif case == "backwards":
        parts = lines[11].split(",")
        parts[0] = str(int(lines[10].split(",")[0]) - 1)
        lines[11] = ",".join(parts)
    elif case == "accel_mps2":
        rows = [ln.split(",") for ln in lines[1:]]
        for r in rows:
            r[4:7] = [repr(float(v) * 9.80665) for v in r[4:7]]
        lines = lines[:1] + [",".join(r) for r in rows]
    elif case == "mapping_missing":
        path.unlink()
        bad = path
    elif case == "mapping_empty":
        path.write_text("")
        bad = path
    if case in ("columns", "non_numeric", "nan", "backwards", "accel_mps2"):
        imu.write_text("\n".join(lines) + "\n")
    before = {p: p.read_bytes() for p in tmp_path.iterdir()}
    out = tmp_path / "out.mcap"
    result = CliRunner().invoke(app, ["import", "csv", "--mapping", str(path), "-o", str(out)])
    text = result.output.strip()
    assert result.exit_code != 0
    assert len(text.splitlines()) == 1 and "Traceback" not in text and "internal error" not in text, text
    assert str(bad) in text and phrase in text, text
    assert not out.exists()
    assert {p: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_odometer_section_round_trip(tmp_path):
    """The odometer CSV: km/h to m/s, its sigma, on the IMU's time axis, through the recording file; the
    installation's vehicle and reference point."""
    from bins500_graph.io.mcap import read_recording

    t_ms = _imu_data()[0]
    t_odo = GPS_T0_S + 0.1 * np.arange(1, 15)
    kmh = np.round(np.linspace(0.0, 36.0, len(t_odo)), 2)
    (tmp_path / "odo.csv").write_text("t,v_kmh,sd\n" + "\n".join(f"{t:.3f},{v},{0.18}" for t, v in zip(t_odo, kmh))
                                      + "\n")
    mapping = _mapping(odometer={"file": "odo.csv", "time": {"column": "t", "unit": "s", "epoch": "gps"},
                                 "speed": {"column": "v_kmh", "unit": "km/h"},
                                 "speed_sd": {"column": "sd", "unit": "km/h"}})
    mapping["installation"]["vehicle"] = "land"
    mapping["installation"]["lever_imu_to_vehicle_ref_b_m"] = [-1.3, 0.0, 0.6]
    path = _write(tmp_path, mapping)
    out = tmp_path / "rec.mcap"
    result = CliRunner().invoke(app, ["import", "csv", "--mapping", str(path), "-o", str(out)])
    assert result.exit_code == 0, result.output
    rec = read_recording(out)
    odo = rec.odometer
    np.testing.assert_allclose(odo.index.to_numpy(), (np.round(t_odo * 1000) - t_ms[0]) * 1e-3, atol=1e-9)
    np.testing.assert_allclose(odo["speed_mps"].to_numpy(), kmh / 3.6, rtol=1e-12)
    np.testing.assert_allclose(odo["sd_mps"].to_numpy(), 0.05, rtol=1e-12)
    assert rec.meta.installation.vehicle == "land"
    np.testing.assert_allclose(rec.meta.installation.lever_imu_to_vehicle_ref_b, [-1.3, 0.0, 0.6])
    bad = _mapping(odometer={"file": "odo.csv", "time": {"column": "t", "unit": "s", "epoch": "relative"},
                             "speed": {"column": "v_kmh", "unit": "km/h"}})
    with pytest.raises(Bins500Error, match="odometer.time.epoch"):
        import_csv(_write(tmp_path, bad))
