"""The simulated world: configuration, exact ray casting, surface queries, truth files."""

import numpy as np
import pytest

from stereo_rig.core.config import ConfigError, load_section
from visnav.sim.noise import fractal_noise
from visnav.sim.world import ROCK, SAND, STRUCTURE, WALL, WorldConfig, make_world

FLAT = {"undulation_m": 0.0, "ripple_height_m": 0.0, "rocks_per_100m2": 0.0, "wreck": False,
        "size_m": [10.0, 10.0], "depth_m": 6.0}
TANK = {"kind": "tank", "size_m": [4.0, 2.0], "depth_m": 2.0,
        "boxes": [[0.8, 0.3, 0.6, 0.4, 0.5, 30.0]], "cylinders": [[-1.0, -0.4, 0.2, 0.8]]}


def world(values, seed=None):
    return make_world(load_section(WorldConfig, values, "[world]"), seed)


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_defaults_are_valid_and_build():
    w = make_world(WorldConfig())
    assert w.terrain_z.shape[0] > 100 and np.isfinite(w.terrain_z).all()
    assert len(w.boxes) == 1  # the wreck


@pytest.mark.parametrize("key, value", [
    ("kind", "lake"), ("size_m", [0.0, 5.0]), ("size_m", [5.0]), ("depth_m", -1.0),
    ("rock_radius_m", [0.5, 0.1]), ("soft_fraction", 1.5), ("boxes", [[1.0, 2.0, 3.0]]),
    ("cylinders", [[0.0, 0.0, -0.2, 1.0]]), ("texture_detail_m", 2.0), ("soft_patches", [[0.0, 0.0]]),
    ("colour", 1)])
def test_bad_values_name_the_key(key, value):
    with pytest.raises(ConfigError, match=key):
        load_section(WorldConfig, {key: value}, "[world]")


def test_flat_floor_range_is_analytic():
    w = world(FLAT)
    rng = np.random.default_rng(1)
    origins = np.column_stack([rng.uniform(-3, 3, 500), rng.uniform(-3, 3, 500), rng.uniform(1, 5, 500)])
    dirs = unit(np.column_stack([rng.normal(0, 0.5, 500), rng.normal(0, 0.5, 500), np.ones(500)]))
    r, n = w.raycast(origins, dirs, 50.0)
    np.testing.assert_allclose(r, (6.0 - origins[:, 2]) / dirs[:, 2], atol=1e-9)
    np.testing.assert_allclose(n, np.tile([0.0, 0.0, -1.0], (500, 1)), atol=1e-12)
    # beyond the grid the floor continues flat at depth_m; upward rays and short ranges miss
    r, _ = w.raycast([[40.0, -30.0, 2.0]], unit([[1.0, 1.0, 1.0]]), 50.0)
    assert r[0] == pytest.approx(4.0 * np.sqrt(3.0))
    r, n = w.raycast([[0.0, 0.0, 2.0], [0.0, 0.0, 2.0]], [[0.0, 0.1, -1.0], [0.0, 0.0, 1.0]], 3.0)
    assert np.isinf(r).all() and not n.any()


