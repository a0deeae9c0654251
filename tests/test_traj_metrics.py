"""Trajectory metrics (ATE, RPE, end-point drift) and the `visnav traj` command."""
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from stereo_rig.core.trajectory import Trajectory, write_kitti_poses, write_tum
from visnav.cli import main
from visnav.trajectory_metrics import MetricsError, compare


def _straight(n=11, step_m=1.0):
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = np.arange(n) * step_m
    return poses


def test_identical_trajectories_have_no_error():
    ref = _straight()
    e = compare(ref, ref)
    assert e.path_length_m == pytest.approx(10.0)
    assert e.ate_rmse_m == pytest.approx(0, abs=1e-12) and e.end_error_percent == pytest.approx(0, abs=1e-12)
    assert e.rpe_rot_rmse_deg == pytest.approx(0, abs=1e-6)


def test_scale_error_and_rotation_drift():
    ref = _straight()
    est = _straight(step_m=1.02)                           # 2 % too long
    est[-1, :3, :3] = Rotation.from_rotvec([0, np.radians(0.5), 0]).as_matrix()
    e = compare(est, ref)
    assert e.end_error_percent == pytest.approx(2.0)
    assert e.rotation_drift_deg_per_m == pytest.approx(0.05)
    assert e.ate_rmse_m == pytest.approx(0.02 * np.sqrt(np.mean(np.arange(11.0) ** 2)))
    assert e.rpe_trans_rmse_m == pytest.approx(0.02)


def test_first_pose_and_se3_alignment():
    ref = _straight()
    ref[:, 0, 3] = np.sin(np.arange(11))                   # not a straight line: alignment is determined
    A = np.eye(4)
    A[:3, :3], A[:3, 3] = Rotation.from_rotvec([0.1, 0.2, 0.3]).as_matrix(), [5, -2, 1]
    moved = A @ ref
    assert compare(moved, ref).ate_rmse_m == pytest.approx(0, abs=1e-9)       # relative to the first pose
    assert compare(moved, ref, "se3").ate_rmse_m == pytest.approx(0, abs=1e-9)


def test_mismatched_lengths_are_an_error():
    with pytest.raises(MetricsError):
        compare(_straight(5), _straight(6))


def test_traj_command_kitti_and_tum(tmp_path, capsys):
    ref, est = _straight(), _straight(step_m=1.01)
    write_kitti_poses(tmp_path / "ref.txt", ref)
    write_kitti_poses(tmp_path / "est.txt", est)
    assert main(["traj", str(tmp_path / "est.txt"), str(tmp_path / "ref.txt"), "--json", str(tmp_path / "k.json")]) == 0
    k = json.loads((tmp_path / "k.json").read_text())
    assert k["end_error_percent"] == pytest.approx(1.0) and k["poses"] == 11
    t = np.arange(11) * 0.1
    write_tum(tmp_path / "ref.tum", Trajectory.from_poses(t, ref), source="test: reference")
    write_tum(tmp_path / "est.tum", Trajectory.from_poses(t[1:-1] + 0.05, est[1:-1]),   # between reference times
              source="test: estimate")
    assert main(["traj", str(tmp_path / "est.tum"), str(tmp_path / "ref.tum"), "--format", "tum",
                 "--json", str(tmp_path / "t.json")]) == 0
    j = json.loads((tmp_path / "t.json").read_text())
    assert j["poses"] == 9 and j["path_length_m"] == pytest.approx(8.0)
    write_kitti_poses(tmp_path / "short.txt", est[:5])
    assert main(["traj", str(tmp_path / "short.txt"), str(tmp_path / "ref.txt")]) == 1
    assert "5 poses" in capsys.readouterr().err
