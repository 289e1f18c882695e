"""Exact vehicle kinematics on the rotating WGS-84 Earth and the ideal IMU.

The vehicle's reference point (the rear-axle centre of a car: the point whose lateral and vertical
velocities vanish) moves along the vehicle's own x axis (no sideslip) with speed ``v(t)``, heading
``psi(t)`` and pitch ``theta(t)`` given in closed form by :mod:`bins500_graph.sim.profiles`; the body
rolls in turns, ``phi = -k atan(v r / g0)`` (outward, ``k`` = :data:`~bins500_graph.sim.profiles.ROLL_GAIN`).
Then, with ``R_nv = Rz(psi) Ry(theta) Rx(phi)`` and the mounting ``R_nb = R_nv R_vb``, for the reference
point (the formulas of the IMU origin when it sits at the reference point, ``imu_offset_v = 0``)::

    vel_n   = v [cos(theta) cos(psi), cos(theta) sin(psi), -sin(theta)]          (exact)
    acc_n   = d vel_n / dt                                                       (exact, closed form)
    omega_nv_v = [phi' - psi' sin(theta),
                  theta' cos(phi) + psi' sin(phi) cos(theta),
                  -theta' sin(phi) + psi' cos(phi) cos(theta)]                    (z-y-x Euler rates)
    omega_nb_b = R_vb^T omega_nv_v
    f_n     = acc_n + (2 omega_ie_n + omega_en_n) x vel_n - g_n                  (NED mechanization)
    f_b     = R_bn f_n,   omega_ib_b = omega_nb_b + R_bn (omega_ie_n + omega_en_n)

with ``g_n = [g_north, 0, g_down]`` the normal gravity of :func:`bins500_graph.base.earth.gravity_normal`
and the Earth and transport rates of :mod:`bins500_graph.base.earth` (one Earth model for the simulator
and the mechanization).

The IMU origin sits at ``imu_offset_v`` from the reference point (vehicle axes; ``l_b = R_vb^T
imu_offset_v`` in IMU axes, fixed to the rigid body).  Its quantities follow exactly, through ECEF
(``d_e = R_eb l_b``)::

    r_imu_e = r_ref_e + d_e,                 v_imu_e = v_ref_e + R_eb (omega_eb_b x l_b)
    f_imu_b = f_ref_b + domega_ib_b/dt x l_b + omega_ib_b x (omega_ib_b x l_b)
              - R_be (g_e(r_imu) - g_e(r_ref) + Omega x (Omega x d_e))

(the difference of the gravitational field between the two points: normal gravity plus the centrifugal
term), the attitude and velocity resolved in the NED frame *at the IMU*; the angular rate is the body's.
The angular acceleration ``domega_ib_b/dt`` is closed-form too (second derivatives of the controls); the
ideal IMU integrates it exactly as ``(omega_ib_b(t_k) - omega_ib_b(t_k-1)) x l_b`` (the raised-cosine
controls' second derivatives jump at the ends of their transitions, which a quadrature would blur).
On a car the IMU then has a lateral velocity ``omega_z x`` in turns, as it does on a real one.

Position is the only quantity without a closed form.  It is integrated once on a knot grid of
:data:`KNOT_DT_S` (10 ms) with 4-node Gauss-Legendre quadrature of the geodetic rates of the exact
``vel_n`` per knot interval, the weak dependence of the rates on position (radii of curvature,
``1 / cos(lat)``) resolved by Picard sweeps to convergence below 1e-15 rad; between knots a cubic
Hermite interpolant on the knot positions and their exact rates is accurate to about 1e-10 m.
Longitude rates grow as ``1 / cos(lat)`` near the poles but stay finite: any latitude except the
poles themselves (|lat| < 89.99 deg along the whole drive) is supported.

The ideal IMU (:func:`ideal_imu`) integrates ``omega_ib_b`` and ``f_b`` over each sample interval
with 4-node Gauss-Legendre quadrature (exact to rounding for the smooth signals at 1 ms): these are
the increments a perfect increment-output IMU reports; coning and sculling are the strapdown's job.

References
----------
Groves, P. D. (2013). Principles of GNSS, Inertial, and Multisensor Integrated Navigation Systems,
2nd ed., eqs. 2.111 (geodetic rates), 5.44 (transport rate), 5.54 (NED velocity equation), 2.56
(Euler rates).
Savage, P. G. (1998). Strapdown inertial navigation integration algorithm design, part 1,
*J. Guidance, Control, and Dynamics* 21(1), 19-28 (increments as the IMU output).
"""

