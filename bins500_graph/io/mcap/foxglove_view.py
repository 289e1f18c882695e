"""The recording's Foxglove view: its GNSS as ``foxglove.LocationFix`` (the Map panel) and its IMU as plottable
``foxglove.Vector3`` means, written beside the batch channels so that a recording opens on a map.

Channels (protobuf message and schema encoding, the schemas of the foxglove-sdk package)::

    /foxglove/gnss                    foxglove.LocationFix  one message per fix: latitude, longitude [deg],
                                      altitude (ellipsoidal) [m], ENU position covariance (diagonal) [m^2],
                                      ENU velocity [m/s] where the fix has one; frame_id "gnss_antenna"
    /foxglove/imu/angular_rate_dps    foxglove.Vector3      mean angular rate over 1/IMU_VIEW_RATE_HZ, IMU axes [deg/s]
    /foxglove/imu/specific_force_mps2 foxglove.Vector3      mean specific force over the same windows, IMU axes [m/s^2]

They are a view, not data: the readers of this package ignore them (the batch channels hold every sample),
and they are left out (with a warning) when the ``foxglove-sdk`` package is missing.  Times: the MCAP
``log_time`` and the LocationFix ``timestamp`` are the recording's own time base (``t_ns``, as the batch
channels), the end of each IMU window for the Vector3 means.

References
----------
Foxglove message schemas, https://docs.foxglove.dev/docs/visualization/message-schemas (LocationFix, Vector3);
foxglove-sdk (https://github.com/foxglove/foxglove-sdk, MIT licence).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from bins500_graph.base.tables import Recording
from bins500_graph.base.units import RAD_TO_DEG

log = logging.getLogger(__name__)

TOPIC_FOXGLOVE_GNSS = "/foxglove/gnss"
TOPIC_FOXGLOVE_RATE = "/foxglove/imu/angular_rate_dps"
TOPIC_FOXGLOVE_FORCE = "/foxglove/imu/specific_force_mps2"
FOXGLOVE_TOPICS = (TOPIC_FOXGLOVE_GNSS, TOPIC_FOXGLOVE_RATE, TOPIC_FOXGLOVE_FORCE)
IMU_VIEW_RATE_HZ = 10.0  # plottable IMU means per second (the batch channel holds every sample)
GNSS_FRAME_ID = "gnss_antenna"
NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class ViewChannel:
    """One channel of the view: schema (name, encoding, data), message encoding, log times and payloads."""

    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    log_time_ns: np.ndarray
    payloads: list[bytes]


def _messages_module():
    try:
        import foxglove.messages as messages
    except ImportError:
        return None
    return messages


def _channel(topic: str, message_type, t_ns: np.ndarray, payloads: list[bytes]) -> ViewChannel:
    schema = message_type.get_schema()
    return ViewChannel(topic=topic, schema_name=schema.name, schema_encoding=schema.encoding,
                       schema_data=bytes(schema.data), message_encoding=schema.encoding,
                       log_time_ns=np.asarray(t_ns, np.int64), payloads=payloads)


def gnss_view(rec: Recording, t_ns: np.ndarray, m) -> ViewChannel | None:
    """``/foxglove/gnss``: one LocationFix per fix (``t_ns`` the fixes' absolute times)."""
    g = rec.gnss
    if len(g) == 0:
        return None
    lat = g["lat"].to_numpy(float) * RAD_TO_DEG
    lon = g["lon"].to_numpy(float) * RAD_TO_DEG
    h = g["h"].to_numpy(float)
    var_enu = np.column_stack([g["sd_e"].to_numpy(float), g["sd_n"].to_numpy(float), g["sd_d"].to_numpy(float)]) ** 2
    vel_enu = np.column_stack([g["vel_e"].to_numpy(float), g["vel_n"].to_numpy(float), -g["vel_d"].to_numpy(float)])
    known = m.LocationFixPositionCovarianceType.DiagonalKnown
    unknown = m.LocationFixPositionCovarianceType.Unknown
    payloads = []
    for k in range(len(g)):
        t = int(t_ns[k])
        var = var_enu[k]
        ok = bool(np.all(np.isfinite(var)))
        cov = [float(var[0]), 0.0, 0.0, 0.0, float(var[1]), 0.0, 0.0, 0.0, float(var[2])] if ok else [0.0] * 9
        vel = vel_enu[k]
        fix = m.LocationFix(timestamp=m.Timestamp(sec=t // NS_PER_S, nsec=t % NS_PER_S), frame_id=GNSS_FRAME_ID,
                            latitude=float(lat[k]), longitude=float(lon[k]), altitude=float(h[k]),
                            position_covariance=cov, position_covariance_type=known if ok else unknown,
                            velocity=m.Vector3(x=float(vel[0]), y=float(vel[1]), z=float(vel[2]))
                            if np.all(np.isfinite(vel)) else None)
        payloads.append(fix.encode())
    return _channel(TOPIC_FOXGLOVE_GNSS, m.LocationFix, t_ns, payloads)


def imu_means(rec: Recording, t_ns: np.ndarray, rate_hz: float = IMU_VIEW_RATE_HZ):
    """Window ends (int64 ns), mean angular rate [rad/s] and specific force [m/s^2] per ``1/rate_hz`` window."""
    imu = rec.imu
    if len(imu) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3))
    window_ns = int(round(NS_PER_S / rate_hz))
    bins = (t_ns - t_ns[0]) // window_ns
    starts = np.concatenate([[0], np.flatnonzero(np.diff(bins)) + 1])
    ends = np.concatenate([starts[1:], [len(t_ns)]]) - 1
    block = imu[["dt", "dtheta_x", "dtheta_y", "dtheta_z", "dv_x", "dv_y", "dv_z"]].to_numpy(float)
    sums = np.add.reduceat(block, starts, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        means = sums[:, 1:] / sums[:, :1]
    return t_ns[ends], means[:, :3], means[:, 3:]


def imu_views(rec: Recording, t_ns: np.ndarray, m) -> list[ViewChannel]:
    """The two Vector3 channels of IMU means."""
    t_end, rate, force = imu_means(rec, t_ns)
    rate_dps = rate * RAD_TO_DEG
    out = []
    for topic, values in ((TOPIC_FOXGLOVE_RATE, rate_dps), (TOPIC_FOXGLOVE_FORCE, force)):
        payloads = [m.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2])).encode() for v in values.tolist()]
        out.append(_channel(topic, m.Vector3, t_end, payloads))
    return out


def foxglove_views(rec: Recording, imu_t_ns: np.ndarray, gnss_t_ns: np.ndarray | None) -> list[ViewChannel]:
    """Every view channel of a recording ([] without the foxglove-sdk package, with a warning)."""
    m = _messages_module()
    if m is None:
        log.warning("the foxglove-sdk package is missing: the recording gets no Foxglove map and plot channels "
                    "(pip install foxglove-sdk)")
        return []
    views = imu_views(rec, imu_t_ns, m)
    if gnss_t_ns is not None:
        fix = gnss_view(rec, gnss_t_ns, m)
        if fix is not None:
            views.insert(0, fix)
    return views
