"""Import of a ROS bag: ``sensor_msgs/msg/Imu``, ``sensor_msgs/msg/NavSatFix`` and optionally
``geometry_msgs/msg/TwistWithCovarianceStamped``.

Bag formats (told apart by content, :func:`bag_format`): a ROS 2 MCAP file (decoded here with
``mcap_ros2``), a ROS 2 bag folder or bare ``.db3`` file, a ROS 1 ``.bag`` (decoded with ``rosbags``
in :mod:`bins500_graph.io.importers.rosbag`).  Every format goes through the same conversion,
:func:`recording_from_messages`, and the shared GNSS repairs (:mod:`bins500_graph.io.importers.gnss`).
A wheel-odometry topic (``nav_msgs/msg/Odometry`` or ``geometry_msgs/msg/TwistStamped``, the only one of
either type) becomes the recording's odometer table.

Mapping
-------
Imu
    ``angular_velocity`` [rad/s] and ``linear_acceleration`` [m/s^2] are rates in the message's
    ``header.frame_id`` axes.  ROS body frames are forward-left-up (REP 103); our IMU body frame is
    forward-right-down, the same axes turned 180 deg about x: ``(x, y, z)_frd = (x, -y, -z)_flu``.
    A frame id ending in ``_frd`` or ``_ned`` (the REP 103 suffix for such frames) is taken as
    forward-right-down already and not flipped.  ``header.stamp`` is the sample time; increments are
    ``rate * dt`` over the interval ending at the stamp (first sample: the median interval);
    ``orientation`` and the covariances are ignored.
NavSatFix
    ``latitude, longitude`` [deg]; ``altitude`` [m] is ellipsoidal by the message definition
    ("Positive is above the WGS 84 ellipsoid"); an installation YAML with ``height: {reference:
    msl, ...}`` overrides this for drivers that publish MSL.  ``position_covariance`` is ENU
    [m^2], row-major: ``sd_n = sqrt(C[1,1])``, ``sd_e = sqrt(C[0,0])``, ``sd_d = sqrt(C[2,2])``; the
    documented defaults by fix type when ``position_covariance_type`` is 0 (unknown).  ``status.status``:
    -1 NO_FIX -> the message is dropped and counted (its position is meaningless), 0 FIX ->
    ``FIX_SINGLE``, 1 SBAS_FIX -> ``FIX_DGNSS``,
    2 GBAS_FIX -> ``FIX_RTK_FLOAT`` (drivers use GBAS for RTK without saying fixed or float; the
    conservative choice).  Messages with a non-finite position are dropped as well.
TwistWithCovarianceStamped
    ``twist.twist.linear`` is taken as ENU [m/s] (as GNSS drivers publish it):
    ``(vel_n, vel_e, vel_d) = (y, x, -z)``; sigmas from the linear block of the 6x6 covariance
    (a non-positive variance, ROS's "unknown", gives NaN).  Each velocity is attached to the fix
    with the same stamp within :data:`VEL_MATCH_TOL_NS`; fixes without one have NaN velocity.

Odometry, TwistStamped
    ``twist(.twist).linear.x`` [m/s]: the forward speed of the child (vehicle) frame (REP 103: x forward,
    the same axis in FLU and FRD), taken as the speed of the vehicle reference point
    (installation ``lever_arms_m.vehicle_ref``); its sigma ``sqrt(twist.covariance[0])`` for Odometry
    (a non-positive variance: NaN, the filter's default), NaN for TwistStamped.  Same time base as the IMU.

Time: ROS stamps are Unix time (UTC by convention); ``t0_ns`` is the first IMU stamp plus the
installation's IMU time offset; ``time_system = "utc"``.

Cost: messages are decoded one by one with ``mcap_ros2.decoder`` (pure Python CDR): measured here
about 0.11 ms per Imu message, i.e. about 11 s per 100,000 messages (an hour at 100 Hz: 40 s).
Everything after decoding is vectorised.

References
----------
ROS REP 103, Standard units of measure and coordinate conventions (2010).
ROS REP 145, Conventions for IMU sensor drivers (2015).
``sensor_msgs/msg/NavSatFix``, ``sensor_msgs/msg/Imu`` message definitions (ROS 2 common_interfaces).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import numpy as np

from bins500_graph._version import __version__
from bins500_graph.base.errors import Bins500Error
from bins500_graph.io.importers.gnss import repair_gnss
from bins500_graph.io.importers.ros_messages import (FIX_TYPE, IMU_TYPE, ODOMETER_TYPES, VEL_TYPE, BagMessages,
                                                     fix_values, imu_values, missing_extra, odometer_values,
                                                     pick_topics, stamp_ns, vel_values)
from bins500_graph.io.importers.installation import (Installation, check_accel_magnitude, record_repairs, check_increasing, fail,
                                           file_sha256, identity_calibration_dict, increments_from_rates,
                                           load_installation, median_rate_hz, require_file)
from bins500_graph.base.tables import (DTHETA_COLUMNS, DV_COLUMNS, FIX_DGNSS, FIX_NONE, FIX_RTK_FLOAT, FIX_SINGLE,
                                     Recording, RecordingMeta, empty_gnss, make_table)
from bins500_graph.base.units import DEG_TO_RAD

log = logging.getLogger(__name__)

ROSBAG1_MAGIC = b"#ROSBAG V2.0"
SQLITE_MAGIC = b"SQLite format 3\x00"
VEL_MATCH_TOL_NS = 10_000_000  # velocity <-> fix stamp match tolerance (10 ms)
NAVSAT_STATUS_TO_FIX = {0: FIX_SINGLE, 1: FIX_DGNSS, 2: FIX_RTK_FLOAT}
FLU_TO_FRD = np.array([1.0, -1.0, -1.0])  # rotation by 180 deg about x, as a sign per axis
FRD_FRAME_SUFFIXES = ("_frd", "_ned")


def _channels(reader, path) -> dict[str, tuple[str, int]]:
    """Topic -> (schema name, message count) from the bag's summary."""
    try:
        summary = reader.get_summary()
    except Exception as exc:  # noqa: BLE001 - mcap raises several types for damaged files
        fail(f"cannot read the MCAP bag ({type(exc).__name__}: {exc})", path)
    if summary is None:
        fail("MCAP bag has no summary section (not finished or truncated)", path)
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    out = {}
    for cid, channel in summary.channels.items():
        schema = summary.schemas.get(channel.schema_id)
        out[channel.topic] = (schema.name if schema else "", int(counts.get(cid, 0)))
    return out


