"""Stationary-alignment factors: zero velocity (ECEF) and known position of the IMU.

During the stationary alignment the vehicle is fixed to the Earth: ``v_e = 0`` (a prior on the
velocity key) and, where the alignment point is known, ``p = p_known`` (a prior on the position of
the pose, gtsam's ``GPSFactor``: residual ``p - p_known`` in ECEF, Jacobian ``[0, R]``).  Both are
built-in C++ factors (fast); the residual definitions are eqs. Z1-Z2 of ``docs/smoother.md``.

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
