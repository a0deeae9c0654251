import json
import math

import numpy as np
import open3d as o3d
import pytest
import rasterio

from stereo_rig.core.geodesy import from_utm, geodetic_to_ned
from stereo_rig.core.georaster import RasterError
from visnav.mapping.layers import (SOURCE_NONE, SOURCE_SONAR, SOURCE_STEREO, LayersError, Rigid2D, SonarGrid,
                                   build_layers, register_sonar, write_layers)
from stereo_rig.core.trajectory import Trajectory

ORIGIN = (43.69, 7.29)
CELL = 0.5


def depth_down_m(north, east):
    return 20.0 + 0.1 * north - 0.05 * east


def plane_mesh(north=(0.0, 40.0), east=(0.0, 30.0), step=2.0):
    """A tilted plane in world NED over the box, z down = depth_down_m."""
    n, e = np.meshgrid(np.arange(north[0], north[1] + 1e-9, step), np.arange(east[0], east[1] + 1e-9, step),
                       indexing="ij")
    vertices = np.column_stack([n.ravel(), e.ravel(), depth_down_m(n, e).ravel()])
    rows, cols = n.shape
    k = np.arange(rows * cols).reshape(rows, cols)[:-1, :-1].ravel()
    triangles = np.concatenate([np.column_stack([k, k + cols, k + 1]),
                                np.column_stack([k + 1, k + cols, k + cols + 1])])
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(triangles))


def intensity_at(north_s, east_s):
    """The synthetic sonar's echo, linear in its own frame."""
    return 0.2 + 0.004 * north_s + 0.003 * east_s


def sonar_grid(mpp=0.25):
    """Sonar seen over north -20..60, east -20..50 of its own frame, unseen where north > 50 and east > 40."""
    rows, cols = int(80 / mpp) + 1, int(70 / mpp) + 1
    n = 60.0 - np.arange(rows)[:, None] * mpp
    e = -20.0 + np.arange(cols)[None, :] * mpp
    image = intensity_at(n, e) + 0 * e
    image[(n > 50) & (e > 40)] = np.nan
    return SonarGrid(image, 60.0, -20.0, mpp)


TRACK = np.array([[0.0, 0.0], [10.0, 5.0], [20.0, 10.0], [30.0, 20.0], [45.0, 35.0]])
T_MAP_SONAR = Rigid2D(math.radians(10.0), 3.0, -2.0)


def read_tif(path):
    with rasterio.open(path) as src:
        return src.read(), src.transform, src.crs, src.descriptions, src.tags()


def cell_centres(transform, shape):
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]]
    return transform @ (cols + 0.5, rows + 0.5)


def test_elevation_is_the_plane_at_each_utm_cell_centre(tmp_path):
    doc = write_layers(tmp_path, plane_mesh(), TRACK, CELL, origin_lat_lon=ORIGIN)
    bands, transform, crs, descriptions, tags = read_tif(tmp_path / "layers.tif")
    assert crs.to_epsg() == 32632 and doc["grid"]["crs"] == "EPSG:32632"
    assert (transform.a, transform.b, transform.d, transform.e) == (CELL, 0.0, 0.0, -CELL)
    assert transform.c % CELL == 0 and transform.f % CELL == 0
    assert descriptions[0] == "elevation_up_m" and descriptions[2].startswith("source")
    x, y = cell_centres(transform, bands[0].shape)
    stereo = bands[2] == SOURCE_STEREO
    north, east = geodetic_to_ned(*from_utm(x[stereo], y[stereo], 32632), ORIGIN)
    assert np.max(np.abs(bands[0][stereo] + depth_down_m(north, east))) < 1e-3
    assert np.all(np.isnan(bands[0][~stereo]))
    assert doc["areas_m2"]["stereo"] == pytest.approx(40 * 30, rel=0.03)
    assert json.loads(tags["source_codes"]) == {"0": "none", "1": "stereo", "2": "sonar only"}


def test_without_an_origin_the_grid_is_local_metres_with_no_crs(tmp_path):
    doc = write_layers(tmp_path, plane_mesh(), TRACK, CELL)
    bands, transform, crs, _, tags = read_tif(tmp_path / "layers.tif")
    assert crs is None and doc["grid"]["crs"] is None and "local grid, no CRS" in doc["grid"]["frame"]
    assert "no CRS" in tags["frame"]
    assert (transform.c, transform.f) == (0.0, 45.0)   # west edge east 0 m, north edge north 45 m (track end)
    east, north = cell_centres(transform, bands[0].shape)
    stereo = bands[2] == SOURCE_STEREO
    assert np.max(np.abs(bands[0][stereo] + depth_down_m(north[stereo], east[stereo]))) < 1e-4
    assert stereo[bands[0].shape[0] - 1, 0] and not stereo[0, -1]   # south-west corner on the mesh


