"""The parts of the fused map on synthetic data: visibility, depth and pooling, TSDF fusion, registration."""
from __future__ import annotations

import numpy as np
import pytest

from recon.depth import DepthMap, depth_from_disparity, drop_depth_edges, pool_depth, pooling_factor
from recon.register import register_to_cloud
from recon.tsdf import TsdfConfig, TsdfError, TsdfVolume, check_pose
from recon.visibility import VisibilityConfig, measure_visibility, noise_sigma, window_radius_for

K = np.array([[200.0, 0, 79.5], [0, 200.0, 59.5], [0, 0, 1]])


def texture(shape=(120, 160), seed=0, contrast=40.0) -> np.ndarray:
    """A blurred random texture around grey 128 (float)."""
    import cv2
    rng = np.random.default_rng(seed)
    return 128 + contrast * cv2.GaussianBlur(rng.normal(0, 1, shape).astype(np.float32), (0, 0), 2.0) / 0.14


def noisy(image: np.ndarray, sigma: float, seed=1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.clip(image + rng.normal(0, sigma, image.shape), 0, 255).astype(np.uint8)


def test_noise_estimate_follows_white_noise():
    for sigma in (1.0, 3.0, 6.0):
        assert noise_sigma(noisy(np.full((200, 200), 128.0), sigma)) == pytest.approx(sigma, rel=0.1)


def test_visibility_verdicts():
    clear = measure_visibility(noisy(texture(), 2.0))
    assert clear.usable and clear.snr > 5
    turbid = measure_visibility(noisy(np.full((120, 160), 128.0) + 0.01 * (texture() - 128), 2.0))
    assert not turbid.usable and "low contrast" in turbid.reason
    dark = measure_visibility(noisy(np.full((120, 160), 3.0), 1.0))
    assert not dark.usable and "dark" in dark.reason
    import cv2
    sharp = measure_visibility(noisy(texture(contrast=400), 0.3), VisibilityConfig(min_sharpness=0.15))
    blurred = measure_visibility(noisy(cv2.GaussianBlur(texture(contrast=400), (0, 0), 5.0), 0.3),
                                 VisibilityConfig(min_sharpness=0.15))
    assert sharp.usable and blurred.snr > 1 and not blurred.usable and "blurred" in blurred.reason


def test_window_grows_with_noise():
    clean, grainy = noisy(texture(), 0.5), noisy(texture(contrast=8), 4.0)
    assert window_radius_for(clean, 0.1, 2, 5) == 2
    assert window_radius_for(grainy, 0.1, 2, 5) > 2


def plane_depth(z=2.0, shape=(120, 160)) -> DepthMap:
    colour = np.repeat(noisy(texture(shape), 1.0)[..., None], 3, axis=2)
    return DepthMap(np.full(shape, z, np.float32), colour, K)


def test_depth_from_disparity_uses_q():
    Q = np.array([[1, 0, 0, -79.5], [0, 1, 0, -59.5], [0, 0, 0, 200.0], [0, 0, 1 / 0.1, 0]])
    d = np.array([[10.0, np.nan, 0.0, 1.0]])
    z = depth_from_disparity(d, Q, max_depth_m=5.0)
    assert z[0, 0] == pytest.approx(2.0) and z[0, 1] == 0 and z[0, 2] == 0 and z[0, 3] == 0   # 20 m > max


def test_pooling_keeps_geometry_and_drops_inconsistent_windows():
    depth = plane_depth()
    depth.depth_m[40:42, 60:62] = 1.0                     # an outlier blob inside one window
    pooled = pool_depth(depth, 2, 3, max_spread=0.005)
    assert pooled.depth_m.shape == (60, 80)
    xyz, _ = pooled.points()
    assert np.allclose(xyz[:, 2], 2.0)
    full, _ = plane_depth().points()                     # the pooled grid's points lie where the full grid's do
    assert xyz[:, 0].min() >= full[:, 0].min() - 1e-9 and xyz[:, 0].max() <= full[:, 0].max() + 1e-9
    assert pooled.depth_m[20, 30] == 2.0                  # the blob is outvoted by its window's median
    rough = plane_depth()
    rough.depth_m[:, 80:] += np.random.default_rng(0).uniform(-0.3, 0.3, (120, 80)).astype(np.float32)
    pooled = pool_depth(rough, 2, 3, max_spread=0.005)
    assert (pooled.depth_m[:, 41:] == 0).all() and (pooled.depth_m[:, :39] == 2.0).all()   # scattered: no sample
    assert pooling_factor(2.0, 500.0, 0.01) == 2 and pooling_factor(2.0, 100.0, 0.01) == 1


def test_depth_edges_are_dropped_on_both_sides():
    depth = plane_depth()
    depth.depth_m[:, 80:] = 2.5
    cleaned = drop_depth_edges(depth, 0.2, 1)
    assert (cleaned.depth_m[:, 79:81] == 0).all() and (cleaned.depth_m[:, :78] > 0).all()


def pose(t=(0, 0, 0), yaw_deg=0.0) -> np.ndarray:
    a = np.radians(yaw_deg)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = t
    return T


def test_tsdf_fuses_a_plane_caps_weights_and_filters():
    volume = TsdfVolume(TsdfConfig(voxel_m=0.01, max_weight=5.0, min_weight=2.0))
    volume.integrate(plane_depth(), pose())
    assert len(volume.extract_mesh().vertices) == 0          # seen once: below the weight filter
    for k in range(8):
        volume.integrate(plane_depth(), pose((0.01 * k, 0, 0)))
    mesh = volume.extract_mesh()
    z = np.asarray(mesh.vertices)[:, 2]
    assert len(z) > 1000 and np.abs(z - 2.0).max() < 0.005
    assert mesh.has_vertex_colors() and mesh.has_vertex_normals()
    assert volume._grid.attribute("weight").numpy().max() <= 5.0
    assert volume.memory_bytes() == volume.block_count * 8 ** 3 * 12


def test_bad_poses_are_refused():
    bad = pose()
    bad[:3, :3] *= 1.1
    with pytest.raises(TsdfError, match="not a rotation"):
        check_pose(bad)
    with pytest.raises(TsdfError, match="finite"):
        check_pose(np.full((4, 4), np.nan))


def relief_depth(T_world_cam: np.ndarray, shape=(120, 160)) -> DepthMap:
    """A textured height field z = 2 + 0.05 sin(3x) cos(2y) (world, camera looking down +z) seen from T."""
    h, w = shape
    v, u = np.mgrid[0:h, 0:w]
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((h, w))], -1)
    R, c = T_world_cam[:3, :3], T_world_cam[:3, 3]
    d = rays @ R.T
    z = np.full((h, w), 2.0)
    for _ in range(30):                                   # fixed point along each ray onto the surface
        p = c + d * (z[..., None])
        surface = 2.0 + 0.05 * np.sin(3 * p[..., 0]) * np.cos(2 * p[..., 1])
        z = (surface - c[2]) / d[..., 2]
    p = c + d * z[..., None]
    grey = 128 + 60 * np.sin(17 * p[..., 0]) * np.sin(13 * p[..., 1])
    return DepthMap(z.astype(np.float32), np.repeat(grey[..., None], 3, 2).astype(np.uint8), K)


