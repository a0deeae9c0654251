"""The TSDF of a large area in square tiles, each fused on its own, merged without seams or duplicates.

The horizontal extent (world x, y) is cut into squares of side `size_m` aligned to multiples of it: tile
(i, j) has the core [i s, (i + 1) s) x [j s, (j + 1) s). A tile is fused from the depth maps whose footprint
touches its region (the core grown by `margin_m` on every side), each cut to the samples whose world point
lies in the region. A voxel's distance and weight depend only on the depth samples that see it, so in the
core the tile's TSDF equals the TSDF of the whole wherever the margin exceeds the reach of a sample: the
truncation band plus one voxel block (the blocks a sample allocates); neighbouring regions then overlap by
2 margin_m. Each tile keeps the triangles whose centroid, and the points, that lie in its core. Along a
border both tiles compute the same vertices bit for bit, so merging by position joins them without seams
or duplicate vertices. Frames: world (right-handed, metres; here the dive's local NED, so x north, y east),
camera (x right, y down, z forward), T_world_cam from camera to world.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recon.depth import DepthMap
from recon.tsdf import TsdfConfig, TsdfVolume


@dataclass(frozen=True)
class Tile:
    """Tile (ix, iy) of the grid of side size_m (m), fused over its core grown by margin_m (m)."""
    ix: int
    iy: int
    size_m: float
    margin_m: float

    @property
    def core(self) -> np.ndarray:
        """(2, 2): [[x0, y0], [x1, y1]] (m), half-open."""
        lo = np.array([self.ix, self.iy], float) * self.size_m
        return np.stack([lo, lo + self.size_m])

    @property
    def region(self) -> np.ndarray:
        """(2, 2): the core grown by the margin (m)."""
        return self.core + np.array([[-self.margin_m], [self.margin_m]])


@dataclass(frozen=True)
class TileJob:
    """What one tile task needs: the tile, the TSDF settings, and the depth maps (.npz files written by
    DepthMap.save) to fuse with their poses T_world_cam (n x 4 x 4), in the order of integration."""
    tile: Tile
    config: TsdfConfig
    depth_files: tuple[Path, ...]
    poses: np.ndarray


@dataclass
class TilePiece:
    """A tile's part of the model (world frame): the mesh's vertices (n x 3 m), their colours (n x 3, [0, 1])
    and triangles (m x 3 indices), the cloud's points, colours and normals; the voxel blocks whose corner
    lies in the core and their bytes (the tiles' sum is the whole model's), the bytes the tile's TSDF held
    (margin included), and seconds."""
    tile: Tile
    vertices: np.ndarray
    vertex_colours: np.ndarray
    triangles: np.ndarray
    points: np.ndarray
    point_colours: np.ndarray
    point_normals: np.ndarray
    blocks: int
    memory_bytes: int
    tile_memory_bytes: int
    integrate_s: float
    extract_s: float


def footprint_xy(bounds_cam: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    """(2, 2) world x, y bounds (m) of a camera-frame box (2 x 3: min, max corner) placed at T_world_cam."""
    corners = np.array([[bounds_cam[i, 0], bounds_cam[j, 1], bounds_cam[k, 2]]
                        for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    xy = (corners @ T_world_cam[:3, :3].T + T_world_cam[:3, 3])[:, :2]
    return np.stack([xy.min(0), xy.max(0)])


def tiles_touched(footprints: list[np.ndarray], size_m: float, margin_m: float) -> dict[tuple[int, int], list[int]]:
    """For every tile whose region touches one of `footprints` ((2, 2) x, y bounds, m), the indices of
    those footprints, in order; tiles sorted by (ix, iy)."""
    touched: dict[tuple[int, int], list[int]] = {}
    for k, box in enumerate(footprints):
        lo = np.floor((box[0] - margin_m) / size_m).astype(int)
        hi = np.floor((box[1] + margin_m) / size_m).astype(int)
        for ix in range(lo[0], hi[0] + 1):
            for iy in range(lo[1], hi[1] + 1):
                touched.setdefault((ix, iy), []).append(k)
    return dict(sorted(touched.items()))


def crop_depth(depth: DepthMap, T_world_cam: np.ndarray, region: np.ndarray) -> DepthMap:
    """`depth` without the samples whose world point lies outside the x, y `region` ((2, 2), m)."""
    v, u = np.nonzero(depth.depth_m > 0)
    z = depth.depth_m[v, u].astype(np.float64)
    K, R, t = depth.K, T_world_cam[:3, :3], T_world_cam[:3, 3]
    xyz = np.column_stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])
    xy = xyz @ R[:2].T + t[:2]
    inside = ((xy >= region[0]) & (xy < region[1])).all(axis=1)
    cropped = np.zeros_like(depth.depth_m)
    cropped[v[inside], u[inside]] = depth.depth_m[v[inside], u[inside]]
    return DepthMap(cropped, depth.colour, depth.K)


def _in_core(xy: np.ndarray, tile: Tile) -> np.ndarray:
    return (np.floor(xy / tile.size_m) == (tile.ix, tile.iy)).all(axis=1)


def fuse_tile(job: TileJob) -> TilePiece:
    """Fuse a tile's depth maps into its own TSDF and keep the part of the surface in its core."""
    tile, volume = job.tile, TsdfVolume(job.config)
    t0 = time.perf_counter()
    for path, T in zip(job.depth_files, job.poses):
        volume.integrate(crop_depth(DepthMap.load(path), T, tile.region), T)
    t1 = time.perf_counter()
    mesh, cloud = volume.extract_mesh(normals=False), volume.extract_cloud()     # normals: after the merge
    vertices, triangles = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    keep = _in_core(vertices[triangles][:, :, :2].sum(axis=1) / 3, tile) if len(triangles) else np.zeros(0, bool)
    used, triangles = np.unique(triangles[keep], return_inverse=True)
    points = np.asarray(cloud.points)
    inside = _in_core(points[:, :2], tile)
    colours = np.asarray(mesh.vertex_colors) if mesh.has_vertex_colors() else np.zeros_like(vertices)
    blocks = int(_in_core(volume.block_origins_m()[:, :2], tile).sum()) if volume.block_count else 0
    return TilePiece(tile, vertices[used], colours[used], triangles.reshape(-1, 3), points[inside],
                     np.asarray(cloud.colors)[inside] if cloud.has_colors() else np.zeros((inside.sum(), 3)),
                     np.asarray(cloud.normals)[inside] if cloud.has_normals() else np.zeros((inside.sum(), 3)),
                     blocks, volume.memory_bytes(blocks), volume.memory_bytes(), t1 - t0, time.perf_counter() - t1)


