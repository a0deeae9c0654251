"""Velocities from frame-to-frame motions, for INS aiding, and their CSV rows.

A motion T_p_c over dt seconds gives the mean linear velocity t / dt (m/s) and angular
velocity rotvec(R) / dt (rad/s), both in the camera frame of the earlier frame p
(x right, y down, z forward). Their covariance is the motion's covariance / dt^2; the
CSV carries its diagonal (variances, (m/s)^2 and (rad/s)^2). Invalid rows carry NaN
velocities and variances, never zeros.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

COLUMNS = ("t_s", "vx", "vy", "vz", "wx", "wy", "wz",
           "var_vx", "var_vy", "var_vz", "var_wx", "var_wy", "var_wz",
           "inliers", "valid", "quality", "pose_source", "note")


@dataclass(frozen=True)
class VelocityRow:
    """One frame pair: time (s, midpoint of the pair), velocity (6,: v m/s then w rad/s, camera frame),
    variances (6,), inlier count, validity, quality in [0, 1], how the later pose was obtained
    ('measured' or 'constant_velocity') and a note (why a row is invalid)."""
    t_s: float
    velocity: np.ndarray
    variance: np.ndarray
    inliers: int
    valid: bool
    quality: float
    pose_source: str
    note: str = ""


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


def write_velocities(path, rows: list[VelocityRow]) -> None:
    """Write `rows` as CSV with the header COLUMNS (NaN written as 'nan')."""
    with open(path, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(COLUMNS)
        for r in rows:
            values = [f"{r.t_s:.6f}"] + [_num(v) for v in r.velocity] + [_num(v) for v in r.variance]
            out.writerow(values + [r.inliers, int(r.valid), f"{r.quality:.3f}", r.pose_source, r.note])


def _num(v: float) -> str:
    return "nan" if not math.isfinite(v) else f"{v:.6g}"
