"""GNSS antenna velocity factor on (pose, velocity) in ECEF, with the lever arm.

Residual (``docs/smoother.md`` eq. G2)::

    r = v + R_eb (omega_eb_b x l_b) - v_ant,measured        (3,) [m/s], ECEF

``omega_eb_b`` (the body rate relative to the Earth, from the increments around the epoch minus
the Earth rate) is held fixed.  Jacobians: pose ``[-R [omega x l]x, 0]``, velocity ``I``.

References
----------
Groves, P. D. (2013), section 14.2.3 (loosely coupled velocity measurement, eq. 14.102).
"""

from __future__ import annotations

import numpy as np

import gtsam

from bins500_graph.base.transform import cross3


def make_gnss_velocity_factor(pose_key: int, vel_key: int, vel_ant_e: np.ndarray,
                              lever_b: np.ndarray, omega_eb_b: np.ndarray,
                              noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """Factor tying ``(pose_key, vel_key)`` to a measured antenna velocity.

    Parameters
    ----------
    vel_ant_e : (3,) ndarray  [m/s] measured antenna velocity, ECEF
    lever_b : (3,) ndarray  [m] antenna relative to the IMU origin, body axes
    omega_eb_b : (3,) ndarray  [rad/s] body rate relative to the Earth at the epoch, body axes
    noise : gtsam noise model of dimension 3
    """
    meas = np.array(vel_ant_e, dtype=float)
    a = cross3(omega_eb_b, lever_b)
    a_x = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    eye3 = np.eye(3)

    def error_func(this: gtsam.CustomFactor, v: gtsam.Values, H):
        R = v.atPose3(pose_key).rotation().matrix()
        err = v.atVector(vel_key) + R @ a - meas
        if H is not None:
            J = np.zeros((3, 6))
            J[:, 0:3] = -R @ a_x
            H[0] = J
            H[1] = eye3.copy()
        return err

    return gtsam.CustomFactor(noise, [int(pose_key), int(vel_key)], error_func)
