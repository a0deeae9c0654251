"""A fan image of Ping360 scan lines for a human check: echo intensity on a metric grid around the head.

Sonar frame: angle 0 grad along x, growing towards y (400 grad a turn). In the image x points up and
y to the right, the head at the centre of the full disc (the image is cropped to the lines' sector).
"""
from __future__ import annotations

import numpy as np

from visnav.sonar.device import GRAD_PER_TURN, SOUND_SPEED_M_S
from visnav.sonar.protocol import DeviceData
from stereo_rig.core.errors import VisnavError


class FanError(VisnavError):
    """Nothing to draw."""


def fan_image(lines: list[DeviceData], size_px: int = 800, sound_speed_m_s: float = SOUND_SPEED_M_S,
              crop: bool = True) -> tuple[np.ndarray, float]:
    """uint8 image of the latest line at each angle (a pixel takes the nearest line within half the angular
    step of the log, else 0) and its metres per pixel. The full disc is `size_px` wide before cropping."""
    if not lines:
        raise FanError("no scan lines to draw")
    latest = {line.angle_grad: line for line in lines}
    angles = np.array(sorted(latest))
    gaps = np.diff(np.r_[angles, angles[0] + GRAD_PER_TURN])
    half_step = max(1.0, float(np.median(gaps))) / 2
    radius_m = max(line.range_m(sound_speed_m_s) for line in lines)
    m_per_px = 2 * radius_m / size_px
    n_max = max(line.number_of_samples for line in lines)
    table = np.zeros((len(angles), n_max + 1), np.uint8)          # last column: beyond a line's range
    step_m = np.empty(len(angles))
    length = np.empty(len(angles), int)
    for k, a in enumerate(angles):
        line = latest[a]
        table[k, :line.number_of_samples] = line.data
        step_m[k] = line.range_m(sound_speed_m_s) / line.number_of_samples
        length[k] = line.number_of_samples
    centre = (size_px - 1) / 2
    rows, cols = np.mgrid[0:size_px, 0:size_px]
    x_m, y_m = (centre - rows) * m_per_px, (cols - centre) * m_per_px
    grad = np.degrees(np.arctan2(y_m, x_m)) * GRAD_PER_TURN / 360 % GRAD_PER_TURN
    nearest = np.searchsorted(angles, grad) % len(angles)
    previous = (nearest - 1) % len(angles)
    dist = lambda k: np.abs((grad - angles[k] + GRAD_PER_TURN / 2) % GRAD_PER_TURN - GRAD_PER_TURN / 2)
    k = np.where(dist(previous) < dist(nearest), previous, nearest)
    sample = (np.hypot(x_m, y_m) / step_m[k]).astype(int)
    sample = np.where((sample < length[k]) & (dist(k) <= half_step), sample, n_max)
    image = table[k, sample]
    if crop:
        hit_rows, hit_cols = np.nonzero(sample < n_max)
        margin = 4
        image = image[max(0, hit_rows.min() - margin):hit_rows.max() + margin + 1,
                      max(0, hit_cols.min() - margin):hit_cols.max() + margin + 1]
    return image, m_per_px
