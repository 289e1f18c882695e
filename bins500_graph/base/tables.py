"""The :class:`Recording` type and the column lists of its tables.

A recording is what ``io`` hands to every processing stage: IMU increments, GNSS fixes, optional
temperature, optional truth (simulated drives), and metadata.  Tables are pandas DataFrames
indexed by ``t_s`` (float seconds since ``df.attrs["t0_ns"]``, the same epoch for every table of a
recording); columns are SI (see the package docstring).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from bins500_graph.base.errors import Bins500Error

AXES = ("x", "y", "z")
DTHETA_COLUMNS = tuple(f"dtheta_{a}" for a in AXES)  # [rad] angle increments in b
DV_COLUMNS = tuple(f"dv_{a}" for a in AXES)  # [m/s] velocity increments in b
IMU_COLUMNS = ("dt",) + DTHETA_COLUMNS + DV_COLUMNS  # dt [s]: the interval ending at t_s

GNSS_POS_COLUMNS = ("lat", "lon", "h")  # [rad, rad, m] antenna, ellipsoidal height
GNSS_VEL_COLUMNS = ("vel_n", "vel_e", "vel_d")  # [m/s] antenna velocity, NED
GNSS_POS_SD_COLUMNS = ("sd_n", "sd_e", "sd_d")  # [m]
GNSS_VEL_SD_COLUMNS = ("sd_vel_n", "sd_vel_e", "sd_vel_d")  # [m/s]; NaN where no velocity
GNSS_COLUMNS = (GNSS_POS_COLUMNS + GNSS_VEL_COLUMNS + GNSS_POS_SD_COLUMNS + GNSS_VEL_SD_COLUMNS
                + ("fix", "num_sats"))

# fix status codes of the ``fix`` column
FIX_NONE, FIX_SINGLE, FIX_DGNSS, FIX_RTK_FLOAT, FIX_RTK_FIXED = 0, 1, 2, 3, 4
FIX_NAMES = {FIX_NONE: "none", FIX_SINGLE: "single", FIX_DGNSS: "dgnss",
             FIX_RTK_FLOAT: "rtk_float", FIX_RTK_FIXED: "rtk_fixed"}

TRUTH_POS_COLUMNS = ("lat", "lon", "h")  # IMU (body-frame origin) position
TRUTH_VEL_COLUMNS = ("vel_n", "vel_e", "vel_d")
TRUTH_ATT_COLUMNS = ("roll", "pitch", "heading")  # of R_nb (IMU axes)
TRUTH_COLUMNS = TRUTH_POS_COLUMNS + TRUTH_VEL_COLUMNS + TRUTH_ATT_COLUMNS
#: the navigation columns of every trajectory table (forward, smoothed, truth, reference) [rad, m, m/s, rad]
NAV_COLUMNS = TRUTH_COLUMNS
#: the 1-sigma columns of every estimated trajectory (forward and smoothed): NED position [m], NED velocity
#: [m/s] and the NED attitude-error angles phi [rad] (the forward filter's phi states; the smoother's
#: body-axis rotation covariance rotated to NED)
TRAJECTORY_SD_COLUMNS = ("sd_pos_n", "sd_pos_e", "sd_pos_d", "sd_vel_n", "sd_vel_e", "sd_vel_d",
                         "sd_att_n", "sd_att_e", "sd_att_d")
#: extra 1-sigma columns of the smoothed trajectory: the Euler angles roll, pitch, heading [rad]
EULER_SD_COLUMNS = ("sd_roll", "sd_pitch", "sd_heading")
# optional truth columns of simulated drives: the Gauss-Markov (in-run) bias realisation
TRUTH_GM_COLUMNS = (tuple(f"gyro_gm_{a}" for a in AXES)  # [rad/s]
                    + tuple(f"accel_gm_{a}" for a in AXES))  # [m/s^2]

TEMPERATURE_COLUMNS = ("temp_c",)  # IMU temperature [deg C]
#: the optional odometer (wheel speed) table: signed speed of the vehicle reference point along the vehicle's
#: forward axis [m/s] and its 1-sigma [m/s] (NaN: the filter's odometer.sd_mps)
ODOMETER_COLUMNS = ("speed_mps", "sd_mps")

#: a reference trajectory (another solution of the drive: a post-processor's, a better INS): the IMU point,
#: NAV_COLUMNS [rad, m, m/s, rad] (NaN where the source has no such value, e.g. no attitude) and 1-sigma
#: NED position [m], NED velocity [m/s], roll/pitch/heading [rad] (NaN where unknown)
REFERENCE_SD_COLUMNS = ("sd_pos_n", "sd_pos_e", "sd_pos_d", "sd_vel_n", "sd_vel_e", "sd_vel_d") + EULER_SD_COLUMNS
REFERENCE_COLUMNS = NAV_COLUMNS + REFERENCE_SD_COLUMNS

#: what carries the IMU (``InstallationMeta.vehicle``): ``land`` a wheeled land vehicle (car, truck, rover:
#: its heading follows the course over ground, non-holonomic), ``pedestrian`` a person on foot (handheld,
#: body-worn: the heading need not follow the course), ``air``, ``marine``, ``unknown`` (not stated)
VEHICLES = ("unknown", "land", "pedestrian", "air", "marine")


@dataclass(frozen=True)
class SensorMeta:
    """What the IMU is and how it reports.

    ``output`` is ``"increments"`` or ``"rates"`` (what the file holds; memory always holds
    increments).  ``preset`` names the simulator's sensor preset where there is one.
    """

    model: str = "unknown"
    serial: str = "unknown"
    imu_rate_hz: float = float("nan")
    output: str = "increments"
    gnss_receiver: str = "unknown"
    preset: str | None = None


@dataclass(frozen=True)
class InstallationMeta:
    """Mounting of the IMU in the vehicle, the lever arms and what the vehicle is.

    ``R_vb`` rotates IMU-body vectors into the vehicle frame (3, 3, vehicle axes forward-right-down);
    ``lever_imu_to_ant_b`` [m] is the GNSS antenna phase centre relative to the IMU origin, in IMU axes;
    ``vehicle`` says what carries the IMU (:data:`VEHICLES`).  ``lever_imu_to_vehicle_ref_b`` [m] (3,) is the
    vehicle's reference point relative to the IMU origin, IMU axes: the point of a land vehicle whose lateral
    and vertical velocities vanish (the rear-axle centre on the road), where the wheel speed is measured;
    None when unknown (the non-holonomic constraint then takes the IMU origin with a sigma widened by the
    angular rate, ``docs/land-vehicle-aiding.md``).  ``gnss_vel_window_s`` [s]: the receiver's velocity is the mean
    velocity over this window centred on its epoch (0: the velocity at the epoch), the GNSS velocity
    measurement model of the filter and the smoother (:mod:`bins500_graph.prefilter.velocity_window`).
    """

    R_vb: np.ndarray = field(default_factory=lambda: np.eye(3))
    lever_imu_to_ant_b: np.ndarray = field(default_factory=lambda: np.zeros(3))
    vehicle: str = "unknown"
    lever_imu_to_vehicle_ref_b: np.ndarray | None = None
    gnss_vel_window_s: float = 0.0

    def __post_init__(self):
        if self.vehicle not in VEHICLES:
            raise Bins500Error(f"installation vehicle {self.vehicle!r} unknown (one of {', '.join(VEHICLES)})")


@dataclass(frozen=True)
class RecordingMeta:
    """Metadata of a recording.

    Parameters
    ----------
    source : dict
        Provenance: ``kind`` ("simulated" or "imported:<format>"), generator version, profile,
        seed, input file names and hashes, notes on repairs made at import.
    sensor, installation
        See :class:`SensorMeta`, :class:`InstallationMeta`.
    factory_calibration : dict or None
        Snapshot of the factory calibration file (its YAML content as a dict) at recording time.
    true_sensor_errors : dict or None
        Simulated drives only: every sensor-error parameter the simulator injected, in the
        calibration-file schema (human units in the keys), plus noise parameters and fault times.
    alignment : dict
        Cyclogram of the drive: ``coarse_s``, ``fine_s`` (end times of the stationary phases
        from the start, [s]) and the alignment point where known.
    gnss_rate_hz : float
    t0_ns : int
        Epoch of every table's ``t_s`` (int64 ns, GPS time where the source says so).
    time_system : str
        "gps", "utc" or "relative".
    height_reference : str
        "ellipsoid" (always, in memory); an importer that converted MSL heights records how.
    """

    source: dict[str, Any] = field(default_factory=dict)
    sensor: SensorMeta = field(default_factory=SensorMeta)
    installation: InstallationMeta = field(default_factory=InstallationMeta)
    factory_calibration: dict[str, Any] | None = None
    true_sensor_errors: dict[str, Any] | None = None
    alignment: dict[str, Any] = field(default_factory=dict)
    gnss_rate_hz: float = float("nan")
    t0_ns: int = 0
    time_system: str = "relative"
    height_reference: str = "ellipsoid"


@dataclass(frozen=True)
class Recording:
    """One drive: IMU increments, GNSS fixes, temperature, truth (simulated only), metadata.

    Parameters
    ----------
    imu : pandas.DataFrame
        Index ``t_s`` [s], columns :data:`IMU_COLUMNS`.
    gnss : pandas.DataFrame
        Index ``t_s``, columns :data:`GNSS_COLUMNS` (may be empty).
    meta : RecordingMeta
    truth : pandas.DataFrame or None
        Index ``t_s``, columns :data:`TRUTH_COLUMNS`; simulated drives only.
    temperature : pandas.DataFrame or None
        Index ``t_s``, columns :data:`TEMPERATURE_COLUMNS`.
    reference : pandas.DataFrame or None
        Index ``t_s``, columns :data:`REFERENCE_COLUMNS`: a reference solution of the drive at the IMU
        point (lever arm and time offset applied at import, ``meta.source["reference"]`` says how);
        metrics use it where there is no truth.
    odometer : pandas.DataFrame or None
        Index ``t_s``, columns :data:`ODOMETER_COLUMNS` (wheel speed at the vehicle reference point).
    """

    imu: pd.DataFrame
    gnss: pd.DataFrame
    meta: RecordingMeta
    truth: pd.DataFrame | None = None
    temperature: pd.DataFrame | None = None
    reference: pd.DataFrame | None = None
    odometer: pd.DataFrame | None = None

    @property
    def duration_s(self) -> float:
        """Span of the IMU samples [s]."""
        t = self.imu.index.to_numpy()
        return float(t[-1] - t[0]) if len(t) > 1 else 0.0

    @property
    def imu_rate_hz(self) -> float:
        """Sample rate from the median interval [Hz]."""
        return float(1.0 / np.median(self.imu["dt"].to_numpy())) if len(self.imu) else float("nan")

    def replace(self, **changes: Any) -> "Recording":
        """A copy with some fields replaced (the recording itself is never mutated)."""
        return dataclasses.replace(self, **changes)


def make_table(t_s: np.ndarray, columns: dict[str, np.ndarray], t0_ns: int) -> pd.DataFrame:
    """Build a time-indexed table with the epoch in ``attrs["t0_ns"]``."""
    df = pd.DataFrame(columns, index=pd.Index(np.asarray(t_s, dtype=np.float64), name="t_s"))
    df.attrs["t0_ns"] = int(t0_ns)
    return df


def empty_gnss(t0_ns: int) -> pd.DataFrame:
    """A GNSS table with no fixes."""
    cols = {c: np.zeros(0) for c in GNSS_COLUMNS}
    cols["fix"] = np.zeros(0, dtype=np.int8)
    cols["num_sats"] = np.zeros(0, dtype=np.int16)
    return make_table(np.zeros(0), cols, t0_ns)


def check_columns(df: pd.DataFrame, required: tuple[str, ...], what: str, path=None) -> None:
    """Raise :class:`Bins500Error` naming the missing columns of a table."""
    missing = [c for c in required if c not in df.columns]
    if missing:
        raise Bins500Error(f"{what} table lacks columns {missing}", path)