def merge_tiles(pieces: list[TilePiece]):
    """The tiles' pieces as one Open3D legacy TriangleMesh (vertices shared along the borders, colours,
    normals computed over the whole) and one PointCloud (colours, normals)."""
    import open3d as o3d

    vectors = o3d.utility.Vector3dVector
    offsets = np.cumsum([0] + [len(p.vertices) for p in pieces])
    mesh = o3d.geometry.TriangleMesh()
    if offsets[-1]:
        vertices = np.vstack([p.vertices for p in pieces])
        unique, first, inverse = np.unique(vertices, axis=0, return_index=True, return_inverse=True)
        triangles = inverse.reshape(-1)[np.vstack([p.triangles + o for p, o in zip(pieces, offsets)])]
        mesh.vertices, mesh.triangles = vectors(unique), o3d.utility.Vector3iVector(triangles)
        mesh.vertex_colors = vectors(np.vstack([p.vertex_colours for p in pieces])[first])
        mesh.compute_vertex_normals()
    cloud = o3d.geometry.PointCloud()
    if any(len(p.points) for p in pieces):
        cloud.points = vectors(np.vstack([p.points for p in pieces]))
        cloud.colors = vectors(np.vstack([p.point_colours for p in pieces]))
        cloud.normals = vectors(np.vstack([p.point_normals for p in pieces]))
    return mesh, cloud
