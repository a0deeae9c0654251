"""Simulated stereo videos of a moving rig whose right camera fires a known time after the left.

A virtual rig looks straight down at a flat textured scene (an image) and moves over it along a
smooth path of varying speed; each camera sees a window of the scene, the right one `baseline_px`
further along x, at time i / fps + offset_s. Used by the tests and `benchmarks/sync_video.py`.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class MovingRig:
    """Window size (px), frame rate, peak speed (px/s) and stereo baseline (px) of the simulation."""
    width_px: int = 320
    height_px: int = 240
    fps: float = 30.0
    peak_speed_px_s: float = 300.0
    baseline_px: float = 20.0
    noise: float = 2.0           # grey levels, Gaussian, per frame

    def origin(self, t_s: np.ndarray, scene_size: tuple[int, int]) -> np.ndarray:
        """(x, y) px of the left window's corner at times `t_s`: two incommensurate sines per axis."""
        w, h = scene_size
        cx, cy = (w - self.width_px - self.baseline_px) / 2, (h - self.height_px) / 2
        ax, ay = 0.7 * cx, 0.7 * cy
        wx = self.peak_speed_px_s / (1.5 * ax)
        t = np.asarray(t_s, float)
        x = cx + ax * (0.8 * np.sin(wx * t) + 0.2 * np.sin(2.7 * wx * t + 0.4))
        y = cy + ay * (0.7 * np.sin(0.63 * wx * t + 1.1) + 0.3 * np.sin(1.9 * wx * t))
        return np.stack([x, y], -1)

    def frame(self, scene: np.ndarray, t_s: float, dx_px: float, rng: np.random.Generator) -> np.ndarray:
        """The view at time `t_s` of a camera `dx_px` right of the left one, with sensor noise."""
        x, y = self.origin(t_s, scene.shape[1::-1]) + (dx_px, 0.0)
        view = cv2.warpAffine(scene, np.float32([[1, 0, -x], [0, 1, -y]]), (self.width_px, self.height_px),
                              flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        return np.clip(view + rng.normal(0, self.noise, view.shape), 0, 255).astype(np.uint8)

    def write_videos(self, scene: np.ndarray, offset_s: float, n_frames: int, left_path, right_path,
                     seed: int = 0) -> None:
        """Write the left and right videos (MJPG AVI) of `n_frames`; the right camera is `offset_s` late."""
        rng = np.random.default_rng(seed)
        size = (self.width_px, self.height_px)
        writers = [cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), self.fps, size, scene.ndim == 3)
                   for p in (left_path, right_path)]
        for i in range(n_frames):
            t = i / self.fps
            writers[0].write(self.frame(scene, t, 0.0, rng))
            writers[1].write(self.frame(scene, t + offset_s, self.baseline_px, rng))
        for w in writers:
            w.release()


def textured_scene(width_px: int = 720, height_px: int = 540, seed: int = 0) -> np.ndarray:
    """A grey random texture with structure at several scales (stand-in for a seabed)."""
    rng = np.random.default_rng(seed)
    scene = np.zeros((height_px, width_px), np.float32)
    for sigma, weight in ((1.0, 0.5), (3.0, 1.0), (9.0, 1.5)):
        scene += weight * cv2.GaussianBlur(rng.normal(0, 1, scene.shape).astype(np.float32), (0, 0), sigma) * sigma
    return cv2.normalize(scene, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
