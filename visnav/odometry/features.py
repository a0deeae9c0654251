"""Interest points of one grey image and their association across time.

Two detectors: SIFT (Lowe 2004; points with descriptors, matched across time by
descriptor distance, as in Ahmad et al.'s ROV motion paper) and the project's
adaptive-threshold Harris (`recon.harris`, the cheap option: no descriptors, points
are followed across time by pyramidal Lucas-Kanade tracking instead).
Pixel coordinates are (x right, y down) in px, float32.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Literal

import cv2
import numpy as np

from stereo_rig.core.config import field


@dataclass(frozen=True)
class FeatureConfig:
    """Detector and temporal matching settings."""
    detector: Literal["sift", "harris"] = "sift"
    max_features: int = field(2000, lambda v: v >= 20, "at least 20")
    ratio: float = field(0.8, lambda v: 0 < v <= 1, "in (0, 1]: Lowe's ratio test on descriptor distances")
    track_window_px: int = field(21, lambda v: v >= 5, "at least 5 px (Lucas-Kanade window, Harris mode)")
    track_levels: int = field(3, lambda v: 0 <= v <= 6, "0 to 6 pyramid levels (Harris mode)")
    track_check_px: float = field(0.5, lambda v: v > 0, "positive px: forward-backward tracking tolerance")
    # Local contrast equalisation (CLAHE) before detection: murky, low-contrast underwater images keep
    # their features; matching and tracking still use the images as they are.
    equalize: bool = False
    # SIFT on the image shrunk to at most this width (px), positions returned in full-resolution pixels. SIFT
    # doubles its input first, so KITTI's 1226 px images are detected at 1.2x: 40 % of the CPU time of
    # full-size SIFT and as accurate (finer scales add few stable points); the lower contrast threshold keeps
    # the point count. Smaller images are used as they are.
    sift_max_width_px: int = field(740, lambda v: v >= 64, "at least 64 px")
    sift_contrast: float = field(0.02, lambda v: 0 < v < 1, "in (0, 1): SIFT's contrast threshold")


@dataclass(frozen=True)
class Features:
    """Points `xy` (N x 2 float32, px) of an image, SIFT `descriptors` (N x 128 float32) or None."""
    xy: np.ndarray
    descriptors: np.ndarray | None

    def __len__(self) -> int:
        return len(self.xy)

    def subset(self, keep: np.ndarray) -> "Features":
        """The features selected by the index or mask `keep`."""
        return Features(self.xy[keep], None if self.descriptors is None else self.descriptors[keep])


class Detector:
    """Detects features in grey uint8 images with one configuration. The OpenCV objects are made per call
    (they are cheap), so one Detector serves several threads."""

    def __init__(self, cfg: FeatureConfig = FeatureConfig()):
        self.cfg = cfg

    def __call__(self, gray: np.ndarray) -> Features:
        """All features of an image."""
        xy, features_of = self.detect(gray)
        return features_of(np.arange(len(xy)))

    def detect(self, gray: np.ndarray) -> tuple[np.ndarray, Callable[[np.ndarray], Features]]:
        """Points (N x 2 float32, px) of an image and a function giving the Features of the points selected by
        an index array; SIFT descriptors are computed only for those (the costly half of SIFT)."""
        cfg = self.cfg
        if cfg.equalize:
            gray = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8)).apply(gray)
        if cfg.detector == "harris":
            from recon.harris import HarrisConfig, detect_harris
            n = cfg.max_features
            xy = detect_harris(gray, HarrisConfig(min_points=max(1, n // 2), max_points=n))[:n].astype(np.float32)
            return xy, lambda keep: Features(xy[keep], None)
        scale = min(1.0, cfg.sift_max_width_px / gray.shape[1])
        small = gray if scale == 1 else cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        sift = cv2.SIFT_create(nfeatures=cfg.max_features, contrastThreshold=cfg.sift_contrast)
        keypoints = sift.detect(small, None)
        xy = np.array(cv2.KeyPoint_convert(keypoints), np.float32).reshape(-1, 2)
        if scale != 1:
            xy = (xy + 0.5) / scale - 0.5

        def features_of(keep: np.ndarray) -> Features:
            chosen = [keypoints[i] for i in keep]
            desc = sift.compute(small, chosen)[1] if chosen else None
            return Features(xy[keep], np.zeros((0, 128), np.float32) if desc is None else desc)
        return xy, features_of


def match_descriptors(a: np.ndarray, b: np.ndarray, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib) of mutual nearest neighbours between descriptor sets (N x D float) that pass
    Lowe's ratio test (best distance below `ratio` times the second best)."""
    if len(a) < 2 or len(b) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    a, b = np.asarray(a, np.float32), np.asarray(b, np.float32)
    d2 = a @ b.T                             # squared distances |a|^2 + |b|^2 - 2 a.b, built in place
    d2 *= -2.0
    d2 += (a * a).sum(1)[:, None]
    d2 += (b * b).sum(1)[None, :]
    rows = np.arange(len(a))
    best = np.argmin(d2, axis=1)
    d_best = d2[rows, best]
    mutual = np.argmin(d2, axis=0)[best] == rows
    d2[rows, best] = np.inf                  # the second best: a row minimum again (20x faster than argpartition)
    d_second = d2.min(axis=1)
    keep = mutual & (np.sqrt(np.maximum(d_best, 0)) < ratio * np.sqrt(np.maximum(d_second, 0)))
    return rows[keep].astype(np.int64), best[keep].astype(np.int64)


def track_points(prev: np.ndarray, curr: np.ndarray, xy: np.ndarray, cfg: FeatureConfig,
                 guess: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Positions in `curr` (N x 2 float32) of points `xy` of `prev` by pyramidal Lucas-Kanade, and a mask of
    those that track back to within `track_check_px` of where they started. `guess`: initial positions."""
    if len(xy) == 0:
        return xy.copy(), np.zeros(0, bool)
    win, levels = (cfg.track_window_px, cfg.track_window_px), cfg.track_levels
    p0 = xy.reshape(-1, 1, 2).astype(np.float32)
    flags = 0 if guess is None else cv2.OPTFLOW_USE_INITIAL_FLOW
    init = None if guess is None else guess.reshape(-1, 1, 2).astype(np.float32).copy()
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(prev, curr, p0, init, winSize=win, maxLevel=levels, flags=flags)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(curr, prev, p1, p0.copy(), winSize=win, maxLevel=levels,
                                            flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm((back - p0).reshape(-1, 2), axis=1) < cfg.track_check_px)
    h, w = curr.shape[:2]
    p1 = p1.reshape(-1, 2)
    ok &= (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1)
    return p1, ok
