import math

import laspy
import numpy as np
import pytest

from stereo_rig.core.geodesy import GeodesyError, ned_to_geodetic, to_utm
from visnav.mapping.georef import GeorefError, write_laz

ORIGIN = (43.69, 7.29)


def cloud(n=2000, seed=0):
    rng = np.random.default_rng(seed)
    points = np.column_stack([rng.uniform(-400, 400, n), rng.uniform(-400, 400, n), rng.uniform(5, 40, n)])
    return points + rng.uniform(0, 1e-3, (n, 3)), rng.uniform(0, 1, (n, 3))


def test_laz_round_trips_to_a_millimetre_in_utm_with_elevation_up(tmp_path):
    points, colours = cloud()
    doc = write_laz(points, colours, None, ORIGIN, tmp_path / "cloud.laz")
    las = laspy.read(tmp_path / "cloud.laz")
    lat, lon = ned_to_geodetic(points[:, 0], points[:, 1], ORIGIN)
    e, n = to_utm(lat, lon, 32632)
    assert las.header.version == "1.4" and las.header.point_format.id == 7
    assert las.header.are_points_compressed and len(las.points) == len(points) == doc["points"]
    assert np.max(np.abs(np.asarray(las.x) - e)) <= 1e-3 and np.max(np.abs(np.asarray(las.y) - n)) <= 1e-3
    assert np.max(np.abs(np.asarray(las.z) + points[:, 2])) <= 1e-3
    assert np.all(np.asarray(las.z) < 0)
    assert np.allclose(las.header.scales, 1e-3) and np.all(np.abs(las.header.offsets - [e.min(), n.min(),
                                                                                       -40]) < 2)
    assert np.array_equal(np.asarray(las.red), np.round(colours[:, 0] * 65535).astype(np.uint16))
    assert doc["epsg"] == 32632 and doc["bounds_m"]["min"][0] == pytest.approx(e.min())


def test_the_crs_is_an_ogc_wkt_record_with_the_global_encoding_bit(tmp_path):
    points, colours = cloud(10)
    write_laz(points, colours, None, ORIGIN, tmp_path / "cloud.laz")
    header = laspy.read(tmp_path / "cloud.laz").header
    wkt = [v for v in header.vlrs if v.record_id == 2112 and v.user_id == "LASF_Projection"]
    assert len(wkt) == 1 and "UTM zone 32N" in wkt[0].string and 'AUTHORITY["EPSG","32632"]' in wkt[0].string
    assert header.global_encoding.wkt


def test_normals_are_turned_into_grid_east_north_up(tmp_path):
    points, colours = cloud(3)
    normals = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]])
    write_laz(points, colours, normals, ORIGIN, tmp_path / "cloud.laz")
    las = laspy.read(tmp_path / "cloud.laz")
    got = np.column_stack([las["NormalX"], las["NormalY"], las["NormalZ"]])
    gamma = math.atan(math.tan(math.radians(ORIGIN[1] - 9.0)) * math.sin(math.radians(ORIGIN[0])))
    # grid north lies gamma east of true north, so true north points -gamma on the grid
    expected = [[-math.sin(gamma), math.cos(gamma), 0], [math.cos(gamma), math.sin(gamma), 0], [0, 0, 1]]
    assert np.allclose(got, expected, atol=2e-4)
    assert abs(got[0, 0]) > 0.01   # the convergence (about 1.2 deg here) is not ignored


def test_a_failed_write_leaves_no_file(tmp_path):
    points, colours = cloud(10)
    with pytest.raises(GeorefError, match="colours: values"):
        write_laz(points, colours * 2, None, ORIGIN, tmp_path / "cloud.laz")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("points, colours, normals, words", [
    (np.zeros((5, 2)), np.zeros((5, 3)), None, r"points_ned: expected shape \(N, 3\)"),
    (np.full((5, 3), np.nan), np.zeros((5, 3)), None, "points_ned: 5 rows are not finite"),
    (np.zeros((5, 3)), np.zeros((4, 3)), None, r"colours: expected shape \(5, 3\)"),
    (np.zeros((5, 3)), np.zeros((5, 3)), np.zeros((3, 3)), r"normals: expected shape \(5, 3\)"),
    (np.zeros((0, 3)), np.zeros((0, 3)), None, "no points"),
])
def test_bad_arrays_are_named(tmp_path, points, colours, normals, words):
    with pytest.raises(GeorefError, match=words):
        write_laz(points, colours, normals, ORIGIN, tmp_path / "cloud.laz")


def test_a_bad_origin_is_named(tmp_path):
    with pytest.raises(GeodesyError, match="origin: latitude 143"):
        write_laz(np.zeros((1, 3)), np.zeros((1, 3)), None, (143.0, 7.0), tmp_path / "cloud.laz")
