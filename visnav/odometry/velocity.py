"""Velocities from frame-to-frame motions, for INS aiding (their rows: stereo_rig.dive.velocities).

A motion T_p_c over dt seconds gives the mean linear velocity t / dt (m/s) and angular
velocity rotvec(R) / dt (rad/s), both in the camera frame of the earlier frame p
(x right, y down, z forward). Their covariance is the motion's covariance / dt^2; VEL.csv
carries its diagonal (variances, (m/s)^2 and (rad/s)^2). Invalid rows carry NaN
velocities and variances, never zeros.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def twist(T_p_c: np.ndarray, dt_s: float) -> np.ndarray:
    """(vx, vy, vz, wx, wy, wz) of a motion over dt_s seconds, in the earlier camera frame."""
    w = Rotation.from_matrix(T_p_c[:3, :3]).as_rotvec()
    return np.concatenate([T_p_c[:3, 3], w]) / dt_s


def motion_of(velocity: np.ndarray, dt_s: float) -> np.ndarray:
    """The 4x4 motion T_p_c that `velocity` (vx..wz) held for dt_s seconds gives (inverse of `twist`)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(velocity[3:] * dt_s).as_matrix()
    T[:3, 3] = velocity[:3] * dt_s
    return T