def _decode(reader, topic: str, count: int, width: int, extract, path) -> tuple[np.ndarray, np.ndarray, list]:
    """Stamps (k,) int64 and values (k, width) of every message on ``topic``, in log-time order."""
    stamps = np.empty(count, dtype=np.int64)
    values = np.empty((count, width))
    frames: set[str] = set()
    n = 0
    try:
        for _schema, _channel, _message, msg in reader.iter_decoded_messages(topics=[topic]):
            if n == len(stamps):  # the statistics undercounted; grow
                stamps = np.resize(stamps, 2 * n + 16)
                values = np.resize(values, (2 * n + 16, width))
            stamps[n] = stamp_ns(msg.header)
            values[n] = extract(msg)
            frames.add(msg.header.frame_id)
            n += 1
    except Bins500Error:
        raise
    except Exception as exc:  # noqa: BLE001 - decoding errors of a damaged bag
        fail(f"cannot decode {topic} message {n + 1} ({type(exc).__name__}: {exc})", path)
    return stamps[:n], values[:n], sorted(frames)


def _sigma(variance: np.ndarray) -> np.ndarray:
    return np.where(variance > 0, np.sqrt(np.abs(variance)), np.nan)


def _read_mcap_bag(path, imu_topic, fix_topic, vel_topic) -> BagMessages:
    try:
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory
    except ImportError as exc:
        raise missing_extra(exc.name or "mcap-ros2-support", "reading a ROS 2 MCAP bag") from None

    with open(path, "rb") as fh:
        if fh.read(8) != b"\x89MCAP0\r\n":
            fail("not an MCAP file (bad magic)", path)
        fh.seek(0)
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        channels = _channels(reader, path)
        topics = pick_topics(channels, imu_topic, fix_topic, vel_topic, path)
        imu = _decode(reader, topics["imu"], channels[topics["imu"]][1], 6, imu_values, path)
        fix = (_decode(reader, topics["fix"], channels[topics["fix"]][1], 8, fix_values, path)
               if topics["fix"] else None)
        vel = (_decode(reader, topics["velocity"], channels[topics["velocity"]][1], 6, vel_values, path)
               if topics["velocity"] else None)
        odo = (_decode(reader, topics["odometer"], channels[topics["odometer"]][1], 2, odometer_values, path)
               if topics["odometer"] else None)
    return BagMessages(imu=imu, fix=fix, vel=vel, topics=topics, channels=channels, odometer=odo)


