"""Land-vehicle factors: the non-holonomic constraint and the odometer, on (pose, velocity) in ECEF.

The velocity of the vehicle's reference point in vehicle axes (``docs/land-vehicle-aiding.md``)::

    w_v = M(m) (R_eb^T v_e + omega_eb_b x l_ref)        M(m) = Exp([0, m_pitch, m_yaw]) R_vb

(``R_vb`` the recorded IMU-to-vehicle rotation, ``m`` the residual mounting pitch and heading, a
2-vector variable of the drive when it is estimated, else zero; ``omega_eb_b`` the body rate relative to
the Earth at the keyframe, held fixed; ``l_ref`` the reference point from the IMU origin, IMU axes).

Non-holonomic constraint: ``r = [w_v,y, w_v,z]`` (2,) [m/s], zero for a car that neither slips sideways
nor leaves the road.  Odometer: ``r = (1 + s) w_v,x - speed_measured`` (1,) [m/s] with the odometer
scale-factor error ``s`` (a 1-vector variable of the drive, or zero).

Jacobians (gtsam's Pose3 tangent ``[rot, trans]``, ``R -> R Exp(d)``): pose ``[M [R^T v]x, 0]``, velocity
``M R^T``, the rows of the residual; the mounting columns by central differences of ``M(m)`` (two angles,
exact to rounding); the scale column ``w_v,x``.

References
----------
Dissanayake, G. et al. (2001), IEEE Trans. Robotics and Automation 17(5) (vehicle-model constraints).
Groves, P. D. (2013), sections 6.3 and 15.3 (odometers, non-holonomic constraints).
"""

from __future__ import annotations

import numpy as np

import gtsam

from bins500_graph.base.transform import cross3, skew

MOUNT_EPS_RAD = 1e-6  # central-difference step of the mounting columns [rad]


def mounted(R_vb: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``Exp([0, m_pitch, m_yaw]) R_vb`` (3, 3)."""
    return gtsam.Rot3.Expmap(np.array([0.0, float(m[0]), float(m[1])])).matrix() @ R_vb


def make_land_velocity_factor(kind: str, pose_key: int, vel_key: int, R_vb: np.ndarray, lever_ref_b: np.ndarray,
                              omega_eb_b: np.ndarray, noise: gtsam.noiseModel.Base, *, speed_mps: float = 0.0,
                              mount_key: int | None = None, scale_key: int | None = None) -> gtsam.CustomFactor:
    """A non-holonomic (``kind="nhc"``, 2 rows) or odometer (``kind="odometer"``, 1 row) factor.

    Parameters
    ----------
    kind : "nhc" or "odometer"
    pose_key, vel_key : int  the keyframe's Pose3 (R_eb, p_e) and ECEF velocity keys
    R_vb : (3, 3) ndarray  recorded IMU-to-vehicle rotation
    lever_ref_b : (3,) ndarray [m]  the vehicle reference point from the IMU origin, IMU axes
    omega_eb_b : (3,) ndarray [rad/s]  body rate relative to the Earth at the keyframe
    noise : gtsam noise model of dimension 2 (nhc) or 1 (odometer)
    speed_mps : float  the measured wheel speed (odometer)
    mount_key : int, optional  the residual mounting [pitch, yaw] variable (2-vector) [rad]
    scale_key : int, optional  the odometer scale-factor error variable (1-vector), odometer only
    """
    if kind not in ("nhc", "odometer"):
        raise ValueError(f"unknown land factor kind {kind!r}")
    rows = [1, 2] if kind == "nhc" else [0]
    R_vb = np.asarray(R_vb, float)
    rot_lever = cross3(omega_eb_b, lever_ref_b)
    keys = [int(pose_key), int(vel_key)]
    if mount_key is not None:
        keys.append(int(mount_key))
    if scale_key is not None and kind == "odometer":
        keys.append(int(scale_key))
    use_scale = kind == "odometer" and scale_key is not None
    speed = float(speed_mps)

    def error_func(this: gtsam.CustomFactor, v: gtsam.Values, H):
        R = v.atPose3(pose_key).rotation().matrix()
        vel = v.atVector(vel_key)
        m = v.atVector(mount_key) if mount_key is not None else np.zeros(2)
        s = float(v.atVector(scale_key)[0]) if use_scale else 0.0
        M = mounted(R_vb, m)
        u_vel = R.T @ vel
        u = u_vel + rot_lever
        w = (M @ u)[rows]
        gain = 1.0 + s if kind == "odometer" else 1.0
        err = gain * w - (speed if kind == "odometer" else 0.0)
        if H is not None:
            J_pose = np.zeros((len(rows), 6))
            J_pose[:, 0:3] = gain * (M @ skew(u_vel))[rows]
            H[0] = J_pose
            H[1] = gain * (M @ R.T)[rows]
            j = 2
            if mount_key is not None:
                J_m = np.zeros((len(rows), 2))
                for c in range(2):
                    d = np.zeros(2)
                    d[c] = MOUNT_EPS_RAD
                    J_m[:, c] = gain * ((mounted(R_vb, m + d) @ u)[rows] - (mounted(R_vb, m - d) @ u)[rows]) \
                        / (2.0 * MOUNT_EPS_RAD)
                H[j] = J_m
                j += 1
            if use_scale:
                H[j] = w.reshape(1, 1)
        return err

    return gtsam.CustomFactor(noise, keys, error_func)
