"""Reference trajectories from a ROS bag: ``nav_msgs/msg/Odometry``, or ``sensor_msgs/msg/NavSatFix`` with
the orientation of a ``sensor_msgs/msg/Imu``.

Read with ``rosbags`` (ROS 2 bag folders, ``.db3`` and ``.mcap`` files, ROS 1 ``.bag``; the ``ros`` extra).
Conventions are REP 103/105/145: world frames ENU, body frames forward-left-up; ``(x, y, z)_frd =
(x, -y, -z)_flu`` and ``R_nb = T R_enu_flu diag(1, -1, -1)`` with ``T`` the ENU/NED swap.  Stamps are
Unix time (UTC).

Odometry
    ``pose.pose.position`` in ``header.frame_id``, taken as a local ENU frame whose origin must be given
    (``origin_lla``: the map frame's datum, e.g. robot_localization's ``datum``); ``orientation`` is the
    body (child frame) in that frame; ``twist.twist.linear`` is in the child (body) frame (REP 105) and
    becomes NED with the attitude; sigmas from the diagonal of the pose and twist covariances (ENU
    position, body velocity taken as its axes' sigma).
NavSatFix + Imu
    The fixes give ``lat, lon, h`` (ellipsoidal by the message definition) and position sigmas (ENU
    covariance diagonal); the Imu ``orientation`` (ENU, REP 145), interpolated to each fix stamp (slerp
    of the nearest two within :data:`ATTITUDE_MATCH_S`), gives roll, pitch, heading; no velocity.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.transform import R_to_rpy, ned_to_lla, quat_to_R
from bins500_graph.io.importers.ros_messages import FIX_TYPE, IMU_TYPE, missing_extra, pick_topic, stamp_ns

ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
ATTITUDE_MATCH_S = 0.1  # an Imu orientation this near a fix stamp gives the fix's attitude
_T_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FLU_FRD = np.diag([1.0, -1.0, -1.0])


def _R_nb(q_xyzw: np.ndarray) -> np.ndarray:
    R_enu_flu = quat_to_R(np.column_stack([q_xyzw[:, 3], q_xyzw[:, :3]]))
    return _T_NED_ENU @ R_enu_flu @ _FLU_FRD


def _sd(variance: np.ndarray) -> np.ndarray:
    return np.where(variance > 0, np.sqrt(np.abs(variance)), np.nan)


def _messages(reader, topic: str, extract) -> tuple[np.ndarray, np.ndarray]:
    connections = [c for c in reader.connections if c.topic == topic]
    stamps, rows = [], []
    for connection, _t, raw in reader.messages(connections=connections):
        msg = reader.deserialize(raw, connection.msgtype)
        stamps.append(stamp_ns(msg.header))
        rows.append(extract(msg))
    return np.asarray(stamps, np.int64), np.asarray(rows, np.float64).reshape(len(rows), -1)


def _odometry_row(msg) -> list[float]:
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    v, cp, cv = msg.twist.twist.linear, msg.pose.covariance, msg.twist.covariance
    return [p.x, p.y, p.z, q.x, q.y, q.z, q.w, v.x, v.y, v.z, cp[0], cp[7], cp[14], cv[0], cv[7], cv[14]]


def _fix_row(msg) -> list[float]:
    c = msg.position_covariance
    return [msg.latitude, msg.longitude, msg.altitude, msg.status.status, c[0], c[4], c[8]]


def _imu_row(msg) -> list[float]:
    q = msg.orientation
    return [q.x, q.y, q.z, q.w]


def _open(path: Path):
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:
        raise missing_extra(exc.name or "rosbags", "reading a ROS reference") from None
    return AnyReader, Stores, get_typestore


def read_ros_reference(path: Path, topic: str | None = None, origin_lla: tuple[float, float, float] | None = None
                       ) -> dict[str, Any]:
    """The Odometry topic (``topic`` or the only one), else the NavSatFix (+ Imu orientation) of a bag.

    ``origin_lla`` (lat, lon [rad], h [m]): the ENU origin of an Odometry's frame (required for Odometry).
    """
    AnyReader, Stores, get_typestore = _open(path)
    with tempfile.TemporaryDirectory(prefix="bins500-ref-") as tmp:
        open_path = path
        if path.is_file() and path.suffix.lower() not in (".bag", ".db3", ".mcap"):
            open_path = Path(tmp) / ("bag" + (".bag" if path.read_bytes()[:8] == b"#ROSBAG " else ".db3"))
            os.symlink(path.resolve(), open_path)
        try:
            reader = AnyReader([open_path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            reader.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises its own and sqlite3/OS errors
            raise Bins500Error(f"cannot read the ROS bag ({type(exc).__name__}: {' '.join(str(exc).split())})",
                               path) from None
        try:
            channels = {t: (info.msgtype or "", int(info.msgcount)) for t, info in reader.topics.items()}
            if topic is not None and topic not in channels:
                raise Bins500Error(f"topic {topic} not in the bag (topics: {sorted(channels)})", path)
            kind = channels[topic][0] if topic else None
            odom = topic if kind == ODOMETRY_TYPE else (
                None if topic else pick_topic(channels, None, ODOMETRY_TYPE, path, required=False))
            if odom is not None:
                t, rows = _messages(reader, odom, _odometry_row)
                return _from_odometry(t, rows, origin_lla, path, odom)
            fix = pick_topic(channels, topic, FIX_TYPE, path, required=True)
            imu = pick_topic(channels, None, IMU_TYPE, path, required=False)
            t, rows = _messages(reader, fix, _fix_row)
            imu_data = _messages(reader, imu, _imu_row) if imu else None
        finally:
            reader.close()
    return _from_fix(t, rows, imu_data, path, fix, imu)


def _from_odometry(t, rows, origin_lla, path, topic) -> dict[str, Any]:
    if origin_lla is None:
        raise Bins500Error(f"an Odometry reference ({topic}) is in a local frame: give its ENU origin "
                           "(--reference-origin LAT,LON,H)", path)
    if len(t) == 0:
        raise Bins500Error(f"no messages on {topic}", path)
    ned = rows[:, [1, 0, 2]] * np.array([1.0, 1.0, -1.0])
    lat, lon, h = ned_to_lla(ned, *origin_lla)
    R_nb = _R_nb(rows[:, 3:7])
    roll, pitch, heading = R_to_rpy(R_nb)
    vel_n = np.einsum("kij,kj->ki", R_nb, rows[:, 7:10] * np.array([1.0, -1.0, -1.0]))
    sd_pos = _sd(rows[:, 10:13])
    cols = {"lat": lat, "lon": lon, "h": h, "vel_n": vel_n[:, 0], "vel_e": vel_n[:, 1], "vel_d": vel_n[:, 2],
            "roll": roll, "pitch": pitch, "heading": heading, "sd_pos_n": sd_pos[:, 1], "sd_pos_e": sd_pos[:, 0],
            "sd_pos_d": sd_pos[:, 2]}
    return {"times": {"unix_ns": t}, "columns": cols, "what": f"ROS Odometry {topic}"}


def _from_fix(t, rows, imu_data, path, fix_topic, imu_topic) -> dict[str, Any]:
    keep = rows[:, 3] >= 0  # NavSatFix status -1: no fix
    t, rows = t[keep], rows[keep]
    if len(t) == 0:
        raise Bins500Error(f"no NavSatFix with a fix on {fix_topic}", path)
    sd = _sd(rows[:, 4:7])
    cols = {"lat": np.deg2rad(rows[:, 0]), "lon": np.deg2rad(rows[:, 1]), "h": rows[:, 2],
            "sd_pos_n": sd[:, 1], "sd_pos_e": sd[:, 0], "sd_pos_d": sd[:, 2]}
    what = f"ROS NavSatFix {fix_topic}"
    if imu_data is not None and len(imu_data[0]):
        from scipy.spatial.transform import Rotation, Slerp

        t_imu, q = imu_data
        order = np.argsort(t_imu, kind="stable")
        t_imu, q = t_imu[order], q[order]
        rot = Rotation.from_matrix(_R_nb(q))
        x = (t_imu - t_imu[0]) / 1e9
        xq = (t - t_imu[0]) / 1e9
        k = np.clip(np.searchsorted(x, xq), 1, len(x) - 1) if len(x) > 1 else np.zeros(len(xq), int)
        near = (np.minimum(np.abs(x[k] - xq), np.abs(x[k - 1] - xq)) <= ATTITUDE_MATCH_S) if len(x) > 1 else \
            np.abs(x[0] - xq) <= ATTITUDE_MATCH_S
        inside = (xq >= x[0]) & (xq <= x[-1])
        att = np.full((len(t), 3), np.nan)
        use = near & inside
        if use.any() and len(x) > 1:
            R = Slerp(x, rot)(xq[use]).as_matrix()
            att[use] = np.column_stack(R_to_rpy(R))
        cols.update(roll=att[:, 0], pitch=att[:, 1], heading=att[:, 2])
        what += f" + Imu orientation {imu_topic}"
    return {"times": {"unix_ns": t}, "columns": cols, "what": what}
