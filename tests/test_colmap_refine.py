"""COLMAP pose refinement (visnav/mapping/colmap_refine.py) on a small simulated dive: a drifting prior is
pulled back to the truth, pairs that cannot be registered keep their input pose, the pose conventions and
the rotation prior's weight hold. Tests that run COLMAP skip when pycolmap is not installed."""
import json
import sys

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from stereo_rig.calibration import load_calibration
from stereo_rig.core.config import ConfigError, load_section
from stereo_rig.dive.info import Dive
from stereo_rig.dive.pairs import image_name, read_frames
from visnav.mapping import colmap_refine
from visnav.mapping.colmap_refine import (ANCHOR_AXIS_RATIO, ANCHOR_REPEATS, ColmapError, ColmapSettings,
                                          anchor_focal_px, anchors, colmap_pose, refine_with_colmap, world_pose)
from stereo_rig.core.trajectory import read_tum
from visnav.mapping.poses import T_body_rectified
from visnav.sim.scenario import scenario_from_dict
from visnav.sim.simulate import Progress, simulate
from visnav.trajectory_metrics import align_se3

SCENE = {   # six pairs at 2 Hz along one line, 1.5 m over a textured seabed, 240x180 px
    "dive": {"name": "colmap", "start_time_s": 1767225600.0, "seed": 3, "origin_lat_lon_deg": [43.69, 7.29]},
    "world": {"size_m": [12.0, 8.0], "depth_m": 4.0, "grid_spacing_m": 0.03, "wreck": False},
    "trajectory": {"start_ne_m": [-3.0, 0.0], "survey_start_ne_m": [-3.0, 0.0], "line_length_m": 5.0, "n_lines": 1,
                   "speed_m_s": 0.5, "altitude_m": 1.5, "surface_s": 1.0, "descent_speed_m_s": 0.5,
                   "return_home": False},
    "turbidity": {"base": 0.0},
    "stereo": {"position_m": [0.3, 0.0, 0.2], "rotation_rpy_deg": [0.0, 0.0, 90.0], "image_size_px": [240, 180],
               "focal_px": 180.0, "baseline_m": 0.12, "rate_hz": 2.0, "capture_window_s": [8.0, 10.5]},
}
SETTINGS = ColmapSettings()


def random_pose(rng) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    T[:3, 3] = rng.normal(scale=5.0, size=3)
    return T


def drifting(truth: np.ndarray, scale: float, drift_deg: float, rng) -> np.ndarray:
    """Dead-reckoned poses: each step scaled and turned by a heading error (about world down) growing to
    drift_deg, plus 3 mm and 0.2 deg of noise a step."""
    out = truth.copy()
    for k in range(1, len(truth)):
        R = Rotation.from_euler("z", drift_deg * k / (len(truth) - 1), degrees=True).as_matrix()
        noise = Rotation.from_rotvec(np.radians(0.2) * rng.normal(size=3)).as_matrix()
        out[k, :3, :3] = R @ truth[k, :3, :3] @ noise
        step = scale * R @ (truth[k, :3, 3] - truth[k - 1, :3, 3])
        out[k, :3, 3] = out[k - 1, :3, 3] + step + 0.003 * rng.normal(size=3)
    return out


