"""The shared dive-folder modules: stereo pairs, dive.toml and trajectory files."""
import os

import numpy as np
import pytest

from stereo_rig.core.config import ConfigError
from stereo_rig.dive.info import Dive, DiveInfo, Mount, read_dive_info, rpy_to_matrix, write_dive_info
from stereo_rig.dive.pairs import PairReader, PairWriter, PairsError, read_frames
from stereo_rig.core.trajectory import (Trajectory, TrajectoryError, read_kitti_poses, read_tum, write_kitti_poses,
                                        write_tum)


def image(value):
    return np.full((8, 10, 3), value, np.uint8)


def test_pairs_round_trip_and_continue_after_restart(tmp_path):
    writer = PairWriter(tmp_path / "stereo")
    assert writer.write(image(1), image(2), 10.0, 10.001, 0.004) == 0
    assert writer.write(image(3), image(4), 10.1, 10.101, 0.005) == 1
    writer.close()
    again = PairWriter(tmp_path / "stereo")  # a new session continues the folder
    assert again.write(image(5), image(6), 10.2, 10.2, 0.005) == 2
    reader = PairReader(tmp_path / "stereo")
    assert [r.index for r in reader.records] == [0, 1, 2]
    assert reader.records[1].t_right_s == pytest.approx(10.101)
    left, right = reader.load(2)
    assert left[0, 0, 0] == 5 and right[0, 0, 0] == 6


def test_pair_line_cut_mid_write_is_dropped_and_repaired(tmp_path):
    writer = PairWriter(tmp_path / "stereo")
    writer.write(image(1), image(2), 1.0, 1.0, 0.01)
    with open(tmp_path / "stereo" / "frames.csv", "a") as f:
        f.write("1,2.0,2.")  # killed while writing
    writer.close()
    assert [r.index for r in read_frames(tmp_path / "stereo")] == [0]
    assert PairWriter(tmp_path / "stereo").write(image(7), image(8), 3.0, 3.0, 0.01) == 1
    assert [r.index for r in read_frames(tmp_path / "stereo")] == [0, 1]


def test_pairs_bad_input_names_file_and_line(tmp_path):
    stereo = tmp_path / "stereo"
    PairWriter(stereo).write(image(1), image(2), 1.0, 1.0, 0.01)
    (stereo / "right" / "000000.png").unlink()
    with pytest.raises(PairsError, match="000000.png"):
        PairReader(stereo).load(0)
    (stereo / "frames.csv").write_bytes(b"\x80ndex,t_left_s,t_right_s,exposure_s\n0,1.0,1.0,0.01\n")
    with pytest.raises(PairsError, match="frames.csv:1: header"):
        read_frames(stereo)


def test_a_damaged_frames_line_is_skipped_and_the_pairs_around_it_kept(tmp_path, caplog):
    """Found by fuzzing: one damaged line (a bad number, bytes that are not text, a NaN time) made the whole
    stereo folder unreadable, or raised UnicodeDecodeError."""
    stereo = tmp_path / "stereo"
    stereo.mkdir()
    (stereo / "frames.csv").write_bytes(b"index,t_left_s,t_right_s,exposure_s\n0,1.0,1.0,0.01\n1,1.1,x,0.01\n"
                                        b"2,1.2,1.2,0.01\n3,\xff1.3,1.3,0.01\n4,nan,1.4,0.01\n5,1.5,1.5,0.01\n")
    assert [r.index for r in read_frames(stereo)] == [0, 2, 5]
    for line in (3, 5, 6):
        assert f"frames.csv:{line}: " in caplog.text


def test_a_repeated_pair_index_is_skipped_with_a_warning(tmp_path, caplog):
    stereo = tmp_path / "stereo"
    stereo.mkdir()
    (stereo / "frames.csv").write_text("index,t_left_s,t_right_s,exposure_s\n0,1.0,1.0,0.01\n1,1.1,1.1,0.01\n"
                                       "1,1.2,1.2,0.01\n2,1.3,1.3,0.01\n")
    assert [r.index for r in read_frames(stereo)] == [0, 1, 2]
    assert "frames.csv:4: pair index 1 out of order" in caplog.text


def test_one_index_far_ahead_costs_only_its_own_line(tmp_path):
    """Found by fuzzing: a damaged index (1 -> 9) made every later pair "not follow" it and be skipped."""
    stereo = tmp_path / "stereo"
    stereo.mkdir()
    (stereo / "frames.csv").write_text("index,t_left_s,t_right_s,exposure_s\n0,1.0,1.0,0.01\n9,1.1,1.1,0.01\n"
                                       "2,1.2,1.2,0.01\n3,1.3,1.3,0.01\n")
    assert [r.index for r in read_frames(stereo)] == [0, 2, 3]


def test_rpy_convention():
    # yaw 90 deg: the sensor's x axis points along body y (right)
    assert np.allclose(rpy_to_matrix([0, 0, 90]) @ [1, 0, 0], [0, 1, 0])
    # pitch 90 deg: the sensor's x axis points along body -z (up)
    assert np.allclose(rpy_to_matrix([0, 90, 0]) @ [1, 0, 0], [0, 0, -1])
    R = rpy_to_matrix([10, 20, 30])
    assert np.allclose(R, rpy_to_matrix([0, 0, 30]) @ rpy_to_matrix([0, 20, 0]) @ rpy_to_matrix([10, 0, 0]))


