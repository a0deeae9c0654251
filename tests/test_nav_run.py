"""`visnav nav` end to end: a synthetic dive folder through the real readers and the CLI, the real pool run,
and bad input."""
import json
import shutil

import numpy as np
import pytest

from stereo_rig.core.trajectory import read_tum
from visnav.cli import main
from visnav.nav.eskf import N_STATES
from visnav.nav.evaluate import path_length_m
from visnav.nav.synthetic import Motion, SensorGrade, simulate, transect_motion, write_dive

POOL = "nav/sonia_pool_2016-03-05_square"


@pytest.fixture(scope="module")
def dive(tmp_path_factory):
    run = simulate(transect_motion(length_m=20.0), 20.0, seed=5, sensors=("dvl", "vision", "depth", "mag"))
    return write_dive(run, tmp_path_factory.mktemp("dive") / "synthetic")


def test_cli_writes_trajectory_covariance_timeline_and_report(dive, tmp_path):
    out = tmp_path / "nav.tum"
    assert main(["nav", str(dive), "--out", str(out), "--velocities", str(dive / "VEL.csv"),
                 "--report", str(tmp_path / "rep")]) == 0
    traj, truth = read_tum(out), read_tum(dive / "truth/trajectory.tum")
    duration = truth.t_s[-1] - truth.t_s[0]
    assert not (tmp_path / "nav.geojson").exists() and not (tmp_path / "nav.gpx").exists()    # no origin
    assert "local frame, no geodetic origin" in out.read_text().splitlines()[0]
    assert abs(len(traj) - (duration * 10 + 1)) <= 2                       # 10 Hz output
    end = truth.at(traj.t_s[-1:]).position_m[0]
    assert np.linalg.norm(traj.position_m[-1, :2] - end[:2]) < 0.005 * path_length_m(truth.position_m)
    cov = np.loadtxt(tmp_path / "nav.cov.csv", delimiter=",", skiprows=1)
    assert cov.shape == (len(traj), 1 + N_STATES + 3) and np.all(cov[:, 1:16] > 0)   # INS states
    assert np.all(cov[:, 1:1 + N_STATES] >= 0)                                             # DVL, GPS: off = 0
    summary = json.loads((tmp_path / "nav.nav.json").read_text())
    assert [e["source"] for e in summary["timeline"]] == ["dvl", "vision", "dvl"]
    assert summary["accepted_updates"]["vision"] > 0 and "rejected_updates" in summary
    report = json.loads((tmp_path / "rep/report.json").read_text())
    assert report["against_truth"]["containment_3sigma"]["all_axes"] >= 0.95
    for name in ("trajectory.png", "sigma.png", "aiding.png"):
        assert (tmp_path / "rep" / name).stat().st_size > 5000


@pytest.mark.parametrize("mode, excluded", [("dvl", "vision"), ("vision", "dvl"), ("none", "dvl")])
def test_cli_modes(dive, tmp_path, mode, excluded):
    out = tmp_path / f"{mode}.tum"
    assert main(["nav", str(dive), "--out", str(out), "--aiding", mode, "--velocities", str(dive / "VEL.csv")]) == 0
    summary = json.loads((tmp_path / f"{mode}.nav.json").read_text())
    assert excluded not in summary["accepted_updates"]
    assert summary["mode"] == mode and "depth" in summary["accepted_updates"]


