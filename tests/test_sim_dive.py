"""A small scenario end to end: `visnav sim` writes a dive folder that the project's own readers read back as
what the simulator sampled, deterministically, with images whose motion and disparity match the truth."""
import hashlib
import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from stereo_rig.dive.depth import read_depth_csv
from stereo_rig.dive.dvl import read_dvl_jsonl
from stereo_rig.dive.gps import read_gps_nmea
from stereo_rig.dive.imu import read_imu_csv
from stereo_rig.dive.info import read_dive_info
from stereo_rig.dive.mag import read_mag_csv
from stereo_rig.dive.pairs import PairReader
from stereo_rig.core.trajectory import read_tum
from visnav.cli import main
from visnav.sim.nav_sensors import simulate_dvl, simulate_imu, site_field_ned_uT
from visnav.sim.scenario import scenario_from_dict
from visnav.sim.simulate import Progress, rng_for, simulate
from visnav.sim.vehicle import plan_path
from visnav.sim.world import make_world
from visnav.sonar.viewer_log import ScanLineReader

SPEED_M_S, ALTITUDE_M, FLOOR_M, CAMERA_Z_M, FOCAL_PX, BASELINE_M, RATE_HZ = 0.5, 1.5, 4.0, 0.2, 120.0, 0.12, 2.0
SMALL = {
    "dive": {"name": "small", "start_time_s": 1767225600.0, "seed": 5, "origin_lat_lon_deg": [43.69, 7.29]},
    "world": {"size_m": [14.0, 8.0], "depth_m": FLOOR_M, "grid_spacing_m": 0.04, "undulation_m": 0.0,
              "rocks_per_100m2": 0.0, "wreck": False, "soft_fraction": 0.0},
    "trajectory": {"start_ne_m": [-4.0, 0.0], "survey_start_ne_m": [-4.0, 0.0], "line_length_m": 6.0, "n_lines": 1,
                   "speed_m_s": SPEED_M_S, "altitude_m": ALTITUDE_M, "surface_s": 1.0, "descent_speed_m_s": 0.5,
                   "return_home": False, "wobble_deg": 0.0},
    "turbidity": {"base": 0.0},
    "stereo": {"position_m": [0.3, 0.0, CAMERA_Z_M], "image_size_px": [160, 120], "focal_px": FOCAL_PX,
               "baseline_m": BASELINE_M, "distortion": [0.0, 0.0, 0.0, 0.0, 0.0], "rate_hz": RATE_HZ,
               "capture_window_s": [12.0, 18.0]},
    "imu": {}, "dvl": {"position_m": [-0.1, 0.0, 0.15]}, "depth": {"output": "pressure_pa"},
    "gps": {}, "mag": {},
    "sonar": {"range_m": 3.0, "number_of_samples": 200, "step_grad": 10, "ping_overhead_s": 0.05,
              "log_start_offset_s": 2.0},
}


@pytest.fixture(scope="module")
def scenario():
    return scenario_from_dict(SMALL, "small")


@pytest.fixture(scope="module")
def dive(tmp_path_factory, scenario):
    out = tmp_path_factory.mktemp("sim") / "dive"
    simulate(scenario, out, progress=Progress(enabled=False))
    return out


def test_the_dive_folder_is_complete_and_dive_toml_has_the_mounts(dive, scenario):
    for rel in ("dive.toml", "manifest.json", "calibration.yaml", "stereo/frames.csv", "nav/imu.csv", "nav/dvl.jsonl", "nav/depth.csv",
                "nav/gps.nmea", "nav/mag.csv", "sonar/ping360.bin", "truth/trajectory.tum", "truth/events.csv",
                "truth/seabed.npz", "truth/seabed.ply"):
        assert (dive / rel).is_file(), rel
    info = read_dive_info(dive)
    assert set(info.sensors) == {"stereo", "imu", "dvl", "depth", "gps", "mag", "sonar"}
    assert info.sensors["dvl"].position_m == (-0.1, 0.0, 0.15)
    assert info.sensors["stereo"].rotation_rpy_deg == (0.0, 0.0, 90.0)
    assert info.origin_lat_lon == (43.69, 7.29)
    assert info.sonar_log_start_time_s == pytest.approx(scenario.dive.start_time_s + 2.0)
    assert not (dive / ".partial").exists()


