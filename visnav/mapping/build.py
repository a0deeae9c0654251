"""The fused model of a dive: depth maps placed by their camera poses, refined, fused in tiles, merged.

The pairs are walked in order (`register_frames`). Each usable pair's pose is predicted from the trajectory;
with a refiner, the pair is registered against the model of the pairs before it (visnav/mapping/refine.py)
and the pose graph refines every pose. Skipped pairs (unusable images, outside the trajectory) are counted
with their reasons. Then the fusion at the poses the whole graph agrees on: the seabed cut into square tiles
(`tile_jobs`, recon/tiles.py), each fused on its own from the depth-map files that touch it (tasks for the
executor), and the tiles' pieces merged into one mesh and cloud (`fused_map`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Protocol

import numpy as np

from recon.depth import DepthMap
from recon.tiles import Tile, TileJob, TilePiece, footprint_xy, merge_tiles, tiles_touched
from recon.tsdf import TsdfConfig
from visnav.mapping.config import TileSettings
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


@dataclass
class PosedPairs:
    """The frames of a dive with the camera poses T_world_cam of the usable ones before and after refinement
    (index -> 4 x 4) and the refinement's report."""
    frames: list[FrameResult]
    poses_in: dict[int, np.ndarray]
    poses_out: dict[int, np.ndarray]
    stats: dict = field(default_factory=dict)


def register_frames(frames: Iterable[FrameResult], pose_of: Callable[[float], np.ndarray | None],
                    refiner: Refiner | None = None) -> PosedPairs:
    """Pose the usable frames: `pose_of(t_s)` gives the input T_world_cam at a pair's time, or None when the
    trajectory does not cover it (the pair is then skipped); a refiner registers each frame as it comes and
    refines all poses at the end. Each frame's depth map is dropped once the refiner has seen it (it stays
    on file for the fusion)."""
    kept, poses_in, started = [], {}, time.perf_counter()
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
        frame.depth = None
    poses_out = refiner.poses() if refiner is not None and poses_in else dict(poses_in)
    stats = {"register_s": time.perf_counter() - started}
    if refiner is not None:
        stats["refine"] = refiner.report()
    return PosedPairs(kept, poses_in, poses_out, stats)


def tile_jobs(posed: PosedPairs, fusion: TsdfConfig, tiles: TileSettings) -> list[TileJob]:
    """One job per tile of the seabed that a used frame's footprint (at its final pose) touches."""
    used = [f for f in posed.frames if f.used and f.bounds_cam is not None]
    margin = tiles.margin_m(fusion)
    touched = tiles_touched([footprint_xy(f.bounds_cam, posed.poses_out[f.index]) for f in used],
                            tiles.size_m, margin)
    return [TileJob(Tile(ix, iy, tiles.size_m, margin), fusion, tuple(used[k].depth_file for k in keys),
                    np.array([posed.poses_out[used[k].index] for k in keys]))
            for (ix, iy), keys in touched.items()]


def fused_map(posed: PosedPairs, pieces: list[TilePiece], fusion_s: float) -> FusedMap:
    """The tiles' pieces merged into the model; figures: tiles, blocks and bytes of the model, the largest
    tile's bytes, integration and extraction seconds summed over the tiles, the fusion's wall time."""
    t0 = time.perf_counter()
    mesh, cloud = merge_tiles(pieces)
    stats = {"tiles": len(pieces), "blocks": sum(p.blocks for p in pieces),
             "memory_bytes": sum(p.memory_bytes for p in pieces),
             "max_tile_memory_bytes": max((p.tile_memory_bytes for p in pieces), default=0),
             "integrate_s": sum(p.integrate_s for p in pieces),
             "extract_s": sum(p.extract_s for p in pieces) + time.perf_counter() - t0,
             "fusion_s": fusion_s + time.perf_counter() - t0, **posed.stats}
    return FusedMap(mesh, cloud, posed.frames, posed.poses_in, posed.poses_out, stats)
