"""Rotations and coordinate transforms (vectorised numpy; scalar-safe for numba where noted).

Rotation conventions are those of the package docstring: ``R_nb = Rz(heading) Ry(pitch) Rx(roll)``,
quaternions scalar first (``_wxyz``), Hamilton product, ``q_nb`` rotates ``b`` vectors into ``n``.
Positions are WGS-84 geodetic ``lat, lon`` [rad] and ellipsoidal ``h`` [m].

References
----------
Groves, P. D. (2013). Principles of GNSS, Inertial, and Multisensor Integrated Navigation Systems,
2nd ed., sections 2.2.2 (Euler angles), 2.4 (ECEF/geodetic), appendix E.6 (quaternions).
Bowring, B. R. (1976). Transformation from spatial to geographical coordinates.
Survey Review 23(181), 323-327.
"""

from __future__ import annotations

import numpy as np

from bins500_graph.base.earth import WGS84_A, WGS84_B, WGS84_E2

__all__ = [
    "skew", "cross3", "wrap_angle", "rpy_to_R", "R_to_rpy", "quat_to_R", "R_to_quat", "rpy_to_quat",
    "quat_to_rpy", "quat_multiply", "quat_conjugate", "rotvec_to_quat", "quat_to_rotvec",
    "lla_to_ecef", "ecef_to_lla", "R_en", "lla_to_ned", "ned_to_lla",
]


def cross3(a, b) -> np.ndarray:
    """``np.cross(a, b)`` of two single 3-vectors, without numpy's axis handling.

    The same products and differences in the same order (bit-identical results); about 20x faster per call,
    which matters where the per-update and per-factor Python code calls it tens of thousands of times (a
    20-min drive's smoother build made 45,000 calls of ``np.cross``, 3.3 s).
    """
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def skew(vec: np.ndarray) -> np.ndarray:
    """Cross-product matrix: ``skew(a) @ b == np.cross(a, b)``. Shape (..., 3) -> (..., 3, 3)."""
    vec = np.asarray(vec, dtype=float)
    out = np.zeros(vec.shape[:-1] + (3, 3))
    out[..., 0, 1] = -vec[..., 2]
    out[..., 0, 2] = vec[..., 1]
    out[..., 1, 0] = vec[..., 2]
    out[..., 1, 2] = -vec[..., 0]
    out[..., 2, 0] = -vec[..., 1]
    out[..., 2, 1] = vec[..., 0]
    return out