def test_readers_get_back_what_the_simulator_sampled(dive, scenario):
    t0 = scenario.dive.start_time_s
    world = make_world(scenario.world)
    path = plan_path(scenario.trajectory, world.seabed_depth_m, rng_for(scenario.dive.seed, "trajectory"))
    t, f, w = simulate_imu(path, scenario.imu, rng_for(scenario.dive.seed, "imu"))
    imu = read_imu_csv(dive / "nav/imu.csv")
    assert imu.stats.kept == len(t) and np.allclose(imu.t_s, t0 + t, atol=1e-6)
    assert np.allclose(imu.accel_m_s2, f, atol=1e-6) and np.allclose(imu.gyro_rad_s, w, atol=1e-6)
    sim = simulate_dvl(world, path, scenario.dvl, rng_for(scenario.dive.seed, "dvl"))
    dvl = read_dvl_jsonl(dive / "nav/dvl.jsonl")
    assert np.array_equal(dvl.valid, sim.valid) and sim.valid.any()
    assert np.allclose(dvl.t_s, t0 + sim.t_s, atol=1e-6)
    assert np.allclose(dvl.velocity_m_s[dvl.valid], sim.velocity_m_s[sim.valid])
    assert np.isnan(dvl.velocity_m_s[~dvl.valid]).all()        # invalid reports are not zero velocities
    truth = read_tum(dive / "truth/trajectory.tum")
    depth = read_depth_csv(dive / "nav/depth.csv")
    assert depth.pressure_pa is not None
    assert np.median(np.abs(depth.depth_m - np.interp(depth.t_s, truth.t_s, truth.position_m[:, 2]))) < 0.02
    mag = read_mag_csv(dive / "nav/mag.csv")
    field = site_field_ned_uT(scenario.mag, scenario.dive.origin_lat_lon_deg, scenario.dive.start_time_s)
    assert np.allclose(np.linalg.norm(mag.field, axis=1), np.linalg.norm(field), atol=2.0)


def test_gps_fixes_only_at_the_surface_and_where_the_vehicle_is(dive, scenario):
    gps = read_gps_nmea(dive / "nav/gps.nmea")
    assert gps.stats.kept == len(gps.fixes) and not gps.stats.skipped
    truth = read_tum(dive / "truth/trajectory.tum")
    depth = np.interp([f.t_s for f in gps.fixes], truth.t_s, truth.position_m[:, 2])
    valid = np.array([f.valid for f in gps.fixes])
    assert valid.any() and not valid.all()
    assert np.all(depth[valid] < 0.35) and np.all(depth[~valid] > 0.25)
    fix = next(f for f in gps.fixes if f.valid)
    north = (fix.lat_deg - 43.69) * 111_132.0
    east = (fix.lon_deg - 7.29) * 111_320.0 * np.cos(np.radians(43.69))
    assert np.hypot(north - (-4.0), east) < 5 * scenario.gps.horizontal_noise_m


def test_sonar_log_has_one_scan_line_per_step_since_the_log_start(dive, scenario):
    reader = ScanLineReader(dive / "sonar/ping360.bin")
    lines = list(reader)
    assert lines and not reader.issues
    angles = np.array([s.data.angle_grad for s in lines])
    assert np.all(np.diff(angles) % 400 == scenario.sonar.step_grad)
    times = np.array([s.time_s for s in lines])
    assert times[0] == pytest.approx(0.0, abs=1e-3) and np.all(np.diff(times) > 0)
    assert lines[0].data.number_of_samples == 200
    assert lines[0].data.range_m(scenario.dive.sound_speed_m_s) == pytest.approx(3.0, rel=0.01)


