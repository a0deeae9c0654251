"""Trajectory error metrics (pure maths on pose arrays; files are read by `stereo_rig.core.trajectory`).

Both trajectories are N x 4 x 4 poses T_world_frame of the same instants. Before
comparing, they are expressed relative to their first pose ('first': what odometry
drift means) or the estimate is aligned to the reference by the least-squares rigid
motion of the positions ('se3', Arun/Umeyama without scale).
- ATE: RMS of the position differences after alignment (m).
- RPE over `delta` frames: RMS of the translation (m) and rotation (deg) errors of the
  relative motions T_i^-1 T_{i+delta} (Sturm et al. 2012, as in TUM RGB-D and evo).
- End-point drift: |p_end - p_ref_end| as a percent of the reference path length, and
  the angle of R_end^T R_ref_end per metre of path (deg/m) -- the figures the KITTI
  snippets are judged by.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from stereo_rig.core.errors import VisnavError
from visnav.odometry.rigid import arun


class MetricsError(VisnavError):
    """Trajectories that cannot be compared (different lengths, too short)."""


@dataclass(frozen=True)
class TrajectoryErrors:
    """The figures of one comparison (units in the names)."""
    poses: int
    path_length_m: float
    ate_rmse_m: float
    ate_max_m: float
    rpe_delta_frames: int
    rpe_trans_rmse_m: float
    rpe_rot_rmse_deg: float
    end_error_m: float
    end_error_percent: float
    end_rotation_deg: float
    rotation_drift_deg_per_m: float
    alignment: str

    def as_dict(self) -> dict:
        return asdict(self)


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Angle (deg) of rotation matrices (..., 3, 3)."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def relative_to_first(poses: np.ndarray) -> np.ndarray:
    """Poses expressed in the frame of the first one (the first becomes the identity)."""
    return np.linalg.inv(poses[0]) @ poses


def align_se3(est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """`est` moved by the rigid motion that best fits its positions onto `ref`'s (least squares)."""
    R, t = arun(est[:, :3, 3], ref[:, :3, 3])
    A = np.eye(4)
    A[:3, :3], A[:3, 3] = R, t
    return A @ est


def path_length_m(poses: np.ndarray) -> float:
    """Length of the polyline through the positions (m)."""
    return float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())


def compare(est: np.ndarray, ref: np.ndarray, alignment: str = "first", delta: int = 1) -> TrajectoryErrors:
    """All figures of `est` against `ref` (N x 4 x 4 each, same instants)."""
    est, ref = np.asarray(est, float), np.asarray(ref, float)
    if est.shape != ref.shape or est.ndim != 3 or est.shape[1:] != (4, 4):
        raise MetricsError(f"trajectories differ in shape: {est.shape} against {ref.shape} (need N x 4 x 4 each)")
    if len(est) < 2:
        raise MetricsError(f"need at least 2 poses to compare, got {len(est)}")
    if alignment not in ("first", "se3"):
        raise MetricsError(f"unknown alignment {alignment!r} (first or se3)")
    est, ref = relative_to_first(est), relative_to_first(ref)
    if alignment == "se3":
        est = align_se3(est, ref)
    d = np.linalg.norm(est[:, :3, 3] - ref[:, :3, 3], axis=1)
    delta = int(min(max(delta, 1), len(est) - 1))
    rel_e = np.linalg.inv(est[:-delta]) @ est[delta:]
    rel_r = np.linalg.inv(ref[:-delta]) @ ref[delta:]
    err = np.linalg.inv(rel_r) @ rel_e
    length = path_length_m(ref)
    end_rot = float(rotation_angle_deg(est[-1, :3, :3].T @ ref[-1, :3, :3]))
    per_m = (lambda v: float(v / length)) if length > 0 else (lambda v: float("nan"))
    return TrajectoryErrors(
        poses=len(est), path_length_m=length,
        ate_rmse_m=float(np.sqrt(np.mean(d ** 2))), ate_max_m=float(d.max()),
        rpe_delta_frames=delta,
        rpe_trans_rmse_m=float(np.sqrt(np.mean(np.sum(err[:, :3, 3] ** 2, axis=1)))),
        rpe_rot_rmse_deg=float(np.sqrt(np.mean(rotation_angle_deg(err[:, :3, :3]) ** 2))),
        end_error_m=float(d[-1]), end_error_percent=100.0 * per_m(d[-1]),
        end_rotation_deg=end_rot, rotation_drift_deg_per_m=per_m(end_rot), alignment=alignment)
