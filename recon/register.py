"""A depth map registered against the model around it: point-to-plane ICP with a colour term, and its information.

The target is a cloud of the model's surface with normals and colours (the earlier pairs that overlap, in
the world); the source is the depth map's points placed by the predicted pose. Open3D's coloured
ICP (Park, Zhou & Koltun 2017: point-to-plane distance plus the colour difference along the surface's colour
gradient) gives the correction. Its uncertainty comes from the same two terms: each correspondence
constrains the motion along the surface normal (geometry) and along the colour gradient in the tangent plane
(texture), so a flat but textured seabed still fixes the motion along it, and a flat, bare one does not.

Poses and corrections act in the world frame: a correction D moves the source points X to D X. Information
matrices are 6 x 6 over a world-frame perturbation (rotation vector, translation), in the order GTSAM uses.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from recon.depth import DepthMap


@dataclass(frozen=True)
class Registration:
    """The correction (4 x 4, world), the share of all source points matched (`fitness`), the RMS point-to-plane
    residual (m), the matched count and the information matrix (6 x 6; zero when it failed)."""
    correction: np.ndarray
    fitness: float
    rmse_m: float
    matches: int
    information: np.ndarray

    @property
    def ok(self) -> bool:
        return self.matches > 0


FAILED = Registration(np.eye(4), 0.0, float("nan"), 0, np.zeros((6, 6)))


def flatten_illumination(rgb: np.ndarray, scale: float = 1 / 16) -> np.ndarray:
    """RGB uint8 divided by its own low-pass (Gaussian of `scale` times the width), so that the fall-off of lamps
    carried by the vehicle, which moves with the camera, does not look like texture that moved (uint8, mid-grey
    128 = the local mean)."""
    c = np.asarray(rgb, np.float32)
    low = cv2.GaussianBlur(c, (0, 0), max(1.0, scale * c.shape[1]))
    return np.clip(c / np.maximum(low, 1.0) * 128.0, 0, 255).astype(np.uint8)


def _intensity(rgb: np.ndarray) -> np.ndarray:
    return np.asarray(rgb, np.float64).mean(axis=-1)


def surface_gradient(vertex: np.ndarray, normal: np.ndarray, intensity: np.ndarray) -> np.ndarray:
    """Per pixel of a ray-cast image, the gradient (intensity per metre, world frame, in the tangent plane) of
    the intensity along the surface, from central differences of vertices and intensities (H x W x 3)."""
    dv_u = np.zeros_like(vertex)
    dv_v = np.zeros_like(vertex)
    di_u = np.zeros(intensity.shape)
    di_v = np.zeros(intensity.shape)
    dv_u[:, 1:-1] = vertex[:, 2:] - vertex[:, :-2]
    dv_v[1:-1] = vertex[2:] - vertex[:-2]
    di_u[:, 1:-1] = intensity[:, 2:] - intensity[:, :-2]
    di_v[1:-1] = intensity[2:] - intensity[:-2]
    A = np.stack([dv_u, dv_v], axis=-2)                       # H x W x 2 x 3
    b = np.stack([di_u, di_v], axis=-1)[..., None]            # H x W x 2 x 1
    AAt = A @ np.swapaxes(A, -1, -2) + np.eye(2) * 1e-12
    g = (np.swapaxes(A, -1, -2) @ np.linalg.solve(AAt, b))[..., 0]
    g -= (g * normal).sum(-1, keepdims=True) * normal
    hit = np.linalg.norm(normal, axis=-1) > 0
    inner = np.zeros_like(hit)
    inner[1:-1, 1:-1] = hit[1:-1, 2:] & hit[1:-1, :-2] & hit[2:, 1:-1] & hit[:-2, 1:-1]
    g[~inner] = 0.0
    return g


def _information(points, normals, gradients, geo_res, col_res, sigma_floor_m, max_samples) -> np.ndarray:
    """Sum of J^T J / sigma^2 over the correspondences for both terms, scaled so that at most `max_samples`
    correspondences count as independent (neighbouring samples share their matching windows)."""
    sigma_g = max(float(np.sqrt(np.mean(geo_res ** 2))), sigma_floor_m)
    sigma_c = max(float(np.sqrt(np.mean(col_res ** 2))), 1e-3)
    Jg = np.hstack([np.cross(points, normals), normals])
    Jc = np.hstack([np.cross(points, gradients), gradients])
    info = Jg.T @ Jg / sigma_g ** 2 + Jc.T @ Jc / sigma_c ** 2
    return info * min(1.0, max_samples / len(points))


def organized_normals(depth: DepthMap) -> tuple[np.ndarray, np.ndarray]:
    """(points, normals), H x W x 3 in the camera frame, of a depth map's grid: normals from the cross product of
    the central differences along rows and columns, pointing at the camera; zeros where a neighbour is missing."""
    h, w = depth.depth_m.shape
    K = depth.K
    v, u = np.mgrid[0:h, 0:w]
    z = depth.depth_m.astype(np.float64)
    points = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=-1)
    du = np.zeros_like(points)
    dv = np.zeros_like(points)
    du[:, 1:-1] = points[:, 2:] - points[:, :-2]
    dv[1:-1] = points[2:] - points[:-2]
    n = np.cross(du, dv)
    n *= -np.sign(np.sum(n * points, axis=-1, keepdims=True))          # towards the camera
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    valid = z > 0
    inner = np.zeros_like(valid)
    inner[1:-1, 1:-1] = valid[1:-1, 2:] & valid[1:-1, :-2] & valid[2:, 1:-1] & valid[:-2, 1:-1] & valid[1:-1, 1:-1]
    normals = np.where(inner[..., None] & (norm > 0), n / np.maximum(norm, 1e-12), 0.0)
    return points, normals


def _covered(points: np.ndarray, target, cover_m: float) -> np.ndarray:
    """Mask of `points` within cover_m of a point of the `target` cloud."""
    from scipy.spatial import cKDTree

    distance, _ = cKDTree(np.asarray(target.points)).query(points, distance_upper_bound=cover_m)
    return np.isfinite(distance)


def register_to_cloud(depth: DepthMap, T_world_cam: np.ndarray, target, max_distance_m: float, iterations: int,
                      sigma_floor_m: float, max_samples: int = 200, cover_m: float | None = None) -> Registration:
    """Register `depth`, placed at T_world_cam, to `target` (an Open3D PointCloud in the world with normals
    and colours), using only the source points within cover_m (default max_distance_m / 2) of the target.
    FAILED when fewer than 10 points correspond."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    cover_m = max_distance_m / 3 if cover_m is None else cover_m
    points, normals = organized_normals(depth)
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    keep = np.linalg.norm(normals, axis=-1) > 0
    if keep.sum() < 10 or len(target.points) < 10:
        return FAILED
    world = points @ R.T + t
    intensity = _intensity(depth.colour.astype(np.float64) / 255.0)
    gradient = surface_gradient(world, normals @ R.T, intensity)[keep]
    # only the part of the source that the target covers: points beyond the model's edge would otherwise match
    # its boundary and pull the source back along its motion
    inside = _covered(world[keep], target, cover_m)
    if inside.sum() < 10:
        return FAILED
    gradient = gradient[inside]
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(world[keep][inside]))
    source.normals = o3d.utility.Vector3dVector((normals @ R.T)[keep][inside])
    source.colors = o3d.utility.Vector3dVector(depth.colour[keep][inside].astype(np.float64) / 255.0)
    criteria = reg.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7, max_iteration=iterations)
    try:
        result = reg.registration_colored_icp(source, target, max_distance_m, np.eye(4),
                                              reg.TransformationEstimationForColoredICP(), criteria)
    except RuntimeError:                 # Open3D raises when no point corresponds
        return FAILED
    pairs = np.asarray(result.correspondence_set)
    if len(pairs) < 10:
        return FAILED
    D = np.asarray(result.transformation)
    src = np.asarray(source.points)[pairs[:, 0]] @ D[:3, :3].T + D[:3, 3]
    tgt_p, tgt_n = np.asarray(target.points)[pairs[:, 1]], np.asarray(target.normals)[pairs[:, 1]]
    geo_res = ((src - tgt_p) * tgt_n).sum(1)
    grad = gradient[pairs[:, 0]] @ D[:3, :3].T
    col_res = _intensity(np.asarray(target.colors)[pairs[:, 1]]) - _intensity(np.asarray(source.colors)[pairs[:, 0]])
    info = _information(src, tgt_n, grad, geo_res, col_res, sigma_floor_m, max_samples)
    fitness = len(pairs) / int(keep.sum())          # of the whole source, not of the part kept
    return Registration(D, fitness, float(np.sqrt(np.mean(geo_res ** 2))), len(pairs), info)
