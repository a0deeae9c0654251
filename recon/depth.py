"""Depth maps for fusion: metric depth from disparity, and pooling to the size of a voxel.

A depth map lives in the rectified left camera (x right, y down, z forward): depth_m (H x W float32 metres,
0 where unknown), the colour image in the same grid (RGB uint8) and the pinhole K (3 x 3, px) of that grid.

At 1-2 m a 1-2 cm voxel covers several pixels, and neighbouring pixels of a correlation matcher share most of
their window, so their errors are correlated rather than independent. Pooling each k x k block of pixels to
one sample (the median of its window, kept only where the window agrees with itself) cuts the outliers that
would otherwise allocate voxel blocks and make floaters, and cuts the integration work by k^2.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numba as nb
import cv2
import numpy as np

from stereo_rig.core.arrays import ArrayFileError, load_arrays
from stereo_rig.core.files import atomic_path


@dataclass(frozen=True)
class DepthMap:
    """Metric depth (m, 0 unknown) with its colours (RGB uint8, H x W x 3) and intrinsics K (px)."""
    depth_m: np.ndarray
    colour: np.ndarray
    K: np.ndarray

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) points in the camera frame (m) and their (N, 3) colours in [0, 1]."""
        v, u = np.nonzero(self.depth_m > 0)
        z = self.depth_m[v, u].astype(np.float64)
        K = self.K
        xyz = np.column_stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])
        return xyz, self.colour[v, u].astype(np.float64) / 255.0

    def save(self, path: str | Path) -> Path:
        """Write to `path` (.npz, uncompressed: depth_m, colour, K), atomically; returns the path."""
        with atomic_path(path) as temp:
            np.savez(temp, depth_m=self.depth_m, colour=self.colour, K=self.K)
        return Path(path)

    @classmethod
    def load(cls, path: str | Path) -> "DepthMap":
        """A depth map written by `save`."""
        arrays = load_arrays(path)
        try:
            return cls(arrays["depth_m"], arrays["colour"], arrays["K"])
        except KeyError as exc:
            raise ArrayFileError(f"{path}: no {exc.args[0]} array (not a depth map)") from None


def depth_from_disparity(disparity: np.ndarray, Q: np.ndarray, max_depth_m: float) -> np.ndarray:
    """Depth (float32 m, 0 unknown) of a rectified left disparity map (px, NaN unmatched) by the
    reprojection matrix Q: Z = Q[2,3] / (Q[3,2] d + Q[3,3]); depths outside (0, max_depth_m] become 0."""
    d = np.asarray(disparity, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = Q[2, 3] / (Q[3, 2] * d + Q[3, 3])
    z = np.where(np.isfinite(z) & (z > 0) & (z <= max_depth_m), z, 0.0)
    return z.astype(np.float32)


@nb.njit(cache=True)
def _pool(depth, k, half, min_valid, max_spread):
    h, w = depth.shape
    ho, wo = h // k, w // k
    out = np.zeros((ho, wo), np.float32)
    buf = np.empty((2 * half + 1) ** 2, np.float32)
    for i in range(ho):
        cy = i * k + (k - 1) // 2
        for j in range(wo):
            cx = j * k + (k - 1) // 2
            n, total = 0, 0
            for y in range(max(cy - half, 0), min(cy + half + 1, h)):
                for x in range(max(cx - half, 0), min(cx + half + 1, w)):
                    total += 1
                    if depth[y, x] > 0:
                        buf[n] = depth[y, x]
                        n += 1
            if n == 0 or n < min_valid * total:
                continue
            s = np.sort(buf[:n])
            med = s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])
            for m in range(n):
                s[m] = abs(s[m] - med)
            spread = np.sort(s)[n // 2]
            if spread <= max_spread * med:
                out[i, j] = med
    return out


def pool_depth(depth: DepthMap, factor: int, window: int, min_valid: float = 0.5,
               max_spread: float = 0.01) -> DepthMap:
    """`depth` pooled by `factor` (one sample per factor x factor block, K scaled to the new grid).

    Each sample is the median of the `window` x `window` pixels about its block's centre; it is kept where at
    least `min_valid` of them have a depth and their median absolute deviation is at most `max_spread` times
    the median (a window that straddles a depth step or holds outliers gives no sample).
    """
    if factor < 1 or window < 1:
        raise ValueError(f"pooling factor {factor} and window {window} must be >= 1")
    pooled = _pool(np.ascontiguousarray(depth.depth_m, np.float32), factor, window // 2, min_valid, max_spread)
    h, w = pooled.shape
    centre = (factor - 1) // 2
    colour = depth.colour[centre::factor, centre::factor][:h, :w]
    K = depth.K.astype(np.float64).copy()
    K[:2, :] /= factor
    K[0, 2] -= centre / factor
    K[1, 2] -= centre / factor
    return DepthMap(pooled, np.ascontiguousarray(colour), K)


def pooling_factor(depth_m: float, focal_px: float, voxel_m: float) -> int:
    """Pixels per voxel side at `depth_m` (rounded, at least 1): the pooling that leaves one sample a voxel."""
    return max(1, int(round(voxel_m * focal_px / max(depth_m, 1e-6))))


def drop_depth_edges(depth: DepthMap, jump_m: float, radius: int = 1) -> DepthMap:
    """`depth` without the samples within `radius` samples of a depth step larger than `jump_m`: on both sides
    of an occluding edge the rays graze the other surface, and fused they smear it into a skirt."""
    z = depth.depth_m
    valid = z > 0
    kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    high = cv2.dilate(np.where(valid, z, 0).astype(np.float32), kernel)
    low = cv2.erode(np.where(valid, z, np.inf).astype(np.float32), kernel)
    edge = valid & (high - low > jump_m)
    return DepthMap(np.where(edge, 0, z).astype(np.float32), depth.colour, depth.K)
