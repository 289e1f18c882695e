"""Initial alignment: coarse (analytic levelling and gyrocompassing), fine (Kalman observations
at standstill) and in-motion (heading from GNSS velocity).

Coarse alignment (the cyclogram's first phase, 0-100 s of the demo drive)
    TRIAD on the mean specific force and angular rate (:func:`triad`), equivalent to levelling from the
    mean specific force ``f_b = R_nb^T (0, 0, -g)``:
    ``roll = atan2(-f_y, -f_z)``, ``pitch = atan2(f_x, sqrt(f_y^2 + f_z^2))``; gyrocompassing from
    the mean angular rate levelled by that tilt, ``omega_l = (Omega cos L cos psi,
    -Omega cos L sin psi, -Omega sin L)``: ``heading = atan2(-omega_l_y, omega_l_x)``.  Theory
    (Titterton section 10.3; Groves 14.4.2): tilt error ``~ b_a / g``, heading error
    ``~ eps_E / (Omega cos L)`` (east gyro drift) plus ``tan L`` times the east tilt error and the
    angle-random-walk term ``ARW / sqrt(T) / (Omega cos L)``.

Fine alignment (100-600 s)
    The filter (:func:`bins500_graph.filter.initialise.static_alignment`) runs at standstill with
    three observations of the paper: zero velocity (3), the known alignment-point position (2), and
    the Earth-rate observation (1), ``z = C0^T int(omega) dt - [0, 0, Omega dt]``.  In the
    local-level frame this is ``z = sum_k R_nb dtheta_k - omega_ie_n T = [omega_ie_n T x] phi + R_nb
    T bg + noise`` (:func:`earth_rate_observation`); its east component carries the heading error.

In-motion alignment (drives that stand still only briefly, or not at all)
    Tilt from a short standstill (>= ``min_levelling_s``) or, without one, from the mean specific force
    over the first seconds, whose sigma is the mean horizontal acceleration over that window (from the
    GNSS velocities) over g (:func:`level_sd_in_motion`); the strapdown then runs with a provisional
    heading, and at the first GNSS epoch whose course over ground is known to
    ``in_motion_course_sd_max_deg`` (course sigma = velocity sigma / speed: the minimum speed follows
    from the receiver's velocity sigma, :func:`course_sd`) the heading is *re-initialised* from the
    course (the vehicle's forward axis through the mounting ``R_vb``), position and velocity from GNSS,
    and the filter starts with the heading sigma of that measurement: the course sigma plus the
    sideslip and residual mounting of a land vehicle, or a wide sigma where the heading need not follow
    the course (a pedestrian's handheld unit, an unknown vehicle), which the GNSS velocity updates then
    narrow.  This is the "re-initialisation once heading is observable" strategy: the phi-model filter
    only ever sees a heading error inside its sigma.

The sensor prior at a standstill (:func:`standstill_gyro_bias`, :func:`standstill_accel_bias`)
    At rest the mean rate is the Earth rate plus the gyro bias, and ``|f|`` is g plus the
    accelerometer error along the vertical.  A mean rate further from the Earth rate (its vertical
    component known after levelling, the horizontal one bounded by ``Omega cos L``) than the prior
    allows, or a ``|f| - g`` beyond it, says the prior is wrong for this unit (a MEMS unit run with FOG
    defaults): the bias is taken from the standstill and its sigma widened to what the data show.

References
----------
Titterton, D., Weston, J. (2004). Strapdown Inertial Navigation Technology, 2nd ed., ch. 10.
Shuster, M. D., Oh, S. D. (1981). Three-axis attitude determination from vector observations.
J. Guidance and Control 4(1), 70-77 (the TRIAD construction of the analytic coarse alignment).
Groves, P. D. (2013), section 14.4 (initialisation and alignment), 5.6.
Chernodarov et al., the BINS-500 paper, observations (1)-(3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bins500_graph.base.earth import OMEGA_IE, earth_rate_n, gravity_normal
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.transform import R_to_rpy, rpy_to_R, skew


@dataclass(frozen=True)
class CoarseAlignment:
    """Result of analytic coarse alignment: attitude [rad] and its theoretical 1-sigma [rad]."""

    roll: float
    pitch: float
    heading: float
    sd_roll: float
    sd_pitch: float
    sd_heading: float
    t_start_s: float
    t_end_s: float
    omega_b: np.ndarray  # mean angular rate [rad/s] (3,)
    f_b: np.ndarray  # mean specific force [m/s^2] (3,)
    sd_noise_n: np.ndarray | None = None  # phi sigma (N, E, D) [rad] of the noise alone (no sensor errors)

    @property
    def R_nb(self) -> np.ndarray:
        """Attitude matrix (3, 3)."""
        return rpy_to_R(self.roll, self.pitch, self.heading)


def level(f_b: np.ndarray) -> tuple[float, float]:
    """Roll and pitch [rad] from a mean specific force ``f_b`` [m/s^2] (3,) at rest."""
    f_x, f_y, f_z = np.asarray(f_b, float)
    return float(np.arctan2(-f_y, -f_z)), float(np.arctan2(f_x, np.hypot(f_y, f_z)))


def gyrocompass(omega_b: np.ndarray, roll: float, pitch: float) -> float:
    """Heading [rad] from a mean angular rate ``omega_b`` [rad/s] (3,) and the tilt."""
    R_lev = rpy_to_R(roll, pitch, 0.0)
    omega_l = R_lev @ np.asarray(omega_b, float)
    return float(np.arctan2(-omega_l[1], omega_l[0]))


def triad(f_b: np.ndarray, omega_b: np.ndarray, f_n: np.ndarray, omega_n: np.ndarray) -> np.ndarray:
    """``R_nb`` from the specific force and Earth rate seen in ``b`` and known in ``n`` (TRIAD).

    The specific force is trusted fully (levelling, plumb-line north component of gravity included),
    the angular rate only for the rotation about it (gyrocompassing): Shuster and Oh (1981).
    """
    def frame(u, w):
        a = u / np.linalg.norm(u)
        b = np.cross(u, w)
        b = b / np.linalg.norm(b)
        return np.column_stack([a, b, np.cross(a, b)])

    return frame(np.asarray(f_n, float), np.asarray(omega_n, float)) @ frame(
        np.asarray(f_b, float), np.asarray(omega_b, float)).T


def coarse_alignment(dtheta: np.ndarray, dv: np.ndarray, dt: np.ndarray, lat: float, h: float, *,
                     gyro_bias_sd: float, accel_bias_sd: float, gyro_arw: float, accel_vrw: float,
                     t_start_s: float = 0.0, t_end_s: float | None = None) -> CoarseAlignment:
    """Levelling and gyrocompassing over a standstill.

    Parameters
    ----------
    dtheta, dv : (k, 3) ndarray  calibrated increments [rad], [m/s] in ``b``
    dt : (k,) ndarray [s]
    lat, h : float  position of the alignment point [rad], [m]
    gyro_bias_sd : float  residual gyro drift sigma [rad/s] (per axis; the east one matters)
    accel_bias_sd : float  residual accelerometer bias sigma [m/s^2]
    gyro_arw, accel_vrw : float  noise densities [rad/sqrt(s)], [(m/s)/sqrt(s)]

    Returns
    -------
    CoarseAlignment  with the theoretical sigma of each angle.
    """
    T = float(np.sum(dt))
    if len(dt) < 2 or T <= 0:
        raise Bins500Error("coarse alignment needs a standstill of at least two IMU samples")
    omega_b = np.sum(dtheta, axis=0) / T
    f_b = np.sum(dv, axis=0) / T
    g_north, g_down = gravity_normal(lat, h)
    R_nb = triad(f_b, omega_b, np.array([-g_north, 0.0, -g_down]), np.array(earth_rate_n(lat), float))
    roll, pitch, heading = (float(v) for v in R_to_rpy(R_nb))
    sd_level = float(np.hypot(accel_bias_sd, accel_vrw / np.sqrt(T)) / g_down)
    omega_h = OMEGA_IE * np.cos(lat)
    sd_heading = float(np.sqrt((gyro_bias_sd / omega_h) ** 2 + (gyro_arw / np.sqrt(T) / omega_h) ** 2
                               + (np.tan(lat) * sd_level) ** 2))
    noise_level = float(accel_vrw / np.sqrt(T) / g_down)
    noise_heading = float(np.hypot(gyro_arw / np.sqrt(T) / omega_h, np.tan(lat) * noise_level))
    return CoarseAlignment(roll, pitch, heading, sd_level, sd_level, sd_heading, float(t_start_s),
                           float(t_start_s + T if t_end_s is None else t_end_s), omega_b, f_b,
                           np.array([noise_level, noise_level, noise_heading]))


def coarse_attitude_sensitivity(ca: CoarseAlignment, lat: float, h: float, J_omega_b: np.ndarray,
                                J_f_b: np.ndarray) -> np.ndarray:
    """How the residual sensor errors move the coarse attitude: ``phi = A x + noise`` (3, n).

    Levelling makes the levelled specific force vertical, gyrocompassing the levelled angular rate
    point north (the phi convention ``R_nb,c = (I - [phi x]) R_nb``; sensor errors ``x`` as the filter
    states, the compensated rate erring by ``J_omega_b x`` and the specific force by ``J_f_b x``)::

        phi_N = df_E / g,   phi_E = -df_N / g,   phi_D = (domega_E - Omega sin L phi_N) / (Omega cos L)

    with ``df_n = R_nb J_f_b x`` and ``domega_n = R_nb J_omega_b x``.  The coarse attitude error *is*
    this combination of the sensor errors (plus the noise of the mean): an initial covariance that
    treats the two as independent counts the sensors' uncertainty twice and, after the zero-velocity
    updates have fixed the observable combination, leaves the tilt far more certain than it is.

    Parameters
    ----------
    ca : CoarseAlignment;  lat, h : alignment point [rad], [m]
    J_omega_b, J_f_b : (3, n) ndarray  derivatives of the compensated rate [rad/s] and specific force
        [m/s^2] by the error state (zero outside the sensor blocks)
    """
    _, g_down = gravity_normal(lat, h)
    R = ca.R_nb
    df_n, dw_n = R @ J_f_b, R @ J_omega_b
    A = np.zeros_like(df_n)
    A[0] = df_n[1] / g_down
    A[1] = -df_n[0] / g_down
    A[2] = (dw_n[1] - OMEGA_IE * np.sin(lat) * A[0]) / (OMEGA_IE * np.cos(lat))
    return A


def coarse_att_sd_n(ca: CoarseAlignment) -> np.ndarray:
    """Sigma of the phi attitude error (north, east, down) [rad] implied by a coarse alignment."""
    return np.array([ca.sd_roll, ca.sd_pitch, ca.sd_heading])


def earth_rate_observation(dtheta_n_sum: np.ndarray, T: float, lat: float, R_nb: np.ndarray,
                           n_states: int, att: slice, bg: slice, arw: float, noise_scale: float = 1.0):
    """The paper's observation (1) in the local-level frame.

    Parameters
    ----------
    dtheta_n_sum : (3,) ndarray [rad]  ``sum_k R_nb,k dtheta_k`` over the step
    T : float  step length [s]
    lat : float [rad];  R_nb : (3, 3);  n_states : int;  att, bg : slices of the state layout
    arw : float  gyro angle random walk [rad/sqrt(s)]

    Returns
    -------
    z (3,), H (3, n), R (3, 3)
    """
    w_ie_n = OMEGA_IE * np.array([np.cos(lat), 0.0, -np.sin(lat)])
    z = np.asarray(dtheta_n_sum, float) - w_ie_n * T
    H = np.zeros((3, n_states))
    H[:, att] = skew(w_ie_n * T)
    H[:, bg] = R_nb * T
    R = np.eye(3) * (noise_scale * arw) ** 2 * T
    return z, H, R


def standstill_end(dtheta: np.ndarray, dv: np.ndarray, dt: np.ndarray, window_s: float = 0.5,
                   k_sigma: float = 6.0, min_rate: float = 2e-4, min_accel: float = 0.02) -> int:
    """Index of the first IMU sample after the initial standstill (0 when there is none).

    The mean angular rate and specific force of consecutive ``window_s`` windows are compared with
    those of the first window; the standstill ends at the first window that departs by more than
    ``k_sigma`` times the window-mean noise (estimated from the first window's spread) or the floors
    ``min_rate`` [rad/s] and ``min_accel`` [m/s^2].
    """
    n_win = max(int(round(window_s / float(np.median(dt)))), 4)
    n_blocks = len(dt) // n_win
    if n_blocks < 2:
        return 0
    rate = (dtheta[:n_blocks * n_win] / dt[:n_blocks * n_win, None]).reshape(n_blocks, n_win, 3)
    force = (dv[:n_blocks * n_win] / dt[:n_blocks * n_win, None]).reshape(n_blocks, n_win, 3)
    rate_mean, force_mean = rate.mean(axis=1), force.mean(axis=1)
    tol_rate = np.maximum(k_sigma * rate[0].std(axis=0) / np.sqrt(n_win), min_rate)
    tol_force = np.maximum(k_sigma * force[0].std(axis=0) / np.sqrt(n_win), min_accel)
    moved = np.any(np.abs(rate_mean - rate_mean[0]) > tol_rate, axis=1) | \
        np.any(np.abs(force_mean - force_mean[0]) > tol_force, axis=1)
    first = np.flatnonzero(moved)
    if len(first) == 0:
        return n_blocks * n_win
    return int(first[0] * n_win) if first[0] > 0 else 0


def standstill_gyro_bias(omega_b: np.ndarray, f_b: np.ndarray, T: float, lat: float, bg_sd: float, arw: float,
                         k_sigma: float = 5.0) -> tuple[bool, np.ndarray, float, float]:
    """The gyro bias from a standstill's mean rate and whether the prior is consistent with it.

    The mean rate ``omega_b`` [rad/s] (3,) over ``T`` [s] at rest is ``R_bn omega_ie_n + b_g``; the up
    axis ``u_b = f_b / |f_b|`` carries the Earth rate's vertical component ``Omega sin L`` (known), the
    rest its horizontal one (magnitude ``Omega cos L``, direction unknown without a heading).  With
    ``r = omega_b - Omega sin L u_b``, the prior ``bg_sd`` [rad/s] (per axis) is inconsistent when
    ``|r . u_b|`` or ``|r_h| - Omega cos L`` exceeds ``k_sigma`` times ``hypot(bg_sd, arw / sqrt(T))``.

    Returns
    -------
    consistent : bool
    b_g : (3,) ndarray  the bias estimate ``r`` [rad/s]
    sd : float  its sigma per axis, ``hypot(Omega cos L, arw / sqrt(T))`` [rad/s]
    excess : float  the larger excess over the Earth rate [rad/s] (the evidence; 0 when within it)
    """
    f_b = np.asarray(f_b, float)
    u_b = f_b / np.linalg.norm(f_b)
    r = np.asarray(omega_b, float) - OMEGA_IE * np.sin(lat) * u_b
    r_v = float(r @ u_b)
    r_h = float(np.linalg.norm(r - r_v * u_b))
    omega_h = OMEGA_IE * np.cos(lat)
    noise = arw / np.sqrt(max(T, 1e-9))
    excess = max(abs(r_v), r_h - omega_h, 0.0)
    consistent = excess <= k_sigma * float(np.hypot(bg_sd, noise))
    return bool(consistent), r, float(np.hypot(omega_h, noise)), float(excess)


def standstill_accel_bias(f_b: np.ndarray, T: float, lat: float, h: float, ba_sd: float, vrw: float,
                          k_sigma: float = 5.0) -> tuple[bool, np.ndarray, float]:
    """The accelerometer error along the vertical from a standstill's mean specific force.

    At rest ``|f_b| = g`` (normal gravity at ``lat, h``) plus the error along the up axis; the prior
    ``ba_sd`` [m/s^2] is inconsistent when ``| |f_b| - g |`` exceeds ``k_sigma`` times
    ``hypot(ba_sd, vrw / sqrt(T))``.  Returns ``(consistent, b_a, excess)``: the bias-equivalent
    ``b_a = (|f_b| - g) f_b / |f_b|`` (3,) [m/s^2] (a scale-factor error of the vertical axis looks the
    same at rest) and ``excess = | |f_b| - g |``.
    """
    f_b = np.asarray(f_b, float)
    norm = float(np.linalg.norm(f_b))
    g = float(np.hypot(*gravity_normal(lat, h)))
    excess = norm - g
    consistent = abs(excess) <= k_sigma * float(np.hypot(ba_sd, vrw / np.sqrt(max(T, 1e-9))))
    return bool(consistent), excess * f_b / norm, float(abs(excess))


def level_sd_in_motion(accel_h_mps2: float, sd_accel_mps2: float, g: float, floor_rad: float) -> float:
    """Tilt sigma [rad] of levelling on the mean specific force while moving: the mean horizontal
    acceleration over the window ``accel_h_mps2`` [m/s^2] (it tilts the mean specific force by
    ``atan(a / g)``), its uncertainty ``sd_accel_mps2`` and the sigma of levelling at rest
    ``floor_rad``: ``hypot(floor, atan((a + sd) / g))``."""
    return float(np.hypot(floor_rad, np.arctan((abs(accel_h_mps2) + sd_accel_mps2) / g)))


def course_sd(sd_vel_h: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Sigma [rad] of the course over ground from a horizontal velocity of sigma ``sd_vel_h`` [m/s] per
    axis at ``speed`` [m/s] (first order, ``sd / v``; inf at rest)."""
    sd_vel_h, speed = np.asarray(sd_vel_h, float), np.asarray(speed, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(speed > 0.0, sd_vel_h / speed, np.inf)
    return np.where(np.isfinite(out), out, np.inf)


def heading_from_course(vel_n: np.ndarray, roll: float, pitch: float, R_vb: np.ndarray) -> float:
    """IMU heading [rad] whose vehicle forward axis points along the horizontal GNSS velocity.

    ``vel_n`` (3,) [m/s]; ``R_vb`` (3, 3) IMU-to-vehicle mounting.  Assumes no sideslip.
    """
    course = float(np.arctan2(vel_n[1], vel_n[0]))
    x_v_b = np.asarray(R_vb, float).T @ np.array([1.0, 0.0, 0.0])
    u = rpy_to_R(roll, pitch, 0.0) @ x_v_b
    return float(course - np.arctan2(u[1], u[0]))
