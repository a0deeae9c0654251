"""Small rotation helpers shared by the odometry and the navigation filter (numpy only)."""
from __future__ import annotations

import numpy as np


def skew(v) -> np.ndarray:
    """Cross-product matrices [v x]: (..., 3, 3) for vectors (..., 3)."""
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    return S - np.swapaxes(S, -1, -2)
