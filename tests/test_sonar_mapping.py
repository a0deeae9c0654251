"""Scan formation, the SSF loop on a synthetic tank, and `visnav sonar map` with its bad-input cases."""
import json
import math

import numpy as np
import pytest

from stereo_rig.core.config import ConfigError
from visnav.cli import main
from visnav.sonar.map_dive import DEFAULT_CONFIG, beam_yaw_body, load_mapping_config
from visnav.sonar.mapping import MappingConfig, SonarMapper
from visnav.sonar.protocol import encode_device_data
from visnav.sonar.scan_formation import ScanConfig, ScanLines, box_resample
from visnav.sonar.synthetic import (DeadReckoningErrors, dead_reckoning, planar_trajectory,
                                    scan_lines, tank_segments, write_sonar_dive, zigzag_path)
from stereo_rig.core.trajectory import interpolate_rows, read_tum, write_tum
from visnav.sonar.viewer_log import ViewerLogWriter

START_S = 1767225600.0


@pytest.fixture(scope="module")
def tank_run():
    """One lap of the zig-zag in the synthetic tank: truth, dead reckoning, scan lines (about 100 s)."""
    rng = np.random.default_rng(0)
    t, truth = zigzag_path(legs=4)
    dr = dead_reckoning(t, truth, DeadReckoningErrors(gyro_bias_deg_s=0.1), rng)
    return t, truth, dr, scan_lines(t, truth, dr, tank_segments(), rng)


def test_box_resample_keeps_the_mean_on_coarser_and_finer_grids():
    samples = np.random.default_rng(0).random(100)
    coarse = box_resample(samples, 2.0, 0.1, 20)
    assert np.allclose(coarse, samples.reshape(20, 5).mean(1))
    fine = box_resample(samples, 2.0, 0.01, 200)
    assert np.allclose(fine[::2], samples) and np.allclose(fine[1::2], samples)


def test_a_line_is_rendered_where_its_frame_puts_it():
    store = ScanLines(0.01, 2.0, ScanConfig(min_range_m=0.0, intensity_threshold=0.0))
    echo = np.zeros(200)
    echo[99] = 1.0                                     # an echo at 0.995 m
    # Node 1 is the vehicle at (1, 2) facing east; its sonar looks 90 degrees to the right: south.
    nodes = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, math.pi / 2]])
    store.add(1, np.array([0.0, 0.0, math.pi / 2]), echo, 2.0)
    x, y, v = store.points(np.array([0]), nodes)
    hit = np.argmax(v)
    assert np.allclose([x[hit], y[hit]], [1.0 - 0.995, 2.0], atol=1e-6)
    n, cell = 128, 0.05
    img = store.render(np.array([0]), nodes, 0, n, cell)     # in node 0's frame (the world here)
    ix, iy = np.unravel_index(np.argmax(img), img.shape)
    assert abs((ix - (n - 1) / 2) * cell - 0.005) <= cell and abs((iy - (n - 1) / 2) * cell - 2.0) <= cell
    # The graph moves node 1: the same line rendered again follows it.
    nodes[1, 0] += 0.5
    img2 = store.render(np.array([0]), nodes, 0, n, cell)
    ix2, _ = np.unravel_index(np.argmax(img2), img2.shape)
    assert abs((ix2 - ix) * cell - 0.5) <= cell


