"""Sliding-window bundle adjustment: synthetic stereo frames of a turning camera with exact truth."""
import numpy as np
from scipy.spatial.transform import Rotation

from visnav.odometry.camera import StereoCamera
from visnav.odometry.features import Features
from visnav.odometry.stereo import StereoFrame, StereoOdometry, StereoOdometryConfig
from visnav.odometry.window import SlidingWindow, WindowConfig

CAM = StereoCamera(700.0, 700.0, 600.0, 185.0, 0.5)


def _pose(yaw_rad, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rotation.from_rotvec([0.0, yaw_rad, 0.0]).as_matrix(), t
    return T


def _turn(n_frames=7, deg_per_frame=3.0, step_m=0.8, descriptors=False):
    """Camera-to-world poses along a turn and, per frame, the visible points' stereo frames (features are the
    world points' indices, so the identity links them)."""
    rng = np.random.default_rng(3)
    z = rng.uniform(5, 40, 1500)
    world = np.stack([rng.uniform(-1.2, 1.2, 1500) * z, rng.uniform(-0.3, 0.3, 1500) * z, z], axis=1)
    poses, yaw, pos = [], 0.0, np.zeros(3)
    for _ in range(n_frames):
        poses.append(_pose(yaw, pos.copy()))
        yaw += np.radians(deg_per_frame)
        pos += step_m * np.array([np.sin(yaw), 0.0, np.cos(yaw)])
    desc = rng.normal(size=(len(world), 128)).astype(np.float32)
    frames, ids = [], []
    for T in poses:
        X = (world - T[:3, 3]) @ T[:3, :3]
        m = CAM.project(X)
        seen = np.flatnonzero((X[:, 2] > 3) & (m[:, 0] > 5) & (m[:, 0] < 1195) & (m[:, 1] > 5) & (m[:, 1] < 365))
        m = m[seen] + rng.normal(scale=0.3, size=(len(seen), 3))
        xy, d = m[:, :2].astype(np.float32), m[:, 0] - m[:, 2]
        feats = Features(xy, desc[seen] if descriptors else None)
        frames.append(StereoFrame(np.zeros((370, 1200), np.uint8), feats, d, CAM.triangulate(xy, d)))
        ids.append(seen)
    return poses, frames, ids


def _pairs(ids_a, ids_b):
    common, ia, ib = np.intersect1d(ids_a, ids_b, return_indices=True)
    return np.stack([ia, ib], axis=1)


def _angle_deg(A, B):
    return float(np.degrees(np.linalg.norm(Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).as_rotvec())))


def test_window_removes_most_of_a_per_frame_drift():
    poses, frames, ids = _turn()
    window = SlidingWindow(CAM, WindowConfig(enabled=True, frames=5))
    bias = _pose(np.radians(0.2), [0.01, 0.0, 0.0])    # each frame-to-frame motion off by 0.2 deg and 1 cm
    chained, drifted = np.eye(4), np.eye(4)
    for k in range(1, len(frames)):
        true = np.linalg.inv(poses[k - 1]) @ poses[k]
        chained = chained @ window.update(frames[k - 1], frames[k], true @ bias, _pairs(ids[k - 1], ids[k]), 0.0)
        drifted = drifted @ true @ bias
    end = poses[-1]
    assert _angle_deg(drifted, end) > 1.1                   # 6 x 0.2 deg without the window
    assert _angle_deg(chained, end) < 0.5 * _angle_deg(drifted, end)
    assert np.linalg.norm(chained[:3, 3] - end[:3, 3]) < 0.5 * np.linalg.norm(drifted[:3, 3] - end[:3, 3])
    assert len(window.entries) == 5                         # the window slides


def test_tracks_chain_through_frames_and_a_break_restarts_the_window():
    poses, frames, ids = _turn(n_frames=4)
    window = SlidingWindow(CAM)
    for k in range(1, 3):
        T = np.linalg.inv(poses[k - 1]) @ poses[k]
        window.update(frames[k - 1], frames[k], T, _pairs(ids[k - 1], ids[k]), 0.0)
    first, last = window.entries[0], window.entries[-1]
    common = np.intersect1d(ids[0], ids[2])                 # points seen in frames 0 and 2: one track each
    t0 = first.tracks[np.searchsorted(ids[0], common)]
    t2 = last.tracks[np.searchsorted(ids[2], common)]
    assert np.all(t0 >= 0) and np.array_equal(t0, t2)
    T = np.linalg.inv(poses[2]) @ poses[3]
    out = window.update(frames[0], frames[3], T, _pairs(ids[0], ids[3]), 0.0)   # prev is not the window's last
    assert len(window.entries) == 2 and np.allclose(out, T)
    window.update(frames[3], frames[2], T, None, 0.0)       # a retry's matches: restart at the later frame
    assert len(window.entries) == 1 and window.entries[0].frame is frames[2]


def test_a_wrong_observation_leaves_its_track():
    poses, frames, ids = _turn(n_frames=4)
    frames[3].features.xy[0] += np.float32(25.0)           # one feature moved 25 px in the newest frame
    window = SlidingWindow(CAM)
    for k in range(1, 4):
        T = np.linalg.inv(poses[k - 1]) @ poses[k]
        window.update(frames[k - 1], frames[k], T, _pairs(ids[k - 1], ids[k]), 0.0)
    tracks = window.entries[3].tracks
    assert tracks[0] == -1 and np.count_nonzero(tracks >= 0) > 0.9 * len(tracks)


def test_stereo_odometry_uses_the_window_when_enabled():
    poses, frames, _ = _turn(n_frames=5, descriptors=True)
    vo = StereoOdometry(CAM, StereoOdometryConfig(window=WindowConfig(enabled=True)))
    chained = np.eye(4)
    for a, b in zip(frames, frames[1:]):
        m = vo.motion(a, b)
        assert m.valid and m.inlier_pairs is not None and len(m.inlier_pairs) == m.inliers
        chained = chained @ m.T_p_c
    assert len(vo.window.entries) == 5
    assert _angle_deg(chained, poses[-1]) < 0.05 and np.linalg.norm(chained[:3, 3] - poses[-1][:3, 3]) < 0.02
    assert StereoOdometry(CAM).window is None              # off by default