def wrap_angle(angle):
    """Wrap an angle [rad] to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def rpy_to_R(roll, pitch, heading) -> np.ndarray:
    """``R_nb`` from roll, pitch, heading [rad]; arrays broadcast, result shape (..., 3, 3)."""
    roll, pitch, heading = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (roll, pitch, heading)))
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    ch, sh = np.cos(heading), np.sin(heading)
    out = np.empty(roll.shape + (3, 3))
    out[..., 0, 0] = cp * ch
    out[..., 0, 1] = sr * sp * ch - cr * sh
    out[..., 0, 2] = cr * sp * ch + sr * sh
    out[..., 1, 0] = cp * sh
    out[..., 1, 1] = sr * sp * sh + cr * ch
    out[..., 1, 2] = cr * sp * sh - sr * ch
    out[..., 2, 0] = -sp
    out[..., 2, 1] = sr * cp
    out[..., 2, 2] = cr * cp
    return out


def R_to_rpy(R_nb: np.ndarray):
    """Roll, pitch, heading [rad] from ``R_nb`` (..., 3, 3).

    Near pitch = +-90 deg roll and heading are not separable; the split then puts the whole
    rotation about the vertical into heading (roll = 0), which round-trips ``R_nb`` exactly.
    """
    R_nb = np.asarray(R_nb, dtype=float)
    pitch = -np.arcsin(np.clip(R_nb[..., 2, 0], -1.0, 1.0))
    cos_pitch = np.hypot(R_nb[..., 2, 1], R_nb[..., 2, 2])
    gimbal = cos_pitch < 1e-9
    roll = np.where(gimbal, 0.0, np.arctan2(R_nb[..., 2, 1], R_nb[..., 2, 2]))
    heading_regular = np.arctan2(R_nb[..., 1, 0], R_nb[..., 0, 0])
    # at pitch = +-90 deg: R = Rz(h) Ry(+-90): element [0,1] = -sin h, [1,1] = cos h
    heading_gimbal = np.arctan2(-R_nb[..., 0, 1], R_nb[..., 1, 1])
    heading = wrap_angle(np.where(gimbal, heading_gimbal, heading_regular))
    return roll, pitch, heading


def quat_to_R(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix from a unit quaternion (..., 4) scalar first."""
    q = np.asarray(q_wxyz, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def R_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (..., 4) scalar first with w >= 0 from a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    cand = np.stack([tr, R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]], axis=-1)
    k = np.argmax(cand, axis=-1)
    q = np.empty(R.shape[:-2] + (4,))
    # each branch divides by the largest component, so it is well conditioned
    s = np.sqrt(np.maximum(1.0 + 2.0 * np.take_along_axis(cand, k[..., None], -1)[..., 0] - tr, 1e-300)) * 2.0
    w = np.where(k == 0, 0.25 * s, 0.0)
    x = np.where(k == 1, 0.25 * s, 0.0)
    y = np.where(k == 2, 0.25 * s, 0.0)
    z = np.where(k == 3, 0.25 * s, 0.0)
    r21, r12 = R[..., 2, 1], R[..., 1, 2]
    r02, r20 = R[..., 0, 2], R[..., 2, 0]
    r10, r01 = R[..., 1, 0], R[..., 0, 1]
    w = np.where(k == 1, (r21 - r12) / s, w)
    w = np.where(k == 2, (r02 - r20) / s, w)
    w = np.where(k == 3, (r10 - r01) / s, w)
    x = np.where(k == 0, (r21 - r12) / s, x)
    x = np.where(k == 2, (r01 + r10) / s, x)
    x = np.where(k == 3, (r02 + r20) / s, x)
    y = np.where(k == 0, (r02 - r20) / s, y)
    y = np.where(k == 1, (r01 + r10) / s, y)
    y = np.where(k == 3, (r12 + r21) / s, y)
    z = np.where(k == 0, (r10 - r01) / s, z)
    z = np.where(k == 1, (r02 + r20) / s, z)
    z = np.where(k == 2, (r12 + r21) / s, z)
    q[..., 0], q[..., 1], q[..., 2], q[..., 3] = w, x, y, z
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def rpy_to_quat(roll, pitch, heading) -> np.ndarray:
    """``q_nb_wxyz`` from roll, pitch, heading [rad]."""
    hr, hp, hh = 0.5 * np.asarray(roll, float), 0.5 * np.asarray(pitch, float), 0.5 * np.asarray(heading, float)
    cr, sr, cp, sp, ch, sh = np.cos(hr), np.sin(hr), np.cos(hp), np.sin(hp), np.cos(hh), np.sin(hh)
    q = np.stack([
        ch * cp * cr + sh * sp * sr,
        ch * cp * sr - sh * sp * cr,
        ch * sp * cr + sh * cp * sr,
        sh * cp * cr - ch * sp * sr,
    ], axis=-1)
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_to_rpy(q_wxyz: np.ndarray):
    """Roll, pitch, heading [rad] from ``q_nb_wxyz``."""
    return R_to_rpy(quat_to_R(q_wxyz))


def quat_multiply(p_wxyz: np.ndarray, q_wxyz: np.ndarray) -> np.ndarray:
    """Hamilton product ``p * q`` (..., 4)."""
    p = np.asarray(p_wxyz, float)
    q = np.asarray(q_wxyz, float)
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ], axis=-1)


