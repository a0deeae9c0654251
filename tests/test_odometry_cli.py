"""`visnav odometry` on a short real KITTI sequence, and its bad-input behaviour."""
import csv
import re
import shutil

import numpy as np
import pytest

from visnav.cli import main


def _kitti_copy(shared_data, tmp_path, n=5, start=10):
    """A KITTI folder of n frames (images linked from ../shared) with its own calib.txt."""
    src = shared_data / "vo" / "kitti_seq_a"
    seq = tmp_path / "seq"
    for cam in ("image_0", "image_1"):
        (seq / cam).mkdir(parents=True)
        for i in range(n):
            (seq / cam / f"{i:06d}.png").symlink_to(src / cam / f"{start + i:06d}.png")
    shutil.copy(src / "calib.txt", seq / "calib.txt")
    return seq


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_odometry_writes_poses_and_velocities(shared_data, tmp_path, capsys):
    seq = _kitti_copy(shared_data, tmp_path)
    out, vel = tmp_path / "poses.txt", tmp_path / "vel.csv"
    assert main(["odometry", str(seq), "--format", "kitti", "--out", str(out), "--velocities", str(vel)]) == 0
    poses = np.loadtxt(out).reshape(-1, 3, 4)
    assert len(poses) == 5 and np.allclose(poses[0], np.eye(4)[:3])
    assert 4.0 < poses[-1][2, 3] < 6.0                    # about 1.2 m per frame, forward (+z)
    rows = _rows(vel)
    assert len(rows) == 4 and all(r["valid"] == "1" and r["pose_source"] == "measured" for r in rows)
    assert all(10 < float(r["vz"]) < 14 and float(r["var_vz"]) > 0 for r in rows)     # ~12 m/s at 10 Hz
    assert all(0 < float(r["quality"]) <= 1 and int(r["inliers"]) > 50 for r in rows)
    offset = re.search(r"disparity offset of the stereo pair: ([-+.\d]+) \+- ([.\d]+) px, estimated .* in 4 pairs",
                       capsys.readouterr().err)
    assert offset and 0.1 < float(offset[1]) < 0.5 and float(offset[2]) < 0.1     # KITTI's: docs/odometry.md


def test_corrupt_frame_is_skipped_and_reported(shared_data, tmp_path, capsys):
    seq = _kitti_copy(shared_data, tmp_path)
    bad = seq / "image_0" / "000002.png"
    bad.unlink()
    bad.write_bytes(b"not a png")
    out, vel = tmp_path / "poses.txt", tmp_path / "vel.csv"
    assert main(["odometry", str(seq), "--out", str(out), "--velocities", str(vel)]) == 0
    err = capsys.readouterr().err
    assert "frame 2 skipped" in err and "000002.png" in err and "constant velocity" in err
    poses = np.loadtxt(out).reshape(-1, 3, 4)
    assert len(poses) == 5 and 1.8 < poses[2][2, 3] < 3.0          # predicted from the last velocity
    rows = _rows(vel)
    assert rows[1]["valid"] == "0" and rows[1]["vx"] == "nan" and rows[1]["pose_source"] == "constant_velocity"
    assert rows[2]["valid"] == "1" and "spans frames 1-3" in rows[2]["note"]
    assert abs(float(rows[2]["t_s"]) - 0.2) < 1e-6                 # midpoint of frames 1 and 3 at 10 Hz


@pytest.mark.parametrize("case,message", [
    ("one_frame", "at least 2"), ("no_calib", "calib.txt"), ("no_baseline", "baseline"),
    ("no_folder", "no such sequence folder"), ("all_mismatched", "could be read")])
def test_bad_sequences_give_clear_errors(shared_data, tmp_path, capsys, case, message):
    seq = _kitti_copy(shared_data, tmp_path, n=1 if case == "one_frame" else 3)
    if case == "no_calib":
        (seq / "calib.txt").unlink()
    elif case == "no_baseline":
        p0 = (seq / "calib.txt").read_text().splitlines()[0]
        (seq / "calib.txt").write_text(p0 + "\n" + p0.replace("P0", "P1") + "\n")
    elif case == "no_folder":
        seq = tmp_path / "absent"
    elif case == "all_mismatched":
        import cv2
        for p in (seq / "image_1").glob("*.png"):
            img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
            p.unlink()
            cv2.imwrite(str(p), img[:, :-10])
    assert main(["odometry", str(seq), "--out", str(tmp_path / "p.txt")]) == 1
    err = capsys.readouterr().err
    assert "visnav odometry: error:" in err and message in err
    if case == "all_mismatched":
        assert "1216x370" in err


def test_tum_beside_kitti_has_the_frame_times_and_the_same_poses(shared_data, tmp_path):
    from scipy.spatial.transform import Rotation

    from stereo_rig.core.trajectory import read_tum
    seq = _kitti_copy(shared_data, tmp_path)
    times = 1000.0 + np.array([0.0, 0.11, 0.19, 0.32, 0.40])       # not the 10 Hz default
    np.savetxt(seq / "times.txt", times)
    out, tum = tmp_path / "poses.txt", tmp_path / "poses.tum"
    assert main(["odometry", str(seq), "--out", str(out), "--tum", str(tum)]) == 0
    kitti = np.loadtxt(out).reshape(-1, 3, 4)
    first = tum.read_text().splitlines()[0]
    assert first.startswith("# visnav odometry: rectified left camera pose")
    traj, rows = read_tum(tum), np.loadtxt(tum)                    # evo and numpy skip the comment lines
    assert np.allclose(traj.t_s, times, atol=1e-6) and rows.shape == (5, 8)
    assert np.allclose(traj.position_m, kitti[:, :, 3], atol=1e-6)
    assert np.allclose(Rotation.from_quat(traj.quat_xyzw).as_matrix(), kitti[:, :, :3], atol=1e-6)


def test_tum_leaves_out_frames_whose_time_does_not_follow(tmp_path, caplog):
    from stereo_rig.core.trajectory import read_tum
    from visnav.commands.odometry import write_tum_poses
    poses = np.tile(np.eye(4), (5, 1, 1))
    poses[:, 2, 3] = np.arange(5.0)
    write_tum_poses(tmp_path / "p.tum", [0.0, 0.1, 0.1, 0.05, 0.3], poses)
    traj = read_tum(tmp_path / "p.tum")
    assert np.allclose(traj.t_s, [0.0, 0.1, 0.3]) and np.allclose(traj.position_m[:, 2], [0.0, 1.0, 4.0])
    assert "2 frames left out" in caplog.text