def bag_format(path: Path) -> str:
    """``"mcap"``, ``"rosbag2"`` (a bag folder, or a bare SQLite ``.db3``) or ``"rosbag1"``, by content."""
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            fail("ROS 2 bag folder has no metadata.yaml", path)
        return "rosbag2"
    path = require_file(path, "ROS bag")
    with open(path, "rb") as fh:
        magic = fh.read(16)
    if magic.startswith(b"\x89MCAP"):
        return "mcap"
    if magic.startswith(ROSBAG1_MAGIC):
        return "rosbag1"
    if magic.startswith(SQLITE_MAGIC):
        return "rosbag2"
    if path.suffix.lower() == ".mcap":
        fail("not an MCAP file (bad magic)", path)
    fail("not a ROS bag: not an MCAP file, a ROS 2 SQLite .db3 or a ROS 1 .bag (by its first bytes)", path)


def import_ros2(bag: str | os.PathLike, *, imu_topic: str | None = None, fix_topic: str | None = None,
                vel_topic: str | None = None,
                installation: Installation | str | os.PathLike | None = None) -> Recording:
    """Build a :class:`~bins500_graph.base.tables.Recording` from a ROS bag.

    Parameters
    ----------
    bag : path
        A ROS 2 bag in MCAP format (one ``.mcap`` file), a ROS 2 bag folder (``metadata.yaml`` with
        ``.db3`` or ``.mcap`` storage), a bare ROS 2 ``.db3`` file, or a ROS 1 ``.bag``; told apart by
        content (:func:`bag_format`).  MCAP files are decoded with ``mcap_ros2``, the others with
        ``rosbags`` (:mod:`bins500_graph.io.importers.rosbag`); the conversion is the same.
    imu_topic, fix_topic, vel_topic : str, optional
        Topics; by default the only topic of each type (velocity and fix are optional).
    installation : Installation or path, optional
        Mounting, lever arm, IMU time offset, height override.

    Returns
    -------
    Recording
    """
    path = Path(bag)
    if not path.exists():
        fail("ROS bag not found", path)
    kind = bag_format(path)
    if installation is None:
        inst = Installation()
    elif isinstance(installation, Installation):
        inst = installation
    else:
        inst = load_installation(installation)
    if kind == "mcap":
        messages = _read_mcap_bag(path, imu_topic, fix_topic, vel_topic)
    else:
        from bins500_graph.io.importers.rosbag import read_rosbag

        messages = read_rosbag(path, kind, imu_topic, fix_topic, vel_topic)
    return recording_from_messages(messages, inst, path, kind)


def _bag_files(path: Path) -> dict[str, dict[str, str]]:
    if path.is_dir():
        return {f"bag/{p.name}": {"name": p.name, "sha256": file_sha256(p)}
                for p in sorted(path.iterdir()) if p.is_file()}
    return {"bag": {"name": path.name, "sha256": file_sha256(path)}}


