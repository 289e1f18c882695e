"""Conventions pinned by round trips and against independent implementations (pymap3d, scipy)."""

import numpy as np
import pymap3d
import pytest
from scipy.spatial.transform import Rotation

from bins500_graph.base import transform as tf
from bins500_graph.base.units import DEG_TO_RAD

ATOL_POS_M = 1e-6  # 1 um
ATOL_ANGLE_RAD = 1e-12
ATOL_R = 1e-12


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


def test_lla_ecef_against_pymap3d(rng):
    lat = rng.uniform(-90, 90, 200)
    lon = rng.uniform(-180, 180, 200)
    h = rng.uniform(-500, 20000, 200)
    lat[:4] = [90.0, -90.0, 0.0, 89.9999]
    r_e = tf.lla_to_ecef(lat * DEG_TO_RAD, lon * DEG_TO_RAD, h)
    x, y, z = pymap3d.geodetic2ecef(lat, lon, h)
    np.testing.assert_allclose(r_e, np.stack([x, y, z], -1), atol=ATOL_POS_M, rtol=0)
    lat2, lon2, h2 = tf.ecef_to_lla(r_e)
    np.testing.assert_allclose(lat2, lat * DEG_TO_RAD, atol=1e-13)
    np.testing.assert_allclose(h2, h, atol=ATOL_POS_M)
    not_pole = np.abs(lat) < 89.99
    np.testing.assert_allclose(tf.wrap_angle(lon2 - lon * DEG_TO_RAD)[not_pole], 0.0, atol=1e-13)


def test_ned_against_pymap3d(rng):
    lat0, lon0, h0 = 55.98, 37.18, 200.0
    lat = lat0 + rng.uniform(-0.05, 0.05, 100)
    lon = lon0 + rng.uniform(-0.05, 0.05, 100)
    h = h0 + rng.uniform(-100, 100, 100)
    ned = tf.lla_to_ned(lat * DEG_TO_RAD, lon * DEG_TO_RAD, h, lat0 * DEG_TO_RAD, lon0 * DEG_TO_RAD, h0)
    n, e, d = pymap3d.geodetic2ned(lat, lon, h, lat0, lon0, h0)
    np.testing.assert_allclose(ned, np.stack([n, e, d], -1), atol=ATOL_POS_M)
    lat2, lon2, h2 = tf.ned_to_lla(ned, lat0 * DEG_TO_RAD, lon0 * DEG_TO_RAD, h0)
    np.testing.assert_allclose(lat2, lat * DEG_TO_RAD, atol=1e-14)
    np.testing.assert_allclose(lon2, lon * DEG_TO_RAD, atol=1e-14)
    np.testing.assert_allclose(h2, h, atol=ATOL_POS_M)


def test_R_en_is_ned_basis():
    lat, lon = 0.7, -1.2
    R = tf.R_en(lat, lon)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=ATOL_R)
    # down axis points along minus the ellipsoid normal
    normal = np.array([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)])
    np.testing.assert_allclose(R[:, 2], -normal, atol=ATOL_R)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_rpy_matrix_quaternion_against_scipy(rng):
    rpy = np.stack([rng.uniform(-np.pi, np.pi, 500), rng.uniform(-np.pi / 2, np.pi / 2, 500),
                    rng.uniform(-np.pi, np.pi, 500)], -1)
    R = tf.rpy_to_R(*rpy.T)
    ref = Rotation.from_euler("ZYX", rpy[:, ::-1]).as_matrix()
    np.testing.assert_allclose(R, ref, atol=ATOL_R)
    q = tf.rpy_to_quat(*rpy.T)
    q_ref = Rotation.from_matrix(ref).as_quat(scalar_first=True)
    q_ref = np.where(q_ref[:, :1] < 0, -q_ref, q_ref)
    np.testing.assert_allclose(q, q_ref, atol=1e-12)
    np.testing.assert_allclose(tf.quat_to_R(q), R, atol=ATOL_R)
    np.testing.assert_allclose(tf.R_to_quat(R), q, atol=1e-12)
    roll, pitch, heading = tf.R_to_rpy(R)
    np.testing.assert_allclose(tf.wrap_angle(roll - rpy[:, 0]), 0, atol=1e-9)
    np.testing.assert_allclose(pitch, rpy[:, 1], atol=1e-9)
    np.testing.assert_allclose(tf.wrap_angle(heading - rpy[:, 2]), 0, atol=1e-9)


@pytest.mark.parametrize("heading_deg", [-180.0, -179.999, 179.999, 180.0, 0.0, 359.0])
def test_heading_wraps(heading_deg):
    R = tf.rpy_to_R(0.1, -0.2, heading_deg * DEG_TO_RAD)
    _, _, heading = tf.R_to_rpy(R)
    assert -np.pi <= heading < np.pi
    assert abs(tf.wrap_angle(heading - heading_deg * DEG_TO_RAD)) < 1e-9


@pytest.mark.parametrize("pitch_deg", [90.0, -90.0, 89.99999, -89.99999])
def test_pitch_near_vertical_round_trips_matrix(pitch_deg):
    R = tf.rpy_to_R(0.3, pitch_deg * DEG_TO_RAD, -2.0)
    rpy = tf.R_to_rpy(R)
    np.testing.assert_allclose(tf.rpy_to_R(*rpy), R, atol=1e-6)
    assert abs(rpy[1] - pitch_deg * DEG_TO_RAD) < 1e-6


def test_quaternion_algebra(rng):
    a = Rotation.random(50, random_state=1)
    b = Rotation.random(50, random_state=2)
    qa, qb = a.as_quat(scalar_first=True), b.as_quat(scalar_first=True)
    np.testing.assert_allclose(tf.quat_to_R(tf.quat_multiply(qa, qb)), (a * b).as_matrix(), atol=1e-12)
    rv = rng.normal(size=(50, 3)) * np.array([[1.0], [1e-8], [1e-3], [3.0]] * 12 + [[1.0], [2.0]])
    np.testing.assert_allclose(tf.quat_to_R(tf.rotvec_to_quat(rv)), Rotation.from_rotvec(rv).as_matrix(), atol=1e-12)
    unique = np.linalg.norm(rv, axis=-1) < np.pi  # the rotation vector is unique below pi
    np.testing.assert_allclose(tf.quat_to_rotvec(tf.rotvec_to_quat(rv[unique])), rv[unique], atol=1e-10)
    np.testing.assert_allclose(tf.quat_multiply(qa, tf.quat_conjugate(qa)), np.tile([1, 0, 0, 0], (50, 1)), atol=1e-12)


def test_skew():
    a, b = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.1, -4.0])
    np.testing.assert_allclose(tf.skew(a) @ b, np.cross(a, b))


def test_cross3_is_numpy_cross_bit_for_bit():
    rng = np.random.default_rng(3)
    for _ in range(500):
        scale = 10.0 ** rng.uniform(-6, 6, size=2)
        a, b = rng.normal(size=3) * scale[0], rng.normal(size=3) * scale[1]
        assert np.array_equal(tf.cross3(a, b), np.cross(a, b))
    assert np.array_equal(tf.cross3([1, 0, 0], [0, 1, 0]), [0.0, 0.0, 1.0])  # lists and ints too