from __future__ import annotations

import numpy as np

from bins500_graph.base import earth
from bins500_graph.base.errors import Bins500Error
from bins500_graph.sim.profiles import ROLL_GAIN, Profile, RampSignal
from bins500_graph.base.transform import R_en, R_to_rpy, ecef_to_lla, lla_to_ecef, rpy_to_R, wrap_angle

KNOT_DT_S = 0.01  # position knot spacing [s]
KNOT_MARGIN_S = 2.0  # knots extend this far before 0 and after the end [s]
GL_NODES_POSITION = 4
GL_NODES_IMU = 4
G_ROLL = 9.80665  # [m/s^2] only scales the body-roll law phi = -k atan(v r / G_ROLL)
MAX_ABS_LAT_DEG = 89.99
_IMU_CHUNK = 100_000  # samples per vectorised block of the ideal IMU


def _gauss_legendre(n: int):
    x, w = np.polynomial.legendre.leggauss(n)
    return x, w


class Trajectory:
    """Exact trajectory of the IMU origin and IMU axes, evaluable at arbitrary times.

    Parameters
    ----------
    accel, yaw_rate, pitch : RampSignal
        Controls: longitudinal acceleration [m/s^2], yaw rate of the vehicle heading [rad/s], vehicle
        pitch [rad].
    lat0, lon0 : float
        Start point [rad].
    h0 : float
        Start ellipsoidal height [m].
    heading0 : float
        Initial vehicle heading [rad].
    t_end_s : float
        Last time the trajectory is needed [s]; it is defined on [-2 s, t_end_s + 2 s].
    R_vb : (3, 3) ndarray
        IMU-to-vehicle mounting (rotates b vectors into v).
    roll_gain : float
        Body roll per rad of lateral tilt angle atan(v r / g).
    imu_offset_v : (3,) ndarray, optional
        IMU origin relative to the vehicle's reference point, vehicle axes [m] (default: the IMU origin
        is the reference point).

    Raises
    ------
    Bins500Error
        The drive comes within 0.01 deg of a pole.
    """

    def __init__(self, accel: RampSignal, yaw_rate: RampSignal, pitch: RampSignal, *, lat0: float,
                 lon0: float, h0: float, heading0: float, t_end_s: float, R_vb: np.ndarray | None = None,
                 roll_gain: float = ROLL_GAIN, imu_offset_v: np.ndarray | None = None):
        self.accel = accel
        self.yaw_rate = yaw_rate
        self.pitch = pitch
        self.lat0, self.lon0, self.h0 = float(lat0), float(lon0), float(h0)
        self.heading0 = float(heading0)
        self.t_end_s = float(t_end_s)
        self.R_vb = np.eye(3) if R_vb is None else np.array(R_vb, float)
        self.R_vb.setflags(write=False)
        self.roll_gain = float(roll_gain)
        self.imu_offset_v = np.zeros(3) if imu_offset_v is None else np.array(imu_offset_v, float).reshape(3)
        self.imu_offset_b = self.R_vb.T @ self.imu_offset_v  # fixed in the body
        for arr in (self.imu_offset_v, self.imu_offset_b):
            arr.setflags(write=False)
        self._offset = bool(np.any(self.imu_offset_v != 0.0))
        if abs(self.lat0) >= np.radians(MAX_ABS_LAT_DEG):
            raise Bins500Error(f"start latitude {np.degrees(self.lat0):.4f} deg is within 0.01 deg of a pole "
                               f"(the pole itself is excluded)")
        self._build_knots()

    @classmethod
    def from_profile(cls, profile: Profile, *, lat0: float, lon0: float, h0: float,
                     R_vb: np.ndarray | None = None, imu_offset_v: np.ndarray | None = None) -> "Trajectory":
        """The trajectory of a :class:`~bins500_graph.sim.profiles.Profile` from a start point [rad, rad, m]."""
        return cls(profile.accel, profile.yaw_rate, profile.pitch, lat0=lat0, lon0=lon0, h0=h0,
                   heading0=profile.heading0, t_end_s=profile.duration_s, R_vb=R_vb, imu_offset_v=imu_offset_v)

    # ------------------------------------------------------------------ closed-form vehicle motion
    def _vehicle(self, t):
        """Speed, its rate, Euler angles of R_nv and their rates (closed form), arrays of t's shape."""
        a, da, speed = self.accel.evaluate(t)
        r, dr, psi_int = self.yaw_rate.evaluate(t)
        theta, dtheta, _ = self.pitch.evaluate(t)
        psi = self.heading0 + psi_int
        # body roll outward in a turn, from the lateral acceleration v r
        lat_tilt = speed * r / G_ROLL
        phi = -self.roll_gain * np.arctan(lat_tilt)
        dphi = -self.roll_gain / (1.0 + lat_tilt * lat_tilt) * (a * r + speed * dr) / G_ROLL
        return speed, a, phi, dphi, theta, dtheta, psi, r

    @staticmethod
    def _vel_acc_n(speed, a, theta, dtheta, psi, dpsi):
        ct, st, cp, sp = np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
        vel_n = np.stack([speed * ct * cp, speed * ct * sp, -speed * st], axis=-1)
        acc_n = np.stack([a * ct * cp - speed * st * dtheta * cp - speed * ct * sp * dpsi,
                          a * ct * sp - speed * st * dtheta * sp + speed * ct * cp * dpsi,
                          -a * st - speed * ct * dtheta], axis=-1)
        return vel_n, acc_n

    @staticmethod
    def _omega_nv_v(phi, dphi, theta, dtheta, dpsi):
        cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
        return np.stack([dphi - dpsi * st, dtheta * cf + dpsi * sf * ct, -dtheta * sf + dpsi * cf * ct], axis=-1)

    # ------------------------------------------------------------------ position on the knot grid
    def _build_knots(self) -> None:
        t0 = -KNOT_MARGIN_S
        n_int = int(np.ceil((self.t_end_s + 2.0 * KNOT_MARGIN_S) / KNOT_DT_S))
        knots = t0 + KNOT_DT_S * np.arange(n_int + 1)
        j0 = int(round(-t0 / KNOT_DT_S))  # knot index of t = 0
        x, w = _gauss_legendre(GL_NODES_POSITION)
        half = 0.5 * KNOT_DT_S
        nodes = (knots[:-1, None] + half) + half * x[None, :]  # (n_int, 4)
        speed, a, phi, dphi, theta, dtheta, psi, r = self._vehicle(nodes)
        vel_n, _ = self._vel_acc_n(speed, a, theta, dtheta, psi, r)
        frac = (nodes - knots[:-1, None]) / KNOT_DT_S  # node position inside its interval, (0, 1)

        def cumulate(rate_nodes):
            inc = half * (rate_nodes @ w)
            out = np.concatenate([[0.0], np.cumsum(inc)])
            return out - out[j0]

        def at_nodes(knot_values):
            return knot_values[:-1, None] * (1.0 - frac) + knot_values[1:, None] * frac

        # height: exact quadrature of -vel_d (no dependence on position)
        dh = cumulate(-vel_n[..., 2])
        h_nodes = self.h0 + at_nodes(dh)
        # latitude: Picard sweeps on the radius of curvature (converges by ~1e-5 per sweep)
        dlat = np.zeros_like(knots)
        for _ in range(12):
            r_m, _ = earth.radii(self.lat0 + at_nodes(dlat))
            new = cumulate(vel_n[..., 0] / (r_m + h_nodes))
            change = np.max(np.abs(new - dlat))
            dlat = new
            if change < 1e-15:
                break
        lat = self.lat0 + dlat
        if np.max(np.abs(lat)) >= np.radians(MAX_ABS_LAT_DEG):
            raise Bins500Error(f"the drive comes within 0.01 deg of a pole (latitude reaches "
                               f"{np.degrees(np.max(np.abs(lat))):.4f} deg); the poles are excluded")
        lat_nodes = self.lat0 + at_nodes(dlat)
        _, r_n = earth.radii(lat_nodes)
        dlon = cumulate(vel_n[..., 1] / ((r_n + h_nodes) * np.cos(lat_nodes)))
        # exact rates at the knots for the Hermite interpolant
        speed_k, a_k, _, _, theta_k, dtheta_k, psi_k, r_k = self._vehicle(knots)
        vel_k, _ = self._vel_acc_n(speed_k, a_k, theta_k, dtheta_k, psi_k, r_k)
        h_k = self.h0 + dh
        dlat_rate, dlon_rate, dh_rate = earth.lla_rates(lat, h_k, vel_k[:, 0], vel_k[:, 1], vel_k[:, 2])
        self._knot_t0 = t0
        self._knots = knots
        self._pos = np.stack([dlat, dlon, dh], axis=-1)  # offsets from the start point
        self._pos_rate = np.stack([dlat_rate, dlon_rate, dh_rate], axis=-1)

    def _position(self, t):
        """``(lat, lon, h)`` at times t (any shape) by cubic Hermite interpolation between knots."""
        t = np.asarray(t, float)
        if t.size and (np.min(t) < self._knots[0] or np.max(t) > self._knots[-1]):
            raise ValueError(f"time outside the trajectory's span [{self._knots[0]:g}, {self._knots[-1]:g}] s")
        u = (t - self._knot_t0) / KNOT_DT_S
        j = np.clip(np.floor(u).astype(np.int64), 0, len(self._knots) - 2)
        s = (u - j)[..., None]
        p0, p1 = self._pos[j], self._pos[j + 1]
        m0, m1 = self._pos_rate[j] * KNOT_DT_S, self._pos_rate[j + 1] * KNOT_DT_S
        s2, s3 = s * s, s * s * s
        pos = ((2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * m1)
        lat = self.lat0 + pos[..., 0]
        lon = wrap_angle(self.lon0 + pos[..., 1])
        h = self.h0 + pos[..., 2]
        return lat, lon, h

    # ------------------------------------------------------------------ public evaluation
    def evaluate(self, t_s) -> dict[str, np.ndarray]:
        """Every kinematic quantity at times ``t_s`` (k,), exact.

        Returns
        -------
        dict
            ``lat, lon`` [rad], ``h`` [m] (k,) of the IMU origin; ``vel_n, acc_n`` (k, 3) [m/s,
            m/s^2] (``acc_n`` is d/dt of the NED components); ``roll, pitch, heading`` (k,) [rad] of
            ``R_nb`` (IMU axes); ``R_nb`` (k, 3, 3); ``omega_nb_b, omega_ib_b`` (k, 3) [rad/s];
            ``f_b`` (k, 3) [m/s^2] specific force; ``omega_ie_n, omega_en_n`` (k, 3) [rad/s];
            ``g_n`` (k, 3) [m/s^2] normal gravity; ``speed`` (k,) [m/s]; ``roll_v, pitch_v,
            heading_v`` (k,) [rad] of the vehicle frame ``R_nv``.
        """
        t = np.atleast_1d(np.asarray(t_s, float))
        out = self._evaluate(t, full=True)
        return out

    def _evaluate(self, t, full: bool, angular_accel: bool = True):
        """The reference point's kinematics, then the IMU origin's (:meth:`_at_imu`) where it is offset.

        ``full=False``: only ``(omega_ib_b, f_b)``; ``angular_accel=False`` leaves the term
        ``domega_ib_b/dt x l_b`` out of ``f_b`` (the ideal IMU integrates it exactly itself)."""
        speed, a, phi, dphi, theta, dtheta, psi, r = self._vehicle(t)
        vel_n, acc_n = self._vel_acc_n(speed, a, theta, dtheta, psi, r)
        lat, lon, h = self._position(t)
        omega_ie_n = np.stack(np.broadcast_arrays(*earth.earth_rate_n(lat)), axis=-1)
        omega_en_n = np.stack(earth.transport_rate_n(lat, h, vel_n[..., 0], vel_n[..., 1]), axis=-1)
        g_north, g_down = earth.gravity_normal(lat, h)
        g_n = np.stack([g_north, np.zeros_like(g_north), g_down], axis=-1)
        f_n = acc_n + np.cross(2.0 * omega_ie_n + omega_en_n, vel_n) - g_n
        omega_nb_b = self._omega_nv_v(phi, dphi, theta, dtheta, r) @ self.R_vb  # R_vb^T w, row-wise
        # R_bn = R_vb^T R_vn: elementary rotations (cheaper than (k, 3, 3) products at 1 kHz x 4 nodes)
        f_b = _n_to_v(f_n, phi, theta, psi) @ self.R_vb
        omega_ib_b = omega_nb_b + _n_to_v(omega_ie_n + omega_en_n, phi, theta, psi) @ self.R_vb
        if self._offset:
            return self._at_imu(t, full, angular_accel, lat, lon, h, vel_n, acc_n, omega_ie_n, omega_en_n, g_n,
                                omega_nb_b, omega_ib_b, f_b, phi, dphi, theta, dtheta, psi, r)
        if not full:
            return omega_ib_b, f_b
        R_nb = rpy_to_R(phi, theta, psi) @ self.R_vb
        roll, pitch, heading = R_to_rpy(R_nb)
        return {"lat": lat, "lon": lon, "h": h, "vel_n": vel_n, "acc_n": acc_n, "roll": roll,
                "pitch": pitch, "heading": heading, "R_nb": R_nb, "omega_nb_b": omega_nb_b,
                "omega_ib_b": omega_ib_b, "f_b": f_b, "omega_ie_n": omega_ie_n, "omega_en_n": omega_en_n,
                "g_n": g_n, "speed": speed, "roll_v": phi, "pitch_v": theta, "heading_v": wrap_angle(psi)}

    def _angular_acceleration(self, t, lat, h, vel_n, acc_n, omega_ie_n, omega_en_n, omega_nb_b, phi, dphi,
                              theta, dtheta, psi, r):
        """``d omega_ib_b / dt`` (k, 3) [rad/s^2], closed form (module docstring)."""
        a, da, speed = self.accel.evaluate(t)
        _, dr, _ = self.yaw_rate.evaluate(t)
        ddr = self.yaw_rate.second_derivative(t)
        ddtheta = self.pitch.second_derivative(t)
        # the roll law phi = -k atan(x), x = v r / g
        x = speed * r / G_ROLL
        dx = (a * r + speed * dr) / G_ROLL
        ddx = (da * r + 2.0 * a * dr + speed * ddr) / G_ROLL
        ddphi = -self.roll_gain * (ddx / (1.0 + x * x) - 2.0 * x * dx * dx / (1.0 + x * x) ** 2)
        cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
        dpsi, ddpsi = r, dr
        dw_v = np.stack([ddphi - ddpsi * st - dpsi * ct * dtheta,
                         ddtheta * cf - dtheta * sf * dphi + ddpsi * sf * ct + dpsi * (cf * dphi * ct - sf * st * dtheta),
                         -ddtheta * sf - dtheta * cf * dphi + ddpsi * cf * ct
                         + dpsi * (-sf * dphi * ct - cf * st * dtheta)], axis=-1)
        # d/dt (R_bn w_n) = -omega_nb_b x (R_bn w_n) + R_bn dw_n/dt, w_n = omega_ie_n + omega_en_n
        r_m, r_n = earth.radii(lat)
        s_l, c_l = np.sin(lat), np.cos(lat)
        w2 = 1.0 - earth.WGS84_E2 * s_l * s_l
        dr_n = earth.WGS84_A * earth.WGS84_E2 * s_l * c_l / w2 ** 1.5  # d R_N / d lat
        dr_m = 3.0 * earth.WGS84_A * (1.0 - earth.WGS84_E2) * earth.WGS84_E2 * s_l * c_l / w2 ** 2.5
        vn, ve, vd = vel_n[..., 0], vel_n[..., 1], vel_n[..., 2]
        an, ae = acc_n[..., 0], acc_n[..., 1]
        dlat = vn / (r_m + h)
        dh = -vd
        rn_h, rm_h = r_n + h, r_m + h
        d_rn_h, d_rm_h = dr_n * dlat + dh, dr_m * dlat + dh
        t_l = s_l / c_l
        dw_n = np.stack([-earth.OMEGA_IE * s_l * dlat + ae / rn_h - ve * d_rn_h / rn_h ** 2,
                         -an / rm_h + vn * d_rm_h / rm_h ** 2,
                         -earth.OMEGA_IE * c_l * dlat - (ae * t_l + ve * dlat / c_l ** 2) / rn_h
                         + ve * t_l * d_rn_h / rn_h ** 2], axis=-1)
        w_b = _n_to_v(omega_ie_n + omega_en_n, phi, theta, psi) @ self.R_vb
        return dw_v @ self.R_vb - np.cross(omega_nb_b, w_b) + _n_to_v(dw_n, phi, theta, psi) @ self.R_vb

    def _at_imu(self, t, full, angular_accel, lat_r, lon_r, h_r, vel_r, acc_r, omega_ie_r, omega_en_r, g_r,
                omega_nb_r, omega_ib_b, f_ref_b, phi, dphi, theta, dtheta, psi, r):
        """The IMU origin's kinematics from the reference point's (module docstring), exact through ECEF."""
        l_b = self.imu_offset_b
        R_nb_r = rpy_to_R(phi, theta, psi) @ self.R_vb
        R_en_r = R_en(lat_r, lon_r)
        R_eb = np.einsum("kij,kjl->kil", R_en_r, R_nb_r)
        d_e = R_eb @ l_b
        lat, lon, h = ecef_to_lla(lla_to_ecef(lat_r, lon_r, h_r) + d_e)
        R_en_i = R_en(lat, lon)
        g_north, g_down = earth.gravity_normal(lat, h)
        g_n = np.stack([g_north, np.zeros_like(g_north), g_down], axis=-1)
        w_e = np.array([0.0, 0.0, earth.OMEGA_IE])
        d_grav_e = (np.einsum("kij,kj->ki", R_en_i, g_n) - np.einsum("kij,kj->ki", R_en_r, g_r)
                    + np.cross(w_e, np.cross(w_e, d_e)))
        f_b = (f_ref_b + np.cross(omega_ib_b, np.cross(omega_ib_b, l_b)) - np.einsum("kji,kj->ki", R_eb, d_grav_e))
        need_wdot = full or angular_accel
        wdot = (self._angular_acceleration(t, lat_r, h_r, vel_r, acc_r, omega_ie_r, omega_en_r, omega_nb_r, phi,
                                           dphi, theta, dtheta, psi, r) if need_wdot else None)
        if angular_accel:
            f_b = f_b + np.cross(wdot, l_b)
        if not full:
            return omega_ib_b, f_b
        omega_eb_b = omega_nb_r + np.einsum("kji,kj->ki", R_nb_r, omega_en_r)
        v_e = np.einsum("kij,kj->ki", R_en_r, vel_r) + np.einsum("kij,kj->ki", R_eb, np.cross(omega_eb_b, l_b))
        vel_n = np.einsum("kji,kj->ki", R_en_i, v_e)
        R_nb = np.einsum("kji,kjl->kil", R_en_i, R_eb)
        omega_ie_n = np.stack(np.broadcast_arrays(*earth.earth_rate_n(lat)), axis=-1)
        omega_en_n = np.stack(earth.transport_rate_n(lat, h, vel_n[..., 0], vel_n[..., 1]), axis=-1)
        omega_nb_b = omega_eb_b - np.einsum("kji,kj->ki", R_nb, omega_en_n)
        # acc_n = d/dt (R_ne v_e) = R_ne a_e - omega_en_n x vel_n
        wdot_eb = wdot + np.cross(omega_eb_b, np.einsum("kji,j->ki", R_eb, w_e))
        a_e = (np.einsum("kij,kj->ki", R_en_r, acc_r + np.cross(omega_en_r, vel_r))
               + np.einsum("kij,kj->ki", R_eb, np.cross(wdot_eb, l_b)
                           + np.cross(omega_eb_b, np.cross(omega_eb_b, l_b))))
        acc_n = np.einsum("kji,kj->ki", R_en_i, a_e) - np.cross(omega_en_n, vel_n)
        roll, pitch, heading = R_to_rpy(R_nb)
        _, _, speed = self.accel.evaluate(t)
        return {"lat": lat, "lon": lon, "h": h, "vel_n": vel_n, "acc_n": acc_n, "roll": roll,
                "pitch": pitch, "heading": heading, "R_nb": R_nb, "omega_nb_b": omega_nb_b,
                "omega_ib_b": omega_ib_b, "f_b": f_b, "omega_ie_n": omega_ie_n, "omega_en_n": omega_en_n,
                "g_n": g_n, "speed": speed, "roll_v": phi, "pitch_v": theta, "heading_v": wrap_angle(psi)}

    @property
    def has_imu_offset(self) -> bool:
        """Whether the IMU origin is away from the vehicle's reference point."""
        return self._offset

    def imu_rates(self, t_s, *, angular_accel: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """``omega_ib_b`` [rad/s] and ``f_b`` [m/s^2], (k, 3) each, at times ``t_s`` (k,);
        ``angular_accel=False``: without the ``domega_ib_b/dt x l_b`` term of an offset IMU."""
        return self._evaluate(np.atleast_1d(np.asarray(t_s, float)), full=False, angular_accel=angular_accel)


def _n_to_v(vec_n, phi, theta, psi):
    """``R_vn vec_n`` for ``R_nv = Rz(psi) Ry(theta) Rx(phi)``, row-wise (k, 3)."""
    x, y, z = vec_n[..., 0], vec_n[..., 1], vec_n[..., 2]
    cp, sp = np.cos(psi), np.sin(psi)
    x, y = cp * x + sp * y, -sp * x + cp * y
    ct, st = np.cos(theta), np.sin(theta)
    x, z = ct * x - st * z, st * x + ct * z
    cf, sf = np.cos(phi), np.sin(phi)
    y, z = cf * y + sf * z, -sf * y + cf * z
    return np.stack([x, y, z], axis=-1)


def ideal_imu(traj: Trajectory, t_s: np.ndarray, *, t_prev_s: float | None = None,
              nodes: int = GL_NODES_IMU) -> tuple[np.ndarray, np.ndarray]:
    """Exact increments of a perfect IMU over the intervals ``[t_{k-1}, t_k]``.

    Parameters
    ----------
    traj : Trajectory
    t_s : (k,) ndarray
        Sample times [s], increasing; each sample's interval ends at ``t_s[k]``.
    t_prev_s : float, optional
        Start of the first interval; default ``t_s[0] - (t_s[1] - t_s[0])`` (one nominal interval).
    nodes : int
        Gauss-Legendre nodes per interval.

    Returns
    -------
    dtheta : (k, 3) ndarray  [rad]
        ``int omega_ib_b dt`` over each interval, body axes.
    dv : (k, 3) ndarray  [m/s]
        ``int f_b dt`` over each interval, body axes.
    """
    t = np.asarray(t_s, float).reshape(-1)
    if t.size == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    if t_prev_s is None:
        if t.size < 2:
            raise ValueError("ideal_imu needs t_prev_s for a single sample")
        t_prev_s = t[0] - (t[1] - t[0])
    start = np.concatenate([[float(t_prev_s)], t[:-1]])
    x, w = _gauss_legendre(nodes)
    dtheta = np.empty((t.size, 3))
    dv = np.empty((t.size, 3))
    for lo in range(0, t.size, _IMU_CHUNK):
        hi = min(lo + _IMU_CHUNK, t.size)
        half = 0.5 * (t[lo:hi] - start[lo:hi])
        mid = 0.5 * (t[lo:hi] + start[lo:hi])
        tn = mid[:, None] + half[:, None] * x[None, :]
        omega, f = traj.imu_rates(tn.reshape(-1), angular_accel=False)
        omega = omega.reshape(hi - lo, nodes, 3)
        f = f.reshape(hi - lo, nodes, 3)
        dtheta[lo:hi] = half[:, None] * np.einsum("knj,n->kj", omega, w)
        dv[lo:hi] = half[:, None] * np.einsum("knj,n->kj", f, w)
        if traj.has_imu_offset:
            # int (domega/dt x l_b) dt = (omega(t_k) - omega(t_k-1)) x l_b, exact over the controls' kinks
            ends, _ = traj.imu_rates(np.concatenate([start[lo:lo + 1], t[lo:hi]]), angular_accel=False)
            dv[lo:hi] += np.cross(ends[1:] - ends[:-1], traj.imu_offset_b)
    return dtheta, dv