def test_sonar_is_resampled_through_the_registration(tmp_path):
    doc = write_layers(tmp_path, plane_mesh(), TRACK, CELL, sonar=sonar_grid(), T_map_sonar=T_MAP_SONAR,
                       origin_lat_lon=ORIGIN)
    bands, transform, *_ = read_tif(tmp_path / "layers.tif")
    x, y = cell_centres(transform, bands[1].shape)
    north, east = geodetic_to_ned(*from_utm(x, y, 32632), ORIGIN)
    sonar_ne = T_MAP_SONAR.inverse(np.stack([north, east], axis=-1))
    inner = ((sonar_ne[..., 0] > -19.5) & (sonar_ne[..., 0] < 59.5) & (sonar_ne[..., 1] > -19.5)
             & (sonar_ne[..., 1] < 49.5) & ~((sonar_ne[..., 0] > 49.5) & (sonar_ne[..., 1] > 39.5)))
    expected = intensity_at(sonar_ne[..., 0], sonar_ne[..., 1])
    assert inner.sum() > 10000
    assert np.max(np.abs(bands[1][inner] - expected[inner])) < 1e-5
    outside = (sonar_ne[..., 0] > 60.5) | (sonar_ne[..., 1] < -20.5) | ((sonar_ne[..., 0] > 50.5)
                                                                       & (sonar_ne[..., 1] > 40.5))
    assert outside.any() and np.all(np.isnan(bands[1][outside]))
    assert doc["areas_m2"]["sonar"] == pytest.approx(80 * 70 - 10 * 10, rel=0.02)
    assert doc["areas_m2"]["sonar_only"] == pytest.approx(doc["areas_m2"]["sonar"] - 40 * 30, rel=0.02)
    assert doc["sonar_registration"]["yaw_deg"] == pytest.approx(10.0)


def test_source_codes_prefer_stereo_then_sonar():
    layers = build_layers(plane_mesh(), TRACK, CELL, sonar=sonar_grid(), T_map_sonar=T_MAP_SONAR)
    g = layers.grid
    source = layers.source
    cell = lambda north, east: (int((g.y0_m - north) / CELL), int((east - g.x0_m) / CELL))
    assert source[cell(20.0, 15.0)] == SOURCE_STEREO
    assert source[cell(-10.0, 15.0)] == SOURCE_SONAR and np.isnan(layers.elevation_up_m[cell(-10.0, 15.0)])
    sonar_unseen = T_MAP_SONAR.apply(np.array([58.0, 48.0]))
    assert source[cell(*sonar_unseen)] == SOURCE_NONE
    assert set(np.unique(source)) == {SOURCE_NONE, SOURCE_STEREO, SOURCE_SONAR}


def test_without_a_mesh_only_sonar_cells_are_filled():
    layers = build_layers(None, TRACK, CELL, sonar=sonar_grid())
    assert np.all(np.isnan(layers.elevation_up_m)) and layers.areas_m2()["stereo"] == 0
    assert set(np.unique(layers.source)) == {SOURCE_NONE, SOURCE_SONAR}


def test_the_preview_draws_both_kinds_of_track(tmp_path):
    import matplotlib.image

    low = np.array([False, False, True, True, False])
    write_layers(tmp_path, plane_mesh(), TRACK, CELL, sonar=sonar_grid(), low_visibility=low,
                 origin_lat_lon=ORIGIN, title="Synthetic dive")
    image = matplotlib.image.imread(tmp_path / "layers.png")[..., :3]
    red = np.all(np.abs(image - [0.839, 0.153, 0.157]) < 0.05, axis=-1)
    orange = np.all(np.abs(image - [1.0, 0.498, 0.055]) < 0.05, axis=-1)
    assert red.sum() > 50 and orange.sum() > 50


def trajectory(t_s, ne):
    return Trajectory(t_s, np.column_stack([ne, np.full(len(t_s), 5.0)]), np.tile([0, 0, 0, 1.0], (len(t_s), 1)))


