"""Stereo motion between two frames: synthetic geometry (exact answers) and real KITTI pairs."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from visnav.odometry.camera import StereoCamera
from visnav.odometry.features import Features
from visnav.odometry.stereo import StereoFrame, StereoOdometry

CAM = StereoCamera(707.0912, 707.0912, 601.8873, 183.1104, 0.537)


def _frame(cam, points, desc, rng, noise_px):
    m = cam.project(points) + rng.normal(scale=noise_px, size=points.shape)
    xy, disp = m[:, :2].astype(np.float32), m[:, 0] - m[:, 2]
    left = np.zeros((370, 1226), np.uint8)                   # only its size is used (quality: image spread)
    return StereoFrame(left, Features(xy, desc), disp, cam.triangulate(xy.astype(np.float64), disp))


def _scene(rng, n=400):
    z = rng.uniform(4, 60, n)
    pts = np.stack([rng.uniform(-0.8, 0.8, n) * z, rng.uniform(-0.2, 0.25, n) * z, z], axis=1)
    desc = rng.normal(size=(n, 128)).astype(np.float32)
    return pts, desc


def _motion(rotvec, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rotation.from_rotvec(rotvec).as_matrix(), t
    return T


@pytest.mark.parametrize("rotvec,t", [([0.002, 0.01, -0.001], [0.02, -0.01, 1.2]),
                                      ([0.0, 0.15, 0.0], [0.3, 0.0, 0.8])])     # a sharp turn: 8.6 deg
def test_motion_recovers_truth_with_outliers(rotvec, t):
    rng = np.random.default_rng(1)
    pts_p, desc = _scene(rng)
    T_p_c = _motion(rotvec, t)
    pts_c = (pts_p - T_p_c[:3, 3]) @ T_p_c[:3, :3]            # the same points in the later camera frame
    visible = (pts_c[:, 2] > 2) & (np.abs(CAM.project(pts_c)[:, 0] - 600) < 600)
    pts_p, pts_c, desc = pts_p[visible], pts_c[visible], desc[visible]
    prev = _frame(CAM, pts_p, desc, rng, 0.2)
    curr = _frame(CAM, pts_c, desc + rng.normal(scale=0.05, size=desc.shape).astype(np.float32), rng, 0.2)
    bad = rng.choice(len(pts_c), len(pts_c) // 5, replace=False)     # 20 % wrong matches: moved points
    curr.points[bad] += rng.uniform(-3, 3, size=(len(bad), 3))
    curr.features.xy[bad] = CAM.project(curr.points[bad])[:, :2]
    curr.disparity[bad] = CAM.fx * CAM.baseline_m / curr.points[bad, 2]
    m = StereoOdometry(CAM).motion(prev, curr)
    assert m.valid and m.inliers >= 0.9 * (len(pts_c) - len(bad)) and m.inliers <= len(pts_c) - len(bad) + 5
    err = np.linalg.inv(T_p_c) @ m.T_p_c
    assert np.linalg.norm(err[:3, 3]) < 0.01
    assert np.degrees(np.linalg.norm(Rotation.from_matrix(err[:3, :3]).as_rotvec())) < 0.02
    assert np.all(np.linalg.eigvalsh(m.covariance) > 0) and 0 < m.score <= 1
    # the covariance is of the right order: the true error is within a few sigma
    assert np.linalg.norm(err[:3, 3]) < 6 * np.sqrt(np.trace(m.covariance[:3, :3]))


def test_too_few_matches_is_invalid_not_zero():
    rng = np.random.default_rng(2)
    pts, desc = _scene(rng, 10)
    a, b = _frame(CAM, pts, desc, rng, 0.1), _frame(CAM, pts, desc, rng, 0.1)
    m = StereoOdometry(CAM).motion(a, b)
    assert not m.valid and m.score == 0 and "fewer than" in m.reason and not np.isfinite(m.covariance).any()


def test_kitti_pairs_match_ground_truth(shared_data):
    from visnav.odometry.sequences import read_kitti
    seq = read_kitti(shared_data / "vo" / "kitti_seq_a")
    gt = np.loadtxt(shared_data / "vo" / "kitti_seq_a" / "poses.txt").reshape(-1, 3, 4)
    vo = StereoOdometry(seq.camera)
    frames = [vo.frame(*seq.load(i)) for i in (20, 21, 23)]       # one and two frames apart
    for (i, a), (j, b) in (((20, frames[0]), (21, frames[1])), ((21, frames[1]), (23, frames[2]))):
        m = vo.motion(a, b)
        H = lambda p: np.vstack([p, [0, 0, 0, 1]])
        truth = np.linalg.inv(H(gt[i])) @ H(gt[j])
        assert m.valid and m.inliers > 100
        assert np.linalg.norm(m.T_p_c[:3, 3] - truth[:3, 3]) < 0.03 * np.linalg.norm(truth[:3, 3])
        angle = np.degrees(np.linalg.norm(Rotation.from_matrix(truth[:3, :3].T @ m.T_p_c[:3, :3]).as_rotvec()))
        assert angle < 0.2


def test_large_motion_is_retried_with_full_size_sift(shared_data):
    """Frames 0 and 6 of kitti_seq_a are 7 m apart: SIFT on the shrunk images finds too few consistent matches,
    the full-size retry recovers the motion."""
    from dataclasses import replace
    from visnav.odometry.sequences import read_kitti
    from visnav.odometry.stereo import MotionConfig, StereoOdometryConfig
    seq = read_kitti(shared_data / "vo" / "kitti_seq_a")
    gt = np.loadtxt(shared_data / "vo" / "kitti_seq_a" / "poses.txt").reshape(-1, 3, 4)
    H = lambda p: np.vstack([p, [0, 0, 0, 1]])
    truth = np.linalg.inv(H(gt[0])) @ H(gt[6])
    cfg = StereoOdometryConfig()
    results = {}
    for retry in (False, True):
        vo = StereoOdometry(seq.camera, replace(cfg, motion=MotionConfig(retry_full_size=retry)))
        a, b = vo.frame(*seq.load(0)), vo.frame(*seq.load(6))
        results[retry] = vo.motion(a, b)
    assert not results[False].valid or results[False].inliers < cfg.motion.retry_below_inliers
    m = results[True]
    assert m.valid and m.inliers > results[False].inliers
    assert np.linalg.norm(m.T_p_c[:3, 3] - truth[:3, 3]) < 0.05 * np.linalg.norm(truth[:3, 3])


def _drive(offset_px: float, n_frames: int = 6, noise_px: float = 0.15):
    """Frames along a forward drive whose measured disparities are the true ones minus offset_px; the
    estimator's motions and its final offset estimate."""
    rng = np.random.default_rng(3)
    pts_w, desc = _scene(rng, 600)
    step = _motion([0.0, 0.01, 0.0], [0.05, 0.0, 1.2])
    vo, poses, frames = StereoOdometry(CAM), [np.eye(4)], []
    for _ in range(n_frames):
        pts = (pts_w - poses[-1][:3, 3]) @ poses[-1][:3, :3]
        f = _frame(CAM, pts, desc, rng, noise_px)
        frames.append(StereoFrame(f.left, f.features, f.disparity - offset_px, f.points))
        poses.append(poses[-1] @ step)
    motions = [vo.motion(a, b) for a, b in zip(frames, frames[1:])]
    return step, motions, vo.offset