def test_dive_info_round_trip(tmp_path):
    info = DiveInfo("harbour-wall-03", 1767225600.0, 1490.0, (43.69, 7.29),
                    {"stereo": Mount((0.3, 0.0, 0.2), (0.0, 0.0, 90.0)), "sonar": Mount((0.1, 0, -0.2))},
                    sonar_log_start_time_s=1767225601.5, water_density_kg_m3=1000.0, start_time_source="gps")
    write_dive_info(tmp_path, info)
    dive = Dive(tmp_path)
    assert dive.info == info and dive.info.sonar_log_start == 1767225601.5
    assert np.allclose(dive.info.sensors["stereo"].T_body_sensor[:3, 3], [0.3, 0, 0.2])
    assert not dive.has("nav/imu.csv")


@pytest.mark.parametrize("text, words", [
    ('sound_speed_ms = 1480.0\n', r"dive.toml: unknown key 'sound_speed_ms' \(known: .*sound_speed_m_s"),
    ('sound_speed_m_s = 0.0\n', r"dive.toml: sound_speed_m_s \(in water\) must be in \[1300, 1800\], got 0.0"),
    ('water_density_kg_m3 = 1.0\n', r"dive.toml: water_density_kg_m3 must be in \[990, 1050\], got 1.0"),
    ('start_time_source = 3\n', r"dive.toml: start_time_source: expected a string, got 3"),
    ('[origin]\nlat_deg = 143.69\nlon_deg = 7.29\n', r"\[origin\].lat_deg must be in \[-90, 90\], got 143.69"),
    ('[origin]\nlat_deg = 43.69\nlon_deg = 187.0\n', r"\[origin\].lon_deg must be in \[-180, 180\], got 187.0"),
    ('[origin]\nlat_deg = 43.69\nlon = 7.29\n', r"\[origin\]: expected a table of lat_deg and lon_deg"),
    ('sensors = true\n', r"dive.toml: sensors: expected tables \[sensors.NAME\], got True"),   # found by fuzzing
])
def test_dive_info_values_are_checked_where_they_enter(tmp_path, text, words):
    (tmp_path / "dive.toml").write_text('format = "dive/1"\nstart_time_s = 1.0\n' + text)
    with pytest.raises(ConfigError, match=words):
        read_dive_info(tmp_path)


def test_dive_info_bad_keys_are_named(tmp_path):
    (tmp_path / "dive.toml").write_text('format = "dive/1"\nstart_time_s = 1.0\n[sensors.dvl]\nposition = [0, 0, 0]\n')
    with pytest.raises(ConfigError, match=r"sensors.dvl.*'position'"):
        read_dive_info(tmp_path)
    (tmp_path / "dive.toml").write_text('format = "dive/1"\n')
    with pytest.raises(ConfigError, match="start_time_s"):
        read_dive_info(tmp_path)


def test_trajectory_files_and_interpolation(tmp_path):
    t = np.array([0.0, 1.0, 2.0])
    q = np.array([[0, 0, 0, 1], [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)], [0, 0, 1, 0]])
    traj = Trajectory(t, [[0, 0, 0], [1, 0, 0], [1, 1, 0]], q)
    write_tum(tmp_path / "t.tum", traj, source="test")
    back = read_tum(tmp_path / "t.tum")
    assert np.allclose(back.position_m, traj.position_m) and np.allclose(back.quat_xyzw, q)
    mid = traj.at(0.5)
    assert np.allclose(mid.position_m, [[0.5, 0, 0]])
    assert np.degrees(mid.rotations.magnitude()) == pytest.approx([45.0])
    write_kitti_poses(tmp_path / "k.txt", traj.poses())
    assert np.allclose(read_kitti_poses(tmp_path / "k.txt"), traj.poses())
    with pytest.raises(TrajectoryError, match="outside"):
        traj.at(3.0)


def test_trajectory_file_errors(tmp_path):
    (tmp_path / "t.tum").write_text("0 0 0 0 0 0 0 1\n0 1 0 0 0 0 0 1\n")
    with pytest.raises(TrajectoryError, match="does not increase"):
        read_tum(tmp_path / "t.tum")
    (tmp_path / "k.txt").write_text("1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(TrajectoryError, match="k.txt:1"):
        read_kitti_poses(tmp_path / "k.txt")


def test_a_second_writer_of_a_stereo_folder_is_refused_and_the_first_keeps_writing(tmp_path):
    from stereo_rig.core.files import FolderBusyError

    first = PairWriter(tmp_path / "stereo")
    first.write(image(1), image(2), 10.0, 10.0, 0.001)
    with pytest.raises(FolderBusyError, match=rf"stereo: being written by another writer \(pid {os.getpid()}\)"):
        PairWriter(tmp_path / "stereo")
    first.write(image(3), image(4), 11.0, 11.0, 0.001)
    first.close()
    with PairWriter(tmp_path / "stereo") as second:           # released: the next session continues the numbering
        assert second.write(image(5), image(6), 12.0, 12.0, 0.001) == 2
    assert [r.index for r in read_frames(tmp_path / "stereo")] == [0, 1, 2]
    assert (tmp_path / "stereo" / ".lock").read_text() == ""


def test_a_dive_whose_writer_was_interrupted_is_refused_and_named(tmp_path):
    from stereo_rig.dive.manifest import IncompleteDiveError, write_manifest, writing_dive
    info = DiveInfo("d", 1.0)
    with pytest.raises(RuntimeError):
        with writing_dive(tmp_path / "d", "visnav sim"):
            write_dive_info(tmp_path / "d", info)
            raise RuntimeError("killed")
    with pytest.raises(IncompleteDiveError, match=r"an incomplete dive \(visnav sim \(process \d+\) stopped"):
        Dive(tmp_path / "d")
    with writing_dive(tmp_path / "d", "visnav sim"):
        write_dive_info(tmp_path / "d", info)
        write_manifest(tmp_path / "d", "visnav sim", {"counts": {}})
    assert Dive(tmp_path / "d").info == info and not (tmp_path / "d" / ".partial").exists()
