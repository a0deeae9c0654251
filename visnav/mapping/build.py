"""The fused model of a dive: depth maps placed by their camera poses, refined, integrated into one TSDF.

The pairs are walked in order. Each usable pair's pose is predicted from the trajectory; with a refiner, the
pair is registered against the model of the pairs before it (visnav/mapping/refine.py) and the pose graph
refines every pose; the pairs are then integrated into the TSDF at the poses the whole graph agrees on at
the end. Skipped pairs (unusable images, outside the trajectory) are counted with their reasons.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Protocol

import numpy as np

from recon.depth import DepthMap
from recon.tsdf import TsdfConfig, TsdfVolume
from visnav.mapping.frames import FrameResult


class Refiner(Protocol):
    def add(self, key: int, T_input: np.ndarray, depth: DepthMap) -> None: ...
    def poses(self) -> dict[int, np.ndarray]: ...
    def report(self) -> dict: ...


@dataclass
class FusedMap:
    """The model (Open3D legacy mesh and cloud, world frame), the frames, the camera poses before and after
    refinement (index -> T_world_cam), and figures: blocks, memory, timings."""
    mesh: object
    cloud: object
    frames: list[FrameResult]
    poses_in: dict[int, np.ndarray]
    poses_out: dict[int, np.ndarray]
    stats: dict = field(default_factory=dict)

    @property
    def fused(self) -> list[FrameResult]:
        return [f for f in self.frames if f.used]

    @property
    def skipped(self) -> list[FrameResult]:
        return [f for f in self.frames if not f.used]


def fuse_frames(frames: Iterable[FrameResult], pose_of: Callable[[float], np.ndarray | None], config: TsdfConfig,
                refiner: Refiner | None = None) -> FusedMap:
    """Fuse the usable frames; `pose_of(t_s)` gives the input T_world_cam at a pair's time, or None when the
    trajectory does not cover it (the pair is then skipped). Without a refiner each frame is integrated as it
    comes; with one, every frame is registered first and all are integrated at the graph's final poses."""
    volume, started = TsdfVolume(config), time.perf_counter()
    kept, poses_in, depths = [], {}, {}
    integrate_s = 0.0
    for frame in frames:
        kept.append(frame)
        if not frame.used:
            continue
        T = pose_of(frame.t_s)
        if T is None:
            frame.depth, frame.reason = None, "outside the trajectory's time span"
            continue
        poses_in[frame.index] = T
        if refiner is not None:
            refiner.add(frame.index, T, frame.depth)
            depths[frame.index] = frame.depth
            continue
        t0 = time.perf_counter()
        volume.integrate(frame.depth, T)
        integrate_s += time.perf_counter() - t0
    poses_out = dict(poses_in)
    if refiner is not None and depths:
        poses_out = refiner.poses()
        t0 = time.perf_counter()
        for k, depth in depths.items():
            volume.integrate(depth, poses_out[k])
        integrate_s += time.perf_counter() - t0
    t0 = time.perf_counter()
    mesh, cloud = volume.extract_mesh(), volume.extract_cloud()
    stats = {"blocks": volume.block_count, "memory_bytes": volume.memory_bytes(),
             "integrate_s": integrate_s, "extract_s": time.perf_counter() - t0,
             "fusion_s": time.perf_counter() - started}
    if refiner is not None:
        stats["refine"] = refiner.report()
    return FusedMap(mesh, cloud, kept, poses_in, poses_out, stats)
