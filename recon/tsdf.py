"""Signed-distance fusion of many depth maps into one surface (Bleier et al. 2017, after Curless & Levoy).

Each voxel holds a truncated signed distance s and a weight w. A depth map integrated at its camera pose
updates every voxel within the truncation band of its surface by the weighted average
    s <- (w s + f d) / (w + f),    w <- min(w + f, w_max)
with uniform weights f = 1 as in the paper, so noise averages out over views, while the cap w_max keeps the
model able to follow a surface that a later, better view corrects. At extraction, voxels seen fewer than
`min_weight` times are dropped (the paper's weight filter: real surfaces are seen more often than outliers).
Storage is sparse (Open3D's VoxelBlockGrid: a hash map of small dense blocks), so memory grows with the
observed surface, not with the bounding box. Frames: world (any right-handed metric frame, here the dive's
local NED) and camera (x right, y down, z forward); T_world_cam takes camera points to the world.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recon.depth import DepthMap
from stereo_rig.core.config import Range, field, non_negative, positive
from stereo_rig.core.errors import VisnavError

VOXEL_M = Range(0.001, 1.0)    # the voxel sizes the fusion accepts, metres


@dataclass(frozen=True)
class TsdfConfig:
    """Voxel size (m), truncation band (voxels each side), weight cap and filter, block side (voxels)."""
    voxel_m: float = field(0.01, VOXEL_M, "metres in [0.001, 1]")
    trunc_voxels: float = field(4.0, lambda v: 1.0 <= v <= 32.0, "voxels in [1, 32]")
    max_weight: float = field(20.0, lambda v: 1 <= v <= 65535, "1 to 65535 (stored as uint16)")
    min_weight: float = field(2.0, non_negative)
    block_resolution: int = field(8, lambda v: v in (4, 8, 16), "4, 8 or 16")
    max_depth_m: float = field(6.0, positive)

    def validate(self, where: str):
        from stereo_rig.core.config import ConfigError
        if self.min_weight > self.max_weight:
            raise ConfigError(f"{where}.min_weight: {self.min_weight} exceeds max_weight ({self.max_weight})")


BYTES_PER_VOXEL = 4 + 2 + 3 * 2
TOUCH_STRIDE = 4        # VoxelBlockGrid allocates blocks from every 4th pixel of each row and column, leaving
                        # out the last rows and columns that do not fill a whole stride, and depths past max_depth_m


class TsdfError(VisnavError):
    """A depth map or pose that cannot be integrated."""


def check_pose(T_world_cam: np.ndarray, where: str = "pose") -> np.ndarray:
    """`T_world_cam` as a float64 4 x 4 rigid transform, or TsdfError saying what is wrong with it."""
    T = np.asarray(T_world_cam, np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise TsdfError(f"{where}: expected a finite 4 x 4 transform, got shape {T.shape}")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or abs(np.linalg.det(R) - 1) > 1e-6:
        raise TsdfError(f"{where}: the rotation part is not a rotation (R^T R differs from I by "
                        f"{np.abs(R.T @ R - np.eye(3)).max():.2e}, det {np.linalg.det(R):.6f})")
    if np.abs(T[3] - (0, 0, 0, 1)).max() > 0:
        raise TsdfError(f"{where}: last row {T[3].tolist()} is not [0, 0, 0, 1]")
    return T


class TsdfVolume:
    """A sparse TSDF volume with colour; integrate depth maps, then extract a mesh or a cloud."""

    def __init__(self, config: TsdfConfig = TsdfConfig()):
        import open3d as o3d

        self.config, self._o3d = config, o3d
        c = o3d.core
        self._device = c.Device("CPU:0")
        self._grid = o3d.t.geometry.VoxelBlockGrid(     # weights and colours as uint16: 12 bytes a voxel
            ("tsdf", "weight", "color"), (c.float32, c.uint16, c.uint16), ((1), (1), (3)),
            config.voxel_m, config.block_resolution, 1000, self._device)
        self.frames = 0

    def _tensor(self, array) -> "o3d.core.Tensor":
        return self._o3d.core.Tensor(np.ascontiguousarray(array))

    def integrate(self, depth: DepthMap, T_world_cam: np.ndarray) -> int:
        """Fuse one depth map seen from `T_world_cam`; returns the number of voxel blocks it touched."""
        T = check_pose(T_world_cam)
        cfg, geometry = self.config, self._o3d.t.geometry
        h, w = depth.depth_m.shape
        touching = depth.depth_m[:h - h % TOUCH_STRIDE:TOUCH_STRIDE, :w - w % TOUCH_STRIDE:TOUCH_STRIDE]
        if not ((touching > 0) & (touching <= cfg.max_depth_m)).any():   # Open3D refuses a map touching no block
            return 0
        image = geometry.Image(self._tensor(depth.depth_m.astype(np.float32)))
        colour = geometry.Image(self._tensor(depth.colour.astype(np.float32) / 255.0))
        K = self._tensor(depth.K.astype(np.float64))
        extrinsic = self._tensor(np.linalg.inv(T))
        blocks = self._grid.compute_unique_block_coordinates(image, K, extrinsic, 1.0, cfg.max_depth_m,
                                                             cfg.trunc_voxels)
        self._grid.integrate(blocks, image, colour, K, K, extrinsic, 1.0, cfg.max_depth_m, cfg.trunc_voxels)
        self._cap_weights(blocks)
        self.frames += 1
        return int(blocks.shape[0])

    def _cap_weights(self, blocks) -> None:
        """w <- min(w, w_max) in the blocks just integrated (VoxelBlockGrid has no cap of its own)."""
        index, _ = self._grid.hashmap().find(blocks)
        weight = self._grid.attribute("weight").numpy()     # shares the grid's memory
        touched = index.numpy().astype(np.int64)
        weight[touched] = np.minimum(weight[touched], np.uint16(self.config.max_weight))

    @property
    def block_count(self) -> int:
        return int(self._grid.hashmap().size())

    def memory_bytes(self, blocks: int | None = None) -> int:
        """Bytes held by the allocated voxel blocks, or by `blocks` of them (a float32 distance, a uint16
        weight, 3 uint16 colours a voxel)."""
        return (self.block_count if blocks is None else blocks) * self.config.block_resolution ** 3 * BYTES_PER_VOXEL

    def block_origins_m(self) -> np.ndarray:
        """(n, 3) world coordinates (m) of the allocated blocks' lowest corners."""
        hashmap = self._grid.hashmap()
        keys = hashmap.key_tensor()[hashmap.active_buf_indices()].numpy()
        return keys.astype(np.float64) * self.config.block_resolution * self.config.voxel_m

    def extract_mesh(self, normals: bool = True):
        """The zero-level surface of voxels with weight >= min_weight, as an Open3D legacy TriangleMesh (world
        frame, vertex colours, and normals unless `normals` is False); empty when nothing passed the filter."""
        o3d = self._o3d
        if self.block_count == 0:
            return o3d.geometry.TriangleMesh()
        mesh = canonical_mesh(self._grid.extract_triangle_mesh(weight_threshold=self.config.min_weight).to_legacy())
        if normals and len(mesh.vertices):
            mesh.compute_vertex_normals()
        return mesh

    def extract_cloud(self):
        """The surface points of voxels with weight >= min_weight, with colours and normals (legacy PointCloud)."""
        o3d = self._o3d
        if self.block_count == 0:
            return o3d.geometry.PointCloud()
        return canonical_cloud(self._grid.extract_point_cloud(weight_threshold=self.config.min_weight).to_legacy())


