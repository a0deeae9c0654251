"""Sparse stereo matching of left-image points on the rows of a rectified pair.

Each point is searched along its own row of the right image over the disparity
range by ZNCC (`recon.correlation`); the best disparity must be distinct (its cost
1 - NCC below `ratio` times that of the best disparity more than 1 px away) and
correlate well. A parabola through the neighbouring scores gives the sub-pixel
disparity, which one level of Lucas-Kanade on the rectified images then refines
(removing the parabola's pull towards integers).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba as nb
import numpy as np

from recon.correlation import WindowStats, zncc
from stereo_rig.core.config import field


@dataclass(frozen=True)
class StereoMatchConfig:
    """Row search settings; max_disparity_px 0 means a fifth of the image width."""
    radius_px: int = field(3, lambda v: 1 <= v <= 10, "1 to 10 px (window half-size)")
    min_disparity_px: float = field(0.5, lambda v: v >= 0, "non-negative px")
    max_disparity_px: int = field(0, lambda v: v >= 0, "non-negative px (0: width / 5)")
    min_ncc: float = field(0.8, lambda v: -1 < v < 1, "in (-1, 1)")
    ratio: float = field(0.9, lambda v: 0 < v <= 1, "in (0, 1]")
    max_row_offset_px: float = field(1.0, lambda v: v > 0, "positive px (rectification tolerance)")


@nb.njit(cache=True, parallel=True, nogil=True)
def _row_search(A, mA, nA, B, mB, nB, r, xs, ys, d_max, ratio, min_ncc):
    """Sub-pixel disparity (NaN when not distinct or not good enough) of integer points (xs, ys)."""
    n, w = xs.shape[0], A.shape[1]
    out = np.full(n, np.nan)
    for k in nb.prange(n):
        x, y = xs[k], ys[k]
        hi = min(d_max, x - r)
        if hi < 1:
            continue
        scores = np.empty(hi + 1)
        for d in range(hi + 1):
            scores[d] = zncc(A, mA, nA, B, mB, nB, y, x, x - d, r)
        best = int(np.argmax(scores))
        second = -1.0
        for d in range(hi + 1):
            if abs(d - best) > 1 and scores[d] > second:
                second = scores[d]
        s = scores[best]
        if s < min_ncc or (1.0 - s) > ratio * (1.0 - second):
            continue
        if best == 0 or best == hi:
            continue
        a, b, c = scores[best - 1], s, scores[best + 1]
        den = a - 2 * b + c
        out[k] = best + (0.5 * (a - c) / den if den < 0 else 0.0)
    return out


def match_rows(left: np.ndarray, right: np.ndarray, xy: np.ndarray, cfg: StereoMatchConfig = StereoMatchConfig(),
               stats: tuple[WindowStats, WindowStats] | None = None) -> np.ndarray:
    """Disparity x_left - x_right (px, float64, NaN where unmatched) of points `xy` (N x 2) of the left
    rectified image. `stats`: the WindowStats of (left, right) for radius_px when already computed."""
    h, w = left.shape[:2]
    r = cfg.radius_px
    d_max = cfg.max_disparity_px or w // 5
    disp = np.full(len(xy), np.nan)
    xi, yi = np.rint(xy[:, 0]).astype(np.int64), np.rint(xy[:, 1]).astype(np.int64)
    inside = (xi >= r) & (xi < w - r) & (yi >= r) & (yi < h - r)
    if not inside.any():
        return disp
    sl, sr = stats or (WindowStats.of(left, r), WindowStats.of(right, r))
    coarse = _row_search(sl.image, sl.mean, sl.norm, sr.image, sr.mean, sr.norm, r, xi[inside], yi[inside],
                         int(d_max), cfg.ratio, cfg.min_ncc)
    disp[inside] = coarse       # found at the rounded position; the disparity holds locally for the sub-pixel one
    return _refine(left, right, xy, disp, cfg)


def _refine(left, right, xy, disp, cfg: StereoMatchConfig) -> np.ndarray:
    """Disparities refined by single-level Lucas-Kanade from their row-search value; NaN when it drifts."""
    ok = np.flatnonzero(np.isfinite(disp))
    if len(ok) == 0:
        return disp
    p0 = xy[ok].reshape(-1, 1, 2).astype(np.float32)
    guess = p0.copy()
    guess[:, 0, 0] -= disp[ok].astype(np.float32)
    size = 2 * cfg.radius_px + 5
    p1, st, _ = cv2.calcOpticalFlowPyrLK(left, right, p0, guess, winSize=(size, size), maxLevel=0,
                                         flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
                                         criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.01))
    p1 = p1.reshape(-1, 2)
    shift = p1[:, 0] - guess[:, 0, 0]
    good = (st.ravel() == 1) & (np.abs(shift) < 1.0) & (np.abs(p1[:, 1] - xy[ok, 1]) < cfg.max_row_offset_px)
    refined = xy[ok, 0] - p1[:, 0]
    out = np.full_like(disp, np.nan)
    keep = good & (refined >= cfg.min_disparity_px)
    out[ok[keep]] = refined[keep]
    return out