def test_damaged_dvl_file_is_counted_and_the_rest_used(dive, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(dive, broken)
    lines = (broken / "nav/dvl.jsonl").read_text().splitlines(keepends=True)
    lines[20] = lines[20][:40] + "\n"                                       # truncated JSON
    lines.insert(50, "\x00\xff garbage\n")
    (broken / "nav/dvl.jsonl").write_text("".join(lines))
    assert main(["nav", str(broken), "--out", str(tmp_path / "b.tum"), "--velocities", str(dive / "VEL.csv")]) == 0
    summary = json.loads((tmp_path / "b.nav.json").read_text())
    assert sum(summary["inputs"]["dvl"]["skipped"].values()) == 2
    assert summary["accepted_updates"]["dvl"] > 50


def test_errors_are_one_line_and_exit_1(dive, tmp_path, capsys):
    no_imu = tmp_path / "no_imu"
    shutil.copytree(dive, no_imu)
    (no_imu / "nav/imu.csv").unlink()
    assert main(["nav", str(no_imu), "--out", str(tmp_path / "x.tum")]) == 1
    assert "imu.csv" in capsys.readouterr().err
    bad_vel = tmp_path / "VEL.csv"
    bad_vel.write_text("t_s,vx,vy\n1,2,3\n")
    assert main(["nav", str(dive), "--out", str(tmp_path / "y.tum"), "--velocities", str(bad_vel)]) == 1
    err = capsys.readouterr().err
    assert "VEL.csv" in err and "'vz'" in err
    assert main(["nav", str(tmp_path), "--out", str(tmp_path / "z.tum")]) == 1
    assert "neither a dive folder" in capsys.readouterr().err


def test_pool_run_closes_its_loop_fast(shared_data, tmp_path):
    out = tmp_path / "pool.tum"
    cfg = tmp_path / "pool.toml"
    cfg.write_text("[filter]\nuse_mag = false\n")       # steel in the pool walls: the compass is unusable there
    assert main(["nav", str(shared_data / POOL), "--out", str(out), "--config", str(cfg)]) == 0
    traj = read_tum(out)
    length = path_length_m(traj.position_m)
    closure = np.linalg.norm(traj.position_m[-1, :2] - traj.position_m[0, :2])
    assert 15.0 < length < 30.0                        # a loop of a few metres a side
    assert closure < 0.1 * length
    summary = json.loads((tmp_path / "pool.nav.json").read_text())
    assert summary["realtime_factor_cpu"] >= 50        # CPU time: the machine is shared with other work
    assert summary["rejected_updates"].get("dvl", 0) < 5


def test_gps_at_the_surface_sets_the_origin_then_dvl_takes_over(tmp_path):
    """A start at the surface (GPS fixes, NMEA through the real reader), then a dive: the first fix is the
    origin, GPS aids until the antenna goes under, then the DVL."""
    t = np.linspace(0, 60, 13)
    down = np.clip((t - 20) / 20, 0, 1) * 4.0                   # 20 s at the surface, then down to 4 m
    motion = Motion(t, np.stack([0.3 * t, 0.1 * t, down], 1), np.zeros((13, 3)), degree=3)
    run = simulate(motion, 10.0, SensorGrade(gps_sigma_m=0.5), seed=6, sensors=("dvl", "depth", "mag", "gps"))
    folder = write_dive(run, tmp_path / "surface", vision_csv=None, origin_lat_lon=(43.69, 7.29))
    out = tmp_path / "s.tum"
    assert main(["nav", str(folder), "--out", str(out)]) == 0
    summary = json.loads((tmp_path / "s.nav.json").read_text())
    assert [e["source"] for e in summary["timeline"]] == ["dvl", "gps", "dvl"]   # DVL from its first report, GPS after rise_s
    assert summary["accepted_updates"]["gps"] >= 1 and summary["origin_lat_lon_deg"] is not None
    traj, truth = read_tum(out), run.truth_p_n
    offset = truth[0, :2]                                       # the first fix is the origin: truth starts here
    end_err = np.linalg.norm(traj.position_m[-1, :2] - (truth[-1, :2] - offset))
    assert end_err < 3 * 0.5 + 0.05 * path_length_m(truth)


def test_with_an_origin_the_track_is_also_geojson_and_gpx_in_wgs84(tmp_path):
    """The origin is the first GPS fix of nav/gps.nmea; GeoJSON and GPX beside the TUM hold the TUM's poses
    at the latitudes and longitudes of the local tangent plane about it, with their times."""
    import xml.etree.ElementTree as ET
    from datetime import datetime, timezone

    from stereo_rig.core.geodesy import geodetic_to_ned
    from stereo_rig.dive.gps import read_gps_nmea
    t = np.linspace(0, 30, 7)
    motion = Motion(t, np.stack([0.3 * t, -0.2 * t, np.zeros(7)], 1), np.zeros((7, 3)), degree=3)
    run = simulate(motion, 10.0, SensorGrade(gps_sigma_m=0.5), seed=7, sensors=("dvl", "depth", "mag", "gps"))
    folder = write_dive(run, tmp_path / "surface", vision_csv=None, origin_lat_lon=(-33.9, 151.3))
    assert main(["nav", str(folder), "--out", str(tmp_path / "s.tum")]) == 0
    first_fix = next(f for f in read_gps_nmea(folder / "nav/gps.nmea").fixes if f.valid)
    summary = json.loads((tmp_path / "s.nav.json").read_text())
    assert summary["origin"]["lat_deg"] == first_fix.lat_deg and summary["origin"]["source"].startswith("first GPS")
    origin = (first_fix.lat_deg, first_fix.lon_deg)
    traj = read_tum(tmp_path / "s.tum")
    assert (tmp_path / "s.tum").read_text().startswith("# visnav nav: body FRD pose")
    feature = json.loads((tmp_path / "s.geojson").read_text())["features"][0]
    assert feature["geometry"]["type"] == "LineString"
    lon, lat = np.array(feature["geometry"]["coordinates"]).T
    assert np.all(lat < -33.8) and np.all(lon > 151.2)                       # south and east: signs kept
    assert np.abs(np.column_stack(geodetic_to_ned(lat, lon, origin)) - traj.position_m[:, :2]).max() < 1e-3
    assert np.allclose(feature["properties"]["t_s"], traj.t_s, atol=1e-6)
    ns = {"g": "http://www.topografix.com/GPX/1/1"}
    points = ET.parse(tmp_path / "s.gpx").getroot().findall("g:trk/g:trkseg/g:trkpt", ns)
    assert len(points) == len(traj)
    when = [datetime.fromisoformat(p.find("g:time", ns).text.replace("Z", "+00:00")) for p in points]
    assert all(w.tzinfo == timezone.utc for w in when)
    assert np.allclose([w.timestamp() for w in when], traj.t_s, atol=1e-3)
    assert np.allclose([float(p.find("g:ele", ns).text) for p in points], -traj.position_m[:, 2], atol=1e-3)
    assert np.allclose([float(p.get("lat")) for p in points], lat, atol=1e-8)


def test_onboard_filter_imports_no_heavy_library(dive, tmp_path):
    """Navigating a dive without stereo pairs must not load OpenCV, open3d, torch or matplotlib."""
    import subprocess
    import sys
    code = ("import sys; from visnav.cli import main; "
            f"main(['nav', {str(dive)!r}, '--out', {str(tmp_path / 'o.tum')!r}, '--velocities', "
            f"{str(dive / 'VEL.csv')!r}]); "
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'cv2', 'open3d', 'torch', 'matplotlib'}))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_stereo_pairs_without_velocities_run_the_odometry(dive, tmp_path, monkeypatch):
    """`visnav nav` on a dive with stereo pairs and no VEL.csv runs the odometry stage first (stubbed here: its
    own tests cover it), and its rows become the vision stream; invalid rows (NaN) are kept as invalid
    reports. The navigation itself (load_input) never runs the odometry."""
    import visnav.odometry.dive_odometry as dive_odometry
    import visnav.odometry.pipeline as pipeline
    import visnav.odometry.stereo as stereo
    from visnav.commands.nav import vision_velocities
    from stereo_rig.dive.velocities import VelocityRow
    from visnav.nav.filter_config import FilterConfig
    from visnav.nav.run import load_input

    folder = tmp_path / "with_pairs"
    shutil.copytree(dive, folder)
    (folder / "stereo").mkdir()
    (folder / "stereo/frames.csv").write_text("index,t_left_s,t_right_s,exposure_s\n")
    calls = []
    monkeypatch.setattr(stereo, "open_stereo", lambda path, fmt: calls.append((path, fmt)) or (3, np.zeros(3), None, None))
    nan6 = np.full(6, np.nan)
    rows = [VelocityRow(1.7e9 + 1, np.array([0.1, -0.4, 0.0, 0, 0, 0]), np.full(6, 1e-4), 80, True, 0.9, "measured"),
            VelocityRow(1.7e9 + 2, nan6, nan6, 0, False, 0.0, "constant_velocity", "lost")]
    monkeypatch.setattr(dive_odometry, "run_odometry", lambda *a, **k: pipeline.OdometryResult(np.eye(4)[None], rows))
    assert load_input(folder, FilterConfig()).streams.vision is None and calls == []
    vision = vision_velocities(folder, None)
    assert calls == [(folder, "dive")]
    assert vision.valid.tolist() == [True, False] and vision.inliers.tolist() == [80, 0]
    assert np.allclose(vision.v_s[0], [0.1, -0.4, 0.0]) and np.allclose(vision.cov[0], np.eye(3) * 1e-4)


