"""ROS 2 ``.db3`` bags (folder and bare file) and ROS 1 ``.bag`` files written here with rosbags' own
writers, imported through ``import ros2`` and compared field by field (times, units, axes) with what
was written; the same conversion as the MCAP path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import FIX_RTK_FLOAT, FIX_SINGLE
from bins500_graph.base.units import DEG_TO_RAD
from bins500_graph.cli.app import app
from bins500_graph.io.importers.gnss import GNSS_SIGMA_DEFAULTS
from bins500_graph.io.importers.ros2 import bag_format, import_ros2

rosbags = pytest.importorskip("rosbags")
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

T0_NS = 1_751_990_000_123_456_789  # a Unix time in 2025 [ns]
N_IMU = 300  # 3 s at 100 Hz
FLU_TO_FRD = np.array([1.0, -1.0, -1.0])


def _imu_truth(seed=5):
    rng = np.random.default_rng(seed)
    t_ns = T0_NS + np.r_[0, np.cumsum(rng.integers(9_000_000, 11_000_000, N_IMU - 1))].astype(np.int64)
    w_flu = rng.normal(0.0, 0.1, (N_IMU, 3))
    f_flu = np.column_stack([rng.normal(0.2, 0.05, N_IMU), rng.normal(-0.1, 0.05, N_IMU),
                             rng.normal(9.81, 0.05, N_IMU)])  # FLU: up is +z at rest
    return t_ns, w_flu, f_flu


FIXES = [  # stamp offset [ns], status, lat, lon, alt, covariance type, ENU variances
    (500_000_000, 0, 40.0, -105.0, 1600.0, 2, (4e-4, 1e-4, 9e-4)),
    (1_500_000_000, 2, 40.00001, -105.00002, 1601.0, 2, (4e-4, 1e-4, 9e-4)),
    (2_000_000_000, -1, 0.0, 0.0, 0.0, 0, (0.0, 0.0, 0.0)),  # NO_FIX
    (2_500_000_000, 0, 40.00002, -105.00004, 1602.0, 0, (0.0, 0.0, 0.0)),  # covariance UNKNOWN
]


def _write(writer, ts, serialize, ros1: bool, *, with_odom=True):
    """Imu, NavSatFix, TwistWithCovarianceStamped (and Odometry) messages through a rosbags writer."""
    T = ts.types
    Time = T["builtin_interfaces/msg/Time"]

    def header(t_ns, frame):
        stamp = Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))
        if ros1:
            return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    V3 = T["geometry_msgs/msg/Vector3"]
    kw = {"typestore": ts}
    c_imu = writer.add_connection("/imu/data", "sensor_msgs/msg/Imu", **kw)
    c_fix = writer.add_connection("/fix", "sensor_msgs/msg/NavSatFix", **kw)
    c_vel = writer.add_connection("/fix_velocity", "geometry_msgs/msg/TwistWithCovarianceStamped", **kw)
    c_odom = writer.add_connection("/odom", "nav_msgs/msg/Odometry", **kw) if with_odom else None
    t_ns, w, f = _imu_truth()
    zeros9 = np.zeros(9)
    for i in range(N_IMU):
        msg = T["sensor_msgs/msg/Imu"](
            header=header(t_ns[i], "imu_link"), orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=zeros9, angular_velocity=V3(x=w[i, 0], y=w[i, 1], z=w[i, 2]),
            angular_velocity_covariance=zeros9, linear_acceleration=V3(x=f[i, 0], y=f[i, 1], z=f[i, 2]),
            linear_acceleration_covariance=zeros9)
        writer.write(c_imu, T0_NS + i * 10_000_000 + 1_000_000, serialize(msg, "sensor_msgs/msg/Imu"))
    for k, (dt_ns, status, lat, lon, alt, cov_type, var_enu) in enumerate(FIXES):
        cov = np.zeros(9)
        cov[[0, 4, 8]] = var_enu
        msg = T["sensor_msgs/msg/NavSatFix"](
            header=header(T0_NS + dt_ns, "gps"), status=T["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
            latitude=lat, longitude=lon, altitude=alt, position_covariance=cov, position_covariance_type=cov_type)
        writer.write(c_fix, T0_NS + dt_ns, serialize(msg, "sensor_msgs/msg/NavSatFix"))
        if k < 2:
            cov36 = np.zeros(36)
            cov36[[0, 7, 14]] = 0.04, 0.01, 0.09  # ENU variances
            twist = T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=V3(x=1.5, y=2.5, z=0.5), angular=V3(x=0.0, y=0.0, z=0.0)),
                covariance=cov36)
            msg = T["geometry_msgs/msg/TwistWithCovarianceStamped"](header=header(T0_NS + dt_ns + 2_000_000, "gps"),
                                                                    twist=twist)
            writer.write(c_vel, T0_NS + dt_ns + 2_000_000,
                         serialize(msg, "geometry_msgs/msg/TwistWithCovarianceStamped"))
    if c_odom is not None:
        pose = T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                                             orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
            covariance=np.zeros(36))
        twist = T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=V3(x=3.0, y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36))
        msg = T["nav_msgs/msg/Odometry"](header=header(T0_NS, "odom"), child_frame_id="base_link", pose=pose,
                                         twist=twist)
        writer.write(c_odom, T0_NS, serialize(msg, "nav_msgs/msg/Odometry"))


def write_ros2_bag(folder: Path, **kw) -> Path:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Writer2(folder, version=9) as writer:
        _write(writer, ts, ts.serialize_cdr, ros1=False, **kw)
    return folder


def write_ros1_bag(path: Path, **kw) -> Path:
    ts = get_typestore(Stores.ROS1_NOETIC)
    with Writer1(path) as writer:
        _write(writer, ts, ts.serialize_ros1, ros1=True, **kw)
    return path


def _check_recording(rec):
    """Field by field against what was written."""
    t_ns, w_flu, f_flu = _imu_truth()
    assert rec.meta.t0_ns == T0_NS and rec.meta.time_system == "utc"
    t_s = (t_ns - T0_NS) * 1e-9
    np.testing.assert_array_equal(rec.imu.index.to_numpy(), t_s)
    dt = rec.imu["dt"].to_numpy()
    np.testing.assert_array_equal(dt[1:], np.diff(t_s))
    np.testing.assert_allclose(rec.imu[["dtheta_x", "dtheta_y", "dtheta_z"]].to_numpy(),
                               w_flu * FLU_TO_FRD * dt[:, None], rtol=1e-15)
    np.testing.assert_allclose(rec.imu[["dv_x", "dv_y", "dv_z"]].to_numpy(), f_flu * FLU_TO_FRD * dt[:, None],
                               rtol=1e-15)
    assert rec.meta.sensor.output == "rates"
    g = rec.gnss
    assert len(g) == 3  # the NO_FIX message dropped
    np.testing.assert_allclose(g.index.to_numpy(), [0.5, 1.5, 2.5], atol=1e-12)
    np.testing.assert_allclose(g["lat"].to_numpy(), np.array([40.0, 40.00001, 40.00002]) * DEG_TO_RAD, rtol=1e-15)
    np.testing.assert_allclose(g["lon"].to_numpy(), np.array([-105.0, -105.00002, -105.00004]) * DEG_TO_RAD,
                               rtol=1e-15)
    np.testing.assert_array_equal(g["h"].to_numpy(), [1600.0, 1601.0, 1602.0])
    np.testing.assert_array_equal(g["fix"].to_numpy(), [FIX_SINGLE, FIX_RTK_FLOAT, FIX_SINGLE])
    # ENU covariance -> NED sigmas; covariance UNKNOWN -> the documented single-point defaults
    single = GNSS_SIGMA_DEFAULTS[FIX_SINGLE]
    np.testing.assert_allclose(g[["sd_n", "sd_e", "sd_d"]].to_numpy(),
                               [[0.01, 0.02, 0.03], [0.01, 0.02, 0.03], [single[0], single[0], single[1]]], rtol=1e-12)
    np.testing.assert_allclose(g[["vel_n", "vel_e", "vel_d"]].to_numpy()[:2], [[2.5, 1.5, -0.5]] * 2)
    assert np.isnan(g["vel_n"].iloc[2])
    np.testing.assert_allclose(g[["sd_vel_n", "sd_vel_e", "sd_vel_d"]].to_numpy()[:2], [[0.1, 0.2, 0.3]] * 2,
                               rtol=1e-12)
    kinds = [r["kind"] for r in rec.meta.source["repairs"]]
    assert kinds == ["gnss_no_fix_dropped", "gnss_sigma_default"]
    assert rec.meta.source["topics"] == {"imu": "/imu/data", "fix": "/fix", "velocity": "/fix_velocity",
                                         "odometer": "/odom"}
    assert rec.meta.source["topics_not_imported"] == {}
    # nav_msgs/Odometry: the child frame's forward speed at its stamp; a zero variance is "unknown"
    np.testing.assert_allclose(rec.odometer.index.to_numpy(), [0.0], atol=1e-12)
    np.testing.assert_array_equal(rec.odometer["speed_mps"].to_numpy(), [3.0])
    assert np.isnan(rec.odometer["sd_mps"].iloc[0])


def test_ros2_db3_folder(tmp_path):
    bag = write_ros2_bag(tmp_path / "bag")
    assert bag_format(bag) == "rosbag2"
    rec = import_ros2(bag)
    _check_recording(rec)
    assert rec.meta.source["kind"] == "imported:ros2" and "rosbags" in rec.meta.source["bag_format"]
    assert any(k.endswith(".db3") for k in rec.meta.source["files"])


def test_ros2_bare_db3_file(tmp_path):
    bag = write_ros2_bag(tmp_path / "bag")
    db3 = next(bag.glob("*.db3"))
    assert bag_format(db3) == "rosbag2"
    _check_recording(import_ros2(db3))
    renamed = tmp_path / "drive.sqlite"  # detected by content, not by name
    renamed.write_bytes(db3.read_bytes())
    _check_recording(import_ros2(renamed))


def test_ros1_bag(tmp_path):
    bag = write_ros1_bag(tmp_path / "drive.bag")
    assert bag_format(bag) == "rosbag1"
    rec = import_ros2(bag)
    _check_recording(rec)
    assert rec.meta.source["kind"] == "imported:ros1"
    odd = tmp_path / "drive.log"  # a ROS 1 bag by content under another extension
    odd.write_bytes(bag.read_bytes())
    _check_recording(import_ros2(odd))


def test_same_recording_as_the_mcap_path(tmp_path):
    """ROS 2 MCAP storage in a bag folder (rosbags) and a bare .mcap file (mcap_ros2): same tables."""
    from rosbags.rosbag2 import StoragePlugin

    ts = get_typestore(Stores.ROS2_HUMBLE)
    folder = tmp_path / "mcapbag"
    with Writer2(folder, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        _write(writer, ts, ts.serialize_cdr, ros1=False)
    via_rosbags = import_ros2(folder)
    via_mcap = import_ros2(next(folder.glob("*.mcap")))
    assert "mcap_ros2" in via_mcap.meta.source["bag_format"]
    for name in ("imu", "gnss"):
        a, b = getattr(via_rosbags, name), getattr(via_mcap, name)
        np.testing.assert_array_equal(a.index.to_numpy(), b.index.to_numpy())
        np.testing.assert_array_equal(a.to_numpy(float), b.to_numpy(float))


def test_cli_db3_and_ros1(tmp_path):
    from bins500_graph.io.mcap import read_recording

    for bag in (write_ros2_bag(tmp_path / "bag2"), write_ros1_bag(tmp_path / "b1.bag")):
        out = tmp_path / (bag.stem + ".mcap")
        result = CliRunner().invoke(app, ["import", "ros2", str(bag), "-o", str(out)])
        assert result.exit_code == 0, result.output
        rec = read_recording(out)
        assert len(rec.imu) == N_IMU and len(rec.gnss) == 3 and rec.meta.t0_ns == T0_NS
        assert np.isfinite(rec.gnss[["sd_n", "sd_e", "sd_d"]].to_numpy()).all()


def _cli_refused(tmp_path, bag, phrase):
    out = tmp_path / "out.mcap"
    result = CliRunner().invoke(app, ["import", "ros2", str(bag), "-o", str(out)])
    text = result.output.strip()
    assert result.exit_code == 2, text
    assert len(text.splitlines()) == 1 and "Traceback" not in text and "internal error" not in text, text
    assert str(bag) in text and phrase in text, text
    assert not out.exists()


def test_bad_bags(tmp_path):
    no_meta = tmp_path / "folder"
    no_meta.mkdir()
    _cli_refused(tmp_path, no_meta, "no metadata.yaml")
    junk = tmp_path / "junk.db3"
    junk.write_bytes(b"definitely not sqlite" * 10)
    _cli_refused(tmp_path, junk, "not a ROS bag")
    bag1 = write_ros1_bag(tmp_path / "cut.bag")
    raw = bag1.read_bytes()
    bag1.write_bytes(raw[: len(raw) // 2])
    _cli_refused(tmp_path, bag1, "ROS 1 bag")
    db3 = next(write_ros2_bag(tmp_path / "b2").glob("*.db3"))
    cut = tmp_path / "cut.db3"
    cut.write_bytes(db3.read_bytes()[:2048])
    _cli_refused(tmp_path, cut, "ROS 2 bag")
    with pytest.raises(Bins500Error, match="topic /nope not in the bag"):
        import_ros2(write_ros1_bag(tmp_path / "t.bag"), imu_topic="/nope")


def test_missing_rosbags_names_the_extra(tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_rosbags(name, *args, **kwargs):
        if name.startswith("rosbags"):
            raise ModuleNotFoundError("No module named 'rosbags'", name="rosbags")
        return real_import(name, *args, **kwargs)

    bag = write_ros1_bag(tmp_path / "b.bag")
    monkeypatch.setattr(builtins, "__import__", no_rosbags)
    out = tmp_path / "out.mcap"
    result = CliRunner().invoke(app, ["import", "ros2", str(bag), "-o", str(out)])
    text = result.output.strip()
    assert result.exit_code == 2 and len(text.splitlines()) == 1, text
    assert "pip install 'bins500-graph[ros]'" in text and "rosbags" in text, text
