"""Reading ROS 2 bag folders, bare ROS 2 ``.db3`` files and ROS 1 ``.bag`` files with ``rosbags``.

Only the decoding lives here: the messages become the arrays of
:class:`bins500_graph.io.importers.ros_messages.BagMessages` and go through the same conversion as a ROS 2
MCAP bag (:func:`bins500_graph.io.importers.ros2.recording_from_messages`), so units, axes, times,
topics and repairs are identical for every bag format.

``rosbags`` (pure Python) reads ROS 1 bags (format 2.0) and ROS 2 bags (SQLite 3 or MCAP storage,
with or without ``metadata.yaml``).  Message definitions come from the bag where it stores them
(every ROS 1 bag; ROS 2 from Iron on); otherwise from ``rosbags``' ROS 2 Humble type store, which
holds ``sensor_msgs``, ``geometry_msgs`` and ``nav_msgs``.  ``rosbags`` tells ROS 1 from ROS 2 by the
file extension; a file whose content and extension disagree is opened through a temporary symbolic
link with the right extension.  ROS 1 ``time`` fields arrive as ``sec``/``nanosec``, as in ROS 2.

References
----------
Ternaris. rosbags documentation, https://ternaris.gitlab.io/rosbags/.
ROS Wiki, Bags/Format/2.0 (ROS 1 bag format).  ROS 2 design, rosbag2 (storage plugins).
"""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path

import numpy as np

from bins500_graph.base.errors import Bins500Error
from bins500_graph.io.importers.installation import fail
from bins500_graph.io.importers.ros_messages import (BagMessages, fix_values, imu_values, missing_extra,
                                                     odometer_values, pick_topics, stamp_ns, vel_values)

log = logging.getLogger(__name__)

SUFFIX = {"rosbag1": ".bag", "rosbag2": ".db3"}


def _import_rosbags():
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:
        raise missing_extra(exc.name or "rosbags", "reading ROS 2 .db3 and ROS 1 .bag files") from None
    return AnyReader, Stores, get_typestore


def _decode(reader, topic: str, count: int, width: int, extract, path):
    """Stamps (k,) int64, values (k, width) and frame ids of every message on ``topic`` (bag order)."""
    connections = [c for c in reader.connections if c.topic == topic]
    stamps = np.empty(count, dtype=np.int64)
    values = np.empty((count, width))
    frames: set[str] = set()
    n = 0
    try:
        for connection, _log_time, raw in reader.messages(connections=connections):
            msg = reader.deserialize(raw, connection.msgtype)
            if n == len(stamps):  # the index undercounted; grow
                stamps = np.resize(stamps, 2 * n + 16)
                values = np.resize(values, (2 * n + 16, width))
            stamps[n] = stamp_ns(msg.header)
            values[n] = extract(msg)
            frames.add(msg.header.frame_id)
            n += 1
    except Bins500Error:
        raise
    except Exception as exc:  # noqa: BLE001 - rosbags, sqlite3 and struct errors of a damaged bag
        fail(f"cannot decode {topic} message {n + 1} ({type(exc).__name__}: {' '.join(str(exc).split())})", path)
    return stamps[:n], values[:n], sorted(frames)


def read_rosbag(path: Path, kind: str, imu_topic: str | None, fix_topic: str | None,
                vel_topic: str | None) -> BagMessages:
    """Decode the Imu, NavSatFix and velocity topics of a ROS 2 (folder or ``.db3``) or ROS 1 bag.

    Parameters
    ----------
    path : Path
        The bag folder or file.
    kind : {"rosbag2", "rosbag1"}
        As told by :func:`bins500_graph.io.importers.ros2.bag_format`.
    imu_topic, fix_topic, vel_topic : str, optional
        Topics; by default the only topic of each type.
    """
    AnyReader, Stores, get_typestore = _import_rosbags()
    with tempfile.TemporaryDirectory(prefix="bins500-bag-") as tmp:
        open_path = path
        if not path.is_dir() and path.suffix.lower() != SUFFIX[kind]:
            open_path = Path(tmp) / ("bag" + SUFFIX[kind])
            os.symlink(path.resolve(), open_path)
        try:
            reader = AnyReader([open_path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            reader.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises its own and sqlite3/OS errors
            what = "ROS 1 bag" if kind == "rosbag1" else "ROS 2 bag"
            fail(f"cannot read the {what} ({type(exc).__name__}: {' '.join(str(exc).split())})", path)
        try:
            channels = {topic: (info.msgtype or "", int(info.msgcount)) for topic, info in reader.topics.items()}
            topics = pick_topics(channels, imu_topic, fix_topic, vel_topic, path)
            imu = _decode(reader, topics["imu"], channels[topics["imu"]][1], 6, imu_values, path)
            fix = (_decode(reader, topics["fix"], channels[topics["fix"]][1], 8, fix_values, path)
                   if topics["fix"] else None)
            vel = (_decode(reader, topics["velocity"], channels[topics["velocity"]][1], 6, vel_values, path)
                   if topics["velocity"] else None)
            odo = (_decode(reader, topics["odometer"], channels[topics["odometer"]][1], 2, odometer_values, path)
                   if topics["odometer"] else None)
        finally:
            reader.close()
    return BagMessages(imu=imu, fix=fix, vel=vel, topics=topics, channels=channels, odometer=odo)


__all__ = ["read_rosbag"]