@pytest.mark.parametrize("offset_px", [0.0, 0.3])
def test_disparity_offset_is_estimated_and_removes_the_scale_bias(offset_px):
    step, motions, estimate = _drive(offset_px)
    assert abs(estimate.value_px - offset_px) < 0.05 and estimate.sigma_px < 0.1
    scale = np.array([np.linalg.norm(m.T_p_c[:3, 3]) for m in motions]) / np.linalg.norm(step[:3, 3])
    assert np.all(np.abs(scale[1:] - 1) < 0.004), scale


def test_without_offset_estimation_an_offset_biases_the_scale():
    from dataclasses import replace
    from visnav.odometry.stereo import MotionConfig, StereoOdometryConfig
    rng = np.random.default_rng(4)
    pts_p, desc = _scene(rng)
    T_p_c = _motion([0.0, 0.01, 0.0], [0.05, 0.0, 1.2])
    pts_c = (pts_p - T_p_c[:3, 3]) @ T_p_c[:3, :3]
    a, b = (_frame(CAM, p, desc, rng, 0.05) for p in (pts_p, pts_c))
    shifted = [StereoFrame(f.left, f.features, f.disparity - 0.3, f.points) for f in (a, b)]
    off = StereoOdometry(CAM, StereoOdometryConfig(motion=replace(MotionConfig(), estimate_disparity_offset=False)))
    m = off.motion(*shifted)
    assert off.offset is None and m.disparity_offset is None
    assert np.linalg.norm(m.T_p_c[:3, 3]) > 1.005 * np.linalg.norm(T_p_c[:3, 3])    # depths too large