def relative_errors(est: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Errors (m, deg) of the motions between consecutive poses."""
    E = [np.linalg.inv(np.linalg.inv(ta) @ tb) @ (np.linalg.inv(ea) @ eb)
         for ea, eb, ta, tb in zip(est, est[1:], truth, truth[1:])]
    return (np.array([np.linalg.norm(e[:3, 3]) for e in E]),
            np.degrees([np.linalg.norm(Rotation.from_matrix(e[:3, :3]).as_rotvec()) for e in E]))


@pytest.fixture(scope="module")
def pycolmap():
    return pytest.importorskip("pycolmap", reason="pycolmap is not installed (pip install pycolmap)")


@pytest.fixture(scope="module")
def dive(tmp_path_factory):
    """(pairs, rectified calibration, true poses of the rectified left camera) of the simulated dive."""
    folder = tmp_path_factory.mktemp("colmap") / "dive"
    simulate(scenario_from_dict(SCENE, "colmap"), folder, progress=Progress(enabled=False))
    calib = load_calibration(folder / "calibration.yaml").rectify()
    records = read_frames(folder / "stereo")
    T_bc = T_body_rectified(Dive(folder).info.sensors["stereo"].T_body_sensor, calib.R1)
    truth = read_tum(folder / "truth" / "trajectory.tum").at([r.t_left_s for r in records]).poses() @ T_bc
    pairs = [(r.index, r.t_left_s, folder / "stereo" / "left" / image_name(r.index),
              folder / "stereo" / "right" / image_name(r.index)) for r in records]
    return pairs, calib, truth


@pytest.fixture(scope="module")
def refined(pycolmap, dive, tmp_path_factory):
    pairs, calib, truth = dive
    prior = drifting(truth, 1.05, 3.0, np.random.default_rng(1))
    work = tmp_path_factory.mktemp("colmap_work")
    result = refine_with_colmap(pairs, calib, {p[0]: T for p, T in zip(pairs, prior)}, work, SETTINGS)
    return result, prior, work


def test_pose_conversion_round_trip_and_convention(pycolmap):
    rng = np.random.default_rng(0)
    for _ in range(5):
        T = random_pose(rng)
        cam_from_world = colmap_pose(T)
        assert np.allclose(world_pose(cam_from_world), T, atol=1e-9)
        # the camera centre goes to the camera origin, a point 2 m ahead to (0, 0, 2)
        assert np.allclose(cam_from_world * T[:3, 3], 0.0, atol=1e-9)
        assert np.allclose(cam_from_world * (T @ [0.0, 0.0, 2.0, 1.0])[:3], [0.0, 0.0, 2.0], atol=1e-9)


def test_anchor_observations_weigh_as_the_rotation_prior(pycolmap):
    sigma_deg = 2.0
    f = anchor_focal_px(sigma_deg)
    camera = pycolmap.Camera(model="PINHOLE", width=10, height=10, params=[f, f, 2 * f, 2 * f])
    T = random_pose(np.random.default_rng(2))
    xyz, pixels = anchors(T, f)

    def chi2(dT):   # BA's cost of the anchors (unit pixel weight) with the camera moved by dT (camera frame)
        cam = colmap_pose(T @ dT) * xyz
        return ANCHOR_REPEATS * np.sum((camera.img_from_cam(cam) - pixels) ** 2)

    assert chi2(np.eye(4)) == pytest.approx(0.0, abs=1e-12)
    delta = np.radians(sigma_deg) / 10
    for axis, sigma in ((0, sigma_deg), (1, sigma_deg), (2, sigma_deg * ANCHOR_AXIS_RATIO)):
        dT = np.eye(4)
        dT[:3, :3] = Rotation.from_rotvec(delta * np.eye(3)[axis]).as_matrix()
        assert chi2(dT) == pytest.approx((np.degrees(delta) / sigma) ** 2, rel=0.02)
    shift = np.eye(4)
    shift[:3, 3] = [1.0, 1.0, 1.0]                      # 1.7 m weighs less than a hundredth of sigma
    assert chi2(shift) < 0.01 ** 2


def test_refined_poses_are_closer_to_the_truth_than_the_drifting_prior(refined, dive):
    result, prior, work = refined
    truth = dive[2]
    assert len(result.registered) == len(truth)
    poses = np.array([result.poses[i] for i in sorted(result.poses)])
    # the scale comes from the rig's baseline, not from the prior's 5 % too long steps
    length = lambda P: np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1).sum()
    assert abs(length(poses) / length(truth) - 1) < 0.005 < 0.04 < abs(length(prior) / length(truth) - 1)
    dt_ref, dr_ref = relative_errors(poses, truth)
    dt_pri, dr_pri = relative_errors(prior, truth)
    assert dt_ref.max() < 0.002 and dr_ref.max() < 0.1
    assert dt_ref.mean() < dt_pri.mean() / 5 and dr_ref.mean() < dr_pri.mean() / 3
    aligned = lambda P: np.linalg.norm(align_se3(P, truth)[:, :3, 3] - truth[:, :3, 3], axis=1).mean()
    assert aligned(poses) < 0.002 < aligned(prior) / 3
    report = json.loads(json.dumps(result.report()))
    assert report["registered"] == len(truth) and report["fallback_to_input_pose"] == {}
    assert report["reprojection_px"]["after_ba"] < 0.5 < report["reprojection_px"]["at_prior_poses"]
    assert report["bundle_adjustment"]["termination"] == "CONVERGENCE"
    assert report["bundle_adjustment"]["baseline_scale"] == pytest.approx(1.0, abs=1e-9)
    assert set(report["timings_s"]) == {"features", "matching", "triangulation", "bundle_adjustment", "total"}
    assert all(p["reprojection_rms_px"] < 0.5 and p["shared_observations"] > 100 for p in report["per_pair"])
    assert (work / "database.db").is_file() and (work / "sparse" / "images.bin").is_file()


def test_pairs_without_features_or_matches_keep_their_input_pose(pycolmap, dive, tmp_path):
    pairs, calib, truth = dive
    rng = np.random.default_rng(3)
    height, width = cv2.imread(str(pairs[0][2])).shape[:2]
    blank, noise = tmp_path / "blank.png", [tmp_path / "noise_left.png", tmp_path / "noise_right.png"]
    cv2.imwrite(str(blank), np.full((height, width), 90, np.uint8))
    for path in noise:
        cv2.imwrite(str(path), cv2.GaussianBlur(rng.integers(0, 255, (height, width), dtype=np.uint8), (3, 3), 0))
    t0 = pairs[-1][1]
    tested = pairs[:4] + [(100, t0 + 0.5, blank, blank), (101, t0 + 1.0, *noise)]
    poses = {p[0]: T for p, T in zip(pairs[:4], truth[:4])}
    poses[100], poses[101] = truth[4], truth[5]
    result = refine_with_colmap(tested + [(102, t0 + 1.5, blank, blank)], calib, poses, tmp_path / "work",
                                SETTINGS)
    assert result.pairs[100].status == "no features" and result.pairs[101].status == "too few matches"
    assert result.pairs[101].keypoints[0] > 100 and result.pairs[101].shared_observations < 30
    for index in (100, 101):
        assert np.array_equal(result.poses[index], poses[index])
        assert result.pairs[index].moved_m == pytest.approx(0.0, abs=1e-12)
    report = result.report()
    assert report["registered"] == 4 and report["pairs_without_input_pose"] == 1   # 102 had no pose
    assert report["fallback_to_input_pose"] == {"no features": 1, "too few matches": 1}
    assert 102 not in result.poses


def test_lone_pair_falls_back_to_its_input_pose(pycolmap, dive, tmp_path):
    pairs, calib, truth = dive
    result = refine_with_colmap(pairs[:1], calib, {pairs[0][0]: truth[0]}, tmp_path, SETTINGS)
    assert result.registered == [] and np.array_equal(result.poses[pairs[0][0]], truth[0])
    assert result.report()["fallback_to_input_pose"] == {"too few matches": 1}


def test_matching_reaches_other_passes_not_the_same_line():
    line = np.tile(np.eye(4), (10, 1, 1))
    line[:, 0, 3] = 0.25 * np.arange(10)
    back = line[::-1].copy()
    back[:, 1, 3] = 1.5                                                 # the next lawn-mower line, flown back
    pairs = colmap_refine._image_pairs(np.concatenate([line, back]), ColmapSettings(neighbours=2,
                                                                                     neighbour_radius_m=2.0))
    same_line = [(k, j) for k, j in pairs if (k < 10) == (j < 10) and j - k > 2]
    across = [(k, j) for k, j in pairs if k < 10 <= j]
    assert same_line == []
    assert {k for k, _ in across} == set(range(10))
    # away from the turn (where the trajectory itself links them), the partners are the pairs straight across
    assert all(abs((19 - j) - k) <= 1 for k, j in across if k < 5)


def test_missing_pycolmap_is_one_clear_error(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "pycolmap", None)
    with pytest.raises(ColmapError, match="pip install pycolmap"):
        refine_with_colmap([], None, {}, tmp_path, SETTINGS)


def test_settings_are_range_checked_and_named():
    assert load_section(ColmapSettings, {"rotation_sigma_deg": 1.0}).rotation_sigma_deg == 1.0
    with pytest.raises(ConfigError, match="rotation_sigma_deg"):
        load_section(ColmapSettings, {"rotation_sigma_deg": 0.0}, "map.toml: [colmap]")
    with pytest.raises(ConfigError, match="neighbors"):
        load_section(ColmapSettings, {"neighbors": 3}, "map.toml: [colmap]")
