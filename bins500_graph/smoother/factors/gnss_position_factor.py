"""GNSS antenna position factor on a pose (ECEF), with the lever arm.

Residual (``docs/smoother.md`` eq. G1)::

    r = p + R_eb l_b - p_ant,measured        (3,) [m], ECEF

Jacobian w.r.t. the pose tangent ``[phi, dp]`` (GTSAM: ``R Exp(phi)``, ``p + R dp``):
``[-R [l]x, R]``.  With a zero lever arm this is gtsam's ``GPSFactor``.

References
----------
Groves, P. D. (2013), section 14.2.3 (loosely coupled position measurement, lever arm eq. 14.101).
"""

from __future__ import annotations

import numpy as np

import gtsam


def make_gnss_position_factor(pose_key: int, pos_ant_e: np.ndarray, lever_b: np.ndarray,
                              noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """Factor tying ``pose_key`` to a measured antenna position.

    Parameters
    ----------
    pos_ant_e : (3,) ndarray  [m] measured antenna position, ECEF
    lever_b : (3,) ndarray  [m] antenna relative to the IMU origin, body axes
    noise : gtsam noise model of dimension 3 (ECEF), optionally robust
    """
    meas = np.array(pos_ant_e, dtype=float)
    lever = np.array(lever_b, dtype=float)
    lever_x = np.array([[0.0, -lever[2], lever[1]], [lever[2], 0.0, -lever[0]],
                        [-lever[1], lever[0], 0.0]])

    def error_func(this: gtsam.CustomFactor, v: gtsam.Values, H):
        pose = v.atPose3(pose_key)
        R = pose.rotation().matrix()
        err = pose.translation() + R @ lever - meas
        if H is not None:
            J = np.empty((3, 6))
            J[:, 0:3] = -R @ lever_x
            J[:, 3:6] = R
            H[0] = J
        return err

    return gtsam.CustomFactor(noise, [int(pose_key)], error_func)