def test_a_stream_whose_sensor_dive_toml_does_not_declare_is_left_out_with_a_warning(dive, tmp_path, caplog):
    """The format's rule: a stream belongs to the dive only with its [sensors.NAME] table."""
    from visnav.nav.filter_config import FilterConfig
    from visnav.nav.run import load_input

    folder = tmp_path / "no_mag_table"
    shutil.copytree(dive, folder)
    toml = (folder / "dive.toml").read_text()

    def without(table: str) -> str:
        """dive.toml without the lines of `table` (its header up to the next header)."""
        kept, inside = [], False
        for line in toml.splitlines(keepends=True):
            if line.startswith("["):
                inside = line.strip() == f"[{table}]"
            if not inside:
                kept.append(line)
        return "".join(kept)

    (folder / "dive.toml").write_text(without("sensors.mag"))
    assert load_input(dive, FilterConfig()).streams.mag is not None
    with caplog.at_level("WARNING"):
        assert load_input(folder, FilterConfig()).streams.mag is None
    assert "nav/mag.csv: not read" in caplog.text and "[sensors.mag]" in caplog.text
    (folder / "dive.toml").write_text(without("sensors.imu"))
    with pytest.raises(ValueError, match=r"no IMU stream .*\[sensors.imu\]"):
        load_input(folder, FilterConfig())


def test_pool_run_follows_the_teams_path_with_the_default_config(shared_data, tmp_path):
    """The default configuration (magnetometer on) on the real pool run: no inertial coast at the corner, few
    rejections, and the track within 0.5 m of the team's own INS path everywhere (digitised once by
    benchmarks/pool_reference_path.py; the picture's x is east, y north)."""
    from pathlib import Path
    out = tmp_path / "pool.tum"
    assert main(["nav", str(shared_data / POOL), "--out", str(out)]) == 0
    summary = json.loads((tmp_path / "pool.nav.json").read_text())
    assert summary["rejected_updates"].get("dvl", 0) <= 3 and summary["rejected_updates"].get("mag", 0) < 100
    assert all(s["blind_s"] is None or s["blind_s"] < 1.0 for s in summary["switches"])
    ref = np.loadtxt(Path(__file__).parents[1] / "benchmarks/sonia_pool_reference_path.csv", delimiter=",")
    en = read_tum(out).position_m[:, [1, 0]]
    off = np.linalg.norm(en[:, None, :] - ref[None, :, :], axis=2).min(axis=1)
    assert off.max() < 0.5
