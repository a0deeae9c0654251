"""Each stereo pair of a dive to a depth map ready for fusion, or to the reason it cannot be used.

Per pair: rectify both images (the calibration's rectification, left camera 1), judge visibility from the
left image (recon.visibility), match densely (recon.dense), convert to metric depth in the rectified left
camera and pool it to one sample per voxel footprint (recon.depth). A pair that is turbid, dark, blurred or
textureless, or whose matching covers almost nothing, is skipped with its reason, never fused.
"""
from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Callable, Iterator

import cv2
import numpy as np

from recon.dense import StereoConfig, compute_disparity, default_max_disparity
from recon.depth import DepthMap, depth_from_disparity, drop_depth_edges, pool_depth, pooling_factor
from recon.visibility import Visibility, measure_visibility, window_radius_for
from stereo_rig.calibration import StereoCalibration, load_calibration
from stereo_rig.dive.pairs import PairReader, PairsError
from visnav.mapping.config import MapConfig
from visnav.parallel import Workers


@dataclass
class FrameResult:
    """One pair: its index and left time (Unix s), the pooled depth map (None when skipped, and once handed
    on), why it was skipped ('' when used), the visibility measures, the matched share, the window radius,
    pyramid level and pooling used; the median depth (m), the depth samples, their camera-frame bounds (2 x 3
    m: min, max corner) and the file the depth map was written to (for the tiles' fusion)."""
    index: int
    t_s: float
    depth: DepthMap | None
    reason: str
    visibility: Visibility | None = None
    density: float = 0.0
    window_radius: int = 0
    pyramid_level: int = 0
    pooling: int = 1
    median_depth_m: float | None = None
    samples: int = 0
    bounds_cam: np.ndarray | None = None
    depth_file: Path | None = None

    @property
    def used(self) -> bool:
        return not self.reason

    def as_dict(self) -> dict:
        return {"index": self.index, "t_s": self.t_s, "used": self.used, "reason": self.reason,
                "density": round(self.density, 4), "window_radius": self.window_radius,
                "pyramid_level": self.pyramid_level, "pooling": self.pooling,
                "samples": self.samples,
                "visibility": None if self.visibility is None else self.visibility.as_dict()}


