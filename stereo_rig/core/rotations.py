"""Small rotation helpers shared by the odometry, the navigation filter, dive mounts and the simulator (numpy only)."""
from __future__ import annotations

import numpy as np


def skew(v) -> np.ndarray:
    """Cross-product matrices [v x]: (..., 3, 3) for vectors (..., 3)."""
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    return S - np.swapaxes(S, -1, -2)


def euler_matrix(rpy_rad: np.ndarray) -> np.ndarray:
    """(N,3,3) R = Rz(yaw) Ry(pitch) Rx(roll) for (N,3) roll, pitch, yaw in radians."""
    r, p, y = np.moveaxis(np.atleast_2d(rpy_rad), -1, 0)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack([np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
                     np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
                     np.stack([-sp, cp * sr, cp * cr], -1)], -2)
