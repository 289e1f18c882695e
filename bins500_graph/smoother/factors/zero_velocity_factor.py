"""Stationary-alignment factors: zero velocity (ECEF), zero rotation and known position of the IMU.

During the stationary alignment the vehicle is fixed to the Earth: ``v_e = 0`` (a prior on the
velocity key) and, where the alignment point is known, ``p = p_known`` (a prior on the position of
the pose, gtsam's ``GPSFactor``: residual ``p - p_known`` in ECEF, Jacobian ``[0, R]``).  Both are
built-in C++ factors (fast); the residual definitions are eqs. Z1-Z2 of ``docs/smoother.md``.
The attitude of a vehicle standing still does not change relative to the Earth either: a zero-rotation
factor between consecutive standstill keyframes (``R_eb,i^T R_eb,j = I``; the paper's Earth-rate
observation (1) in graph form) makes the gyro signal at rest measure the Earth rate, so the vertical gyro
bias is observed during the alignment (with the IMU factors' rotating-frame transition; without it yaw
and the vertical bias are one unobservable direction at rest).

References
----------
Groves, P. D. (2013), section 15.3 (zero-velocity and stationary updates).
"""

from __future__ import annotations

import numpy as np

import gtsam


def make_zero_velocity_factor(vel_key: int, sd_mps: float) -> gtsam.NonlinearFactor:
    """``v_e = 0`` with isotropic 1-sigma ``sd_mps`` [m/s]."""
    return gtsam.PriorFactorVector(int(vel_key), np.zeros(3),
                                   gtsam.noiseModel.Isotropic.Sigma(3, float(sd_mps)))


def make_known_position_factor(pose_key: int, pos_e: np.ndarray, sd_m: float) -> gtsam.NonlinearFactor:
    """IMU position ``p = pos_e`` (ECEF [m]) with isotropic 1-sigma ``sd_m`` [m]."""
    return gtsam.GPSFactor(int(pose_key), np.asarray(pos_e, float),
                           gtsam.noiseModel.Isotropic.Sigma(3, float(sd_m)))


def make_zero_rotation_factor(pose_key_i: int, pose_key_j: int, sd_rad: float,
                              translation_sd_m: float = 1.0e3) -> gtsam.NonlinearFactor:
    """``R_eb,i = R_eb,j`` between two standstill keyframes with 1-sigma ``sd_rad`` per axis.

    A ``BetweenFactorPose3`` with the identity as measurement; the translation part is loose
    (``translation_sd_m``): position is the zero-velocity and known-position factors' business.
    """
    sigmas = np.r_[np.full(3, float(sd_rad)), np.full(3, float(translation_sd_m))]  # Pose3 tangent [rot; trans]
    return gtsam.BetweenFactorPose3(int(pose_key_i), int(pose_key_j), gtsam.Pose3(),
                                    gtsam.noiseModel.Diagonal.Sigmas(sigmas))
