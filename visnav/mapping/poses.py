"""Camera poses of the stereo pairs from a body trajectory, and a trajectory corrected by refined poses.

Frames: world = the dive's local NED; body FRD; the camera is the rectified left camera (x right, y down,
z forward), mounted at T_body_left (dive.toml [sensors.stereo]) and turned by the rectification R1
(X_rect = R1 X_left). T_a_b takes points from frame b to frame a.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from stereo_rig.core.trajectory import Trajectory


def T_body_rectified(T_body_left: np.ndarray, R1: np.ndarray) -> np.ndarray:
    """Pose of the rectified left camera in the body frame."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R1, float).T
    return np.asarray(T_body_left, float) @ T


def covered(traj: Trajectory, t_s: float) -> bool:
    """True when `t_s` lies within the trajectory's span."""
    return len(traj) >= 2 and traj.t_s[0] <= t_s <= traj.t_s[-1]


def camera_pose(traj: Trajectory, t_s: float, T_body_cam: np.ndarray) -> np.ndarray:
    """T_world_cam at `t_s` (inside the trajectory's span)."""
    return traj.at(t_s).poses()[0] @ T_body_cam


def corrected_trajectory(traj: Trajectory, t_s: np.ndarray, before: np.ndarray, after: np.ndarray) -> Trajectory:
    """`traj` moved by the corrections C_k = after_k before_k^-1 (world frame) found at times t_s (N,): each
    pose of `traj` gets the correction interpolated at its time (linear in translation, slerp in rotation),
    held at the first and last correction outside their span."""
    if len(t_s) == 0:
        return traj
    C = np.einsum("nij,njk->nik", after, np.linalg.inv(before))
    t = np.clip(traj.t_s, t_s[0], t_s[-1])
    if len(t_s) == 1:
        Ct = np.repeat(C, len(t), axis=0)
    else:
        Ct = np.tile(np.eye(4), (len(t), 1, 1))
        Ct[:, :3, :3] = Slerp(t_s, Rotation.from_matrix(C[:, :3, :3]))(t).as_matrix()
        Ct[:, :3, 3] = np.stack([np.interp(t, t_s, C[:, k, 3]) for k in range(3)], axis=1)
    return Trajectory.from_poses(traj.t_s, np.einsum("nij,njk->nik", Ct, traj.poses()))
