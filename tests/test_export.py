"""``bins500 export``: every format read back with an independent reader and compared with the run.

Readers: pandas (CSV), xml.etree (KML), gpxpy (GPX), struct (SBET), json (GeoJSON).  The run folder is
written through :mod:`bins500_graph.io.run_folder` from a known trajectory (so the expected values are
the test's own), with a recording beside it for the SBET body rates; one CLI test exports a real
forward run.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import xml.etree.ElementTree as ET
from datetime import datetime, timedelta, timezone

import numpy as np
import pandas as pd
import pytest

from bins500_graph.base import gpstime
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import NAV_COLUMNS, TRAJECTORY_SD_COLUMNS
from bins500_graph.io import run_folder
from bins500_graph.io.export import FORMATS, export_run
from bins500_graph.io.export.sbet import RECORD_BYTES, SBET_FIELDS
from bins500_graph.io.mcap import write_recording

ATOL_DEG = 1e-12  # shortest round-trip floats: far below the 1e-9 deg (0.1 mm) the brief asks
KML_NS = {"k": "http://www.opengis.net/kml/2.2", "gx": "http://www.google.com/kml/ext/2.2"}
# the simulator's epoch (GPS ns, 2026-06-01): GPS-UTC is 18 s then (the last leap second: 2017-01-01)
T0_NS = 1464336000000000000


def _trajectory(n: int = 50, dt: float = 0.1, t_start: float = 12.3) -> pd.DataFrame:
    rng = np.random.default_rng(4)
    t = t_start + dt * np.arange(n)
    data = {"lat": np.deg2rad(55.98 + 1e-4 * np.sin(t / 7) + rng.normal(0, 1e-9, n)),
            "lon": np.deg2rad(37.18 + 1e-4 * np.cos(t / 5)), "h": 200 + rng.normal(0, 0.3, n),
            "vel_n": rng.normal(3, 1, n), "vel_e": rng.normal(-2, 1, n), "vel_d": rng.normal(0, 0.1, n),
            "roll": rng.normal(0, 0.02, n), "pitch": rng.normal(0, 0.02, n),
            "heading": np.angle(np.exp(1j * (0.3 * t)))}
    for c in TRAJECTORY_SD_COLUMNS:
        data[c] = rng.uniform(0.01, 0.2, n)
    df = pd.DataFrame(data, index=pd.Index(t, name="t_s"))
    df["mode"] = "navigation"
    return df


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, drive_factory):
    """A run folder: forward trajectory (known values), forward_info with the GPS time base, the recording."""
    run = tmp_path_factory.mktemp("export_run")
    rec = drive_factory("static", duration_s=30.0, align_s=30.0, imu_rate_hz=100.0, seed=5)
    assert rec.meta.t0_ns == T0_NS and rec.meta.time_system == "gps"  # the simulator's epoch: 2026-06-01
    rec_path = write_recording(run / "drive.mcap", rec)
    traj = _trajectory()
    run_folder.save_forward(run, {"trajectory": traj}, {"t0_ns": T0_NS, "time_system": "gps"})
    run_folder.write_summary(run, run_folder.build_summary("forward", recording=run_folder.recording_block(
        rec_path, rec), timing={}))
    return run, traj, rec


def _expected_times(t_s: np.ndarray):
    """GPS week/sow and UTC computed with datetime (independently of base.gpstime)."""
    gps_epoch = datetime(1980, 1, 6, tzinfo=timezone.utc)
    weeks, sows, utc = [], [], []
    for t in t_s:
        ns = T0_NS + int(round(t * 1e9))
        weeks.append(ns // (604800 * 10 ** 9))
        sows.append((ns - weeks[-1] * 604800 * 10 ** 9) / 1e9)
        utc.append(gps_epoch + timedelta(microseconds=(ns - 18 * 10 ** 9) // 1000))
    return np.array(weeks), np.array(sows), utc


def test_csv_round_trip(run_dir, tmp_path):
    run, traj, _ = run_dir
    path, _ = export_run(run, "csv", tmp_path / "t.csv")
    back = pd.read_csv(path)
    np.testing.assert_array_equal(back["t_s"].to_numpy(), traj.index.to_numpy())  # times exactly
    np.testing.assert_allclose(back["lat_deg"], np.rad2deg(traj["lat"]), rtol=0, atol=ATOL_DEG)
    np.testing.assert_allclose(back["lon_deg"], np.rad2deg(traj["lon"]), rtol=0, atol=ATOL_DEG)
    np.testing.assert_array_equal(back["h_m"], traj["h"])
    np.testing.assert_array_equal(back["vel_e_mps"], traj["vel_e"])
    np.testing.assert_allclose(back["heading_deg"], np.rad2deg(traj["heading"]), rtol=1e-15)
    np.testing.assert_array_equal(back["sd_pos_n_m"], traj["sd_pos_n"])
    np.testing.assert_allclose(back["sd_att_d_deg"], np.rad2deg(traj["sd_att_d"]), rtol=1e-15)
    week, sow, utc = _expected_times(traj.index.to_numpy())
    np.testing.assert_array_equal(back["gps_week"], week)
    np.testing.assert_allclose(back["gps_sow_s"], sow, rtol=0, atol=1e-9)
    parsed = [datetime.fromisoformat(u.replace("Z", "+00:00")[:26]) for u in back["utc"]]
    assert [p.replace(tzinfo=timezone.utc) for p in parsed] == utc
    assert set(back["mode"]) == {"navigation"}


def test_kml_round_trip(run_dir, tmp_path):
    run, traj, _ = run_dir
    path, _ = export_run(run, "kml", tmp_path / "t.kml")
    root = ET.parse(path).getroot()
    text = root.find(".//k:LineString/k:coordinates", KML_NS).text
    coords = np.array([[float(v) for v in c.split(",")] for c in text.split()])
    np.testing.assert_allclose(coords[:, 0], np.rad2deg(traj["lon"]), rtol=0, atol=ATOL_DEG)
    np.testing.assert_allclose(coords[:, 1], np.rad2deg(traj["lat"]), rtol=0, atol=ATOL_DEG)
    np.testing.assert_array_equal(coords[:, 2], traj["h"])
    whens = [w.text for w in root.iter("{http://www.opengis.net/kml/2.2}when")]
    gx = np.array([[float(v) for v in c.text.split()] for c in root.iter("{http://www.google.com/kml/ext/2.2}coord")])
    assert len(whens) == len(gx) == len(traj)
    np.testing.assert_allclose(gx[:, 1], np.rad2deg(traj["lat"]), rtol=0, atol=ATOL_DEG)
    _, _, utc = _expected_times(traj.index.to_numpy())
    assert [datetime.fromisoformat(w.replace("Z", "+00:00")[:26]).replace(tzinfo=timezone.utc) for w in whens] == utc
    assert root.find(".//k:LineString/k:altitudeMode", KML_NS).text == "clampToGround"


def test_gpx_round_trip(run_dir, tmp_path):
    gpxpy = pytest.importorskip("gpxpy")
    run, traj, _ = run_dir
    path, _ = export_run(run, "gpx", tmp_path / "t.gpx")
    points = gpxpy.parse(path.read_text()).tracks[0].segments[0].points
    assert len(points) == len(traj)
    np.testing.assert_allclose([p.latitude for p in points], np.rad2deg(traj["lat"]), rtol=0, atol=ATOL_DEG)
    np.testing.assert_allclose([p.longitude for p in points], np.rad2deg(traj["lon"]), rtol=0, atol=ATOL_DEG)
    np.testing.assert_array_equal([p.elevation for p in points], traj["h"])
    _, _, utc = _expected_times(traj.index.to_numpy())
    assert [p.time for p in points] == utc  # GPX time: microseconds, as written


def test_sbet_struct_decode(run_dir, tmp_path):
    run, traj, rec = run_dir
    path, _ = export_run(run, "sbet", tmp_path / "t.sbet")
    data = path.read_bytes()
    assert len(data) == RECORD_BYTES * len(traj) == 136 * len(traj)
    rows = np.array([struct.unpack_from("<17d", data, k * 136) for k in range(len(traj))])
    f = {name: rows[:, i] for i, name in enumerate(SBET_FIELDS)}
    _, sow, _ = _expected_times(traj.index.to_numpy())
    np.testing.assert_allclose(f["time_s"], sow, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(f["lat_rad"], traj["lat"])
    np.testing.assert_array_equal(f["lon_rad"], traj["lon"])
    np.testing.assert_array_equal(f["alt_m"], traj["h"])
    np.testing.assert_array_equal(f["vel_x_mps"], traj["vel_n"])  # wander frame, wander angle 0: x north
    np.testing.assert_array_equal(f["vel_y_mps"], -traj["vel_e"])  # y west
    np.testing.assert_array_equal(f["vel_z_mps"], traj["vel_d"])
    np.testing.assert_array_equal(f["platform_heading_rad"], traj["heading"])
    assert np.all(f["wander_angle_rad"] == 0)
    # body rates: the recording's increments summed over (t[k-1], t[k]] by an explicit loop
    imu = rec.imu
    t_imu = imu.index.to_numpy()
    t = traj.index.to_numpy()
    for k in (1, 17, len(t) - 1):
        sel = (t_imu > t[k - 1] + 1e-6) & (t_imu <= t[k] + 1e-6)  # float times: 1 us tolerance
        dt = imu["dt"].to_numpy()[sel].sum()
        np.testing.assert_allclose(f["rate_z_rps"][k], imu["dtheta_z"].to_numpy()[sel].sum() / dt, rtol=1e-9)
        np.testing.assert_allclose(f["force_z_mps2"][k], imu["dv_z"].to_numpy()[sel].sum() / dt, rtol=1e-9)
    assert abs(np.median(f["force_z_mps2"]) + 9.8) < 0.05  # standing still: specific force is -g along z (down)


def test_geojson_round_trip(run_dir, tmp_path):
    run, traj, _ = run_dir
    path, _ = export_run(run, "geojson", tmp_path / "t.geojson")
    doc = json.loads(path.read_text())
    assert doc["type"] == "FeatureCollection"
    feature = doc["features"][0]
    assert feature["geometry"]["type"] == "LineString"
    coords = np.array(feature["geometry"]["coordinates"])
    np.testing.assert_allclose(coords[:, 0], np.rad2deg(traj["lon"]), rtol=0, atol=ATOL_DEG)
    np.testing.assert_allclose(coords[:, 1], np.rad2deg(traj["lat"]), rtol=0, atol=ATOL_DEG)
    np.testing.assert_array_equal(coords[:, 2], traj["h"])
    assert feature["properties"]["t_s"] == traj.index.tolist()
    _, _, utc = _expected_times(traj.index.to_numpy())
    times = [datetime.fromisoformat(u.replace("Z", "+00:00")[:26]) for u in feature["properties"]["coordTimes"]]
    assert [x.replace(tzinfo=timezone.utc) for x in times] == utc


def test_relative_time_base_leaves_gps_columns_empty(tmp_path):
    run = tmp_path / "run"
    traj = _trajectory(10)
    run_folder.save_forward(run, {"trajectory": traj}, {"t0_ns": 0, "time_system": "relative"})
    run_folder.write_summary(run, run_folder.build_summary("forward", recording=None, timing={}))
    back = pd.read_csv(export_run(run, "csv", tmp_path / "r.csv")[0])
    assert back["gps_week"].isna().all() and back["utc"].isna().all()
    np.testing.assert_array_equal(back["t_s"], traj.index)
    doc = json.loads(export_run(run, "geojson", tmp_path / "r.geojson")[0].read_text())
    assert "coordTimes" not in doc["features"][0]["properties"]
    sbet = np.frombuffer(export_run(run, "sbet", tmp_path / "r.sbet")[0].read_bytes(), "<f8").reshape(-1, 17)
    np.testing.assert_array_equal(sbet[:, 0], traj.index)  # t_s, said in a warning
    assert np.isnan(sbet[:, 14]).all()  # no recording: no body rates


def test_errors(run_dir, tmp_path):
    run, _, _ = run_dir
    with pytest.raises(Bins500Error, match="unknown format"):
        export_run(run, "shp", tmp_path / "x")
    with pytest.raises(Bins500Error, match="no smoothed trajectory"):
        export_run(run, "csv", tmp_path / "x.csv", solution="smoothed")
    with pytest.raises(Bins500Error, match="not a run folder"):
        export_run(tmp_path, "csv", tmp_path / "x.csv")
    export_run(run, "csv", tmp_path / "x.csv")
    with pytest.raises(Bins500Error, match="exists") as exc:
        export_run(run, "csv", tmp_path / "x.csv")
    assert exc.value.exit_code == 3


def test_gps_time_conversions_agree_with_datetime():
    """base.gpstime against datetime arithmetic, across the 2016-12-31 leap second."""
    for utc, leap in ((datetime(2016, 12, 31, 23, 59, 0, tzinfo=timezone.utc), 17),
                      (datetime(2017, 1, 1, 0, 0, 1, tzinfo=timezone.utc), 18),
                      (datetime(1999, 6, 1, tzinfo=timezone.utc), 13)):
        unix_ns = int(utc.timestamp()) * 10 ** 9
        gps_ns = int((utc - datetime(1980, 1, 6, tzinfo=timezone.utc)).total_seconds() + leap) * 10 ** 9
        assert gpstime.to_gps_ns(np.array([unix_ns]), "utc")[0] == gps_ns
        assert gpstime.to_unix_ns(np.array([gps_ns]), "gps")[0] == unix_ns
    week, sow = gpstime.week_seconds(np.array([gps_ns]))
    assert gpstime.gps_ns_from_week_seconds(week, sow)[0] == gps_ns


@pytest.mark.parametrize("fmt", FORMATS)
def test_cli_export_of_a_forward_run(fmt, tmp_path_factory, drive_file, valid_summary):
    """The command on a real forward run: exit 0, one line, the file decodes to the run's epochs."""
    base = tmp_path_factory.getbasetemp() / "export_cli_run"
    if not (base / "summary.json").exists():
        rec = drive_file("figure8", duration_s=150.0, align_s=60.0, imu_rate_hz=100.0, seed=2)
        subprocess.run([sys.executable, "-m", "bins500_graph.cli.app", "forward", str(rec), "--out", str(base)],
                       check=True, capture_output=True)
        valid_summary(base)
    out = tmp_path_factory.mktemp("exp") / f"t.{fmt}"
    done = subprocess.run([sys.executable, "-m", "bins500_graph.cli.app", "export", str(base), "--format", fmt,
                           "-o", str(out)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("export: forward trajectory") and str(out) in done.stdout
    n = len(pd.read_parquet(base / "forward_trajectory.parquet"))
    if fmt == "sbet":
        assert out.stat().st_size == 136 * n
    elif fmt == "csv":
        assert len(pd.read_csv(out)) == n
    elif fmt == "geojson":
        assert len(json.loads(out.read_text())["features"][0]["geometry"]["coordinates"]) == n
    else:
        assert out.read_text().count("<trkpt" if fmt == "gpx" else "<gx:coord>") == n


def test_cli_unknown_format_exit_2(tmp_path):
    done = subprocess.run([sys.executable, "-m", "bins500_graph.cli.app", "export", str(tmp_path), "--format", "shp",
                           "-o", str(tmp_path / "x")], capture_output=True, text=True)
    assert done.returncode == 2 and "error" in done.stderr and "\n" == done.stderr[-1]