def test_events_record_the_gps_fix_changes(dive):
    rows = (dive / "truth/events.csv").read_text().splitlines()
    assert rows[0] == "t_s,event,detail"
    events = [r.split(",")[1] for r in rows[1:]]
    assert events[0] == "gps_fix_lost" and events[-1] == "gps_fix"


def test_images_move_with_the_vehicle_and_their_disparity_matches_the_altitude(dive):
    reader = PairReader(dive / "stereo")
    assert len(reader) == 13
    camera_altitude = ALTITUDE_M - CAMERA_Z_M
    flow, disparity = [], []
    for k in range(len(reader) - 1):
        a, b = (cv2.cvtColor(reader.load(i)[0], cv2.COLOR_BGR2GRAY).astype(np.float64) for i in (k, k + 1))
        flow.append(cv2.phaseCorrelate(a, b)[0])
    for k in range(len(reader)):
        left, right = (cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float64) for img in reader.load(k))
        disparity.append(cv2.phaseCorrelate(left, right)[0])
    (dx, dy), (disp_x, disp_y) = np.median(flow, axis=0), np.median(disparity, axis=0)
    # forward motion moves the seabed towards the bottom of the image (image top to the bow)
    assert dy == pytest.approx(FOCAL_PX * SPEED_M_S / RATE_HZ / camera_altitude, rel=0.1) and abs(dx) < 1.0
    # the right camera sees the seabed shifted left by f b / Z
    assert -disp_x == pytest.approx(FOCAL_PX * BASELINE_M / camera_altitude, rel=0.1) and abs(disp_y) < 0.5


def test_the_simulation_is_deterministic(dive, scenario, tmp_path):
    simulate(scenario, tmp_path / "again", progress=Progress(enabled=False))

    def digest(folder):
        return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(folder.rglob("*")) if p.is_file()}
    assert digest(dive) == digest(tmp_path / "again")


# --- the command ------------------------------------------------------------------------------------------------

def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_sim_help_has_an_example(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["sim", "--help"])
    assert exit_.value.code == 0 and "example:" in capsys.readouterr().out


def test_a_bad_scenario_is_one_line_naming_the_key(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[stereo]\nbaseline_m = 0.0\n")
    code, _, err = run(capsys, "sim", bad, "--out", tmp_path / "dive")
    assert code == 1 and "baseline_m" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "dive").exists()


def test_sim_refuses_a_folder_holding_other_files(capsys, tmp_path):
    (tmp_path / "notes.txt").write_text("keep me")
    good = tmp_path / "good.toml"
    good.write_text("[imu]\n")
    code, _, err = run(capsys, "sim", good, "--out", tmp_path)
    assert code == 1 and "not empty" in err
    code, _, err = run(capsys, "sim", good, "--out", tmp_path, "--overwrite")
    assert code == 1 and "not a dive folder" in err and (tmp_path / "notes.txt").exists()


def test_an_interrupted_simulation_is_refused_by_readers_and_written_again(tmp_path, scenario, monkeypatch):
    from stereo_rig.dive.info import Dive
    from stereo_rig.dive.manifest import IncompleteDiveError
    from visnav.sim import simulate as sim_module

    def killed(*args):
        raise KeyboardInterrupt
    monkeypatch.setitem(sim_module.WRITERS, "mag", killed)
    with pytest.raises(KeyboardInterrupt):
        simulate(scenario, tmp_path / "d", progress=Progress(enabled=False))
    with pytest.raises(IncompleteDiveError, match="visnav sim"):
        Dive(tmp_path / "d")
    monkeypatch.undo()
    simulate(scenario, tmp_path / "d", progress=Progress(enabled=False))       # no --overwrite needed
    assert Dive(tmp_path / "d").info.name == "small" and (tmp_path / "d" / "nav/mag.csv").exists()


