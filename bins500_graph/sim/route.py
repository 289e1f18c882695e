"""A planned route from a bare trajectory CSV: smoothed, its kinematics derived, ready for the simulator.

``bins500 plan ROUTE.csv`` plans a route nobody has driven yet: a table of times and positions (a
route planner's output, a previous drive's reference track).  :func:`read_route_csv` loads and checks
it (units in the column names, converted to SI once here); :func:`route_profile` turns it into a
:class:`~bins500_graph.sim.profiles.Profile` whose three controls (speed and its rate, heading and its
rate, pitch) are smoothing splines, so that the simulator's own
:class:`~bins500_graph.sim.kinematics.Trajectory` and :func:`~bins500_graph.sim.kinematics.ideal_imu`
(the same Earth model, the body roll of a car in turns, the unit's mounting) synthesise the route's
ideal IMU and GNSS exactly as for a profile.  Nothing of the kinematics is re-implemented here.

Steps (SI inside):

1. positions as geodetic ``lat, lon, h`` (a local ``north_m, east_m, up_m`` table is mapped onto the
   curvilinear frame at the origin: ``lat = lat0 + north / (R_M(lat0) + h0)``,
   ``lon = lon0 + east / ((R_N(lat0) + h0) cos lat0)``, ``h = h0 + up``);
2. each coordinate (in metres about the first row) smoothed by a cubic smoothing spline
   (:func:`scipy.interpolate.make_smoothing_spline`) whose penalty is that of a low-pass at
   ``f_c = min(0.5 Hz, Nyquist / 2)``: ``lam = 1 / (dt (2 pi f_c)^4)`` (the spline's response
   ``1 / (1 + lam dt (2 pi f)^4)``, half at ``f_c``), so the derived acceleration is not the CSV's rounding;
3. at the rows: the NED velocity from the spline (exact geodetic rates), speed ``|v|``, course
   ``atan2(v_e, v_n)`` and pitch ``atan2(-v_d, |v_h|)`` where the vehicle moves (``|v| >`` :data:`MOVING_SPEED_MPS`),
   interpolated (unwrapped) through stops; a ``heading_deg`` column turns the vehicle where it stands
   (turns in place): the heading is the column plus the crab angle (course - column) of the moving
   rows, interpolated through the stops, so in motion the course still decides (the simulator's
   vehicle has no sideslip) and the route follows the CSV's positions;
4. speed (zero below :data:`STANDSTILL_SPEED_MPS`), heading and pitch smoothed again by the same
   spline: the controls with their exact derivatives (heading rate, its rate for the body roll).

The trajectory is then the simulator's: the vehicle (its reference point, the preset's
``lever_imu_to_vehicle_ref_m`` from the IMU; a preset without one: the IMU origin) moves along its x
axis (no sideslip) with that speed, heading and pitch, and its position is the integral of that
velocity from the route's first point: the CSV's rows are the path of that reference point.  :func:`route_profile` reports how far it strays from the CSV's positions
(``max_deviation_m``): the integral of the smoothing's velocity error.

Format (``docs/calibration-planning.md``): a header row; ``time_s`` (strictly increasing, any start)
and either ``lat_deg, lon_deg, height_m`` or ``north_m, east_m, up_m``; optional ``heading_deg``
(the vehicle's heading, 0 north, 90 east).  Other columns, NaN, fewer than :data:`MIN_ROWS` rows or
:data:`MIN_DURATION_S` seconds, steps longer than :data:`MAX_STEP_S`, latitudes or longitudes out of
range are refused with a one-line :class:`~bins500_graph.base.errors.Bins500Error` naming the file.

References
----------
Reinsch, C. H. (1967). Smoothing by spline functions. Numer. Math. 10, 177-183.
Craven, P., Wahba, G. (1979). Smoothing noisy data with spline functions. Numer. Math. 31, 377-403
(the smoothing spline as a low-pass filter).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.interpolate import BSpline, make_smoothing_spline

from bins500_graph.base import earth
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.transform import wrap_angle
from bins500_graph.sim.kinematics import MAX_ABS_LAT_DEG
from bins500_graph.sim.profiles import Profile

log = logging.getLogger(__name__)

__all__ = ["RouteTable", "read_route_csv", "route_profile", "RouteProfile", "ROUTE_COLUMNS"]

GEODETIC_COLUMNS = ("lat_deg", "lon_deg", "height_m")
LOCAL_COLUMNS = ("north_m", "east_m", "up_m")
ROUTE_COLUMNS = ("time_s",) + GEODETIC_COLUMNS + LOCAL_COLUMNS + ("heading_deg",)
MIN_ROWS = 10
MIN_DURATION_S = 10.0
MAX_STEP_S = 10.0  # a longer gap between rows leaves the motion between them unknown
MOVING_SPEED_MPS = 0.5  # below: the course is not the heading (held through the stop)
STANDSTILL_SPEED_MPS = 0.05  # below: the vehicle stands (speed exactly 0)
TURNING_RATE_RPS = 0.005  # above: the vehicle turns (ends the initial standstill, the alignment)
SMOOTHING_CUTOFF_HZ = 0.5  # low-pass of the smoothing spline (below a car's body modes)


@dataclass(frozen=True)
class RouteTable:
    """A route CSV in SI: times [s] from its first row, geodetic position [rad, rad, m], heading [rad] or None."""

    path: str
    t_s: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    heading: np.ndarray | None
    t0_s: float  # the file's first time [s]
    columns: tuple[str, ...] = field(default=())


def _fail(path, problem: str):
    raise Bins500Error(problem, path)


def read_route_csv(path: str | Path, *, origin_lla_deg: tuple[float, float, float] | None = None) -> RouteTable:
    """Read and check a route CSV (module docstring); ``origin_lla_deg`` anchors a local table
    (default :data:`~bins500_graph.sim.simulate.DEFAULT_ORIGIN_LLA_DEG`)."""
    path = Path(path)
    try:
        df = pd.read_csv(path, skipinitialspace=True)
    except FileNotFoundError:
        _fail(path, "no such file")
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        _fail(path, f"not a readable CSV ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})")
    cols = [str(c).strip() for c in df.columns]
    df.columns = cols
    unknown = [c for c in cols if c not in ROUTE_COLUMNS]
    if unknown:
        _fail(path, f"unknown column(s) {', '.join(unknown)} (a route has time_s, lat_deg/lon_deg/height_m or "
                    f"north_m/east_m/up_m, optional heading_deg: units in the names)")
    if len(set(cols)) != len(cols):
        _fail(path, "a column appears twice")
    if "time_s" not in cols:
        _fail(path, "no time_s column")
    geo = [c for c in GEODETIC_COLUMNS if c in cols]
    loc = [c for c in LOCAL_COLUMNS if c in cols]
    if geo and loc:
        _fail(path, "both geodetic (lat_deg, lon_deg, height_m) and local (north_m, east_m, up_m) columns: give one set")
    given = geo or loc
    want = GEODETIC_COLUMNS if geo else LOCAL_COLUMNS
    if len(given) != 3:
        missing = [c for c in want if c not in cols]
        _fail(path, f"missing position column(s) {', '.join(missing)}")
    for c in cols:
        if not pd.api.types.is_numeric_dtype(df[c]):
            _fail(path, f"column {c} is not numeric")
    arr = {c: df[c].to_numpy(float) for c in cols}
    for c in cols:
        bad = ~np.isfinite(arr[c])
        if bad.any():
            _fail(path, f"column {c}: NaN or infinite value in row {int(np.argmax(bad)) + 2} (line of the file)")
    t = arr["time_s"]
    if t.size < MIN_ROWS:
        _fail(path, f"too short: {t.size} rows (at least {MIN_ROWS})")
    dt = np.diff(t)
    if np.any(dt <= 0.0):
        k = int(np.argmax(dt <= 0.0))
        _fail(path, f"time_s not strictly increasing at line {k + 3} ({t[k]:.6g} then {t[k + 1]:.6g} s)")
    if t[-1] - t[0] < MIN_DURATION_S:
        _fail(path, f"too short: {t[-1] - t[0]:.3g} s (at least {MIN_DURATION_S:g} s)")
    if dt.max() > MAX_STEP_S:
        k = int(np.argmax(dt))
        _fail(path, f"a {dt[k]:.3g} s step between rows at line {k + 3} (at most {MAX_STEP_S:g} s: the motion in "
                    f"between is unknown)")
    if geo:
        lat_d, lon_d, h = arr["lat_deg"], arr["lon_deg"], arr["height_m"]
        if np.max(np.abs(lat_d)) >= MAX_ABS_LAT_DEG:
            _fail(path, f"lat_deg out of range ({lat_d[np.argmax(np.abs(lat_d))]:.6g}; |lat| < {MAX_ABS_LAT_DEG} deg)")
        if np.max(np.abs(lon_d)) > 360.0:
            _fail(path, f"lon_deg out of range ({lon_d[np.argmax(np.abs(lon_d))]:.6g}; |lon| <= 360 deg)")
        lat, lon = np.radians(lat_d), np.radians(lon_d)
    else:
        from bins500_graph.sim.simulate import DEFAULT_ORIGIN_LLA_DEG

        lat0_d, lon0_d, h0 = DEFAULT_ORIGIN_LLA_DEG if origin_lla_deg is None else origin_lla_deg
        lat0, lon0 = np.radians(lat0_d), np.radians(lon0_d)
        r_m, r_n = earth.radii(lat0)
        lat = lat0 + arr["north_m"] / (r_m + h0)
        lon = lon0 + arr["east_m"] / ((r_n + h0) * np.cos(lat0))
        h = h0 + arr["up_m"]
        if np.max(np.abs(np.degrees(lat))) >= MAX_ABS_LAT_DEG:
            _fail(path, f"north_m takes the route within 0.01 deg of a pole")
    if not (np.all(h > -1.0e4) and np.all(h < 1.0e5)):
        _fail(path, "height out of range (-10 km < h < 100 km)")
    heading = None
    if "heading_deg" in cols:
        hd = arr["heading_deg"]
        if np.max(np.abs(hd)) > 720.0:
            _fail(path, f"heading_deg out of range ({hd[np.argmax(np.abs(hd))]:.6g}; |heading| <= 720 deg)")
        heading = np.radians(hd)
    return RouteTable(path=str(path), t_s=t - t[0], lat=lat, lon=lon, h=np.asarray(h, float), heading=heading,
                      t0_s=float(t[0]), columns=tuple(cols))


def _smoother(t: np.ndarray, y: np.ndarray, cutoff_hz: float) -> BSpline:
    dt = float(np.median(np.diff(t)))
    lam = 1.0 / (dt * (2.0 * np.pi * cutoff_hz) ** 4)
    return make_smoothing_spline(t, y, lam=lam)


class _Control:
    """A control of the simulator's vehicle (the interface of :class:`~bins500_graph.sim.profiles.RampSignal`:
    ``evaluate(t) -> (value, rate, third)``) from a smoothing spline, held outside ``[0, t_end]``.

    ``kind``: ``"speed"`` returns (speed rate, its rate, speed) for ``Trajectory``'s ``accel`` control
    (speed clipped at 0, its rate 0 there); ``"heading"`` (heading rate, its rate, heading - heading0);
    ``"pitch"`` (pitch, its rate, 0)."""

    def __init__(self, spline: BSpline, t_end_s: float, kind: str, offset: float = 0.0):
        self.s, self.d1, self.d2 = spline, spline.derivative(1), spline.derivative(2)
        self.d3 = spline.derivative(3)
        self.t_end_s, self.kind, self.offset = float(t_end_s), kind, float(offset)

    def second_derivative(self, t_s):
        """Second time derivative of the control's value (``RampSignal.second_derivative``): of the
        speed rate or the heading rate the spline's third derivative (piecewise constant), of the pitch its
        second."""
        t = np.asarray(t_s, float)
        tc = np.clip(t, 0.0, self.t_end_s)
        inside = (t >= 0.0) & (t <= self.t_end_s)
        d = self.d2(tc) if self.kind == "pitch" else self.d3(tc)
        if self.kind == "speed":
            inside = inside & (self.s(tc) > 0.0)
        return np.where(inside, d, 0.0)

    def evaluate(self, t_s):
        t = np.asarray(t_s, float)
        tc = np.clip(t, 0.0, self.t_end_s)
        inside = (t >= 0.0) & (t <= self.t_end_s)
        v, d1 = self.s(tc), np.where(inside, self.d1(tc), 0.0)
        d2 = np.where(inside, self.d2(tc), 0.0)
        if self.kind == "speed":
            moving = v > 0.0
            return np.where(moving, d1, 0.0), np.where(moving, d2, 0.0), np.maximum(v, 0.0)
        if self.kind == "heading":
            return d1, d2, v - self.offset
        return v, d1, np.zeros_like(v)


@dataclass(frozen=True)
class RouteProfile:
    """The route as a simulator profile, its start point and what the smoothing did."""

    profile: Profile
    origin_lla_deg: tuple[float, float, float]
    info: dict


def _fill_angle(t: np.ndarray, angle: np.ndarray, valid: np.ndarray, default: float) -> np.ndarray:
    """Unwrap the valid samples and interpolate through the others (held before the first and after the last)."""
    if not valid.any():
        return np.full_like(t, default)
    a = np.unwrap(angle[valid])
    return np.interp(t, t[valid], a)


def route_profile(route: RouteTable, *, cutoff_hz: float = SMOOTHING_CUTOFF_HZ) -> RouteProfile:
    """The route's controls (module docstring, steps 2-4) as a :class:`Profile` for
    :func:`~bins500_graph.sim.simulate.simulate`; ``info``: the initial standstill, the cutoff, the
    largest distance between the integrated trajectory and the CSV's positions."""
    t = route.t_s
    t_end = float(t[-1])
    dt = float(np.median(np.diff(t)))
    fc = float(min(cutoff_hz, 0.25 / dt))
    lat0, lon0, h0 = float(route.lat[0]), float(route.lon[0]), float(route.h[0])
    r_m0, r_n0 = earth.radii(lat0)
    kx, ky = r_m0 + h0, (r_n0 + h0) * np.cos(lat0)
    # positions in metres about the first row (constant factors: exact back to geodetic rates)
    sx = _smoother(t, (route.lat - lat0) * kx, fc)
    sy = _smoother(t, wrap_angle(route.lon - lon0) * ky, fc)
    sz = _smoother(t, route.h - h0, fc)
    lat_s, h_s = lat0 + sx(t) / kx, h0 + sz(t)
    r_m, r_n = earth.radii(lat_s)
    v_n = sx.derivative(1)(t) / kx * (r_m + h_s)
    v_e = sy.derivative(1)(t) / ky * (r_n + h_s) * np.cos(lat_s)
    v_d = -sz.derivative(1)(t)
    v_h = np.hypot(v_n, v_e)
    speed = np.sqrt(v_h ** 2 + v_d ** 2)
    moving = speed > MOVING_SPEED_MPS
    course = np.arctan2(v_e, v_n)
    if route.heading is not None:
        # in motion the course decides (the simulator's vehicle has no sideslip); the crab angle
        # (course - heading) is held through the stops, where the heading column turns the vehicle
        head = np.unwrap(route.heading)
        psi = head + _fill_angle(t, wrap_angle(course - head), moving, 0.0)
    else:
        psi = _fill_angle(t, course, moving, 0.0)
    theta = _fill_angle(t, np.arctan2(-v_d, v_h), moving, 0.0)
    speed_ctl = np.where(speed < STANDSTILL_SPEED_MPS, 0.0, speed)
    s_speed, s_psi, s_theta = _smoother(t, speed_ctl, fc), _smoother(t, psi, fc), _smoother(t, theta, fc)
    heading0 = float(s_psi(0.0))
    accel = _Control(s_speed, t_end, "speed")
    yaw = _Control(s_psi, t_end, "heading", offset=heading0)
    pitch = _Control(s_theta, t_end, "pitch")
    # the initial standstill (the alignment): until the vehicle moves or turns
    active = moving | (np.abs(s_psi.derivative(1)(t)) > TURNING_RATE_RPS)
    align = float(np.floor(t[np.argmax(active)])) if active.any() else t_end
    name = f"route:{Path(route.path).name}"
    prof = Profile(name=name, duration_s=t_end, align_s=align, accel=accel, yaw_rate=yaw, pitch=pitch,  # type: ignore[arg-type]
                   heading0=wrap_angle(heading0), gnss_outages_s=[],
                   manoeuvres=[{"kind": "route_csv", "t_s": 0.0, "duration_s": t_end, "file": route.path}])
    origin = (float(np.degrees(lat0 + sx(0.0) / kx)), float(np.degrees(wrap_angle(lon0 + sy(0.0) / ky))),
              float(h0 + sz(0.0)))
    info = {"rows": int(t.size), "duration_s": t_end, "align_s": align, "smoothing_cutoff_hz": fc,
            "heading": "heading_deg column" if route.heading is not None else "course (held through stops)",
            "max_speed_mps": float(speed.max()), "moving_fraction": float(moving.mean())}
    return RouteProfile(profile=prof, origin_lla_deg=origin, info=info)


def deviation_m(route: RouteTable, lat: np.ndarray, lon: np.ndarray, t_s: np.ndarray) -> float:
    """Largest horizontal distance [m] between a trajectory (lat, lon [rad] at ``t_s``) and the CSV's positions."""
    la = np.interp(t_s, route.t_s, route.lat)
    lo = np.interp(t_s, route.t_s, np.unwrap(route.lon))
    dn, de = earth.horizontal_error_wgs84(lat, lon, la, lo)
    return float(np.max(np.hypot(dn, de)))
