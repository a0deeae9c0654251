"""Harris interest points with an adaptive threshold.

Instead of a fixed response threshold, the threshold is searched (bisection on a
log scale) until the number of local maxima above it falls in a configured
interval, as in the shallow-water rig paper (Harris detector with its threshold
adapted to the shooting conditions). A floor relative to the image's grey-level
range stops the search from promoting noise: open water and dark, flat areas
keep few or no points, which is intended.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from stereo_rig.core.config import field, non_negative


@dataclass(frozen=True)
class HarrisConfig:
    """Harris detector settings; counts are per image."""
    min_points: int = field(1500, lambda v: v > 0, "must be positive")
    max_points: int = field(6000, lambda v: v > 0, "must be positive")
    block_size: int = field(3, lambda v: v >= 2, "at least 2 px")
    aperture: int = field(3, lambda v: v in (1, 3, 5, 7), "1, 3, 5 or 7")
    k: float = field(0.04, lambda v: 0 < v < 0.25, "between 0 and 0.25")
    # Response floor as a share of (grey-level range)^4; below it a corner is noise.
    noise_floor: float = field(1e-7, non_negative)
    border_px: int = field(4, non_negative)
    # The interval applies to the whole image, split evenly over tiles x tiles cells, each
    # with its own threshold, so weakly lit parts of the scene keep their share of points.
    tiles: int = field(4, lambda v: v >= 1, "at least 1")

    def validate(self, where: str) -> None:
        from stereo_rig.core.config import ConfigError
        if self.min_points > self.max_points:
            raise ConfigError(f"{where}: min_points {self.min_points} exceeds max_points {self.max_points}")


def harris_response(gray: np.ndarray, cfg: HarrisConfig) -> np.ndarray:
    """Harris corner response (float32, same shape) of a grey image of any depth."""
    return cv2.cornerHarris(np.float32(gray), cfg.block_size, cfg.aperture, cfg.k)


def local_maxima(response: np.ndarray, border_px: int) -> tuple[np.ndarray, np.ndarray]:
    """(xy int32 N x 2, response N) of the strict 3x3 local maxima away from the border."""
    peak = response >= cv2.dilate(response, np.ones((3, 3), np.uint8))
    peak &= response > 0
    if border_px:
        peak[:border_px] = peak[-border_px:] = False
        peak[:, :border_px] = peak[:, -border_px:] = False
    ys, xs = np.nonzero(peak)
    return np.stack([xs, ys], 1).astype(np.int32), response[ys, xs]


def adaptive_threshold(values: np.ndarray, lo: int, hi: int, floor: float, iterations: int = 40) -> float:
    """Threshold t >= floor such that lo <= count(values > t) <= hi, searched by bisection.

    When even the floor leaves fewer than `lo` values, the floor is returned (few points
    where there is little texture); the search stops as soon as the count is in range.
    """
    top = float(values.max(initial=0.0))
    if top <= floor or np.count_nonzero(values > floor) <= hi:
        return floor
    a, b = np.log(max(floor, top * 1e-9)), np.log(top)
    for _ in range(iterations):
        t = float(np.exp(0.5 * (a + b)))
        n = np.count_nonzero(values > t)
        if n < lo:
            b = np.log(t)
        elif n > hi:
            a = np.log(t)
        else:
            return t
    return float(np.exp(b))


def detect_harris(gray: np.ndarray, cfg: HarrisConfig = HarrisConfig()) -> np.ndarray:
    """Interest points (x, y) int32 N x 2 of a grey image, strongest first."""
    response = harris_response(gray, cfg)
    xy, values = local_maxima(response, cfg.border_px)
    floor = cfg.noise_floor * (float(np.ptp(gray)) if gray.size else 0.0) ** 4
    h, w = gray.shape
    cell = (xy[:, 1] * cfg.tiles // h) * cfg.tiles + xy[:, 0] * cfg.tiles // w
    n_cells = cfg.tiles * cfg.tiles
    lo, hi = max(1, cfg.min_points // n_cells), max(1, cfg.max_points // n_cells)
    keep = np.zeros(len(values), bool)
    for c in range(n_cells):
        inside = cell == c
        keep[inside] = values[inside] > adaptive_threshold(values[inside], lo, hi, floor)
    order = np.argsort(-values[keep], kind="stable")
    return xy[keep][order]