def test_sim_command_writes_a_dive(tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text('[dive]\nname = "cli"\n[trajectory]\nline_length_m = 2.0\nn_lines = 1\nsurface_s = 1.0\n'
                        "altitude_m = 8.0\n[imu]\n[depth]\n")
    done = subprocess.run([sys.executable, "-m", "visnav.cli", "sim", str(scenario), "--out", str(tmp_path / "d"),
                           "--no-errors"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "imu samples" in done.stdout and read_dive_info(tmp_path / "d").name == "cli"
    assert set(read_dive_info(tmp_path / "d").sensors) == {"imu", "depth"}


DEMO_SCENARIO = """
[dive]
name = "tiny-demo"
[world]
size_m = [12.0, 8.0]
depth_m = 4.0
grid_spacing_m = 0.04
wreck = false
[trajectory]
start_ne_m = [-3.0, 0.0]
survey_start_ne_m = [-3.0, 0.0]
line_length_m = 4.0
n_lines = 1
surface_s = 1.0
altitude_m = 1.5
return_home = false
[stereo]
image_size_px = [240, 180]
focal_px = 180.0
rate_hz = 1.0
capture_window_s = [10.0, 13.0]
[imu]
[dvl]
"""


def test_demo_simulates_and_places_stereo_clouds_on_the_true_seabed(capsys, tmp_path):
    scenario = tmp_path / "tiny.toml"
    scenario.write_text(DEMO_SCENARIO)
    code, out, _ = run(capsys, "demo", "--out", tmp_path / "demo", "--scenario", scenario, "--pairs", "2", "--quiet")
    assert code == 0 and str(tmp_path / "demo") in out.splitlines()[-1]
    report = json.loads((tmp_path / "demo" / "demo.json").read_text())
    assert report["dive"]["stereo pairs"] == 4 and len(report["stereo"]) == 2
    for row in report["stereo"]:
        assert row["density"] > 0.5 and row["seabed_error_m"] < 0.05
        folder = tmp_path / "demo" / "stereo" / f"{row['pair']:06d}"
        assert (folder / "cloud.ply").is_file()
        assert (tmp_path / "demo" / "scores" / f"{row['pair']:06d}_cloud_world.ply").is_file()
    # the later stages ran through their commands and are scored against the truth
    assert (tmp_path / "demo" / "odometry" / "velocities.csv").is_file()
    assert (tmp_path / "demo" / "nav" / "trajectory.tum").is_file()
    assert report["errors_vs_truth"]["nav"]["poses"] > 10 and report["errors_vs_truth"]["nav"]["final_m"] < 5.0
    assert "sonar" not in report["errors_vs_truth"] and "sonar map" not in out  # the tiny dive has no Ping360


def test_a_right_camera_time_offset_is_rendered_and_recorded(tmp_path):
    doc = {**SMALL, "stereo": {**SMALL["stereo"], "right_time_offset_s": 0.1, "capture_window_s": [14.0, 15.0]}}
    doc = {k: v for k, v in doc.items() if k in ("dive", "world", "trajectory", "turbidity", "stereo")}
    simulate(scenario_from_dict(doc, "offset"), tmp_path / "d", progress=Progress(enabled=False))
    reader = PairReader(tmp_path / "d" / "stereo")
    offsets = [r.t_right_s - r.t_left_s for r in reader.records]
    assert len(offsets) == 3 and np.allclose(offsets, 0.1, atol=2e-6)
    shifts = []
    for k in range(len(reader)):
        left, right = (cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float64) for img in reader.load(k))
        shifts.append(cv2.phaseCorrelate(left, right)[0][1])
    # the right image is taken 0.1 s later: the seabed has moved down by f v dt / Z besides the disparity
    assert np.median(shifts) == pytest.approx(FOCAL_PX * SPEED_M_S * 0.1 / (ALTITUDE_M - CAMERA_Z_M), abs=0.5)