def test_tank_walls_and_structures_are_analytic():
    w = world(TANK)
    o = [0.0, 0.0, 1.0]
    r, n = w.raycast(o, [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], 30.0)
    np.testing.assert_allclose(r, [2.0, 2.0, 1.0, 1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(n, [[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1]], atol=1e-12)
    d = unit([1.0, 1.0, 0.0])  # into the corner: the nearer (east) wall first
    assert w.raycast(o, [d], 30.0)[0][0] == pytest.approx(np.sqrt(2.0))
    box_top, cyl_top = w.boxes[0, 6], w.cylinders[0, 3]
    assert box_top == pytest.approx(1.5) and cyl_top == pytest.approx(1.2)
    assert w.boxes[0, 7] > 2.0 and w.cylinders[0, 4] > 2.0  # buried in the floor
    r, n = w.raycast([[0.8, 0.3, 0.2], [-1.0, 0.5, 1.8]], [[0, 0, 1], [0, -1, 0]], 30.0)
    np.testing.assert_allclose(r, [1.5 - 0.2, 0.9 - 0.2], atol=1e-12)
    np.testing.assert_allclose(n, [[0, 0, -1], [0, 1, 0]], atol=1e-12)
    # the box's side, along its own across axis (heading 30 deg)
    a = np.radians(30.0)
    across = np.array([-np.sin(a), np.cos(a), 0.0])
    start = np.array([0.8, 0.3, 1.8]) + 0.9 * across
    r, n = w.raycast(start, [-across], 30.0)
    assert r[0] == pytest.approx(0.9 - 0.2) and n[0] == pytest.approx(across)
    np.testing.assert_allclose(w.seabed_depth_m([0.8, -1.0, 1.5], [0.3, -0.4, -0.8]), [1.5, 1.2, 2.0])
    pts = np.array([[2.0, 0.0, 1.0], [1.5, 0.9, 2.0], [0.8, 0.3, box_top]])
    assert list(w.material_at(pts)) == [WALL, SAND, STRUCTURE]
    assert not w.is_soft(np.zeros(10), np.zeros(10)).any()


def test_relief_hits_lie_on_the_surface():
    w = world({"size_m": [20.0, 20.0], "wreck": False, "rocks_per_100m2": 30.0}, seed=3)
    rng = np.random.default_rng(2)
    n_rays = 4000
    origins = np.column_stack([rng.uniform(-8, 8, n_rays), rng.uniform(-8, 8, n_rays), np.full(n_rays, 8.0)])
    dirs = unit(np.column_stack([rng.normal(0, 0.7, n_rays), rng.normal(0, 0.7, n_rays), np.ones(n_rays)]))
    r, n = w.raycast(origins, dirs, 40.0)
    assert np.isfinite(r).all()
    p = origins + r[:, None] * dirs
    assert np.median(np.abs(w.seabed_depth_m(p[:, 0], p[:, 1]) - p[:, 2])) < 1e-6
    assert np.percentile(np.abs(w.seabed_depth_m(p[:, 0], p[:, 1]) - p[:, 2]), 99) < 1e-3
    # nothing is crossed before the hit: the height above the floor stays positive on the way
    for f in (0.25, 0.5, 0.9, 0.99):
        q = origins + (f * r)[:, None] * dirs
        assert (w.seabed_depth_m(q[:, 0], q[:, 1]) > q[:, 2]).all()
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    assert (n[:, 2] < 0).all()  # normals face the water
    assert (w.material == ROCK).mean() > 0.02


def test_deterministic_from_the_seed():
    small = {"size_m": [12.0, 12.0], "grid_spacing_m": 0.1}
    a, b, c = world(small, 5), world(small, 5), world(small, 6)
    assert np.array_equal(a.terrain_z, b.terrain_z) and not np.array_equal(a.terrain_z, c.terrain_z)
    pts = np.column_stack([np.linspace(-5, 5, 300), np.linspace(-2, 4, 300), np.full(300, 10.0)])
    assert np.array_equal(a.reflectance(pts), b.reflectance(pts))
    assert np.abs(a.reflectance(pts) - c.reflectance(pts)).mean() > 0.02


def test_texture_has_fine_detail_filtered_by_footprint():
    w = world(FLAT)
    x = np.arange(2000) * 0.001  # 1 mm steps along a 2 m line on the floor
    pts = np.column_stack([x, np.zeros_like(x), np.full_like(x, 6.0)])
    grey = w.reflectance(pts).mean(axis=1)
    assert ((grey >= 0) & (grey <= 1)).all()
    fine = np.abs(np.diff(grey[::5])).mean()  # change over 5 mm
    assert fine > 0.01
    coarse = np.abs(np.diff(w.reflectance(pts, footprint_m=0.05).mean(axis=1)[::5])).mean()
    assert coarse < 0.5 * fine


def test_floor_texture_is_planar_and_walls_vary_with_depth():
    w = world(TANK)
    ne = np.column_stack([np.linspace(-1.5, 1.5, 200), np.linspace(-0.7, 0.7, 200)])
    floor = w.reflectance(np.column_stack([ne, np.full(200, 2.0)]))
    assert (w.material_at(np.column_stack([ne, np.full(200, 2.0)])) == SAND).all()
    # planar noise: a function of north and east only, so the floor has no seams or stretch
    planar = fractal_noise(np.column_stack([ne, np.zeros(200)]), 0.5, 0.01, 0.85, 7, planar=True)
    np.testing.assert_array_equal(planar, fractal_noise(np.column_stack([ne, np.full(200, 3.3)]), 0.5, 0.01,
                                                        0.85, 7, planar=True))
    # the east wall in 3D: its texture changes down the wall at a fixed north
    down = np.column_stack([np.full(200, 0.5), np.full(200, 1.0), np.linspace(0.2, 1.8, 200)])
    assert (w.material_at(down) == WALL).all()
    wall = w.reflectance(down).mean(axis=1)
    assert np.abs(np.diff(wall)).mean() > 0.005 and floor.std() > 0.02


def test_soft_patches_cover_the_configured_fraction():
    w = world({"soft_fraction": 0.3, "size_m": [60.0, 60.0], "grid_spacing_m": 0.25}, seed=2)
    nn, ee = np.meshgrid(np.linspace(-29, 29, 120), np.linspace(-29, 29, 120))
    soft = w.is_soft(nn, ee)
    assert soft.shape == nn.shape and 0.2 < soft.mean() < 0.4
    assert not world({"soft_fraction": 0.0}).is_soft(nn, ee).any()
    patch = world({"soft_fraction": 0.0, "soft_patches": [[3.0, -2.0, 1.5]]})
    assert list(patch.is_soft([3.0, 4.4, 4.6, 3.0], [-2.0, -2.0, -2.0, 0.0])) == [True, True, False, False]


def test_save_truth_writes_the_floor(tmp_path):
    w = world(TANK)
    npz_path, ply_path = w.save_truth(tmp_path)
    assert npz_path == tmp_path / "truth" / "seabed.npz"
    z = np.load(npz_path)
    h, wd = z["z_down_m"].shape
    i, j = 30, 26
    north = z["origin_ne_m"][0] + i * z["spacing_m"]
    east = z["origin_ne_m"][1] + j * z["spacing_m"]
    assert z["z_down_m"][i, j] == pytest.approx(w.seabed_depth_m(north, east), abs=1e-5)
    assert (z["z_down_m"] < 1.9).any()  # the structures are in the truth
    np.testing.assert_allclose(z["walls_ne_m"], [-2, 2, -1, 1])
    header = ply_path.read_bytes()[:400].decode("ascii", "replace")
    assert header.startswith("ply\nformat binary_little_endian") and f"element vertex {h * wd}" in header
