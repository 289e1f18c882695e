"""Reference trajectories: read back from every source, carried to the IMU, stored in the recording, and
used by the metrics where there is no truth.

Acceptance (issue 19): ``evaluate --reference`` on a simulated drive without truth, with the truth
exported to CSV and read back as the reference, gives the metrics of ``evaluate`` against the truth
(within 1 mm; measured: identical).  The other sources are built from the simulator's truth with
independent code (pymap3d for the lever arm and the ENU frames, scipy for rotations, rosbags' writer).
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from bins500_graph.base import gpstime
from bins500_graph.base.errors import Bins500Error
from bins500_graph.evaluation.metrics import forward_metrics, reference_of
from bins500_graph.io.export.csv import write_csv
from bins500_graph.io.export.sbet import sbet_records
from bins500_graph.io.export.trajectory import ExportTrajectory
from bins500_graph.io.mcap import read_info, read_recording, write_recording
from bins500_graph.io.reference import attach_reference, load_reference

pymap3d = pytest.importorskip("pymap3d")

ATOL_RAD = 1e-9 * np.pi / 180  # 1e-9 deg
DRIVE = dict(duration_s=180.0, align_s=60.0, imu_rate_hz=100.0, seed=3)


@pytest.fixture(scope="module")
def drive(drive_factory):
    return drive_factory("figure8", **DRIVE)


def _export(rec, table, path):
    return write_csv(path, ExportTrajectory("truth", table, rec.meta.t0_ns, rec.meta.time_system, path.parent, None))


def _close_to_truth(ref, truth, *, atol_m=1e-6, vel=1e-9, att=1e-12):
    t = truth.index.to_numpy()
    assert len(ref) == len(truth)
    np.testing.assert_allclose(ref.index.to_numpy(), t, rtol=0, atol=1e-9)
    ref, truth = ref.reset_index(drop=True), truth.reset_index(drop=True)  # compare row by row
    n, e, d = pymap3d.geodetic2ned(ref["lat"].to_numpy(), ref["lon"].to_numpy(), ref["h"].to_numpy(),
                                   truth["lat"].to_numpy(), truth["lon"].to_numpy(), truth["h"].to_numpy(), deg=False)
    assert np.max(np.abs(np.column_stack([n, e, d]))) < atol_m
    if vel is not None:
        np.testing.assert_allclose(ref[["vel_n", "vel_e", "vel_d"]], truth[["vel_n", "vel_e", "vel_d"]], atol=vel)
    if att is not None:
        np.testing.assert_allclose(ref[["roll", "pitch"]], truth[["roll", "pitch"]], atol=att)
        np.testing.assert_allclose(np.angle(np.exp(1j * (ref["heading"] - truth["heading"]).to_numpy())), 0, atol=att)


def test_export_csv_read_back_as_reference(drive, tmp_path):
    path = _export(drive, drive.truth, tmp_path / "truth.csv")
    ref = load_reference(path, drive.meta)
    np.testing.assert_array_equal(ref.index.to_numpy(), drive.truth.index.to_numpy())  # times exactly
    np.testing.assert_allclose(ref["lat"], drive.truth["lat"], rtol=0, atol=ATOL_RAD)
    _close_to_truth(ref, drive.truth)
    assert ref.attrs["source"]["columns"] == ["lat", "lon", "h", "vel_n", "vel_e", "vel_d", "roll", "pitch", "heading"]


def test_acceptance_evaluate_reference_equals_truth(drive, tmp_path, valid_summary):
    """evaluate vs truth == evaluate on the drive without truth, --reference the exported truth (1 mm)."""
    with_truth = write_recording(tmp_path / "truth.mcap", drive)
    without = write_recording(tmp_path / "no_truth.mcap", drive.replace(truth=None))
    csv = _export(drive, drive.truth, tmp_path / "truth.csv")
    runs = {}
    for name, rec, extra in (("truth", with_truth, []), ("reference", without, ["--reference", str(csv)])):
        out = tmp_path / name
        done = subprocess.run([sys.executable, "-m", "bins500_graph.cli.app", "evaluate", str(rec), "--outage", "30",
                               "--period", "90", "--out", str(out), *extra], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        runs[name] = valid_summary(out)
    a, b = runs["truth"], runs["reference"]
    assert a["reference"] == "truth" and b["reference"] == "reference"
    assert b["reference_trajectory"]["rows"] == len(drive.truth)
    for block in ("forward", "smoothed"):
        for key in ("pos_rms_h_m", "vel_rms_h_mps"):
            assert abs(a[block][key] - b[block][key]) < 1e-3
        assert abs(a[block]["heading_rms_deg"] - b[block]["heading_rms_deg"]) < 1e-6
        assert abs(a[block]["outage"]["30"] - b[block]["outage"]["30"]) < 1e-3
    for key in ("forward_nees_mean", "smoothed_nees_mean"):
        assert b["consistency"][key] == pytest.approx(a["consistency"][key], rel=1e-6)


def test_forward_reference(drive, tmp_path, valid_summary):
    """forward --reference on the drive without truth: the errors of forward against truth."""
    csv = _export(drive, drive.truth, tmp_path / "truth.csv")
    runs = {}
    for name, rec, extra in (("truth", write_recording(tmp_path / "t.mcap", drive), []),
                             ("reference", write_recording(tmp_path / "n.mcap", drive.replace(truth=None)),
                              ["--reference", str(csv)])):
        done = subprocess.run([sys.executable, "-m", "bins500_graph.cli.app", "forward", str(rec), "--out",
                               str(tmp_path / name), *extra], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        runs[name] = valid_summary(tmp_path / name)
    assert runs["reference"]["reference"] == "reference" and runs["truth"]["reference"] == "truth"
    for key in ("pos_rms_h_m", "vel_rms_h_mps"):
        assert abs(runs["truth"]["forward"][key] - runs["reference"]["forward"][key]) < 1e-3
    assert runs["reference"]["consistency"]["forward_nees_mean"] == pytest.approx(
        runs["truth"]["consistency"]["forward_nees_mean"], rel=1e-6)


def _moved(truth, lever_b):
    """The truth carried from the IMU to a point ``lever_b`` (IMU axes), with pymap3d and scipy."""
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_euler("ZYX", truth[["heading", "pitch", "roll"]].to_numpy())  # R_nb = Rz Ry Rx
    lever_n = rot.apply(lever_b)
    lat, lon, h = pymap3d.ned2geodetic(lever_n[:, 0], lever_n[:, 1], lever_n[:, 2], truth["lat"], truth["lon"],
                                       truth["h"], deg=False)
    t = truth.index.to_numpy()
    # angular rate of the body in n from the attitude history (central differences), then v + w x l
    dq = rot[2:] * rot[:-2].inv()
    w = np.vstack([np.zeros(3), dq.as_rotvec() / (t[2:] - t[:-2])[:, None], np.zeros(3)])
    vel = truth[["vel_n", "vel_e", "vel_d"]].to_numpy() + np.cross(w, lever_n)
    out = truth.copy()
    out["lat"], out["lon"], out["h"] = lat, lon, h
    out[["vel_n", "vel_e", "vel_d"]] = vel
    return out


def test_lever_arm_and_time_offset(drive, tmp_path):
    lever = np.array([1.2, -0.4, -1.5])
    moved = _moved(drive.truth, lever)
    shifted = moved.set_axis(moved.index + 0.25)  # the reference's clock 0.25 s late
    shifted.attrs = dict(moved.attrs)
    path = _export(drive, shifted, tmp_path / "moved.csv")
    ref = load_reference(path, drive.meta, lever_imu_to_ref_b=lever, time_offset_s=-0.25)
    inner = slice(1, -1)  # the reference's finite differences have no rate at the ends
    _close_to_truth(ref.iloc[inner], drive.truth.iloc[inner], atol_m=1e-6, vel=2e-4, att=1e-12)
    without = load_reference(path, drive.meta, time_offset_s=-0.25)
    n, e, d = pymap3d.geodetic2ned(without["lat"].to_numpy(), without["lon"].to_numpy(), without["h"].to_numpy(),
                                   drive.truth["lat"].to_numpy(), drive.truth["lon"].to_numpy(),
                                   drive.truth["h"].to_numpy(), deg=False)
    assert np.hypot(n, e).max() > 1.0  # the lever arm matters


def test_yaml_mapping_reference(drive, tmp_path):
    truth = drive.truth.iloc[::10]
    gps = gpstime.absolute_ns(drive.meta.t0_ns, truth.index.to_numpy())
    week, sow = gpstime.week_seconds(gps)
    df = pd.DataFrame({"wk": week, "sow": sow, "la": np.rad2deg(truth["lat"]), "lo": np.rad2deg(truth["lon"]),
                       "alt": truth["h"], "ve": truth["vel_e"], "vn": truth["vel_n"], "vu": -truth["vel_d"],
                       "r": truth["roll"], "p": truth["pitch"], "y": truth["heading"]})
    df.to_csv(tmp_path / "ref.txt", sep=";", index=False)
    (tmp_path / "ref.yaml").write_text(
        "schema_version: 1\nfile: ref.txt\ndelimiter: ';'\n"
        "time: {column: sow, unit: s, epoch: gps_week, week_column: wk}\n"
        "lat: {column: la, unit: deg}\nlon: {column: lo, unit: deg}\nheight: {column: alt, unit: m}\n"
        "velocity: {columns: [ve, vn, vu], unit: m/s, frame: enu}\n"
        "attitude: {columns: [r, p, y], unit: rad}\n")
    ref = load_reference(tmp_path / "ref.yaml", drive.meta)
    _close_to_truth(ref, truth)
    (tmp_path / "bad.yaml").write_text("file: ref.txt\ntime: {column: sow, unit: s, epoch: gps}\nlat: {column: la, "
                                       "unit: deg}\nlon: {column: lo, unit: deg}\nheight: {column: alt, unit: m}\n"
                                       "speed: 3\n")
    with pytest.raises(Bins500Error, match="unknown mapping keys"):
        load_reference(tmp_path / "bad.yaml", drive.meta)


def test_sbet_reference(drive, tmp_path):
    truth = drive.truth.iloc[::5]
    records = sbet_records(ExportTrajectory("truth", truth, drive.meta.t0_ns, "gps", tmp_path, None))
    (tmp_path / "ref.out").write_bytes(records.tobytes())
    ref = load_reference(tmp_path / "ref.out", drive.meta)
    _close_to_truth(ref, truth, atol_m=1e-6, vel=1e-12, att=1e-12)


def _ros_bag(folder, drive, *, odometry: bool, origin):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore
    from scipy.spatial.transform import Rotation

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    truth = drive.truth.iloc[::10]
    unix = gpstime.to_unix_ns(gpstime.absolute_ns(drive.meta.t0_ns, truth.index.to_numpy()), "gps")
    # body FLU in ENU: yaw_enu = 90 deg - heading, pitch_flu = -pitch, roll_flu = roll
    R = Rotation.from_euler("ZYX", np.column_stack([np.pi / 2 - truth["heading"].to_numpy(), -truth["pitch"].to_numpy(),
                                                    truth["roll"].to_numpy()]))
    q = R.as_quat()  # x, y, z, w
    if odometry:
        e, n, u = pymap3d.geodetic2enu(truth["lat"].to_numpy(), truth["lon"].to_numpy(), truth["h"].to_numpy(),
                                       *origin, deg=False)
    v_enu = np.column_stack([truth["vel_e"].to_numpy(), truth["vel_n"].to_numpy(), -truth["vel_d"].to_numpy()])
    v_flu = R.inv().apply(v_enu)
    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    with Writer(folder, version=9) as w:
        def header(t, frame):
            return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=int(t // 10**9),
                                                                               nanosec=int(t % 10**9)), frame_id=frame)
        if odometry:
            c = w.add_connection("/odometry/filtered", "nav_msgs/msg/Odometry", typestore=ts)
            for k in range(len(truth)):
                pose = T["geometry_msgs/msg/PoseWithCovariance"](pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=e[k], y=n[k], z=u[k]),
                    orientation=Q(x=q[k, 0], y=q[k, 1], z=q[k, 2], w=q[k, 3])), covariance=np.zeros(36))
                twist = T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](
                    linear=V3(x=v_flu[k, 0], y=v_flu[k, 1], z=v_flu[k, 2]), angular=V3(x=0.0, y=0.0, z=0.0)),
                    covariance=np.zeros(36))
                msg = T["nav_msgs/msg/Odometry"](header=header(unix[k], "map"), child_frame_id="base_link",
                                                 pose=pose, twist=twist)
                w.write(c, int(unix[k]), ts.serialize_cdr(msg, "nav_msgs/msg/Odometry"))
        else:
            cf = w.add_connection("/fix", "sensor_msgs/msg/NavSatFix", typestore=ts)
            ci = w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=ts)
            z9 = np.zeros(9)
            for k in range(len(truth)):
                cov = np.array([4e-4, 0, 0, 0, 1e-4, 0, 0, 0, 9e-4])
                msg = T["sensor_msgs/msg/NavSatFix"](
                    header=header(unix[k], "gps"), status=T["sensor_msgs/msg/NavSatStatus"](status=2, service=1),
                    latitude=float(np.rad2deg(truth["lat"].iloc[k])), longitude=float(np.rad2deg(truth["lon"].iloc[k])),
                    altitude=float(truth["h"].iloc[k]), position_covariance=cov, position_covariance_type=2)
                w.write(cf, int(unix[k]), ts.serialize_cdr(msg, "sensor_msgs/msg/NavSatFix"))
                imu = T["sensor_msgs/msg/Imu"](header=header(unix[k], "imu_link"),
                                               orientation=Q(x=q[k, 0], y=q[k, 1], z=q[k, 2], w=q[k, 3]),
                                               orientation_covariance=z9, angular_velocity=V3(x=0.0, y=0.0, z=0.0),
                                               angular_velocity_covariance=z9,
                                               linear_acceleration=V3(x=0.0, y=0.0, z=9.8),
                                               linear_acceleration_covariance=z9)
                w.write(ci, int(unix[k]), ts.serialize_cdr(imu, "sensor_msgs/msg/Imu"))
    return folder, truth


def test_ros_odometry_reference(drive, tmp_path):
    pytest.importorskip("rosbags")
    origin = (float(drive.truth["lat"].iloc[0]), float(drive.truth["lon"].iloc[0]), 190.0)
    bag, truth = _ros_bag(tmp_path / "odom_bag", drive, odometry=True, origin=origin)
    with pytest.raises(Bins500Error, match="ENU origin"):
        load_reference(bag, drive.meta)
    ref = load_reference(bag, drive.meta, origin_lla=origin)
    _close_to_truth(ref, truth, atol_m=1e-6, vel=1e-9, att=1e-9)


def test_ros_navsatfix_imu_reference(drive, tmp_path):
    pytest.importorskip("rosbags")
    bag, truth = _ros_bag(tmp_path / "fix_bag", drive, odometry=False, origin=None)
    ref = load_reference(bag, drive.meta)
    _close_to_truth(ref, truth, atol_m=1e-6, vel=None, att=1e-9)
    assert np.isnan(ref["vel_n"]).all()
    np.testing.assert_allclose(ref["sd_pos_n"], 0.01)  # ENU covariance: north variance is C[1,1]
    np.testing.assert_allclose(ref["sd_pos_e"], 0.02)


def test_recording_round_trip_and_import_command(drive, tmp_path):
    src = write_recording(tmp_path / "drive.mcap", drive.replace(truth=None))
    csv = _export(drive, drive.truth.iloc[::10], tmp_path / "ref.csv")
    out = tmp_path / "with_ref.mcap"
    done = subprocess.run([sys.executable, "-m", "bins500_graph.cli.app", "import", "reference", str(src),
                           "--reference", str(csv), "--reference-lever", "0,0,0", "-o", str(out)],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "reference bins500 export CSV" in done.stdout
    back = read_recording(out)
    direct = attach_reference(read_recording(src), csv)
    pd.testing.assert_frame_equal(back.reference, direct.reference, check_exact=False, rtol=0, atol=1e-14)
    assert back.meta.source["reference"]["rows"] == len(drive.truth.iloc[::10])
    info = read_info(out)
    assert info["has_reference"] and info["reference_message_count"] > 0
    assert reference_of(back)[0] == "reference"
    again = subprocess.run([sys.executable, "-m", "bins500_graph.cli.app", "import", "reference", str(src),
                            "--reference", str(csv), "-o", str(out)], capture_output=True, text=True)
    assert again.returncode == 3  # exists


def test_partial_reference_metrics(drive, tmp_path):
    """A position-only reference (NavSatFix without Imu): position RMS as against truth, no heading, NEES
    over the three position errors."""
    from bins500_graph.filter.forward import run_forward

    result = run_forward(drive, None)
    full = forward_metrics(result, drive)
    only_pos = drive.truth[["lat", "lon", "h"]].copy()
    for c in ("vel_n", "vel_e", "vel_d", "roll", "pitch", "heading"):
        only_pos[c] = np.nan
    only_pos.attrs = dict(drive.truth.attrs)
    path = _export(drive, only_pos, tmp_path / "pos.csv")
    rec = attach_reference(drive.replace(truth=None), path)
    part = forward_metrics(result, rec)
    assert part["reference"] == "reference"
    assert part["pos_rms_h_m"] == pytest.approx(full["pos_rms_h_m"], abs=1e-9)
    assert part["heading_rms_deg"] is None and part["vel_rms_h_mps"] is None
    assert part["forward_nees_mean"] is not None and part["forward_nees_mean"] != full["forward_nees_mean"]


def test_reference_errors(drive, tmp_path):
    only_pos = drive.truth[["lat", "lon", "h"]].iloc[::10].copy()
    only_pos.attrs = dict(drive.truth.attrs)
    path = _export(drive, only_pos, tmp_path / "pos.csv")
    with pytest.raises(Bins500Error, match="lever arm needs the reference's attitude"):
        load_reference(path, drive.meta, lever_imu_to_ref_b=[1.0, 0, 0])
    relative = drive.meta.__class__(**{**drive.meta.__dict__, "time_system": "relative"})
    with pytest.raises(Bins500Error, match="relative"):
        load_reference(path, relative)
    with pytest.raises(Bins500Error, match="not found"):
        load_reference(tmp_path / "nothing.csv", drive.meta)
    (tmp_path / "x.dat").write_text("1,2\n")
    with pytest.raises(Bins500Error, match="reference format"):
        load_reference(tmp_path / "x.dat", drive.meta)


def test_parquet_reference_on_another_epoch(drive, tmp_path):
    """A table on a time axis with its own t0_ns (as ``import onav --reference`` writes): moved to the
    recording's epoch; ``sd_n/sd_e/sd_d`` read as the position sigmas."""
    truth = drive.truth.iloc[::10].copy()
    shift_ns = 2_500_000_000
    table = truth.set_axis(truth.index - shift_ns / 1e9)
    table["sd_n"] = 0.5
    table.attrs = {"t0_ns": drive.meta.t0_ns + shift_ns}
    table.to_parquet(tmp_path / "ref.parquet")
    ref = load_reference(tmp_path / "ref.parquet", drive.meta)
    _close_to_truth(ref, truth, atol_m=1e-6, vel=1e-12, att=1e-12)
    assert (ref["sd_pos_n"] == 0.5).all() and ref["sd_pos_e"].isna().all()