def test_registration_recovers_an_offset_and_reports_its_information():
    import open3d as o3d

    target_depth = relief_depth(pose())
    xyz, rgb = target_depth.points()
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    target.colors = o3d.utility.Vector3dVector(rgb)
    target.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(16))
    target.orient_normals_towards_camera_location(np.zeros(3))
    true_pose = pose((0.1, 0.05, 0.0), 2.0)
    guess = pose((0.1 + 0.01, 0.05 - 0.008, 0.004), 2.3)
    reg = register_to_cloud(relief_depth(true_pose), guess, target, 0.04, 40, 0.001)
    assert reg.ok and reg.fitness > 0.5
    error = reg.correction @ guess @ np.linalg.inv(true_pose)
    assert np.linalg.norm(error[:3, 3]) < 0.003
    assert np.all(np.linalg.eigvalsh(reg.information) > 0)


def test_tiled_fusion_matches_the_untiled_one(tmp_path):
    """Ten views of the relief along a line, fused whole and in 0.5 m tiles: the same surface, no seams."""
    import open3d as o3d
    from recon.tiles import Tile, TileJob, footprint_xy, fuse_tile, merge_tiles, tiles_touched

    config = TsdfConfig(voxel_m=0.01)
    poses = [pose((0.08 * k, 0.03 * k, 0.0), 2.0 * k) for k in range(10)]
    depths = [relief_depth(T) for T in poses]
    whole = TsdfVolume(config)
    for depth, T in zip(depths, poses):
        whole.integrate(depth, T)
    reference = whole.extract_mesh()
    files = [depth.save(tmp_path / f"{k:06d}.npz") for k, depth in enumerate(depths)]
    bounds = [np.stack([d.points()[0].min(0), d.points()[0].max(0)]) for d in depths]
    margin = 3 * config.trunc_voxels * config.voxel_m
    touched = tiles_touched([footprint_xy(b, T) for b, T in zip(bounds, poses)], 0.5, margin)
    assert len(touched) >= 9
    pieces = [fuse_tile(TileJob(Tile(ix, iy, 0.5, margin), config, tuple(files[k] for k in keys),
                                np.array([poses[k] for k in keys]))) for (ix, iy), keys in touched.items()]
    mesh, cloud = merge_tiles(pieces)
    V, W = np.asarray(mesh.vertices), np.asarray(reference.vertices)
    assert len(np.unique(V, axis=0)) == len(V)                       # no duplicates along the borders
    assert abs(len(V) - len(W)) <= 0.002 * len(W) and abs(len(mesh.triangles) - len(reference.triangles)) <= 0.002 * len(reference.triangles)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(reference))
    distance = scene.compute_distance(o3d.core.Tensor(V.astype(np.float32))).numpy()
    assert np.percentile(distance, 99.9) < 0.1 * config.voxel_m
    edges = np.sort(np.vstack([np.asarray(mesh.triangles)[:, [a, b]] for a, b in ((0, 1), (1, 2), (2, 0))]), axis=1)
    _, uses = np.unique(edges, axis=0, return_counts=True)
    ref_edges = np.sort(np.vstack([np.asarray(reference.triangles)[:, [a, b]] for a, b in ((0, 1), (1, 2), (2, 0))]), axis=1)
    _, ref_uses = np.unique(ref_edges, axis=0, return_counts=True)
    assert (uses == 1).sum() <= (ref_uses == 1).sum() * 1.01 + 10    # no open seams: boundary edges as in the whole
    assert len(cloud.points) == pytest.approx(len(whole.extract_cloud().points), rel=0.002)
    assert mesh.has_vertex_normals() and mesh.has_vertex_colors() and cloud.has_normals()
    assert sum(p.blocks for p in pieces) == pytest.approx(whole.block_count, rel=0.01)   # blocks counted once


