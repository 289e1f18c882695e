"""ROS message handling shared by the bag readers (MCAP through ``mcap_ros2``, the rest through ``rosbags``).

The roles (Imu, NavSatFix, velocity), how a topic is chosen for each, and which fields of each message
the importer uses, as flat float rows; :mod:`bins500_graph.io.importers.ros2` turns them into a
recording.  Messages are any objects with the ROS field names as attributes (both decoders give such).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bins500_graph.base.errors import Bins500Error
from bins500_graph.io.importers.installation import fail

IMU_TYPE = "sensor_msgs/msg/Imu"
FIX_TYPE = "sensor_msgs/msg/NavSatFix"
VEL_TYPE = "geometry_msgs/msg/TwistWithCovarianceStamped"
ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
TWIST_TYPE = "geometry_msgs/msg/TwistStamped"
ODOMETER_TYPES = (ODOMETRY_TYPE, TWIST_TYPE)  # wheel odometry: the forward speed of the vehicle (child) frame


@dataclass(frozen=True)
class BagMessages:
    """The messages of a bag that the importer uses, decoded to arrays (any bag format).

    ``imu``, ``fix``, ``vel``: (stamps (k,) int64 ns, values (k, w), frame ids) or None, with the
    value layouts of :func:`imu_values` (6), :func:`fix_values` (8) and :func:`vel_values` (6).
    ``topics``: the chosen topic of each role; ``channels``: every topic of the bag -> (type, count).
    ``odometer``: the wheel-odometry topic (``nav_msgs/Odometry`` or ``geometry_msgs/TwistStamped``), layout
    of :func:`odometer_values`.
    """

    imu: tuple[np.ndarray, np.ndarray, list[str]]
    fix: tuple[np.ndarray, np.ndarray, list[str]] | None
    vel: tuple[np.ndarray, np.ndarray, list[str]] | None
    topics: dict[str, str | None]
    channels: dict[str, tuple[str, int]]
    odometer: tuple[np.ndarray, np.ndarray, list[str]] | None = None  # values of :func:`odometer_values` (2)


def missing_extra(package: str, what: str) -> Bins500Error:
    """The one-line error of a missing optional package (exit code 2)."""
    return Bins500Error(f"{what} needs the Python package {package}: pip install 'bins500-graph[ros]'")


def pick_topics(channels, imu_topic, fix_topic, vel_topic, path) -> dict[str, str | None]:
    """The topic of each role (the only one of its type unless named)."""
    return {"imu": pick_topic(channels, imu_topic, IMU_TYPE, path, required=True),
            "fix": pick_topic(channels, fix_topic, FIX_TYPE, path, required=False),
            "velocity": pick_topic(channels, vel_topic, VEL_TYPE, path, required=False),
            "odometer": pick_odometer_topic(channels, path)}


def pick_odometer_topic(channels, path) -> str | None:
    """The only wheel-odometry topic (``ODOMETER_TYPES``), None without one; several: a one-line error."""
    candidates = sorted(t for t, (name, _) in channels.items() if name in ODOMETER_TYPES)
    if len(candidates) > 1:
        fail(f"several odometry topics {candidates}; the importer takes one (remove the others from the bag)", path)
    return candidates[0] if candidates else None


def odometer_values(msg) -> list[float]:
    """``[speed, variance]``: ``twist.linear.x`` of the child (vehicle) frame [m/s] (REP 103: x forward) and
    its variance (``nav_msgs/Odometry``: ``twist.covariance[0]``; a TwistStamped has none: NaN)."""
    if hasattr(msg, "child_frame_id"):  # nav_msgs/Odometry: TwistWithCovariance in the child frame
        return [msg.twist.twist.linear.x, msg.twist.covariance[0]]
    return [msg.twist.linear.x, float("nan")]


def pick_topic(channels, wanted: str | None, msg_type: str, path, *, required: bool) -> str | None:
    if wanted is not None:
        if wanted not in channels:
            fail(f"topic {wanted} not in the bag (topics: {sorted(channels)})", path)
        if channels[wanted][0] != msg_type:
            fail(f"topic {wanted} has type {channels[wanted][0]}, expected {msg_type}", path)
        return wanted
    candidates = sorted(t for t, (name, _) in channels.items() if name == msg_type)
    if len(candidates) > 1:
        fail(f"several {msg_type} topics {candidates}; choose one with the topic option", path)
    if not candidates:
        if required:
            fail(f"no {msg_type} topic in the bag (topics: {sorted(channels)})", path)
        return None
    return candidates[0]


def stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def imu_values(msg) -> list[float]:
    w, f = msg.angular_velocity, msg.linear_acceleration
    return [w.x, w.y, w.z, f.x, f.y, f.z]


def fix_values(msg) -> list[float]:
    c = msg.position_covariance
    return [msg.latitude, msg.longitude, msg.altitude, msg.status.status, msg.position_covariance_type,
            c[0], c[4], c[8]]


def vel_values(msg) -> list[float]:
    v, c = msg.twist.twist.linear, msg.twist.covariance
    return [v.x, v.y, v.z, c[0], c[7], c[14]]



__all__ = ["IMU_TYPE", "FIX_TYPE", "VEL_TYPE", "ODOMETER_TYPES", "ODOMETRY_TYPE", "TWIST_TYPE", "odometer_values",
           "pick_odometer_topic", "BagMessages", "missing_extra", "pick_topic", "pick_topics",
           "stamp_ns", "imu_values", "fix_values", "vel_values"]