class PairDepth:
    """Turns the pairs of one stereo folder into FrameResults."""

    def __init__(self, reader: PairReader, calib: StereoCalibration, method: str, stereo: StereoConfig,
                 config: MapConfig, device: str = "cpu"):
        self.reader, self.method, self.stereo, self.config, self.device = reader, method, stereo, config, device
        self.rect = calib if calib.P1 is not None else calib.rectify()
        self.maps = self.rect.rectify_maps()
        self.max_disparity = default_max_disparity(calib.image_size[0])

    @property
    def K(self) -> np.ndarray:
        """Intrinsics (px) of the rectified left camera."""
        return np.asarray(self.rect.P1[:3, :3], np.float64)

    def _load(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        left, right = self.reader.load(i, cv2.IMREAD_COLOR)
        size = tuple(self.rect.image_size)
        for name, img in (("left", left), ("right", right)):
            if (img.shape[1], img.shape[0]) != size:
                raise PairsError(f"{self.reader.folder / name}: pair {self.reader.records[i].index} is "
                                 f"{img.shape[1]}x{img.shape[0]} px, the calibration {size[0]}x{size[1]} px")
        return left, right

    def _rectified(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m1x, m1y, m2x, m2y = self.maps
        left = cv2.remap(left, m1x, m1y, cv2.INTER_LINEAR)
        right = cv2.remap(right, m2x, m2y, cv2.INTER_LINEAR)
        return cv2.cvtColor(left, cv2.COLOR_BGR2GRAY), cv2.cvtColor(right, cv2.COLOR_BGR2GRAY), left[:, :, ::-1]

    def _stereo_config(self, radius: int) -> StereoConfig:
        weak = self.stereo.propagation.min_peak_ratio if self.config.stereo.interpolate_weak else 0.0
        return dataclasses.replace(self.stereo, propagation=dataclasses.replace(
            self.stereo.propagation, window_radius=radius, min_peak_ratio=weak))

    def __call__(self, i: int, depth_hint_m: float | None = None) -> FrameResult:
        """Pair i; `depth_hint_m`, the median depth of a pair matched before it (None: none yet), chooses the
        pyramid level and bounds the disparity search."""
        record = self.reader.records[i]
        result = FrameResult(record.index, record.t_left_s, None, "")
        try:
            left, right = self._load(i)
        except PairsError as exc:
            result.reason = f"unreadable: {exc}"
            return result
        cfg, raw_grey = self.config, cv2.cvtColor(left, cv2.COLOR_BGR2GRAY)
        result.visibility = measure_visibility(raw_grey, cfg.visibility)
        if not result.visibility.usable:
            result.reason = result.visibility.reason
            return result
        s, level = cfg.stereo, self._level(depth_hint_m)
        grey_l, grey_r, rgb = self._rectified(left, right)
        for _ in range(level):
            raw_grey, grey_l, grey_r, rgb = (cv2.pyrDown(x) for x in (raw_grey, grey_l, grey_r, rgb))
        radius = s.window_radius or window_radius_for(raw_grey, s.target_sigma_px / 2 ** level,
                                                      s.min_window_radius, s.max_window_radius)
        result.window_radius, result.pyramid_level = radius, level
        disparity = compute_disparity(grey_l, grey_r, self.method, self._max_disparity(level, depth_hint_m),
                                      self._stereo_config(radius), self.device)
        result.density = float(np.isfinite(disparity).mean())
        if result.density < s.min_density:
            result.reason = f"no match: disparity for {100 * result.density:.1f} % of the image (< {100 * s.min_density:g} %)"
            return result
        K = self.K.copy()
        K[:2] /= 2 ** level
        depth = DepthMap(depth_from_disparity(disparity * 2 ** level, self.rect.Q, cfg.fusion.max_depth_m), rgb, K)
        result.median_depth_m = float(np.median(depth.depth_m[depth.depth_m > 0]))
        result.depth, result.pooling = self._pool(depth, result.median_depth_m)
        xyz, _ = result.depth.points()
        result.samples = len(xyz)
        if len(xyz):
            result.bounds_cam = np.stack([xyz.min(0), xyz.max(0)])
        return result

    def _max_disparity(self, level: int, depth_hint_m: float | None) -> int:
        """The search range at `level`: a third of the image width, or, once a pair has been matched, the
        disparity of a surface at a third of its median depth if that is less (px at that level)."""
        d = self.max_disparity
        if depth_hint_m is not None:
            f_b = self.rect.Q[2, 3] / self.rect.Q[3, 2]          # focal (px) times baseline (m)
            d = min(d, int(np.ceil(3 * f_b / depth_hint_m)))
        return max(2, -(-d // 2 ** level))

    def _level(self, depth_hint_m: float | None) -> int:
        """The pyramid level to match at: the coarsest whose pixel still covers at most a voxel at the hinted
        depth (full resolution without a hint)."""
        if depth_hint_m is None:
            return 0
        footprint_px = self.config.fusion.voxel_m * self.K[0, 0] / depth_hint_m
        return int(np.clip(np.floor(np.log2(max(footprint_px, 1.0))), 0, self.config.stereo.max_pyramid_level))

    def _pool(self, depth: DepthMap, median_depth_m: float) -> tuple[DepthMap, int]:
        p = self.config.pooling
        if not p.enabled:
            return depth, 1
        factor = pooling_factor(median_depth_m, depth.K[0, 0], self.config.fusion.voxel_m)
        window = max(p.min_window, factor + 1 - factor % 2)
        pooled = pool_depth(depth, factor, window, p.min_valid, p.max_spread)
        if p.edge_radius:
            pooled = drop_depth_edges(pooled, p.edge_jump_voxels * self.config.fusion.voxel_m, p.edge_radius)
        return pooled, factor


@dataclass(frozen=True)
class PairSource:
    """What a worker needs to compute a dive's pairs: the stereo folder, the calibration file, the matching
    method, the settings and the device, and the folder the depth maps are written to."""
    stereo: Path
    calibration: Path
    method: str
    stereo_config: StereoConfig
    config: MapConfig
    device: str
    spool: Path


@lru_cache(maxsize=4)
def _pair_depth(source: PairSource) -> PairDepth:
    """The worker's PairDepth of a source (read once: the pair list, the calibration, the rectification maps)."""
    calib = load_calibration(source.calibration).rectify()
    return PairDepth(PairReader(source.stereo), calib, source.method, source.stereo_config, source.config,
                     source.device)


def pair_task(source: PairSource, i: int, depth_hint_m: float | None) -> FrameResult:
    """Pair i of `source` (a worker task): its FrameResult, its depth map also written to the spool folder."""
    result = _pair_depth(source)(i, depth_hint_m)
    if result.depth is not None:
        result.depth_file = result.depth.save(source.spool / f"{result.index:06d}.npz")
    return result


def frame_results(source: PairSource, count: int, workers: Workers,
                  progress: Callable[[int, int], None] = lambda done, total: None) -> Iterator[FrameResult]:
    """The FrameResult of each of the `count` pairs of `source`, in order, computed by `workers` and at most
    2 x its slots ahead of the consumer (so a long dive's depth maps do not pile up in memory). Each pair gets
    the median depth of the last pair matched among those consumed when it was submitted: the same results
    for the same number of slots, whatever runs them."""
    ahead, hint = 2 * max(workers.slots, 1), None
    pending = deque(workers.submit(pair_task, source, i, hint) for i in range(min(ahead, count)))
    for k in range(count):
        result = pending.popleft().result()
        hint = result.median_depth_m if result.median_depth_m is not None else hint
        if k + ahead < count:
            pending.append(workers.submit(pair_task, source, k + ahead, hint))
        yield result
        progress(k + 1, count)
