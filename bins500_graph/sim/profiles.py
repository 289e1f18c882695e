"""Drive profiles: smooth vehicle controls with closed-form integrals and derivatives.

A vehicle is steered by three *controls*, each a :class:`RampSignal`: longitudinal acceleration
``a(t)`` [m/s^2], yaw rate ``r(t)`` [rad/s] (the time derivative of the vehicle heading) and the
vehicle pitch ``theta(t)`` [rad] (road grade).  A ramp signal starts at level zero and changes level
only through raised-cosine transitions ``delta * S((t - t_i) / T_i)``,
``S(u) = (1 - cos(pi u)) / 2`` for ``0 <= u <= 1``; the transitions of one signal never overlap, so
the value, its time derivative and its integral from ``t = 0`` are closed-form at any time
(one ``searchsorted`` per call, vectorised).  Speed is ``v(t) = integral of a``, heading is
``psi0 + integral of r``: both exact.

A profile is a deterministic sequence of manoeuvres drawn from the seed (:func:`build_profile`):

``demo``
    The BINS-500 cyclogram: standstill for coarse (0-100 s) and fine (100-600 s) alignment, then urban
    driving (turns both ways, roundabouts, stops at lights, accelerations, hills of 2-6 % grade) to 1800 s, with
    urban GNSS outages of 10-60 s.
``figure8``
    Standstill for ``align_s`` (default 120 s), then figure-eights of 50 m loop radius at 10 m/s
    (yaw rate 0.2 rad/s); default 600 s in all.
``straight``
    Standstill for ``align_s`` (default 300 s), then a straight level road at about 20 m/s with an
    acceleration or a braking every 40-70 s; default 1800 s.
``static``
    Standing still the whole time; default 7200 s.
``sine``
    No standstill by default (``align_s`` 0): the vehicle pulls away to 8.4 m/s (about 7 s), then drives
    a level road with sinusoidal speed and heading for ever: speed 10 +- 2 m/s (period 60 s,
    acceleration amplitude 0.21 m/s^2), yaw rate +- 0.1 rad/s (period 40 s: the heading weaves
    +- 37 deg about a mean course, lateral acceleration up to about 1.2 m/s^2); default 2400 s.  Both
    controls are exact sinusoids after their first quarter period (back-to-back raised-cosine
    half-periods are cosines); the mean speed is 10 m/s.  The 10 m/s sine-motion drive of published
    GNSS/INS filter comparisons; a bench that wants the drive to start in motion drops the run-up
    (:data:`SINE_RUNUP_S`).
``walk``
    A person on foot with a handheld or body-worn unit: a short standstill (``align_s`` default 5 s),
    then walking at about 1.4 m/s (1.1-1.7 m/s, changes at 0.5 m/s^2) along straight legs of 15-60 s
    with turns of 30-180 deg at up to 0.6 rad/s and stops of 3-10 s now and then; level ground;
    default 600 s.  Gait-free: the body moves smoothly along the path and points along it (the
    heading equals the course; no step accelerations, no sway), which is the part of a walk an
    alignment from the course has to handle; the recording's vehicle is ``pedestrian``
    (:data:`PROFILE_VEHICLE`), so the filter does not know that the heading follows the course.

``spin``
    Standstill for ``align_s`` (default 120 s), then turns in place (a turntable, a tracked vehicle):
    full turns at 0.3 rad/s, alternately clockwise and counter-clockwise, with 20 s pauses; default 600 s.
``hills``
    Standstill for ``align_s`` (default 120 s), then a road at 15 m/s over hills of 8 % grade (up and
    down, 20 s holds, 40 s level between them); default 900 s.  The calibration planner's manoeuvres
    (:mod:`bins500_graph.calibration.planner`) are ``figure8``, ``static`` (a stop), ``spin`` and ``hills``.

``duration_s`` lengthens a profile (the driving pattern repeats, with new random parameters from
the same seeded stream) or cuts it (the recording then ends mid-manoeuvre).

References
----------
Chernodarov et al., Semi-natural testing of the BINS-500 software (the cyclogram: 100 s coarse and
500 s fine alignment, then the drive).
Gillespie, T. D. (1992). Fundamentals of Vehicle Dynamics. SAE, chapter 8 (body roll in turns).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bins500_graph.base.errors import Bins500Error

PROFILES = ("demo", "figure8", "straight", "static", "sine", "walk", "spin", "hills")
# default total duration and standstill for alignment [s]
DEFAULT_DURATION_S = {"demo": 1800.0, "figure8": 600.0, "straight": 1800.0, "static": 7200.0, "sine": 2400.0,
                      "walk": 600.0, "spin": 600.0, "hills": 900.0}
DEFAULT_ALIGN_S = {"demo": 600.0, "figure8": 120.0, "straight": 300.0, "static": 600.0, "sine": 0.0, "walk": 5.0,
                   "spin": 120.0, "hills": 120.0}
#: what carries the IMU in each profile (the recording's ``installation.vehicle``); "land" where not listed
PROFILE_VEHICLE = {"walk": "pedestrian"}
# the walk profile: mean speed and its range, speed changes, turn rate, legs and stops
WALK_SPEED_MPS = 1.4
WALK_SPEED_RANGE_MPS = (1.1, 1.7)
WALK_ACCEL_MPS2 = 0.5
WALK_MAX_TURN_RATE_RPS = 0.6
WALK_LEG_S = (15.0, 60.0)
WALK_STOP_S = (3.0, 10.0)
# the sine profile: mean speed, speed amplitude and period, yaw-rate amplitude and period, pull-away
SINE_SPEED_MPS = 10.0
SINE_SPEED_AMPLITUDE_MPS = 2.0
SINE_SPEED_PERIOD_S = 60.0
SINE_YAW_RATE_AMPLITUDE_RPS = 0.1
SINE_YAW_RATE_PERIOD_S = 40.0
SINE_PULL_AWAY_MPS2 = 1.5
SINE_RUNUP_S = 30.0  # after the standstill: the pull-away (7 s) and the first quarter periods (15 s) are over
COARSE_ALIGN_MAX_S = 100.0  # coarse alignment ends at min(100 s, align_s / 6)
ROLL_GAIN = 0.07  # body roll [rad] per rad of atan(lateral accel / g): a car's soft suspension


def coarse_alignment_s(align_s: float) -> float:
    """End of the coarse-alignment phase [s]: ``min(100, align_s / 6)`` (100 s of 600 s in ``demo``)."""
    return float(min(COARSE_ALIGN_MAX_S, align_s / 6.0))


def _smooth_step(u):
    """Raised-cosine step ``S(u)``, its derivative ``dS/du`` and integral ``J(u) = int_0^u S`` (u clipped)."""
    uc = np.clip(u, 0.0, 1.0)
    s = 0.5 * (1.0 - np.cos(np.pi * uc))
    ds = np.where((u > 0.0) & (u < 1.0), 0.5 * np.pi * np.sin(np.pi * uc), 0.0)  # exactly 0 outside
    # J(u) = u/2 - sin(pi u)/(2 pi) on [0, 1], then J(1) + (u - 1) = u - 1/2 beyond
    j = np.where(u >= 1.0, u - 0.5, 0.5 * uc - np.sin(np.pi * uc) / (2.0 * np.pi))
    j = np.where(u <= 0.0, 0.0, j)
    return s, ds, j


@dataclass(frozen=True)
class RampSignal:
    """A signal made of non-overlapping raised-cosine transitions, starting at level 0.

    Parameters
    ----------
    start_s : (m,) ndarray
        Start time of each transition [s], increasing.
    length_s : (m,) ndarray
        Duration of each transition [s], > 0; ``start_s[i] + length_s[i] <= start_s[i + 1]``.
    delta : (m,) ndarray
        Change of level of each transition (unit of the signal).
    """

    start_s: np.ndarray
    length_s: np.ndarray
    delta: np.ndarray
    level_after: np.ndarray = field(init=False, repr=False)
    integral_at_start: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        start = np.asarray(self.start_s, float).reshape(-1)
        length = np.asarray(self.length_s, float).reshape(-1)
        delta = np.asarray(self.delta, float).reshape(-1)
        if not (start.shape == length.shape == delta.shape):
            raise ValueError("RampSignal: start_s, length_s and delta must have the same length")
        if np.any(length <= 0.0):
            raise ValueError("RampSignal: transition lengths must be positive")
        if np.any(start[1:] < start[:-1] + length[:-1] - 1e-9):
            raise ValueError("RampSignal: transitions overlap")
        if start.size and start[0] < 0.0:
            raise ValueError("RampSignal: transitions start at t >= 0 (the level is 0 before)")
        level_after = np.cumsum(delta)
        level_before = level_after - delta
        # integral from 0 to the start of transition i (level 0 before the first one)
        seg = np.zeros_like(start)
        if start.size > 1:
            gaps = start[1:] - start[:-1]
            # int over [t_i, t_{i+1}] = L_{i-1} gap + delta_i (gap - T_i / 2)
            seg[1:] = level_before[:-1] * gaps + delta[:-1] * (gaps - 0.5 * length[:-1])
        integral = np.cumsum(seg)
        for name, value in (("start_s", start), ("length_s", length), ("delta", delta),
                            ("level_after", level_after), ("integral_at_start", integral)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    def evaluate(self, t_s):
        """Value, time derivative and integral from ``t = 0`` at times ``t_s`` (any shape).

        Returns
        -------
        value, rate, integral : ndarray, shape of ``t_s``
        """
        t = np.asarray(t_s, float)
        if self.start_s.size == 0:
            zero = np.zeros_like(t)
            return zero, zero.copy(), zero.copy()
        idx = np.searchsorted(self.start_s, t, side="right") - 1
        before_all = idx < 0
        i = np.maximum(idx, 0)
        t_i = self.start_s[i]
        T_i = self.length_s[i]
        d_i = self.delta[i]
        base = self.level_after[i] - d_i
        s, ds, j = _smooth_step((t - t_i) / T_i)
        value = np.where(before_all, 0.0, base + d_i * s)
        rate = np.where(before_all, 0.0, d_i * ds / T_i)
        integral = np.where(before_all, 0.0,
                            self.integral_at_start[i] + base * (t - t_i) + d_i * T_i * j)
        return value, rate, integral

    def second_derivative(self, t_s):
        """Second time derivative at times ``t_s`` (any shape): ``delta S''(u) / T^2``,
        ``S''(u) = pi^2 / 2 cos(pi u)`` inside a transition (it jumps at the transition's ends), 0 outside."""
        t = np.asarray(t_s, float)
        if self.start_s.size == 0:
            return np.zeros_like(t)
        idx = np.searchsorted(self.start_s, t, side="right") - 1
        i = np.maximum(idx, 0)
        T_i = self.length_s[i]
        u = (t - self.start_s[i]) / T_i
        inside = (idx >= 0) & (u > 0.0) & (u < 1.0)
        return np.where(inside, self.delta[i] * 0.5 * np.pi ** 2 * np.cos(np.pi * np.clip(u, 0.0, 1.0)) / T_i ** 2,
                        0.0)

    @property
    def end_s(self) -> float:
        """End of the last transition [s] (0 when there is none)."""
        return float(self.start_s[-1] + self.length_s[-1]) if self.start_s.size else 0.0


class _Planner:
    """Sequential manoeuvre planner: appends transitions to the three controls at a time cursor."""

    def __init__(self, t_start_s: float):
        self.t = float(t_start_s)
        self.speed = 0.0
        self.accel: list[tuple[float, float, float]] = []
        self.yaw_rate: list[tuple[float, float, float]] = []
        self.pitch: list[tuple[float, float, float]] = []
        self.log: list[dict] = []

    def cruise(self, duration_s: float) -> None:
        self.log.append({"kind": "cruise", "t_s": self.t, "duration_s": duration_s})
        self.t += duration_s

    def change_speed(self, target_mps: float, accel_mps2: float, ramp_s: float = 1.5) -> None:
        """Accelerate or brake to ``target_mps`` with about ``accel_mps2``; speed stays monotone."""
        dv = float(target_mps) - self.speed
        if abs(dv) < 1e-12:
            return
        hold = max(abs(dv) / abs(accel_mps2), ramp_s)
        amplitude = dv / hold  # int of the pulse = amplitude * hold = dv exactly
        self.accel.append((self.t, ramp_s, amplitude))
        self.accel.append((self.t + hold, ramp_s, -amplitude))
        self.log.append({"kind": "speed", "t_s": self.t, "from_mps": self.speed, "to_mps": float(target_mps)})
        self.t += hold + ramp_s
        self.speed = float(target_mps)

    def turn(self, angle_rad: float, lateral_accel_mps2: float = 2.0, max_rate_rps: float = 0.35,
             ramp_s: float = 2.0) -> None:
        """Turn by ``angle_rad`` (positive: to the right) at the current speed."""
        if self.speed <= 0.0:
            raise ValueError("a turn needs a moving vehicle")
        rate = min(lateral_accel_mps2 / self.speed, max_rate_rps)
        hold = max(abs(angle_rad) / rate, ramp_s)
        amplitude = angle_rad / hold
        self.yaw_rate.append((self.t, ramp_s, amplitude))
        self.yaw_rate.append((self.t + hold, ramp_s, -amplitude))
        self.log.append({"kind": "turn", "t_s": self.t, "angle_deg": float(np.degrees(angle_rad))})
        self.t += hold + ramp_s

    def hill(self, grade: float, hold_s: float, ramp_s: float = 4.0) -> None:
        """Drive over a hill: pitch ramps to ``atan(grade)``, holds, ramps back to level."""
        angle = float(np.arctan(grade))
        self.pitch.append((self.t, ramp_s, angle))
        self.pitch.append((self.t + ramp_s + hold_s, ramp_s, -angle))
        self.log.append({"kind": "hill", "t_s": self.t, "grade_pct": 100.0 * grade, "hold_s": hold_s})
        self.t += 2.0 * ramp_s + hold_s

    def signals(self) -> tuple[RampSignal, RampSignal, RampSignal]:
        def make(items):
            if not items:
                return RampSignal(np.zeros(0), np.zeros(0), np.zeros(0))
            arr = np.array(items, float)
            return RampSignal(arr[:, 0], arr[:, 1], arr[:, 2])
        return make(self.accel), make(self.yaw_rate), make(self.pitch)


@dataclass(frozen=True)
class Profile:
    """A drive profile: the controls, the initial heading and the cyclogram.

    Attributes
    ----------
    name : str
    duration_s, align_s : float
        Total duration and the initial standstill [s].
    accel : RampSignal  [m/s^2]
    yaw_rate : RampSignal  [rad/s]
    pitch : RampSignal  [rad]
    heading0 : float  initial vehicle heading [rad]
    gnss_outages_s : list of (start, end)  urban GNSS outages [s]
    manoeuvres : list of dict  what the planner did (for humans and reports)
    """

    name: str
    duration_s: float
    align_s: float
    accel: RampSignal
    yaw_rate: RampSignal
    pitch: RampSignal
    heading0: float
    gnss_outages_s: list
    manoeuvres: list


def _demo_pattern(plan: _Planner, rng: np.random.Generator, end_s: float) -> None:
    """Urban driving: a fixed cycle of block kinds with random parameters, repeated until ``end_s``."""
    cycle = ("go", "cruise", "turn+", "cruise", "hill", "speed", "turn-", "cruise", "roundabout", "stop",
             "cruise", "turn", "hill", "cruise", "turn-", "speed", "turn+", "roundabout", "stop")
    k = 0
    while plan.t < end_s:
        kind = cycle[k % len(cycle)]
        k += 1
        if kind == "go" or (plan.speed == 0.0 and kind not in ("stop",)):
            plan.change_speed(rng.uniform(8.0, 14.0), rng.uniform(1.0, 2.0))
            if kind == "go":
                continue
        if kind == "cruise":
            plan.cruise(rng.uniform(8.0, 35.0))
        elif kind.startswith("turn"):
            sign = {"turn+": 1.0, "turn-": -1.0}.get(kind, rng.choice([-1.0, 1.0]))
            angle = np.radians(90.0 if rng.uniform() < 0.6 else rng.uniform(25.0, 120.0))
            plan.turn(sign * angle, lateral_accel_mps2=rng.uniform(1.5, 3.0))
        elif kind == "roundabout":
            # right-hand traffic: in to the right, round counter-clockwise (left), out to the right
            plan.change_speed(rng.uniform(6.0, 8.0), rng.uniform(1.0, 2.0))
            exit_deg = rng.choice([180.0, 270.0, 360.0])
            plan.turn(np.radians(30.0), lateral_accel_mps2=2.0)  # positive: to the right
            plan.turn(np.radians(-(exit_deg + 60.0)), lateral_accel_mps2=rng.uniform(1.8, 2.5))
            plan.turn(np.radians(30.0), lateral_accel_mps2=2.0)
        elif kind == "hill":
            plan.hill(rng.choice([-1.0, 1.0]) * rng.uniform(0.02, 0.06), rng.uniform(8.0, 30.0))
        elif kind == "speed":
            plan.change_speed(rng.uniform(6.0, 16.0), rng.uniform(0.8, 2.0))
        elif kind == "stop":
            plan.change_speed(0.0, rng.uniform(1.5, 2.5))
            plan.cruise(rng.uniform(5.0, 30.0))
            plan.change_speed(rng.uniform(8.0, 14.0), rng.uniform(1.0, 2.0))


def _figure8_pattern(plan: _Planner, end_s: float, speed_mps: float = 10.0, rate_rps: float = 0.2,
                     ramp_s: float = 3.0) -> None:
    """Figure-eights: alternate full loops to the right and to the left at a constant speed."""
    plan.change_speed(speed_mps, 1.0)
    plan.cruise(5.0)
    loop_s = 2.0 * np.pi / rate_rps  # mid-transition to mid-transition: exactly 2 pi of heading
    level = 0.0
    sign = 1.0
    while plan.t < end_s:
        target = sign * rate_rps
        plan.yaw_rate.append((plan.t, ramp_s, target - level))
        level = target
        plan.log.append({"kind": "loop", "t_s": plan.t, "direction": "right" if sign > 0 else "left"})
        plan.t += loop_s
        sign = -sign
    plan.yaw_rate.append((plan.t, ramp_s, -level))
    plan.t += ramp_s


def _straight_pattern(plan: _Planner, rng: np.random.Generator, end_s: float) -> None:
    """A straight level road near 20 m/s: accelerate or brake every 40-70 s."""
    plan.change_speed(20.0, 1.0)
    up = True
    while plan.t < end_s:
        plan.cruise(rng.uniform(40.0, 70.0))
        plan.change_speed(20.0 + (1.0 if up else -1.0) * rng.uniform(3.0, 8.0), rng.uniform(0.8, 2.0))
        up = not up


def _sine_pattern(plan: _Planner, end_s: float) -> None:
    """Sinusoidal speed and yaw rate (see the module docstring): each control first rises from 0 to its
    amplitude in a quarter period (one raised-cosine transition), then alternates between + and -
    amplitude in back-to-back half-period transitions, which are exact cosines."""
    accel_amp = 2.0 * np.pi * SINE_SPEED_AMPLITUDE_MPS / SINE_SPEED_PERIOD_S
    # the first quarter adds accel_amp * T / 8 to the speed: start below the mean by that much
    plan.change_speed(SINE_SPEED_MPS - accel_amp * SINE_SPEED_PERIOD_S / 8.0, SINE_PULL_AWAY_MPS2)
    t0 = plan.t
    for items, amp, period in ((plan.accel, accel_amp, SINE_SPEED_PERIOD_S),
                               (plan.yaw_rate, SINE_YAW_RATE_AMPLITUDE_RPS, SINE_YAW_RATE_PERIOD_S)):
        items.append((t0, period / 4.0, amp))
        t, sign = t0 + period / 4.0, -1.0
        while t < end_s:
            items.append((t, period / 2.0, sign * 2.0 * amp))
            t += period / 2.0
            sign = -sign
    plan.log.append({"kind": "sine", "t_s": t0, "speed_mps": SINE_SPEED_MPS,
                     "speed_amplitude_mps": SINE_SPEED_AMPLITUDE_MPS, "speed_period_s": SINE_SPEED_PERIOD_S,
                     "yaw_rate_amplitude_rps": SINE_YAW_RATE_AMPLITUDE_RPS,
                     "yaw_rate_period_s": SINE_YAW_RATE_PERIOD_S})
    plan.t = max(plan.t, end_s)


def _walk_pattern(plan: _Planner, rng: np.random.Generator, end_s: float) -> None:
    """Walking: legs at 1.1-1.7 m/s, turns both ways, a stop every few legs (module docstring)."""
    plan.change_speed(WALK_SPEED_MPS, WALK_ACCEL_MPS2, ramp_s=1.0)
    k = 0
    while plan.t < end_s:
        k += 1
        plan.cruise(rng.uniform(*WALK_LEG_S))
        if k % 4 == 0:
            plan.change_speed(0.0, WALK_ACCEL_MPS2, ramp_s=1.0)
            plan.cruise(rng.uniform(*WALK_STOP_S))
            plan.change_speed(rng.uniform(*WALK_SPEED_RANGE_MPS), WALK_ACCEL_MPS2, ramp_s=1.0)
        elif k % 2 == 0:
            plan.change_speed(rng.uniform(*WALK_SPEED_RANGE_MPS), WALK_ACCEL_MPS2, ramp_s=1.0)
        angle = np.radians(rng.uniform(30.0, 180.0)) * rng.choice([-1.0, 1.0])
        plan.turn(angle, lateral_accel_mps2=WALK_MAX_TURN_RATE_RPS * plan.speed, max_rate_rps=WALK_MAX_TURN_RATE_RPS,
                  ramp_s=1.0)


def _spin_pattern(plan: _Planner, end_s: float, rate_rps: float = 0.3, ramp_s: float = 3.0,
                  pause_s: float = 20.0) -> None:
    """Turns in place: full turns at ``rate_rps``, alternating direction, ``pause_s`` between them."""
    turn_s = 2.0 * np.pi / rate_rps  # mid-transition to mid-transition: exactly one turn
    sign = 1.0
    while plan.t < end_s:
        plan.yaw_rate.append((plan.t, ramp_s, sign * rate_rps))
        plan.yaw_rate.append((plan.t + turn_s, ramp_s, -sign * rate_rps))
        plan.log.append({"kind": "spin", "t_s": plan.t, "direction": "right" if sign > 0 else "left"})
        plan.t += turn_s + ramp_s + pause_s
        sign = -sign


def _hills_pattern(plan: _Planner, end_s: float, speed_mps: float = 15.0, grade: float = 0.08) -> None:
    """Hills of ``grade``, up then down, at a constant speed."""
    plan.change_speed(speed_mps, 1.0)
    sign = 1.0
    while plan.t < end_s:
        plan.cruise(40.0)
        plan.hill(sign * grade, 20.0)
        sign = -sign


def _demo_outages(rng: np.random.Generator, align_s: float, duration_s: float) -> list:
    """Urban GNSS outages of 10-60 s after alignment, about one per 200 s of driving, not overlapping."""
    drive_s = duration_s - align_s
    if drive_s < 120.0:
        return []
    lengths = [15.0, 40.0, 25.0, 60.0, 10.0, 30.0]
    count = max(1, int(drive_s // 200.0))
    slot = drive_s / count
    out = []
    for k in range(count):
        length = min(lengths[k % len(lengths)], 0.5 * slot)
        start = align_s + k * slot + rng.uniform(0.15, 0.85 - length / slot) * slot
        out.append((float(np.round(start, 3)), float(np.round(start + length, 3))))
    return out


def build_profile(name: str, *, duration_s: float | None = None, align_s: float | None = None,
                  seed: int = 0) -> Profile:
    """Build a named profile deterministically from the seed.

    Parameters
    ----------
    name : {"demo", "figure8", "straight", "static", "sine", "walk", "spin", "hills"}
    duration_s : float, optional
        Total duration [s]; default per profile (:data:`DEFAULT_DURATION_S`).
    align_s : float, optional
        Initial standstill [s]; default per profile (:data:`DEFAULT_ALIGN_S`).
    seed : int

    Raises
    ------
    Bins500Error
        Unknown profile, non-positive duration, negative or too long standstill.
    """
    if name not in PROFILES:
        raise Bins500Error(f"unknown profile {name!r} (choose one of {', '.join(PROFILES)})")
    duration = float(DEFAULT_DURATION_S[name] if duration_s is None else duration_s)
    align = float(DEFAULT_ALIGN_S[name] if align_s is None else align_s)
    if not np.isfinite(duration) or duration <= 0.0:
        raise Bins500Error(f"duration must be positive, got {duration_s!r}")
    if not np.isfinite(align) or align < 0.0:
        raise Bins500Error(f"align-s must be non-negative, got {align_s!r}")
    if name == "static":
        align = min(align, duration)
    elif align >= duration:
        raise Bins500Error(f"align-s ({align:g} s) must be shorter than the duration ({duration:g} s)")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED, PROFILES.index(name)]))
    heading0 = float(rng.uniform(-np.pi, np.pi))
    plan = _Planner(align)
    outages: list = []
    if name == "demo":
        _demo_pattern(plan, rng, duration)
        outages = _demo_outages(rng, align, duration)
    elif name == "figure8":
        _figure8_pattern(plan, duration)
    elif name == "straight":
        _straight_pattern(plan, rng, duration)
    elif name == "sine":
        _sine_pattern(plan, duration)
    elif name == "walk":
        _walk_pattern(plan, rng, duration)
    elif name == "spin":
        _spin_pattern(plan, duration)
    elif name == "hills":
        _hills_pattern(plan, duration)
    accel, yaw_rate, pitch = plan.signals()
    return Profile(name=name, duration_s=duration, align_s=align, accel=accel, yaw_rate=yaw_rate,
                   pitch=pitch, heading0=heading0, gnss_outages_s=outages, manoeuvres=plan.log)