def test_map_fills_between_beams_but_keeps_sampled_cells():
    """A full turn in 1.8 deg steps to 10 m over a 2 cm grid: at 10 m the beams are 31 cm apart. Every cell of
    the swept annulus has a value, cells hit by a line keep their own mean, and nothing is filled beyond
    half a gap from the sweep."""
    from visnav.sonar.scan_formation import fill_radius_cells, render_map
    store = ScanLines(0.02, 10.0, ScanConfig(min_range_m=0.0, intensity_threshold=0.0))
    angles = np.radians(np.arange(0, 360, 1.8))
    for k, a in enumerate(angles):
        store.add(0, np.array([0.0, 0.0, a]), np.full(500, 0.2 + 0.6 * (k % 2)), 10.0)   # odd lines brighter
    nodes = np.zeros((1, 3))
    m = render_map(store, nodes, 0.02)
    assert fill_radius_cells(store, nodes, 0.02) == 8
    north = m.north0_m - np.arange(m.mean.shape[0])[:, None] * 0.02
    east = m.east0_m + np.arange(m.mean.shape[1])[None, :] * 0.02
    r = np.hypot(north, east)
    assert np.isfinite(m.mean[(r > 0.5) & (r < 9.9)]).all()
    assert np.isnan(m.mean[r > 10.4]).all()
    line = store.points(np.array([1]), nodes)                  # an odd line's own cells keep 0.8
    rows = np.rint((m.north0_m - line[0]) / 0.02).astype(int)
    cols = np.rint((line[1] - m.east0_m) / 0.02).astype(int)
    assert np.median(m.mean[rows, cols][200:]) > 0.7


def test_beam_yaw_follows_the_mount():
    a = np.radians([0.0, 90.0])
    assert np.allclose(beam_yaw_body(np.eye(3), a), a)
    upside_down = np.diag([1.0, -1.0, -1.0])             # rolled 180 degrees: the head turns the other way
    assert np.allclose(beam_yaw_body(upside_down, a), -a)


def run_mapper(lines, method):
    cfg = MappingConfig(method=method)
    m = SonarMapper(cfg, lines.range_m)
    for i in range(len(lines.t_s)):
        m.add_line(lines.t_s[i], lines.dr[i], lines.beam_yaw_rad[i], lines.samples[i], lines.range_m)
    return m.finish()


def test_ssf_reduces_the_dead_reckoning_error(tank_run):
    t, truth, dr, lines = tank_run
    result = run_mapper(lines, "ssf")
    gt = interpolate_rows(lines.t_s, lines.truth, result.t_s)
    err = np.hypot(*(result.poses[:, :2] - gt[:, :2]).T).mean()
    err_dr = np.hypot(*(result.dr_poses[:, :2] - gt[:, :2]).T).mean()
    assert err_dr > 0.1
    assert err < 0.6 * err_dr
    accepted = [d for d in result.diagnostics if d["accepted"]]
    assert len(accepted) >= 0.8 * len(result.diagnostics) > 0
    assert {"kind", "peak", "sd_x_m", "sd_yaw_deg", "reason"} <= set(result.diagnostics[0])
    assert result.lines == len(lines.t_s)


def test_conventional_scan_slam_runs_on_the_same_lines(tank_run):
    *_, lines = tank_run
    result = run_mapper(lines, "conventional")
    gt = interpolate_rows(lines.t_s, lines.truth, result.t_s)
    err_dr = np.hypot(*(result.dr_poses[:, :2] - gt[:, :2]).T).mean()
    assert np.hypot(*(result.poses[:, :2] - gt[:, :2]).T).mean() < err_dr


@pytest.fixture(scope="module")
def tank_dive(tank_run, tmp_path_factory):
    t, truth, dr, lines = tank_run
    folder = write_sonar_dive(tmp_path_factory.mktemp("tank") / "dive", lines, START_S)
    write_tum(folder.parent / "dr.tum", planar_trajectory(t + START_S, dr), source="test: dead reckoning")
    return folder