def test_tiles_must_overlap_by_twice_the_band():
    from stereo_rig.core.config import ConfigError, load_section
    from visnav.mapping.config import TileSettings

    with pytest.raises(ConfigError, match="overlap_bands"):
        load_section(TileSettings, {"overlap_bands": 1.5}, "map.toml: [tiles]")
    tiles = load_section(TileSettings, {"size_m": 3.0}, "map.toml: [tiles]")
    assert tiles.margin_m(TsdfConfig(voxel_m=0.02)) == pytest.approx(0.5 * 6 * 4 * 0.02)


@pytest.mark.parametrize("width, column, depth_m", [(322, 320, 1.0), (320, 316, 100.0)])
def test_a_map_whose_samples_open3d_does_not_touch_with_is_skipped_not_an_error(width, column, depth_m):
    """Open3D allocates blocks from every 4th pixel of the whole strides only, up to max_depth_m: a map with a
    sample only in the last, partial column, or only too far, touches no block (Open3D would abort)."""
    depth = np.zeros((240, width), np.float32)
    depth[0, column] = depth_m
    K = np.array([[200.0, 0, width / 2], [0, 200.0, 120], [0, 0, 1]])
    volume = TsdfVolume(TsdfConfig())
    assert volume.integrate(DepthMap(depth, np.zeros((240, width, 3), np.uint8), K), np.eye(4)) == 0
    depth[0, column - 4] = 1.0
    assert volume.integrate(DepthMap(depth, np.zeros((240, width, 3), np.uint8), K), np.eye(4)) > 0
