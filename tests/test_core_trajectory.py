"""The one time association: times of one series inside another's span, the other's values there."""
import numpy as np
import pytest

from stereo_rig.core.trajectory import Trajectory, TrajectoryError, associate, interpolate_rows, read_tum, write_tum


def test_interpolate_rows_is_linear_and_holds_the_ends():
    rows = interpolate_rows([0.0, 2.0], [[0.0, 10.0], [2.0, 30.0]], [-1.0, 1.0, 5.0])
    np.testing.assert_allclose(rows, [[0.0, 10.0], [1.0, 20.0], [2.0, 30.0]])


def test_associate_keeps_the_times_inside_the_span():
    inside, rows = associate([-0.5, 0.0, 0.5, 1.0, 1.5], [0.0, 1.0], [[0.0], [4.0]])
    assert inside.tolist() == [False, True, True, True, False]
    np.testing.assert_allclose(rows[:, 0], [0.0, 2.0, 4.0])


def _turning():
    t = np.array([0.0, 1.0, 2.0])
    yaw = np.radians([0.0, 90.0, 180.0])
    quat = np.column_stack([np.zeros(3), np.zeros(3), np.sin(yaw / 2), np.cos(yaw / 2)])
    return Trajectory(t, [[0, 0, 0], [1, 0, 0], [1, 1, 0]], quat)


def test_trajectory_associate_interpolates_position_and_attitude():
    inside, at = _turning().associate([-1.0, 0.5, 1.5, 3.0])
    assert inside.tolist() == [False, True, True, False]
    np.testing.assert_allclose(at.position_m, [[0.5, 0, 0], [1, 0.5, 0]])
    np.testing.assert_allclose(at.rotations.as_euler("xyz", degrees=True)[:, 2], [45.0, 135.0])


def test_trajectory_associate_needs_two_common_times():
    with pytest.raises(TrajectoryError, match=r"est.txt: fewer than 2 poses inside the time span"):
        _turning().associate([1.5, 5.0], "est.txt")


def test_tum_round_trip_is_written_atomically(tmp_path):
    path = tmp_path / "t" / "traj.txt"
    write_tum(path, _turning(), source="test: a turning body")
    assert [p.name for p in path.parent.iterdir()] == ["traj.txt"]
    back = read_tum(path)
    np.testing.assert_allclose(back.position_m, _turning().position_m, atol=1e-6)


def test_tum_starts_with_its_source_and_still_reads_with_numpy_and_read_tum(tmp_path):
    path = tmp_path / "traj.tum"
    write_tum(path, _turning(), source="visnav nav: body FRD pose in the dive's local NED (m)")
    lines = path.read_text().splitlines()
    assert lines[0] == "# visnav nav: body FRD pose in the dive's local NED (m)"
    assert lines[1] == "# t_s tx ty tz qx qy qz qw" and not lines[2].startswith("#")
    rows = np.loadtxt(path)                                      # as the checks and evo read it
    np.testing.assert_allclose(rows[:, 1:4], read_tum(path).position_m)
    assert len(rows) == len(_turning())


@pytest.mark.parametrize("source", ["", "  ", "two\nlines"])
def test_tum_source_must_be_one_line(tmp_path, source):
    with pytest.raises(TrajectoryError, match="source line must be one non-empty line"):
        write_tum(tmp_path / "t.tum", _turning(), source=source)
    assert not (tmp_path / "t.tum").exists()


def test_damaged_trajectory_files_are_refused_naming_the_line(tmp_path):
    """Found by fuzzing: a byte that is not text raised UnicodeDecodeError; a KITTI pose file with NaN or a matrix
    that is not a rotation was read as poses."""
    from stereo_rig.core.trajectory import read_kitti_poses
    path = tmp_path / "traj.tum"
    path.write_bytes(b"1.0 0 0 0 0 0 0 1\n\xb12.0 0 0 0 0 0 0 1\n")
    with pytest.raises(TrajectoryError, match="traj.tum:2"):
        read_tum(path)
    identity = "1 0 0 0 0 1 0 0 0 0 1 0\n"
    path = tmp_path / "poses.txt"
    for bad, why in (("1 0 0 0 0 1 0 0 0 0 nan 0\n", "not a finite number"),
                     ("2 0 0 0 0 1 0 0 0 0 1 0\n", "not a rotation")):
        path.write_text(identity + bad)
        with pytest.raises(TrajectoryError, match=f"pose 2.*{why}"):
            read_kitti_poses(path)
    path.write_text(identity * 2)
    assert read_kitti_poses(path).shape == (2, 4, 4)