def quat_conjugate(q_wxyz: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion)."""
    q = np.array(q_wxyz, dtype=float, copy=True)
    q[..., 1:] *= -1.0
    return q


def rotvec_to_quat(rotvec: np.ndarray) -> np.ndarray:
    """Quaternion of a rotation vector [rad] (..., 3); exact, with a series near zero."""
    rotvec = np.asarray(rotvec, float)
    angle = np.linalg.norm(rotvec, axis=-1)
    half = 0.5 * angle
    small = angle < 1e-6
    # sin(half)/angle -> 1/2 - angle^2/48 as angle -> 0
    k = np.where(small, 0.5 - angle * angle / 48.0, np.sin(half) / np.where(small, 1.0, angle))
    return np.concatenate([np.cos(half)[..., None], rotvec * k[..., None]], axis=-1)


def quat_to_rotvec(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation vector [rad] (..., 3) of a unit quaternion, angle in [0, pi]."""
    q = np.asarray(q_wxyz, float)
    q = np.where(q[..., :1] < 0.0, -q, q)
    vec_norm = np.linalg.norm(q[..., 1:], axis=-1)
    angle = 2.0 * np.arctan2(vec_norm, q[..., 0])
    small = vec_norm < 1e-12
    k = np.where(small, 2.0 / np.where(np.abs(q[..., 0]) > 0, q[..., 0], 1.0), angle / np.where(small, 1.0, vec_norm))
    return q[..., 1:] * k[..., None]


def lla_to_ecef(lat, lon, h) -> np.ndarray:
    """ECEF position [m] (..., 3) from geodetic lat, lon [rad] and ellipsoidal height h [m]."""
    lat, lon, h = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (lat, lon, h)))
    s = np.sin(lat)
    r_n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * s * s)
    cos_lat = np.cos(lat)
    return np.stack([
        (r_n + h) * cos_lat * np.cos(lon),
        (r_n + h) * cos_lat * np.sin(lon),
        (r_n * (1.0 - WGS84_E2) + h) * s,
    ], axis=-1)


def ecef_to_lla(r_e: np.ndarray):
    """Geodetic lat, lon [rad], h [m] from ECEF (..., 3).

    Bowring's closed form followed by two Newton refinements: better than 1e-9 m for heights
    from -10 km to 100 km, poles included.
    """
    r_e = np.asarray(r_e, dtype=float)
    x, y, z = r_e[..., 0], r_e[..., 1], r_e[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    ep2 = (WGS84_A ** 2 - WGS84_B ** 2) / WGS84_B ** 2
    theta = np.arctan2(z * WGS84_A, p * WGS84_B)
    lat = np.arctan2(z + ep2 * WGS84_B * np.sin(theta) ** 3, p - WGS84_E2 * WGS84_A * np.cos(theta) ** 3)
    for _ in range(2):
        s = np.sin(lat)
        r_n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * s * s)
        lat = np.arctan2(z + WGS84_E2 * r_n * s, p)
    s, c = np.sin(lat), np.cos(lat)
    r_n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * s * s)
    # height along the normal, well conditioned at every latitude
    h = p * c + z * s - WGS84_A * np.sqrt(1.0 - WGS84_E2 * s * s)
    return lat, lon, h


def R_en(lat, lon) -> np.ndarray:
    """Rotation from local NED to ECEF at geodetic lat, lon [rad]; shape (..., 3, 3)."""
    lat, lon = np.broadcast_arrays(np.asarray(lat, float), np.asarray(lon, float))
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    out = np.empty(lat.shape + (3, 3))
    out[..., 0, 0] = -sl * co
    out[..., 0, 1] = -so
    out[..., 0, 2] = -cl * co
    out[..., 1, 0] = -sl * so
    out[..., 1, 1] = co
    out[..., 1, 2] = -cl * so
    out[..., 2, 0] = cl
    out[..., 2, 1] = 0.0
    out[..., 2, 2] = -sl
    return out


def lla_to_ned(lat, lon, h, lat0: float, lon0: float, h0: float) -> np.ndarray:
    """NED offsets [m] (..., 3) of points from a reference point, in the reference's tangent frame."""
    d_e = lla_to_ecef(lat, lon, h) - lla_to_ecef(lat0, lon0, h0)
    return np.einsum("ji,...j->...i", R_en(lat0, lon0), d_e)


def ned_to_lla(ned: np.ndarray, lat0: float, lon0: float, h0: float):
    """Geodetic lat, lon [rad], h [m] of NED offsets [m] (..., 3) from a reference point."""
    r_e = lla_to_ecef(lat0, lon0, h0) + np.einsum("ij,...j->...i", R_en(lat0, lon0), np.asarray(ned, float))
    return ecef_to_lla(r_e)
