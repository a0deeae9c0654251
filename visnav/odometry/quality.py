"""Quality score in [0, 1] of a frame-to-frame motion, for gating and weighting it in the navigation filter.

The product of five factors, each 1 when that aspect is good, falling towards 0 as it degrades (turbidity,
blur, darkness, a featureless or repetitive scene): the inlier count (saturating at `good_inliers`), the
inlier ratio of the candidate matches, the spread of the inliers over the image (occupied cells of a 4 x 4
grid, saturating at half of them), the spread in depth (inliers near enough to fix the translation,
saturating at `good_inliers` / 3; stereo only) and the reprojection residual (RMS at most `residual_px`
gives 1, more lowers it in proportion).
"""
from __future__ import annotations

import numpy as np

GRID = 4


def image_spread(xy: np.ndarray, shape: tuple[int, ...]) -> float:
    """Fraction of the cells of a GRID x GRID grid over an image of `shape` (rows, cols) holding a point
    of `xy` (N x 2 px), saturating at half the cells."""
    h, w = shape[:2]
    cx = np.clip((xy[:, 0] * GRID / w).astype(int), 0, GRID - 1)
    cy = np.clip((xy[:, 1] * GRID / h).astype(int), 0, GRID - 1)
    return min(1.0, len(np.unique(cy * GRID + cx)) / (GRID * GRID / 2))


def quality_score(inliers: int, matches: int, xy: np.ndarray, shape: tuple[int, ...], rms_px: float,
                  good_inliers: int, residual_px: float, near: int | None = None) -> float:
    """Score of a motion from `inliers` of `matches` candidates, the inliers' image positions `xy` (px) in an
    image of `shape`, their reprojection RMS (px) and, for stereo, the number `near` of near inliers."""
    if inliers == 0 or matches == 0 or not np.isfinite(rms_px):
        return 0.0
    score = min(1.0, inliers / good_inliers) * inliers / matches * image_spread(xy, shape)
    if near is not None:
        score *= min(1.0, 3.0 * near / good_inliers)
    return float(score * min(1.0, residual_px / max(rms_px, 1e-9)))
