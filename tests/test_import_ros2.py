"""ROS 2 bag importer: a real MCAP bag written here with mcap_ros2.writer; axes, units, times, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bins500_graph.cli.app import app
from bins500_graph.base.errors import Bins500Error
from bins500_graph.io.importers.ros2 import import_ros2
from bins500_graph.base.tables import FIX_DGNSS, FIX_RTK_FLOAT, FIX_SINGLE
from bins500_graph.base.units import DEG_TO_RAD

mcap_ros2_writer = pytest.importorskip("mcap_ros2.writer")

_SEP = "=" * 80 + "\n"
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
_VECTOR3 = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
IMU_DEF = ("std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\n"
           "geometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\n"
           "geometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n"
           + _SEP + _HEADER + _SEP + _TIME + _SEP
           + "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n" + _SEP + _VECTOR3)
FIX_DEF = ("std_msgs/Header header\nsensor_msgs/NavSatStatus status\nfloat64 latitude\nfloat64 longitude\n"
           "float64 altitude\nfloat64[9] position_covariance\nuint8 position_covariance_type\n"
           + _SEP + _HEADER + _SEP + _TIME + _SEP + "MSG: sensor_msgs/NavSatStatus\nint8 status\nuint16 service\n")
VEL_DEF = ("std_msgs/Header header\ngeometry_msgs/TwistWithCovariance twist\n"
           + _SEP + _HEADER + _SEP + _TIME + _SEP
           + "MSG: geometry_msgs/TwistWithCovariance\ngeometry_msgs/Twist twist\nfloat64[36] covariance\n"
           + _SEP + "MSG: geometry_msgs/Twist\ngeometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n"
           + _SEP + _VECTOR3)

T0_NS = 1_751_990_000_123_456_789  # a Unix time in 2025 [ns]
N_IMU = 300  # 3 s at 100 Hz
N_FIX = 3


def _stamp(t_ns: int) -> dict:
    return {"sec": int(t_ns // 1_000_000_000), "nanosec": int(t_ns % 1_000_000_000)}


def _imu_truth(seed=5):
    rng = np.random.default_rng(seed)
    t_ns = T0_NS + np.cumsum(rng.integers(9_000_000, 11_000_000, N_IMU)).astype(np.int64)
    t_ns[0] = T0_NS
    t_ns = np.sort(t_ns)
    w_flu = rng.normal(0.0, 0.1, (N_IMU, 3))
    f_flu = np.column_stack([rng.normal(0.2, 0.05, N_IMU), rng.normal(-0.1, 0.05, N_IMU),
                             rng.normal(9.81, 0.05, N_IMU)])  # FLU: up is +z at rest
    return t_ns, w_flu, f_flu


def _write_bag(path: Path, *, frame_id="imu_link", imu_times=None, fix_status=(0, 2, -1), with_vel=True,
               extra_imu_topic=False, accel_scale=1.0):
    t_ns, w_flu, f_flu = _imu_truth()
    if imu_times is not None:
        t_ns = imu_times
    with open(path, "wb") as fh:
        writer = mcap_ros2_writer.Writer(fh)
        imu_schema = writer.register_msgdef("sensor_msgs/msg/Imu", IMU_DEF)
        fix_schema = writer.register_msgdef("sensor_msgs/msg/NavSatFix", FIX_DEF)
        vel_schema = writer.register_msgdef("geometry_msgs/msg/TwistWithCovarianceStamped", VEL_DEF)
        zeros9 = [0.0] * 9
        for i in range(N_IMU):
            msg = {"header": {"stamp": _stamp(t_ns[i]), "frame_id": frame_id},
                   "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}, "orientation_covariance": zeros9,
                   "angular_velocity": dict(zip("xyz", map(float, w_flu[i]))), "angular_velocity_covariance": zeros9,
                   "linear_acceleration": dict(zip("xyz", map(float, f_flu[i] * accel_scale))),
                   "linear_acceleration_covariance": zeros9}
            log_ns = T0_NS + i * 10_000_000 + 1_000_000  # receive time, independent of the stamp
            writer.write_message("/imu/data", imu_schema, msg, log_time=log_ns)
            if extra_imu_topic:
                writer.write_message("/imu2/data", imu_schema, msg, log_time=log_ns)
        for k in range(N_FIX):
            t_fix = T0_NS + 500_000_000 + k * 1_000_000_000
            cov = [4e-4, 0, 0, 0, 1e-4, 0, 0, 0, 9e-4]  # ENU: sd_e 2 cm, sd_n 1 cm, sd_u 3 cm
            writer.write_message("/fix", fix_schema, {
                "header": {"stamp": _stamp(t_fix), "frame_id": "gps"},
                "status": {"status": fix_status[k], "service": 1},
                "latitude": 40.0 + 1e-5 * k, "longitude": -105.0, "altitude": 1600.0 + k,
                "position_covariance": cov, "position_covariance_type": 2}, log_time=t_fix)
            if with_vel and k < 2:
                cov36 = [0.0] * 36
                cov36[0], cov36[7], cov36[14] = 0.04, 0.01, 0.09  # ENU variances
                writer.write_message("/fix_velocity", vel_schema, {
                    "header": {"stamp": _stamp(t_fix + 2_000_000), "frame_id": "gps"},  # 2 ms later
                    "twist": {"twist": {"linear": {"x": 1.5, "y": 2.5, "z": 0.5},
                                        "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
                              "covariance": cov36}}, log_time=t_fix + 2_000_000)
        writer.finish()
    return path


def test_axes_units_times(tmp_path):
    bag = _write_bag(tmp_path / "bag.mcap")
    rec = import_ros2(bag)
    t_ns, w_flu, f_flu = _imu_truth()
    assert rec.meta.t0_ns == T0_NS and rec.meta.time_system == "utc"
    t_s = (t_ns - T0_NS) * 1e-9
    np.testing.assert_array_equal(rec.imu.index.to_numpy(), t_s)
    dt = rec.imu["dt"].to_numpy()
    np.testing.assert_array_equal(dt[1:], np.diff(t_s))
    # FLU -> FRD: x kept, y and z negated
    flip = np.array([1.0, -1.0, -1.0])
    np.testing.assert_allclose(rec.imu[["dtheta_x", "dtheta_y", "dtheta_z"]].to_numpy(),
                               w_flu * flip * dt[:, None], rtol=1e-15)
    dv = rec.imu[["dv_x", "dv_y", "dv_z"]].to_numpy()
    np.testing.assert_allclose(dv, f_flu * flip * dt[:, None], rtol=1e-15)
    assert np.all(dv[:, 2] < 0)  # at rest the FRD z specific force points up: negative
    assert rec.meta.sensor.output == "rates"
    # NavSatFix: NO_FIX dropped, statuses mapped, ENU covariance -> NED sigmas, ellipsoidal altitude
    g = rec.gnss
    assert len(g) == 2
    np.testing.assert_allclose(g.index.to_numpy(), [0.5, 1.5], atol=1e-12)
    np.testing.assert_allclose(g["lat"].to_numpy(), np.array([40.0, 40.00001]) * DEG_TO_RAD, rtol=1e-15)
    np.testing.assert_array_equal(g["h"].to_numpy(), [1600.0, 1601.0])
    np.testing.assert_allclose(g[["sd_n", "sd_e", "sd_d"]].to_numpy(), [[0.01, 0.02, 0.03]] * 2, rtol=1e-12)
    np.testing.assert_array_equal(g["fix"].to_numpy(), [FIX_SINGLE, FIX_RTK_FLOAT])
    # Twist ENU -> NED, matched within 10 ms
    np.testing.assert_allclose(g[["vel_n", "vel_e", "vel_d"]].to_numpy(), [[2.5, 1.5, -0.5]] * 2)
    np.testing.assert_allclose(g[["sd_vel_n", "sd_vel_e", "sd_vel_d"]].to_numpy(), [[0.1, 0.2, 0.3]] * 2,
                               rtol=1e-12)
    assert rec.meta.height_reference == "ellipsoid"


def test_frd_frame_id_is_not_flipped_and_sbas_maps_to_dgnss(tmp_path):
    bag = _write_bag(tmp_path / "bag.mcap", frame_id="imu_link_frd", fix_status=(1, 1, 1), with_vel=False)
    rec = import_ros2(bag)
    _, w, _ = _imu_truth()
    dt = rec.imu["dt"].to_numpy()
    np.testing.assert_allclose(rec.imu[["dtheta_x", "dtheta_y", "dtheta_z"]].to_numpy(), w * dt[:, None],
                               rtol=1e-15)
    np.testing.assert_array_equal(rec.gnss["fix"].to_numpy(), [FIX_DGNSS] * 3)
    assert np.isnan(rec.gnss["vel_n"]).all()


def test_cli_round_trip(tmp_path):
    from bins500_graph.io.mcap import read_recording

    bag = _write_bag(tmp_path / "bag.mcap")
    out = tmp_path / "rec.mcap"
    result = CliRunner().invoke(app, ["import", "ros2", str(bag), "-o", str(out)])
    assert result.exit_code == 0, result.output
    rec = read_recording(out)
    assert len(rec.imu) == N_IMU and len(rec.gnss) == 2 and rec.meta.t0_ns == T0_NS
    assert rec.meta.source["topics"] == {"imu": "/imu/data", "fix": "/fix", "velocity": "/fix_velocity", "odometer": None}


def _cli_refused(tmp_path, args, bad, phrase):
    out = tmp_path / "out.mcap"
    before = {p: p.read_bytes() for p in tmp_path.iterdir()}
    result = CliRunner().invoke(app, ["import", "ros2", *map(str, args), "-o", str(out)])
    text = result.output.strip()
    assert result.exit_code != 0
    assert len(text.splitlines()) == 1 and "Traceback" not in text and "internal error" not in text, text
    assert str(bad) in text and phrase in text, text
    assert not out.exists()
    assert {p: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_bad_bags(tmp_path):
    missing = tmp_path / "missing.mcap"
    _cli_refused(tmp_path, [missing], missing, "not found")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    _cli_refused(tmp_path, [empty], empty, "empty")
    text = tmp_path / "text.mcap"
    text.write_text("not a bag at all\n")
    _cli_refused(tmp_path, [text], text, "not an MCAP file")
    bag = _write_bag(tmp_path / "bag.mcap")
    _cli_refused(tmp_path, [bag, "--imu-topic", "/nope"], bag, "topic /nope not in the bag")
    _cli_refused(tmp_path, [bag, "--imu-topic", "/fix"], bag, "expected sensor_msgs/msg/Imu")
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(bag.read_bytes()[: len(bag.read_bytes()) // 2])
    _cli_refused(tmp_path, [truncated], truncated, "truncated")


def test_bad_content(tmp_path):
    two = _write_bag(tmp_path / "two.mcap", extra_imu_topic=True)
    with pytest.raises(Bins500Error, match="several sensor_msgs/msg/Imu topics"):
        import_ros2(two)
    assert len(import_ros2(two, imu_topic="/imu2/data").imu) == N_IMU
    t_ns = _imu_truth()[0].copy()
    t_ns[100] = t_ns[98]  # a stamp going backwards
    back = _write_bag(tmp_path / "back.mcap", imu_times=t_ns)
    with pytest.raises(Bins500Error, match="header.stamp time does not increase at message 101"):
        import_ros2(back)
    in_g = _write_bag(tmp_path / "g.mcap", accel_scale=1.0 / 9.80665)  # a driver publishing g
    with pytest.raises(Bins500Error, match="look like g"):
        import_ros2(in_g)