def test_sonar_map_command_writes_the_contract(tank_dive, tmp_path):
    out = tmp_path / "map"
    assert main(["sonar", "map", str(tank_dive), "--trajectory", str(tank_dive.parent / "dr.tum"), "--out", str(out)]) == 0
    info = json.loads((out / "map.json").read_text())
    grid = np.load(out / "map.npy")
    assert list(grid.shape) == info["shape"] and info["metres_per_pixel"] > 0 and "north" in info["frame"]
    traj = read_tum(out / "trajectory.tum")
    assert len(traj) == info["nodes"] > 0
    # The pillar (1.2..1.35 m north, 1.3..1.45 m east) is where map.json's origin and cell size place it.
    cell = info["metres_per_pixel"]
    row = round((info["origin_north_m"] - 1.275) / cell)
    col = round((1.375 - info["origin_east_m"]) / cell)
    k = round(0.12 / cell)
    assert np.nanmax(grid[row - k:row + k + 1, col - k:col + k + 1]) > 0.5 * np.nanpercentile(grid, 99.9)
    assert (out / "map.png").stat().st_size > 0 and (out / "registrations.csv").exists()


def test_damaged_lines_are_counted_and_the_rest_mapped(tank_dive, tmp_path):
    """A log with a zero-sample line and an out-of-range angle among good lines."""
    import shutil
    dive = tmp_path / "dive"
    shutil.copytree(tank_dive, dive)
    log = dive / "sonar" / "ping360.bin"
    from visnav.sonar.viewer_log import ScanLineReader
    good = list(ScanLineReader(tank_dive / "sonar" / "ping360.bin"))
    with ViewerLogWriter(log, flush_each=False) as w:
        for i, line in enumerate(good):
            w.write(line.time_s, line.data.encode())
            if i == 100:
                w.write(line.time_s, encode_device_data(10, np.zeros(0, np.uint8)))
            if i == 200:
                w.write(line.time_s, encode_device_data(450, np.zeros(200, np.uint8)))
    out = tmp_path / "map"
    assert main(["sonar", "map", str(dive), "--trajectory", str(tank_dive.parent / "dr.tum"), "--out", str(out)]) == 0
    info = json.loads((out / "map.json").read_text())
    assert info["scan_lines"] == len(good)
    skipped = {k: v for k, v in info["skipped"].items() if k != "issues"}
    assert sum(skipped.values()) == 2 and len(info["skipped"]["issues"]) == 2


def test_a_persian_digit_log_gives_the_same_map(tank_dive, tmp_path):
    """The dive's log rewritten as Ping Viewer writes it on a Persian Windows (record times in U+06F0..U+06F9)."""
    import shutil
    from visnav.sonar.viewer_log import ScanLineReader
    dive = tmp_path / "dive"
    shutil.copytree(tank_dive, dive)
    lines = list(ScanLineReader(tank_dive / "sonar" / "ping360.bin"))
    with ViewerLogWriter(dive / "sonar" / "ping360.bin", flush_each=False, zero_digit="\u06f0") as w:
        for line in lines:
            w.write(line.time_s, line.data.encode())
    assert "\u06f0".encode("utf-16-be") in (dive / "sonar" / "ping360.bin").read_bytes()[:400]
    maps = {}
    for name, folder in (("ascii", tank_dive), ("persian", dive)):
        out = tmp_path / f"map-{name}"
        assert main(["sonar", "map", str(folder), "--trajectory", str(tank_dive.parent / "dr.tum"),
                     "--out", str(out)]) == 0
        maps[name] = json.loads((out / "map.json").read_text()), np.load(out / "map.npy")
    assert maps["persian"][0]["scan_lines"] == maps["ascii"][0]["scan_lines"] == len(lines)
    assert np.array_equal(maps["persian"][1], maps["ascii"][1], equal_nan=True)


def test_a_dive_without_navigation_is_mapped_from_the_sonar_alone(tank_dive, tmp_path, capsys):
    out = tmp_path / "map"
    assert main(["sonar", "map", str(tank_dive), "--out", str(out)]) == 0
    info = json.loads((out / "map.json").read_text())
    assert any("no navigation" in n for n in info["notes"])
    assert "no navigation" in capsys.readouterr().err
    assert (out / "trajectory.tum").exists() and info["closures_accepted"] > 0


