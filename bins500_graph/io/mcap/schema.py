"""What a bins500 recording holds: format name and version, topics, the batch message types and how
their file fields map to memory columns.

Layout (full description in ``docs/recording-format.md``)::

    /imu               bins500_msgs/msg/ImuIncrementBatch  (or ImuRateBatch)  ~0.1 s per message
    /gnss              bins500_msgs/msg/GnssBatch                            ~1 s per message
    /imu/temperature   bins500_msgs/msg/TemperatureBatch                     ~1 s per message
    /odometer          bins500_msgs/msg/OdometerBatch  (optional wheel speed) ~1 s per message
    /truth             bins500_msgs/msg/TruthBatch  (simulated drives only)  ~1 s per message
    /reference         bins500_msgs/msg/ReferenceBatch (optional)            ~1 s per message
    metadata records   bins500 (format, version), recording, sensor, installation,
                       factory_calibration, true_sensor_errors, alignment, source, statistics
                       (:mod:`.metadata`)

Times are int64 ns (``t_ns``) per sample inside each message; the MCAP ``log_time`` of a message is
the time of its first sample.  File field names carry their units (``dtheta_x_rad``, ``lat_deg``,
``temp_c``); memory is SI (see :mod:`bins500_graph`): a :class:`Field` converts one to the other.
Rate-output sensors store rates, which become increments once (:func:`rates_to_increments`).

References
----------
Foxglove (2022). MCAP file format specification, https://mcap.dev/spec (records, CRCs, summary).
ROS 2 design, "Interface definition" (``.msg`` syntax), https://design.ros2.org/articles/interface_definition.html.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from bins500_graph.base.tables import FIX_NAMES, IMU_COLUMNS, make_table
from bins500_graph.base.units import DEG_TO_RAD, RAD_TO_DEG
from bins500_graph.io.mcap.cdr import BatchType

FORMAT_NAME = "bins500-recording"
FORMAT_VERSION = 1
PROFILE = "bins500"
MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"

TOPIC_IMU = "/imu"
TOPIC_GNSS = "/gnss"
TOPIC_TEMPERATURE = "/imu/temperature"
TOPIC_ODOMETER = "/odometer"
TOPIC_TRUTH = "/truth"
TOPIC_TRUTH_SENSOR = "/truth/sensor_errors"
TOPIC_REFERENCE = "/reference"

IMU_BATCH_S = 0.1  # about 100 samples per message at 1 kHz (DESIGN pitfall 4)
SLOW_BATCH_S = 1.0  # GNSS, temperature, truth

# ---------------------------------------------------------------------------------------------
# message types
# ---------------------------------------------------------------------------------------------
AXES = ("x", "y", "z")
IMU_INCREMENT_BATCH = BatchType(
    "bins500_msgs/msg/ImuIncrementBatch",
    (("int64", "t_ns", "sample time = end of the integration interval [ns]"),
     ("float64", "dt_s", "integration interval of each sample [s]"))
    + tuple(("float64", f"dtheta_{a}_rad", f"angle increment about IMU axis {a} [rad]") for a in AXES)
    + tuple(("float64", f"dv_{a}_mps", f"velocity increment (integrated specific force) along {a} [m/s]")
            for a in AXES),
    doc="A batch of IMU increments (about 0.1 s) in IMU body axes b (forward-right-down).\n"
        "Sample k integrates over (t_ns[k] - dt_s[k], t_ns[k]]; every array has the same length.")
IMU_RATE_BATCH = BatchType(
    "bins500_msgs/msg/ImuRateBatch",
    (("int64", "t_ns", "sample time [ns]"),)
    + tuple(("float64", f"gyro_{a}_rps", f"angular rate of b w.r.t. inertial space about {a} [rad/s]")
            for a in AXES)
    + tuple(("float64", f"accel_{a}_mps2", f"specific force along {a} [m/s^2]") for a in AXES),
    doc="A batch of IMU rate outputs (about 0.1 s) in IMU body axes b, for sensors that output\n"
        "rates.  Readers integrate them once: increment = rate * dt, dt from consecutive t_ns.")
GNSS_BATCH = BatchType(
    "bins500_msgs/msg/GnssBatch",
    (("int64", "t_ns", "fix time [ns]"),
     ("float64", "lat_deg", "antenna latitude, WGS-84 [deg]"),
     ("float64", "lon_deg", "antenna longitude, WGS-84 [deg]"),
     ("float64", "h_m", "antenna ellipsoidal height [m]"),
     ("float64", "vel_n_mps", "antenna velocity north [m/s], NaN if none"),
     ("float64", "vel_e_mps", "antenna velocity east [m/s]"),
     ("float64", "vel_d_mps", "antenna velocity down [m/s]"),
     ("float64", "sd_n_m", "position sigma north [m]"),
     ("float64", "sd_e_m", "position sigma east [m]"),
     ("float64", "sd_d_m", "position sigma down [m]"),
     ("float64", "sd_vel_n_mps", "velocity sigma north [m/s], NaN if no velocity"),
     ("float64", "sd_vel_e_mps", "velocity sigma east [m/s]"),
     ("float64", "sd_vel_d_mps", "velocity sigma down [m/s]"),
     ("uint8", "fix", "fix status, one of the FIX_ constants"),
     ("int16", "num_sats", "satellites used, -1 if unknown")),
    doc="A batch of GNSS fixes (about 1 s).",
    constants=tuple(f"uint8 FIX_{name.upper()}={code}" for code, name in FIX_NAMES.items()))
TEMPERATURE_BATCH = BatchType(
    "bins500_msgs/msg/TemperatureBatch",
    (("int64", "t_ns", "sample time [ns]"),
     ("float64", "temp_c", "IMU temperature [deg C]")),
    doc="A batch of IMU temperature samples (about 1 s).")
ODOMETER_BATCH = BatchType(
    "bins500_msgs/msg/OdometerBatch",
    (("int64", "t_ns", "sample time [ns]"),
     ("float64", "speed_mps", "signed speed of the vehicle reference point along the vehicle's forward axis [m/s]"),
     ("float64", "sd_mps", "its 1-sigma [m/s], NaN if not given")),
    doc="A batch of wheel-speed (odometer) samples (about 1 s): the speed of the vehicle's reference point\n"
        "(installation metadata lever_imu_to_vehicle_ref_b_m), forward positive.")
TRUTH_BATCH = BatchType(
    "bins500_msgs/msg/TruthBatch",
    (("int64", "t_ns", "time [ns]"),
     ("float64", "lat_deg", "IMU latitude, WGS-84 [deg]"),
     ("float64", "lon_deg", "IMU longitude [deg]"),
     ("float64", "h_m", "IMU ellipsoidal height [m]"),
     ("float64", "vel_n_mps", "IMU velocity north [m/s]"),
     ("float64", "vel_e_mps", "IMU velocity east [m/s]"),
     ("float64", "vel_d_mps", "IMU velocity down [m/s]"),
     ("float64", "roll_deg", "roll of R_nb [deg]"),
     ("float64", "pitch_deg", "pitch of R_nb [deg]"),
     ("float64", "heading_deg", "heading of R_nb [deg]")),
    doc="A batch of the true trajectory of a simulated drive (about 1 s).")
TRUTH_SENSOR_BATCH = BatchType(
    "bins500_msgs/msg/SensorErrorTruthBatch",
    (("int64", "t_ns", "time [ns]"),)
    + tuple(("float64", f"gyro_gm_{a}_rps", f"true Gauss-Markov gyro bias, axis {a} [rad/s]") for a in AXES)
    + tuple(("float64", f"accel_gm_{a}_mps2", f"true Gauss-Markov accelerometer bias, axis {a} [m/s^2]")
            for a in AXES),
    doc="A batch of the true in-run (Gauss-Markov) sensor biases of a simulated drive (about 1 s),\n"
        "at the truth table's times; the constant parts are in the true_sensor_errors metadata.")
REFERENCE_BATCH = BatchType(
    "bins500_msgs/msg/ReferenceBatch",
    (("int64", "t_ns", "time [ns]"),
     ("float64", "lat_deg", "IMU latitude, WGS-84 [deg]"),
     ("float64", "lon_deg", "IMU longitude [deg]"),
     ("float64", "h_m", "IMU ellipsoidal height [m]"),
     ("float64", "vel_n_mps", "IMU velocity north [m/s], NaN if none"),
     ("float64", "vel_e_mps", "IMU velocity east [m/s]"),
     ("float64", "vel_d_mps", "IMU velocity down [m/s]"),
     ("float64", "roll_deg", "roll of R_nb [deg], NaN if none"),
     ("float64", "pitch_deg", "pitch of R_nb [deg]"),
     ("float64", "heading_deg", "heading of R_nb [deg]"),
     ("float64", "sd_pos_n_m", "position sigma north [m], NaN if unknown"),
     ("float64", "sd_pos_e_m", "position sigma east [m]"),
     ("float64", "sd_pos_d_m", "position sigma down [m]"),
     ("float64", "sd_vel_n_mps", "velocity sigma north [m/s], NaN if unknown"),
     ("float64", "sd_vel_e_mps", "velocity sigma east [m/s]"),
     ("float64", "sd_vel_d_mps", "velocity sigma down [m/s]"),
     ("float64", "sd_roll_deg", "roll sigma [deg], NaN if unknown"),
     ("float64", "sd_pitch_deg", "pitch sigma [deg]"),
     ("float64", "sd_heading_deg", "heading sigma [deg]")),
    doc="A batch of a reference trajectory of the drive (about 1 s): another solution (a post-processor's,\n"
        "a better INS) carried to the IMU point, lever arm and time offset applied (source metadata).")
BATCH_TYPES = {t.name: t for t in (IMU_INCREMENT_BATCH, IMU_RATE_BATCH, GNSS_BATCH,
                                   TEMPERATURE_BATCH, ODOMETER_BATCH, TRUTH_BATCH, TRUTH_SENSOR_BATCH, REFERENCE_BATCH)}


@dataclass(frozen=True)
class Field:
    """File field <-> memory column(s): ``file = memory * to_file``."""

    file: str
    columns: tuple[str, ...]
    to_file: float = 1.0
    from_file: float = 1.0


def _deg(file: str, column: str) -> Field:
    """An angle stored in degrees."""
    return Field(file, (column,), RAD_TO_DEG, DEG_TO_RAD)


def _si(file: str, column: str) -> Field:
    return Field(file, (column,))


GNSS_FIELDS = (
    _deg("lat_deg", "lat"), _deg("lon_deg", "lon"), _si("h_m", "h"),
    _si("vel_n_mps", "vel_n"), _si("vel_e_mps", "vel_e"), _si("vel_d_mps", "vel_d"),
    _si("sd_n_m", "sd_n"), _si("sd_e_m", "sd_e"), _si("sd_d_m", "sd_d"),
    _si("sd_vel_n_mps", "sd_vel_n"), _si("sd_vel_e_mps", "sd_vel_e"), _si("sd_vel_d_mps", "sd_vel_d"),
    _si("fix", "fix"), _si("num_sats", "num_sats"))
TRUTH_FIELDS = (
    _deg("lat_deg", "lat"), _deg("lon_deg", "lon"), _si("h_m", "h"),
    _si("vel_n_mps", "vel_n"), _si("vel_e_mps", "vel_e"), _si("vel_d_mps", "vel_d"),
    _deg("roll_deg", "roll"), _deg("pitch_deg", "pitch"), _deg("heading_deg", "heading"))
TRUTH_SENSOR_FIELDS = (tuple(_si(f"gyro_gm_{a}_rps", f"gyro_gm_{a}") for a in AXES)
                        + tuple(_si(f"accel_gm_{a}_mps2", f"accel_gm_{a}") for a in AXES))
TEMPERATURE_FIELDS = (_si("temp_c", "temp_c"),)
REFERENCE_FIELDS = TRUTH_FIELDS + (
    _si("sd_pos_n_m", "sd_pos_n"), _si("sd_pos_e_m", "sd_pos_e"), _si("sd_pos_d_m", "sd_pos_d"),
    _si("sd_vel_n_mps", "sd_vel_n"), _si("sd_vel_e_mps", "sd_vel_e"), _si("sd_vel_d_mps", "sd_vel_d"),
    _deg("sd_roll_deg", "sd_roll"), _deg("sd_pitch_deg", "sd_pitch"), _deg("sd_heading_deg", "sd_heading"))
ODOMETER_FIELDS = (_si("speed_mps", "speed_mps"), _si("sd_mps", "sd_mps"))
IMU_INCREMENT_FIELDS = ((_si("dt_s", "dt"),) + tuple(_si(f"dtheta_{a}_rad", f"dtheta_{a}") for a in AXES)
                         + tuple(_si(f"dv_{a}_mps", f"dv_{a}") for a in AXES))
IMU_RATE_FIELDS = (tuple(_si(f"gyro_{a}_rps", f"dtheta_{a}") for a in AXES)
                    + tuple(_si(f"accel_{a}_mps2", f"dv_{a}") for a in AXES))
_MEMORY_DTYPES = {"fix": np.int8, "num_sats": np.int16}


# ---------------------------------------------------------------------------------------------
# file fields <-> memory tables
# ---------------------------------------------------------------------------------------------
def rates_dt(t_ns: np.ndarray, nominal_rate_hz: float) -> np.ndarray:
    """Interval of each rate sample [s]: the time since the previous one, ``1/nominal`` for the first.

    Parameters
    ----------
    t_ns : (k,) int64 ndarray  sample times [ns]
    nominal_rate_hz : float  declared rate; NaN: the median interval is used for the first sample
    """
    dt = np.empty(len(t_ns))
    if len(t_ns) == 0:
        return dt
    dt[1:] = np.diff(t_ns) * 1e-9
    if np.isfinite(nominal_rate_hz) and nominal_rate_hz > 0:
        dt[0] = 1.0 / nominal_rate_hz
    else:
        dt[0] = float(np.median(dt[1:])) if len(t_ns) > 1 else float("nan")
    return dt


def columns_to_file(df: pd.DataFrame, fields: tuple[Field, ...]) -> dict[str, np.ndarray]:
    out = {}
    for f in fields:
        col = df[f.columns[0]].to_numpy()
        if f.to_file != 1.0:
            col = col.astype(np.float64) * f.to_file
        out[f.file] = col
    return out


def rates_to_increments(t_s: np.ndarray, t_ns: np.ndarray, rates: list[np.ndarray],
                         nominal_rate_hz: float, t0_ns: int) -> pd.DataFrame:
    """IMU table of increments from the six rate columns: ``increment = rate * dt`` (:func:`rates_dt`)."""
    block = np.empty((7, len(t_ns)))  # column-major: one contiguous row per column
    block[0] = rates_dt(t_ns, nominal_rate_hz)
    for k, rate in enumerate(rates):
        np.multiply(rate, block[0], out=block[1 + k])
    return frame_from_block(t_s, block, IMU_COLUMNS, t0_ns)


def frame_from_block(t_s: np.ndarray, block: np.ndarray, columns, t0_ns: int) -> pd.DataFrame:
    """A float table from a (n_columns, n) block, without copying it."""
    df = pd.DataFrame(block.T, columns=list(columns), index=pd.Index(t_s, name="t_s"), copy=False)
    df.attrs["t0_ns"] = int(t0_ns)
    return df


def t_s_from_ns(t_ns: np.ndarray, t0_ns: int) -> np.ndarray:
    return (t_ns - np.int64(t0_ns)).astype(np.float64) / 1e9


def fields_to_table(cols: dict[str, np.ndarray], fields: tuple[Field, ...], t0_ns: int) -> pd.DataFrame:
    table = {}
    for f in fields:
        arr = cols[f.file]
        if f.from_file != 1.0:
            arr = arr * f.from_file
        table[f.columns[0]] = arr.astype(_MEMORY_DTYPES.get(f.columns[0], np.float64))
    return make_table(t_s_from_ns(cols["t_ns"], t0_ns), table, t0_ns)
