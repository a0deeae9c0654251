"""Outlier removal by local flow statistics.

A match is a vector from its left point to its right point. A vector that departs
from the median of its k nearest neighbours' vectors by more than a tolerance is
unlikely to be right (shallow-water rig paper, outlier suppression step).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from stereo_rig.config import field


@dataclass(frozen=True)
class FlowFilterConfig:
    """Neighbourhood size and tolerance (px) of the local flow test."""
    neighbours: int = field(8, lambda v: v >= 2, "at least 2")
    tolerance_px: float = field(2.0, lambda v: v > 0, "positive")
    max_distance_px: float = field(40.0, lambda v: v > 0, "positive")


def flow_inliers(xy: np.ndarray, flow: np.ndarray, cfg: FlowFilterConfig = FlowFilterConfig()) -> np.ndarray:
    """Boolean mask of matches consistent with their neighbours.

    xy: N x 2 positions (px); flow: N x D vectors (px), for stereo D = 1 (-disparity).
    Matches with no neighbour within `max_distance_px` cannot be judged and are kept
    only if at least half their neighbours are in reach.
    """
    n = len(xy)
    if n <= cfg.neighbours:
        return np.ones(n, bool)
    flow = np.asarray(flow, np.float64).reshape(n, -1)
    dist, idx = cKDTree(xy).query(xy, k=cfg.neighbours + 1, distance_upper_bound=cfg.max_distance_px)
    dist, idx = dist[:, 1:], idx[:, 1:]
    near = np.isfinite(dist)
    neighbour_flow = np.where(near[..., None], flow[np.minimum(idx, n - 1)], np.nan)
    median = np.nanmedian(neighbour_flow, axis=1) if near.any() else np.full_like(flow, np.nan)
    deviation = np.linalg.norm(flow - median, axis=1)
    enough = near.sum(1) >= cfg.neighbours // 2
    return enough & (deviation <= cfg.tolerance_px)