def test_a_dive_without_sonar_log_is_a_clear_error(tank_dive, tmp_path, capsys):
    import shutil
    dive = tmp_path / "dive"
    shutil.copytree(tank_dive, dive)
    (dive / "sonar" / "ping360.bin").unlink()
    assert main(["sonar", "map", str(dive), "--trajectory", str(tank_dive.parent / "dr.tum"),
                 "--out", str(tmp_path / "map")]) == 1
    assert "ping360.bin" in capsys.readouterr().err


def test_mapping_config_file(tmp_path):
    assert load_mapping_config(DEFAULT_CONFIG).scan.size_px in (128, 256)
    bad = tmp_path / "sonar.toml"
    bad.write_text("[map]\nr_lc_m = 0.5\n[map.scan]\nsize_px = 100\n")
    with pytest.raises(ConfigError, match=r"\[map\].scan.size_px"):
        load_mapping_config(bad)
    bad.write_text("[map]\nbogus = 1\n")
    with pytest.raises(ConfigError, match="bogus"):
        load_mapping_config(bad)


ORIGIN = (59.9, 1.2)    # UTM zone 31N, 1.8 deg west of its central meridian: the grid turns by about -1.6 deg


def _with_origin(tank_dive, folder):
    import dataclasses
    import shutil

    from stereo_rig.dive.info import read_dive_info, write_dive_info
    shutil.copytree(tank_dive, folder)
    write_dive_info(folder, dataclasses.replace(read_dive_info(folder), origin_lat_lon=ORIGIN))
    return folder


def test_with_an_origin_the_map_is_a_utm_geotiff_and_the_track_geojson_and_gpx(tank_dive, tmp_path):
    import xml.etree.ElementTree as ET

    import rasterio

    from stereo_rig.core.geodesy import from_utm, geodetic_to_ned, ned_to_utm
    from visnav.mapping.layers import SonarGrid
    dive, out = _with_origin(tank_dive, tmp_path / "dive"), tmp_path / "map"
    assert main(["sonar", "map", str(dive), "--trajectory", str(tank_dive.parent / "dr.tum"), "--out", str(out)]) == 0
    info = json.loads((out / "map.json").read_text())
    assert info["georeferenced"] and info["local_reason"] is None
    assert info["origin"] == {"lat_deg": ORIGIN[0], "lon_deg": ORIGIN[1], "source": "dive.toml [origin]"}
    assert info["projection"]["epsg"] == 32631 and info["projection"]["name"] == "WGS 84 / UTM zone 31N"
    assert 'AUTHORITY["EPSG","32631"]' in info["projection"]["wkt"]
    with rasterio.open(out / "map.tif") as tif:
        band, T, crs = tif.read(1), tif.transform, tif.crs
    cell = info["metres_per_pixel"]
    assert crs.to_epsg() == 32631 and (T.a, T.b, T.d, T.e) == (cell, 0.0, 0.0, -cell)   # north up, metres
    # Each cell centre of the GeoTIFF, taken back through PROJ and the local tangent plane, holds the local
    # map's value there: the affine, the axes (east +x, north +y) and the convergence are all right.
    rows, cols = np.mgrid[0:band.shape[0], 0:band.shape[1]]
    x, y = T @ (cols + 0.5, rows + 0.5)
    north, east = geodetic_to_ned(*from_utm(x, y, 32631), ORIGIN)
    local = SonarGrid.read(out).sample(north, east)
    seen = np.isfinite(band)
    assert seen.sum() > 1000 and np.array_equal(seen, np.isfinite(local))
    assert np.max(np.abs(band[seen] - local[seen])) < 1e-5
    # The brightest pixel of map.npy lies where its UTM coordinates say, and is bright there.
    grid = np.load(out / "map.npy")
    r, c = np.unravel_index(np.nanargmax(grid), grid.shape)
    e, n = ned_to_utm(info["origin_north_m"] - r * cell, info["origin_east_m"] + c * cell, ORIGIN)
    col, row = ~T @ (float(e), float(n))
    assert band[int(row), int(col)] > 0.5 * np.nanmax(grid)
    # The optimised track beside its TUM, in WGS-84.
    traj = read_tum(out / "trajectory.tum")
    first = (out / "trajectory.tum").read_text().splitlines()[0]
    assert first.startswith("# visnav sonar: ") and "origin lat 59.90000000 lon 1.20000000" in first
    feature = json.loads((out / "trajectory.geojson").read_text())["features"][0]
    lon, lat = np.array(feature["geometry"]["coordinates"]).T
    assert np.allclose(np.column_stack(geodetic_to_ned(lat, lon, ORIGIN)), traj.position_m[:, :2], atol=1e-3)
    assert np.allclose(feature["properties"]["t_s"], traj.t_s, atol=1e-6)
    points = ET.parse(out / "trajectory.gpx").getroot().findall(".//{http://www.topografix.com/GPX/1/1}trkpt")
    assert len(points) == len(traj) and (out / "map_preview.png").stat().st_size > 0


