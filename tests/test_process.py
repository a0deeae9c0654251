"""`visnav process` on a small simulated dive: every stage the dive allows runs in order, the manifest lists
every file with its checksum, a rerun is served from the cache, a run killed half way resumes to the same
outputs, the output folder belongs to one dive and one writer, and a dive with missing parts runs what it can."""
import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from stereo_rig.core.files import LOCK_NAME, FolderBusyError
from visnav.cli import main
from visnav.pipeline import cache
from visnav.pipeline.run import MANIFEST, ProcessError, ProcessOptions, process_dive
from visnav.pipeline.stages import STAGES
from visnav.sim.scenario import scenario_from_dict
from visnav.sim.simulate import Progress, simulate

SCENARIO = {
    "dive": {"name": "process-test", "start_time_s": 1767225600.0, "seed": 3, "origin_lat_lon_deg": [43.69, 7.29]},
    "world": {"size_m": [12.0, 8.0], "depth_m": 4.0, "grid_spacing_m": 0.04, "wreck": False},
    "trajectory": {"start_ne_m": [-3.0, 0.0], "survey_start_ne_m": [-3.0, 0.0], "line_length_m": 4.0, "n_lines": 1,
                   "surface_s": 1.0, "altitude_m": 1.5, "return_home": False},
    "stereo": {"image_size_px": [240, 180], "focal_px": 180.0, "rate_hz": 1.0, "capture_window_s": [10.0, 14.0]},
    "imu": {}, "dvl": {}, "depth": {},
    "sonar": {"range_m": 5.0, "step_grad": 4},
}
QUIET = ProcessOptions(progress=False, workers=1)
# values that measure time, which no two runs share; everything else in the outputs must be identical, the
# floats of JSON documents to 10 significant digits (Open3D's multi-threaded ICP sums differ in the last bit)
TIMING_KEYS = ("seconds", "processing_s", "cpu_s", "realtime_factor", "realtime_factor_cpu", "seconds_per_scan_line",
               "seconds_per_registration", "integrate_s", "extract_s", "fusion_s", "register_s")


@pytest.fixture(scope="module")
def dive(tmp_path_factory):
    folder = tmp_path_factory.mktemp("process") / "dive"
    simulate(scenario_from_dict(SCENARIO, "process-test"), folder, progress=Progress(enabled=False))
    return folder


@pytest.fixture(scope="module")
def processed(dive, tmp_path_factory):
    out = tmp_path_factory.mktemp("process") / "out"
    return out, process_dive(dive, out, QUIET)


def without_timings(x):
    if isinstance(x, dict):
        return {k: without_timings(v) for k, v in x.items() if k not in TIMING_KEYS}
    if isinstance(x, list):
        return [without_timings(v) for v in x]
    return float(f"{x:.10g}") if isinstance(x, float) else x


def products(out) -> dict:
    """Every product file of a processed folder: JSON documents without their timings, CSV without the
    registrations' timing column, other files by checksum."""
    found = {}
    for stage in (s.name for s in STAGES):
        for path in sorted((out / stage).rglob("*")) if (out / stage).is_dir() else []:
            if not path.is_file() or path.name == cache.STAMP:
                continue
            rel = path.relative_to(out).as_posix()
            if path.suffix == ".json":
                found[rel] = without_timings(json.loads(path.read_text()))
            elif path.name == "registrations.csv":
                rows = [line.split(",") for line in path.read_text().splitlines()]
                col = rows[0].index("seconds")
                found[rel] = [r[:col] + r[col + 1:] for r in rows]
            else:
                found[rel] = cache.file_checksum(path)
    return found