def lawnmower(t_s):
    return np.column_stack([20 * np.sin(t_s / 40), 0.5 * t_s])


def test_register_sonar_recovers_a_known_rigid_offset():
    rng = np.random.default_rng(4)
    t_map = np.arange(0.0, 200.0, 0.2)
    t_sonar = np.arange(-10.3, 210.0, 1.0)
    truth = Rigid2D(math.radians(-7.0), 4.0, -2.5)
    sonar_ne = truth.inverse(lawnmower(t_sonar)) + rng.normal(0, 0.02, (len(t_sonar), 2))
    fit = register_sonar(trajectory(t_sonar, sonar_ne), trajectory(t_map, lawnmower(t_map)))
    assert fit.pairs == 200   # the sonar poses inside the map trajectory's span
    assert math.degrees(fit.yaw_rad) == pytest.approx(-7.0, abs=0.05)
    assert fit.north_m == pytest.approx(4.0, abs=0.02) and fit.east_m == pytest.approx(-2.5, abs=0.02)
    assert 0.015 < fit.rms_m < 0.04
    ne = np.array([[1.0, 2.0], [-3.0, 7.0]])
    assert np.allclose(fit.inverse(fit.apply(ne)), ne)


def test_register_sonar_refuses_what_it_cannot_fit():
    t = np.arange(0.0, 10.0)
    with pytest.raises(LayersError, match="fewer than 2 poses inside"):
        register_sonar(trajectory(t + 100, lawnmower(t)), trajectory(t, lawnmower(t)))
    with pytest.raises(LayersError, match="rotation is undetermined"):
        register_sonar(trajectory(t, np.zeros((10, 2))), trajectory(t, lawnmower(t)))


def test_sonar_grid_reads_a_sonar_map_folder(tmp_path):
    np.save(tmp_path / "map.npy", np.array([[0.5, np.nan]]))
    (tmp_path / "map.json").write_text(json.dumps({"origin_north_m": 3.0, "origin_east_m": -1.0,
                                                   "metres_per_pixel": 0.2}))
    grid = SonarGrid.read(tmp_path)
    assert grid.sample(np.array([3.0, 3.0]), np.array([-1.0, -0.8])) == pytest.approx([0.5, np.nan],
                                                                                      nan_ok=True)
    (tmp_path / "map.json").write_text("{}")
    with pytest.raises(LayersError, match="map.json: no origin_north_m"):
        SonarGrid.read(tmp_path)


@pytest.mark.parametrize("kwargs, words", [
    (dict(cell_m=0.0), "cell_m 0.0: must be a positive"),
    (dict(cell_m=0.001), "exceed 25000000; choose larger cells"),
    (dict(track_ne=np.zeros((3, 3))), r"track: expected finite \(N, 2\)"),
    (dict(low_visibility=np.zeros(2, bool)), r"low_visibility: expected shape \(5,\)"),
])
def test_bad_input_is_named_and_writes_nothing(tmp_path, kwargs, words):
    args = dict(mesh=plane_mesh(), track_ne=TRACK, cell_m=CELL) | kwargs
    with pytest.raises(RasterError, match=words):         # LayersError, or the grid's own RasterError
        write_layers(tmp_path / "out", **args)
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


def test_a_bad_sonar_map_is_named():
    with pytest.raises(LayersError, match=r"sonar map: expected a 2-D array"):
        SonarGrid(np.zeros(4), 0.0, 0.0, 0.1)
    with pytest.raises(LayersError, match="metres_per_pixel -1"):
        SonarGrid(np.zeros((2, 2)), 0.0, 0.0, -1.0)


def test_the_preview_samples_large_layers_at_their_coarse_cell_centres(monkeypatch):
    import visnav.mapping.layers as layers_module

    monkeypatch.setattr(layers_module, "PREVIEW_MAX_PX", 30)
    layers = build_layers(plane_mesh(), TRACK, CELL)
    coarse = layers_module._for_preview(layers)
    step = math.ceil(max(layers.source.shape) / 30)
    assert step % 2 == 1 and max(coarse.source.shape) <= 30 and coarse.grid.cell_m == CELL * step
    east, north = coarse.grid.centres_xy()
    stereo = coarse.source == SOURCE_STEREO
    assert stereo.sum() > 100
    assert np.max(np.abs(coarse.elevation_up_m[stereo] + depth_down_m(north[stereo], east[stereo]))) < 1e-4