def test_without_an_origin_the_geotiff_is_the_local_map_with_no_crs(tank_dive, tmp_path):
    import rasterio

    out, dr = tmp_path / "map", str(tank_dive.parent / "dr.tum")
    assert main(["sonar", "map", str(tank_dive), "--trajectory", dr, "--out", str(out)]) == 0
    info = json.loads((out / "map.json").read_text())
    assert not info["georeferenced"] and "no geodetic origin" in info["local_reason"]
    assert info["origin"] is None and info["projection"] is None and info["geotiff"]["grid"]["crs"] is None
    with rasterio.open(out / "map.tif") as tif:
        band, T, crs = tif.read(1), tif.transform, tif.crs
    cell = info["metres_per_pixel"]
    assert crs is None and (T.c, T.f) == (info["origin_east_m"] - cell / 2, info["origin_north_m"] + cell / 2)
    assert np.array_equal(band, np.load(out / "map.npy"), equal_nan=True)       # the pixels as they are
    assert not (out / "trajectory.geojson").exists() and not (out / "trajectory.gpx").exists()
    assert "local frame, no geodetic origin" in (out / "trajectory.tum").read_text().splitlines()[0]


def test_without_navigation_a_map_with_an_origin_stays_local(tank_dive, tmp_path):
    dive, out = _with_origin(tank_dive, tmp_path / "dive"), tmp_path / "map"
    assert main(["sonar", "map", str(dive), "--out", str(out)]) == 0
    info = json.loads((out / "map.json").read_text())
    assert not info["georeferenced"] and info["local_reason"].startswith("no navigation")
    assert not (out / "trajectory.geojson").exists()


def test_a_utm_grid_too_large_for_the_map_cell_takes_a_whole_multiple_of_it(monkeypatch):
    from stereo_rig.core import georaster
    from stereo_rig.dive.origin import LocalOrigin
    from visnav.mapping.layers import SonarGrid
    from visnav.sonar.map_georef import raster_grid

    sonar = SonarGrid(np.ones((200, 300)), 10.0, -5.0, 0.05)          # 10 m x 15 m at 5 cm
    origin = LocalOrigin(*ORIGIN, "test")
    fine = raster_grid(sonar, np.zeros((1, 2)), origin)
    assert fine.cell_m == 0.05 and fine.rows * fine.cols > 60000
    monkeypatch.setattr(georaster, "MAX_CELLS", 5000)
    coarse = raster_grid(sonar, np.zeros((1, 2)), origin)
    factor = coarse.cell_m / 0.05
    assert factor == pytest.approx(round(factor)) and round(factor) > 1 and coarse.rows * coarse.cols <= 5000
    assert coarse.rows * coarse.cols > 5000 / 4                    # not coarser than needed