def test_every_stage_runs_in_order_and_the_manifest_lists_every_file(processed):
    out, doc = processed
    assert [s["name"] for s in doc["stages"]] == ["sync", "stereo", "odometry", "nav", "sonar", "map", "report"]
    assert {s["name"]: s["status"] for s in doc["stages"]} == dict.fromkeys(
        ["sync", "stereo", "odometry", "nav", "sonar", "map", "report"], "done")
    assert "report.html" in {f["path"] for f in doc["files"]}
    assert json.loads((out / MANIFEST).read_text())["complete"] is True
    listed = {f["path"]: f for f in doc["files"]}
    for name in ("sync/sync.json", "stereo/stereo.json", "odometry/velocities.csv", "nav/trajectory.tum",
                 "sonar/map.npy", "map/mesh.ply", "map/map.json"):
        assert listed[name]["checksum"] == cache.file_checksum(out / name), name
    nav = next(s for s in doc["stages"] if s["name"] == "nav")
    assert any(k.startswith("odometry/velocities.csv") for k in nav["inputs"])      # nav used the odometry's output
    assert any(k.startswith("dive/nav/imu.csv") for k in nav["inputs"])
    assert set(doc["configuration"]) == {"process", "stereo", "nav", "sonar", "map"}
    assert doc["versions"]["numpy"] and doc["dive"]["name"] == "process-test"


def test_a_rerun_is_served_from_the_cache_and_a_changed_input_reruns_what_depends_on_it(dive, processed, tmp_path):
    out, first = processed
    again = process_dive(dive, out, QUIET)
    assert {s["status"] for s in again["stages"] if s["name"] != "report"} == {"cached"}
    stage_files = lambda doc: {f["path"]: f["checksum"] for f in doc["files"] if f["stage"] not in ("process", "report")}
    assert stage_files(again) == stage_files(first)
    copy, copy_out = tmp_path / "dive", tmp_path / "out"
    shutil.copytree(dive, copy)                 # copy2 keeps the images' times: their checksums stay
    shutil.copytree(out, copy_out)
    (copy_out / ".dive.json").write_text(json.dumps({"dive": str(copy.resolve()), "name": "process-test"}))
    depth = copy / "nav" / "depth.csv"
    depth.write_text("".join(depth.read_text().splitlines(keepends=True)[:-1]))      # one sample fewer
    status = {s["name"]: s["status"] for s in process_dive(copy, copy_out, QUIET)["stages"]}
    assert status == {"sync": "cached", "stereo": "cached", "odometry": "cached", "nav": "done", "sonar": "done",
                      "map": "done", "report": "done"}


