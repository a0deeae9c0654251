"""Outlier removal by local flow statistics.

A match is a vector from its left point to its right point. A vector that departs
from the median of its k nearest neighbours' vectors by more than a tolerance is
unlikely to be right (shallow-water rig paper, outlier suppression step).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from stereo_rig.core.config import field, positive


@dataclass(frozen=True)
class FlowFilterConfig:
    """Neighbourhood size and tolerance (px) of the local flow test."""
    neighbours: int = field(8, lambda v: v >= 2, "at least 2")
    tolerance_px: float = field(2.0, positive)
    max_distance_px: float = field(40.0, positive)


def flow_inliers(xy: np.ndarray, flow: np.ndarray, cfg: FlowFilterConfig = FlowFilterConfig()) -> np.ndarray:
    """Boolean mask of matches consistent with their neighbours.

    xy: N x 2 positions (px); flow: N x D vectors (px), for stereo D = 1 (-disparity).
    A match with fewer than half its neighbours within `max_distance_px` cannot be
    judged and is dropped.
    """
    n = len(xy)
    if n == 0:
        return np.ones(0, bool)
    flow = np.asarray(flow, np.float64).reshape(n, -1)
    dist, idx = cKDTree(xy).query(xy, k=cfg.neighbours + 1, distance_upper_bound=cfg.max_distance_px)
    dist, idx = dist[:, 1:], idx[:, 1:]
    near = np.isfinite(dist)
    enough = near.sum(1) >= cfg.neighbours // 2
    neighbour_flow = np.where(near[enough][..., None], flow[np.minimum(idx[enough], n - 1)], np.nan)
    keep = np.zeros(n, bool)
    keep[enough] = np.linalg.norm(flow[enough] - np.nanmedian(neighbour_flow, axis=1), axis=1) <= cfg.tolerance_px
    return keep
