"""`visnav map` end to end on a small simulated dive (320x240 pairs at 2 Hz over rocks, a silt cloud)."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from stereo_rig.dive.events import read_events
from stereo_rig.core.trajectory import Trajectory, read_tum, write_tum
from visnav.cli import main as visnav

SCENARIO = """
[dive]
name = "tiny"
start_time_s = 1767225600.0
seed = 1
origin_lat_lon_deg = [43.69, 7.29]
[world]
kind = "seabed"
seed = 7
size_m = [12.0, 12.0]
depth_m = 4.0
grid_spacing_m = 0.02
wreck = false
rocks_per_100m2 = 30.0
[trajectory]
pattern = "lawnmower"
start_ne_m = [-2.0, 0.0]
survey_start_ne_m = [-1.5, 0.0]
line_heading_deg = 0.0
line_length_m = 3.0
n_lines = 1
speed_m_s = 0.5
altitude_m = 1.5
surface_s = 2.0
descent_speed_m_s = 0.5
return_home = false
[turbidity]
base = 0.1
segments = [[13.0, 14.5, 0.95]]
ramp_s = 0.3
[stereo]
image_size_px = [320, 240]
focal_px = 250.0
baseline_m = 0.12
rate_hz = 2.0
capture_window_s = [9.0, 17.0]
[imu]
[dvl]
[depth]
[mag]
"""


@pytest.fixture(scope="module")
def dive(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("map")
    (root / "tiny.toml").write_text(SCENARIO)
    assert visnav(["sim", str(root / "tiny.toml"), "--out", str(root / "dive"), "--quiet"]) == 0
    return root / "dive"


@pytest.fixture(scope="module")
def mapped(dive, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("out") / "map"
    assert visnav(["map", str(dive), "--trajectory", str(dive / "truth" / "trajectory.tum"), "--out", str(out)]) == 0
    return out


def seabed_distance_m(dive: Path, vertices: np.ndarray) -> np.ndarray:
    import open3d as o3d
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(o3d.io.read_triangle_mesh(str(dive / "truth" / "seabed.ply"))))
    return scene.compute_distance(o3d.core.Tensor(vertices.astype(np.float32))).numpy()


def test_map_writes_every_product_in_the_dive_frame(dive, mapped):
    import laspy
    import open3d as o3d
    import rasterio

    mesh = o3d.io.read_triangle_mesh(str(mapped / "mesh.ply"))
    assert mesh.has_vertex_colors() and mesh.has_vertex_normals()
    assert np.median(seabed_distance_m(dive, np.asarray(mesh.vertices))) < 0.01
    cloud = o3d.io.read_point_cloud(str(mapped / "cloud.ply"))
    assert cloud.has_colors() and cloud.has_normals() and len(cloud.points) > 10000
    las = laspy.read(mapped / "cloud.laz")
    wkt = next(v.string for v in las.header.vlrs if type(v).__name__ == "WktCoordinateSystemVlr")
    assert len(las.points) == len(cloud.points) and "UTM zone 32N" in wkt
    assert np.median(las.z) == pytest.approx(-np.median(np.asarray(cloud.points)[:, 2]), abs=0.001)
    with rasterio.open(mapped / "layers.tif") as tif:
        assert tif.count == 3 and tif.crs is not None
    doc = json.loads((mapped / "map.json").read_text())
    assert doc["origin"] == {"lat_deg": 43.69, "lon_deg": 7.29, "source": "dive.toml [origin]"}
    assert doc["projection"]["epsg"] == 32632 and "UTM zone 32N" in doc["projection"]["wkt"]
    assert (mapped / "trajectory.tum").read_text().startswith("# visnav map: ")
    assert (mapped / "trajectory.geojson").stat().st_size > 0 and (mapped / "trajectory.gpx").stat().st_size > 0
    assert doc["vertices"] == len(mesh.vertices) and doc["points"] == len(cloud.points)
    assert doc["pairs_fused"] + doc["pairs_skipped"] == doc["pairs"] == 17
    assert (mapped / "layers.png").stat().st_size > 0
    assert not list(mapped.glob(".*tmp*")), "temporary files left behind"


def test_the_silt_cloud_is_found_within_a_pair_interval(dive, mapped):
    doc = json.loads((mapped / "map.json").read_text())
    events = read_events(dive / "truth" / "events.csv")
    low = next(t for t, event, _ in events if event == "visibility_low")
    high = next(t for t, event, _ in events if event == "visibility_restored")
    assert len(doc["low_visibility"]) == 1
    start, end = doc["low_visibility"][0]
    assert abs(start - low) <= 0.5 and abs(end - high) <= 0.5
    skipped = [s for s in doc["skipped"] if low <= s["t_s"] <= high]
    assert skipped and all(s["reason"] for s in skipped)
    assert [c["source"] for c in doc["coverage"]] == ["stereo", "none", "stereo"]   # no sonar in this dive


def test_refinement_leaves_the_true_trajectory_alone(dive, mapped):
    refine = json.loads((mapped / "map.json").read_text())["fusion"]["refine"]
    assert refine["registered"] >= 10
    assert refine["max_moved_m"] < 0.002
    refined, truth = read_tum(mapped / "trajectory.tum"), read_tum(dive / "truth" / "trajectory.tum")
    assert np.abs(refined.position_m - truth.position_m).max() < 0.002


def test_refinement_takes_out_a_drift(dive, tmp_path):
    truth = read_tum(dive / "truth" / "trajectory.tum")
    p0 = truth.position_m[0]
    drifted = Trajectory(truth.t_s, p0 + 1.03 * (truth.position_m - p0), truth.quat_xyzw)
    write_tum(tmp_path / "drift.tum", drifted, source="test: drifted truth")
    assert visnav(["map", str(dive), "--trajectory", str(tmp_path / "drift.tum"), "--out", str(tmp_path / "m")]) == 0
    refined = read_tum(tmp_path / "m" / "trajectory.tum")
    frames = [f["t_s"] for f in json.loads((tmp_path / "m" / "map.json").read_text())["frames"] if f["used"]]
    step = lambda tr: np.linalg.norm(np.diff(tr.at(frames).position_m, axis=0), axis=1)
    before = np.abs(step(drifted) - step(truth)).mean()
    after = np.abs(step(refined) - step(truth)).mean()
    assert after < 0.8 * before
    scales = json.loads((tmp_path / "m" / "map.json").read_text())["fusion"]["refine"]["trajectory_scales"]
    assert scales["horizontal"] > 0.5          # the drift is seen (the true trajectory's scale is ~0.001)


def test_unusable_inputs_are_skipped_or_refused(dive, tmp_path, capsys):
    broken = tmp_path / "dive"
    shutil.copytree(dive, broken)
    (broken / "stereo" / "left" / "000003.png").write_bytes(b"not a png")
    short = read_tum(dive / "truth" / "trajectory.tum")
    inside = short.t_s <= short.t_s[0] + 12.0                  # ends before the last pairs
    write_tum(tmp_path / "short.tum", Trajectory(short.t_s[inside], short.position_m[inside], short.quat_xyzw[inside]),
              source="test: truth cut short")
    assert visnav(["map", str(broken), "--trajectory", str(tmp_path / "short.tum"), "--refine", "none",
                   "--out", str(tmp_path / "m")]) == 0
    doc = json.loads((tmp_path / "m" / "map.json").read_text())
    reasons = {s["index"]: s["reason"] for s in doc["skipped"]}
    assert "unreadable" in reasons[3] and "000003.png" in reasons[3]
    assert any("outside the trajectory" in r for r in reasons.values())
    (broken / "stereo" / "frames.csv").unlink()
    assert visnav(["map", str(broken), "--out", str(tmp_path / "m2")]) == 1
    assert "frames.csv" in capsys.readouterr().err


def test_without_navigation_the_odometry_gives_the_poses(dive, tmp_path):
    bare = tmp_path / "dive"
    shutil.copytree(dive, bare)
    (bare / "nav" / "imu.csv").unlink()
    assert visnav(["map", str(bare), "--refine", "none", "--out", str(tmp_path / "m")]) == 0
    doc = json.loads((tmp_path / "m" / "map.json").read_text())
    assert doc["trajectory_source"].startswith("stereo visual odometry alone")
    truth, vo = read_tum(dive / "truth" / "trajectory.tum"), read_tum(tmp_path / "m" / "odometry" / "trajectory.tum")
    t = vo.t_s[[0, -1]]
    travelled = lambda tr: np.linalg.norm(np.diff(tr.at(t).position_m, axis=0))
    assert travelled(vo) == pytest.approx(travelled(truth), rel=0.05)


def test_a_trajectory_that_is_not_rotations_is_an_error(dive, tmp_path, capsys):
    rows = np.loadtxt(dive / "truth" / "trajectory.tum")
    rows[:, 4:8] = np.nan
    np.savetxt(tmp_path / "nan.tum", rows)
    assert visnav(["map", str(dive), "--trajectory", str(tmp_path / "nan.tum"), "--out", str(tmp_path / "m")]) == 1
    assert "nan.tum" in capsys.readouterr().err


def test_cuda_without_a_gpu_is_a_clear_error(dive, tmp_path, capsys):
    torch = pytest.importorskip("torch", reason="the accelerated path needs torch (the gpu or test extra)")
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA: the error case cannot arise")
    assert visnav(["map", str(dive), "--device", "cuda", "--out", str(tmp_path / "m")]) == 1
    assert "CUDA is not available" in capsys.readouterr().err


def test_a_dask_cluster_gives_the_same_map_as_local_processes(dive, mapped, tmp_path):
    """Two Dask worker processes on loopback (the slots of the default two local workers): the same mesh."""
    distributed = pytest.importorskip("distributed")
    import open3d as o3d
    from visnav.mapping.config import load_map_config
    from visnav.mapping.run import MapRequest, map_dive

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        request = MapRequest(dive, tmp_path / "m", dive / "truth" / "trajectory.tum", scheduler=cluster.scheduler_address)
        doc = map_dive(request, load_map_config())
    assert doc["fusion"]["tiles"] > 1
    vertices = lambda folder: np.sort(np.asarray(o3d.io.read_triangle_mesh(str(folder / "mesh.ply")).vertices), axis=0)
    assert np.array_equal(vertices(tmp_path / "m"), vertices(mapped))
    assert not list((tmp_path / "m").glob(".depth-*")), "the depth spool is left behind"


def test_several_dives_on_one_executor(dive, mapped, tmp_path):
    import open3d as o3d
    from visnav.mapping.config import load_map_config
    from visnav.mapping.run import MapRequest, map_dives
    from visnav.parallel import open_workers

    truth = dive / "truth" / "trajectory.tum"
    requests = [MapRequest(dive, tmp_path / "a", truth), MapRequest(dive, tmp_path / "b", truth, refine="none")]
    with open_workers(2) as workers:
        docs = map_dives(requests, load_map_config(), workers)
    assert [d["refine"] for d in docs] == ["icp", "none"]
    assert all((tmp_path / name / "map.json").is_file() for name in "ab")
    vertices = lambda folder: np.sort(np.asarray(o3d.io.read_triangle_mesh(str(folder / "mesh.ply")).vertices), axis=0)
    assert np.array_equal(vertices(tmp_path / "a"), vertices(mapped))


def test_an_unreachable_scheduler_is_a_clear_error(dive, tmp_path, capsys):
    pytest.importorskip("distributed")
    assert visnav(["map", str(dive), "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path / "m")]) == 1
    assert "tcp://127.0.0.1:9" in capsys.readouterr().err