def test_a_run_killed_half_way_resumes_to_the_same_outputs(dive, processed, tmp_path):
    out, _ = processed
    resumed = tmp_path / "resumed"
    code = ("import sys; from visnav.pipeline.run import ProcessOptions, process_dive; "
            f"process_dive(sys.argv[1], sys.argv[2], ProcessOptions(progress=False, workers=1))")
    proc = subprocess.Popen([sys.executable, "-c", code, str(dive), str(resumed)], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while not (resumed / "map").is_dir() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (resumed / MANIFEST).exists() and (resumed / "nav" / cache.STAMP).is_file()
    doc = process_dive(dive, resumed, QUIET)
    status = {s["name"]: s["status"] for s in doc["stages"]}
    assert status["nav"] == "cached" and status["map"] == "done"
    assert products(resumed) == products(out)


def test_an_output_folder_of_another_dive_is_refused_unless_overwrite(dive, processed, tmp_path):
    out, _ = processed
    other = tmp_path / "other"
    shutil.copytree(dive, other)
    with pytest.raises(ProcessError, match="outputs of dive .*--overwrite"):
        process_dive(other, out, QUIET)
    stray = tmp_path / "stray"
    stray.mkdir()
    (stray / "notes.txt").write_text("mine")
    assert main(["process", str(dive), "--out", str(stray), "--no-progress"]) == 1
    assert (stray / "notes.txt").read_text() == "mine"


def test_a_second_writer_is_refused_naming_the_holder(dive, tmp_path):
    out = tmp_path / "locked"
    out.mkdir()
    with open(out / LOCK_NAME, "w") as f:
        f.write("4242")
        f.flush()
        fcntl.flock(f, fcntl.LOCK_EX)
        with pytest.raises(FolderBusyError, match="pid 4242"):
            process_dive(dive, out, QUIET)


def test_a_dive_with_missing_parts_runs_what_it_can_and_says_why(dive, tmp_path):
    partial = tmp_path / "partial"
    shutil.copytree(dive, partial, ignore=shutil.ignore_patterns("nav", "sonar"))
    doc = process_dive(partial, tmp_path / "out", QUIET)
    stages = {s["name"]: s for s in doc["stages"]}
    assert stages["nav"]["status"] == "skipped" and "no IMU" in stages["nav"]["reason"]
    assert stages["sonar"]["status"] == "skipped" and "no sonar log" in stages["sonar"]["reason"]
    assert stages["map"]["status"] == "done"                 # on the odometry's trajectory
    assert "visual odometry" in json.loads((tmp_path / "out" / "map" / "map.json").read_text())["trajectory_source"]


def test_several_dives_get_one_folder_each(dive, tmp_path):
    second = tmp_path / "second"
    shutil.copytree(dive, second, ignore=shutil.ignore_patterns("sonar", "stereo"))
    assert main(["process", str(dive), str(second), "--out", str(tmp_path / "season"), "--no-progress",
                 "--workers", "1"]) == 0
    for name in (dive.name, "second"):
        assert json.loads((tmp_path / "season" / name / MANIFEST).read_text())["complete"] is True
    log_of = lambda name: (tmp_path / "season" / name / "process.log").read_text()
    assert "stereo: running" in log_of(dive.name)            # the dives ran side by side, each logging its own
    assert "stereo: skipped" in log_of("second") and "stereo: running" not in log_of("second")


def test_a_dive_recorded_as_two_videos_gets_its_pairs_from_the_sync_stage(dive, tmp_path):
    import numpy as np

    from stereo_rig.calibration import StereoCalibration, write_calibration_yaml
    from stereo_rig.sync_sim import MovingRig, textured_scene

    videos = tmp_path / "videos"
    shutil.copytree(dive, videos, ignore=shutil.ignore_patterns("stereo", "sonar", "calibration.yaml"))
    (videos / "stereo").mkdir()
    rig, late_s = MovingRig(width_px=160, height_px=120, fps=30.0, peak_speed_px_s=200.0, baseline_px=10.0), 0.7 / 30
    rig.write_videos(textured_scene(400, 300, seed=3), late_s, 100, videos / "stereo/left.avi",
                     videos / "stereo/right.avi")
    K = np.array([[150.0, 0, 80], [0, 150.0, 60], [0, 0, 1]])
    write_calibration_yaml(StereoCalibration((160, 120), K, np.zeros(5), K, np.zeros(5), np.eye(3),
                                             np.array([-0.1, 0, 0])), videos / "calibration.yaml")
    out = tmp_path / "out"
    doc = process_dive(videos, out, QUIET)
    status = {s["name"]: s["status"] for s in doc["stages"]}
    assert status["sync"] == "done" and status["stereo"] == "done"
    sync = json.loads((out / "sync" / "sync.json").read_text())
    assert sync["offset_s"] == pytest.approx(late_s, abs=0.002) and sync["pairs"] >= 5
    assert sync["acceptance"]["sync_error_s"] == sync["uncertainty_s"]
    extracted = out / "sync" / "dive" / "stereo" / "frames.csv"
    assert len(extracted.read_text().splitlines()) == sync["pairs"] + 1
    assert json.loads((out / "stereo" / "stereo.json").read_text())["pairs"][0]["density"] > 0.5
    again = {s["name"]: s["status"] for s in process_dive(videos, out, QUIET)["stages"]}
    assert again["sync"] == again["stereo"] == "cached"