def _order(points: np.ndarray) -> np.ndarray:
    """The lexicographic order of points by x, then y, then z."""
    return np.lexsort(points.T[::-1])


def canonical_mesh(mesh):
    """`mesh` with its vertices in lexicographic order and its triangles sorted (each starting at its smallest
    vertex, winding kept): the grid's hash map hands them out in an order that changes from run to run."""
    import open3d as o3d

    v = np.asarray(mesh.vertices)
    order = _order(v)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    tri = rank[np.asarray(mesh.triangles)]
    tri = np.take_along_axis(tri, (np.argmin(tri, axis=1)[:, None] + np.arange(3)) % 3, axis=1)
    tri = tri[np.lexsort(tri.T[::-1])]
    out = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v[order]), o3d.utility.Vector3iVector(tri))
    if mesh.has_vertex_colors():
        out.vertex_colors = o3d.utility.Vector3dVector(np.asarray(mesh.vertex_colors)[order])
    return out


def canonical_cloud(cloud):
    """`cloud` with its points (and their colours and normals) in lexicographic order."""
    import open3d as o3d

    order = _order(np.asarray(cloud.points))
    out = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(cloud.points)[order]))
    if cloud.has_colors():
        out.colors = o3d.utility.Vector3dVector(np.asarray(cloud.colors)[order])
    if cloud.has_normals():
        out.normals = o3d.utility.Vector3dVector(np.asarray(cloud.normals)[order])
    return out
