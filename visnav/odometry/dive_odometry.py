"""Stereo visual odometry of a dive folder, as a library function, and the body trajectory it implies.

Frames: the odometry's poses are the rectified left camera's, camera-to-world with frame 0 the identity
(x right, y down, z forward); the body trajectory is body FRD in a local NED whose origin is the body at the
first pair, level, heading north (the only start that vision alone can give).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from visnav.odometry.pipeline import OdometryResult, run_odometry
from stereo_rig.core.trajectory import Trajectory


@dataclass(frozen=True)
class DiveOdometry:
    """The odometry of a dive's pairs: the chain's result and each pair's time (s, dive clock)."""
    result: OdometryResult
    t_s: np.ndarray


def dive_odometry(folder: str | Path, report: Callable[[str], None] = lambda s: None,
                  progress: Callable[[int], None] = lambda i: None) -> DiveOdometry:
    """Stereo visual odometry (SIFT) over every pair of the dive folder's stereo/ (docs/odometry.md)."""
    from visnav.odometry.stereo import open_stereo

    n, t_s, prepare, measure = open_stereo(Path(folder), "dive")
    return DiveOdometry(run_odometry(n, t_s, prepare, measure, report=report, progress=progress),
                        np.asarray(t_s, float))


BODY_TUM_SOURCE = ("visnav odometry: body FRD pose from stereo visual odometry alone, in a world frame where the "
                   "body starts at the origin, level, heading north (x north, y east, z down, m)")


def body_trajectory(odometry: DiveOdometry, T_body_cam: np.ndarray) -> Trajectory:
    """Body poses T_world_body = T_body_cam P_k T_body_cam^-1 from the camera poses P_k, the camera mounted at
    T_body_cam (rectified left camera in the body frame)."""
    body = np.einsum("ij,njk,kl->nil", T_body_cam, odometry.result.poses, np.linalg.inv(T_body_cam))
    return Trajectory.from_poses(odometry.t_s, body)
