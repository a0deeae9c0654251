"""Trajectories for GIS tools: GeoJSON and GPX beside the TUM (stereo_rig.core.track_files)."""
import json
import math
import xml.etree.ElementTree as ET
from datetime import datetime, timezone

import numpy as np
import pytest

from stereo_rig.core.geodesy import WGS84_A_M, WGS84_E2, geodetic_to_ned, ned_to_geodetic
from stereo_rig.core.track_files import geo_paths, iso_utc, write_trajectory
from stereo_rig.core.trajectory import Trajectory, read_tum

GPX = {"g": "http://www.topografix.com/GPX/1/1"}
T0 = 1767225600.0          # 2026-01-01T00:00:00Z


def track(north, east, depth=None):
    n = len(north)
    depth = np.zeros(n) if depth is None else depth
    return Trajectory(T0 + 0.25 * np.arange(n), np.column_stack([north, east, depth]), np.tile([0, 0, 0, 1.0], (n, 1)))


def test_on_the_equator_a_kilometre_is_the_ellipsoids_radii(tmp_path):
    """1 km north at the equator is 1000 / (a (1 - e^2)) rad of latitude; 1 km east is 1000 / a rad of longitude."""
    paths = write_trajectory(tmp_path / "t.tum", track([0.0, 1000.0, 0.0], [0.0, 0.0, 1000.0]), "test: square",
                             (0.0, 10.0))
    assert [p.name for p in paths] == ["t.tum", "t.geojson", "t.gpx"]
    lon, lat = np.array(json.loads(paths[1].read_text())["features"][0]["geometry"]["coordinates"]).T
    assert lat[1] == pytest.approx(math.degrees(1000 / (WGS84_A_M * (1 - WGS84_E2))), abs=1e-8)
    assert lon[2] == pytest.approx(10.0 + math.degrees(1000 / WGS84_A_M), abs=1e-8)
    assert lat[0] == 0.0 and lon[0] == 10.0 and lon[1] == 10.0 and lat[2] == 0.0


def test_geojson_and_gpx_round_trip_to_the_local_positions_with_their_times(tmp_path):
    rng = np.random.default_rng(3)
    origin = (-45.1, -70.3)                                       # south and west
    traj = track(rng.uniform(-800, 800, 50), rng.uniform(-800, 800, 50), rng.uniform(0, 60, 50))
    tum, geojson, gpx = write_trajectory(tmp_path / "nav.tum", traj, "test: random walk", origin)
    assert (geojson, gpx) == geo_paths(tum)
    doc = json.loads(geojson.read_text())
    feature = doc["features"][0]
    lon, lat = np.array(feature["geometry"]["coordinates"]).T
    expected_lat, expected_lon = ned_to_geodetic(traj.position_m[:, 0], traj.position_m[:, 1], origin)
    assert np.abs(lat - expected_lat).max() < 1e-8 and np.abs(lon - expected_lon).max() < 1e-8
    back = np.column_stack(geodetic_to_ned(lat, lon, origin))
    assert np.abs(back - traj.position_m[:, :2]).max() < 2e-3                  # 8 decimals: about 1 mm
    props = feature["properties"]
    assert np.allclose(props["t_s"], traj.t_s) and np.allclose(props["depth_m"], traj.position_m[:, 2], atol=1e-4)
    assert props["time_start"] == "2026-01-01T00:00:00.000Z" and props["source"] == "test: random walk"
    root = ET.parse(gpx).getroot()
    assert root.tag == "{http://www.topografix.com/GPX/1/1}gpx" and root.get("version") == "1.1"
    points = root.findall("g:trk/g:trkseg/g:trkpt", GPX)
    assert len(points) == len(traj)
    assert np.allclose([float(p.get("lat")) for p in points], expected_lat, atol=1e-8)
    assert np.allclose([float(p.get("lon")) for p in points], expected_lon, atol=1e-8)
    assert np.allclose([float(p.find("g:ele", GPX).text) for p in points], -traj.position_m[:, 2], atol=1e-3)
    when = [datetime.strptime(p.find("g:time", GPX).text, "%Y-%m-%dT%H:%M:%S.%fZ").replace(tzinfo=timezone.utc)
            for p in points]
    assert np.allclose([w.timestamp() for w in when], traj.t_s, atol=1e-3)
    assert read_tum(tum).t_s.tolist() == pytest.approx(traj.t_s.tolist())
    assert "origin lat -45.10000000 lon -70.30000000" in tum.read_text().splitlines()[0]


def test_without_an_origin_only_the_tum_is_written(tmp_path):
    paths = write_trajectory(tmp_path / "t.tum", track([0.0, 1.0], [0.0, 1.0]), "test: local")
    assert paths == [tmp_path / "t.tum"] and sorted(p.name for p in tmp_path.iterdir()) == ["t.tum"]
    assert (tmp_path / "t.tum").read_text().startswith("# test: local; local frame, no geodetic origin\n")


def test_a_single_pose_is_a_point(tmp_path):
    _, geojson, _ = write_trajectory(tmp_path / "t.tum", track([5.0], [0.0]), "test: one pose", (10.0, 20.0))
    geometry = json.loads(geojson.read_text())["features"][0]["geometry"]
    assert geometry["type"] == "Point" and geometry["coordinates"][1] > 10.0


def test_iso_utc_is_milliseconds_with_z():
    text = iso_utc([T0, T0 + 3661.2345])
    assert text.tolist() == ["2026-01-01T00:00:00.000Z", "2026-01-01T01:01:01.234Z"]
    assert datetime.fromtimestamp(T0, timezone.utc).isoformat().startswith(text[0][:19])