def recording_from_messages(messages: BagMessages, inst: Installation, path: Path, kind: str) -> Recording:
    """The recording of decoded bag messages (shared by every bag format; mapping in the module docstring)."""
    notes: list[str] = []
    imu_topic, fix_topic = messages.topics["imu"], messages.topics["fix"]
    imu_ns, imu_vals, imu_frames = messages.imu
    fixes, vels = messages.fix, messages.vel
    if len(imu_ns) < 2:
        fail(f"{imu_topic} has {len(imu_ns)} messages; need at least two", path)
    if not np.isfinite(imu_vals).all():
        i = int(np.flatnonzero(~np.isfinite(imu_vals).all(axis=1))[0])
        fail(f"{imu_topic} message {i + 1} has NaN rates", path)
    check_increasing(imu_ns, f"{imu_topic} header.stamp", path, label="message")
    frd = [f.lower().endswith(FRD_FRAME_SUFFIXES) for f in imu_frames]
    if len(set(frd)) > 1:
        fail(f"{imu_topic} mixes FLU and FRD frame ids {imu_frames}", path)
    sign = np.ones(3) if frd and frd[0] else FLU_TO_FRD
    axes_note = ("frame id marks FRD: axes kept" if frd and frd[0]
                 else "ROS FLU -> FRD: x kept, y and z negated")

    imu_ns = imu_ns + int(round(inst.imu_time_offset_s * 1e9))
    t0_ns = int(imu_ns[0])
    t_s = (imu_ns - t0_ns) * 1e-9
    omega_b = imu_vals[:, 0:3] * sign
    f_b = imu_vals[:, 3:6] * sign
    check_accel_magnitude(f_b, "m/s^2", path)
    dt, dtheta, _ = increments_from_rates(t_s, omega_b)
    _, dv, _ = increments_from_rates(t_s, f_b)
    columns = {"dt": dt}
    columns.update({c: dtheta[:, i] for i, c in enumerate(DTHETA_COLUMNS)})
    columns.update({c: dv[:, i] for i, c in enumerate(DV_COLUMNS)})
    imu = make_table(t_s, columns, t0_ns)

    height_note = "no GNSS"
    repairs: list[dict[str, Any]] = []
    if fixes is not None and len(fixes[0]):
        fix_ns, fv, _ = fixes
        # NO_FIX (fix type none) and non-finite positions are dropped by repair_gnss below (counted there)
        usable = np.isfinite(fv[:, 0:3]).all(axis=1) & (fv[:, 3] >= 0)
        if usable.any():
            check_increasing(fix_ns[usable], f"{fix_topic} header.stamp", path, label="message")
        h, height_note = inst.height.to_ellipsoidal(fv[:, 2])
        if inst.height.reference == "ellipsoid":
            height_note = "NavSatFix altitude is ellipsoidal (message definition); not converted"
        known_cov = fv[:, 4] > 0
        gnss_cols: dict[str, np.ndarray] = {
            "lat": fv[:, 0] * DEG_TO_RAD, "lon": fv[:, 1] * DEG_TO_RAD, "h": h,
            "sd_n": np.where(known_cov, _sigma(fv[:, 6]), np.nan),
            "sd_e": np.where(known_cov, _sigma(fv[:, 5]), np.nan),
            "sd_d": np.where(known_cov, _sigma(fv[:, 7]), np.nan),
        }
        vel = np.full((len(fix_ns), 6), np.nan)
        if vels is not None and len(vels[0]):
            vel_ns, vv, _ = vels
            order = np.argsort(vel_ns, kind="stable")
            vel_ns, vv = vel_ns[order], vv[order]
            j = np.clip(np.searchsorted(vel_ns, fix_ns), 1, len(vel_ns) - 1) if len(vel_ns) > 1 \
                else np.zeros(len(fix_ns), dtype=int)
            if len(vel_ns) > 1:  # nearest of the two neighbours
                j = np.where(np.abs(vel_ns[j - 1] - fix_ns) <= np.abs(vel_ns[j] - fix_ns), j - 1, j)
            matched = np.abs(vel_ns[j] - fix_ns) <= VEL_MATCH_TOL_NS
            # ENU -> NED
            vel[matched] = vv[j[matched]][:, [1, 0, 2, 4, 3, 5]] * np.array([1, 1, -1, 1, 1, 1])
            vel[matched, 3:] = _sigma(vel[matched, 3:])
            unmatched = len(vel_ns) - len(np.unique(j[matched]))
            if unmatched:
                notes.append(f"{unmatched} velocity messages without a fix within "
                             f"{VEL_MATCH_TOL_NS / 1e6:g} ms dropped")
                log.warning("%s: %s", path, notes[-1])
        gnss_cols.update({"vel_n": vel[:, 0], "vel_e": vel[:, 1], "vel_d": vel[:, 2],
                          "sd_vel_n": vel[:, 3], "sd_vel_e": vel[:, 4], "sd_vel_d": vel[:, 5]})
        status = fv[:, 3].astype(int)
        fix = np.full(len(status), FIX_SINGLE, dtype=np.int8)
        for code, fix_code in NAVSAT_STATUS_TO_FIX.items():
            fix[status == code] = fix_code
        fix[status < 0] = FIX_NONE  # STATUS_NO_FIX
        gnss_cols["fix"] = fix
        gnss_cols["num_sats"] = np.zeros(len(status), dtype=np.int16)  # NavSatFix has no count
        gnss, repairs = repair_gnss(make_table((fix_ns - t0_ns) * 1e-9, gnss_cols, t0_ns), path=path,
                                    what=f"NavSatFix topic {fix_topic}")
    else:
        if fix_topic is None:
            log.warning("%s: no %s topic; the recording has no GNSS", path, FIX_TYPE)
        gnss = empty_gnss(t0_ns)

    odometer = None
    odo_topic = messages.topics.get("odometer")
    if messages.odometer is not None and len(messages.odometer[0]):
        odo_ns, odo_vals, _ = messages.odometer
        order = np.argsort(odo_ns, kind="stable")
        odo_ns, odo_vals = odo_ns[order], odo_vals[order]
        keep = np.concatenate([[True], np.diff(odo_ns) > 0])  # one sample per stamp
        if not keep.all():
            notes.append(f"{odo_topic}: {int((~keep).sum())} messages with a repeated stamp dropped")
        odo_ns, odo_vals = odo_ns[keep], odo_vals[keep]
        odometer = make_table((odo_ns - t0_ns) * 1e-9,
                              {"speed_mps": odo_vals[:, 0], "sd_mps": _sigma(odo_vals[:, 1])}, t0_ns)
    not_imported: dict[str, str] = {t: typ for t, (typ, _) in messages.channels.items()
                                    if typ in ODOMETER_TYPES and t != odo_topic}
    default_model = "ROS 1 sensor_msgs/Imu" if kind == "rosbag1" else "ROS 2 sensor_msgs/Imu"
    sensor = inst.sensor_meta(median_rate_hz(t_s), "rates", default_model=default_model,
                              default_receiver=default_model.replace("Imu", "NavSatFix"))
    source: dict[str, Any] = {
        "kind": "imported:ros1" if kind == "rosbag1" else "imported:ros2",
        "software": f"bins500-graph {__version__}",
        "bag_format": {"mcap": "ROS 2 MCAP (mcap_ros2)", "rosbag2": "ROS 2 bag (rosbags)",
                       "rosbag1": "ROS 1 bag (rosbags)"}[kind],
        "files": _bag_files(path),
        "topics": dict(messages.topics),
        "topics_not_imported": not_imported,
        "imu_frame_ids": imu_frames,
        "axes": axes_note,
        "units": "angular_velocity rad/s, linear_acceleration m/s^2; increments = rate * dt",
        "height_conversion": height_note,
        "time": {"t0": "header.stamp of the first Imu message (Unix time, UTC) plus the IMU time offset",
                 "imu_time_offset_s": inst.imu_time_offset_s},
        "notes": notes,
        "installation": inst.provenance(),
    }
    source = record_repairs(source, repairs)
    meta = RecordingMeta(source=source, sensor=sensor, installation=inst.meta(),
                         factory_calibration=identity_calibration_dict(sensor),
                         gnss_rate_hz=median_rate_hz(gnss.index.to_numpy()), t0_ns=t0_ns,
                         time_system="utc", height_reference="ellipsoid")
    return Recording(imu=imu, gnss=gnss, meta=meta, odometer=odometer)


__all__ = ["import_ros2", "bag_format", "recording_from_messages", "BagMessages", "IMU_TYPE", "FIX_TYPE", "VEL_TYPE", "VEL_MATCH_TOL_NS", "NAVSAT_STATUS_TO_FIX"]
