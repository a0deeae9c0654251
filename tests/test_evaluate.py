"""Tests of recon.evaluate: metrics on hand-made arrays, ground-truth reading, the metric depth comparison."""
import json

import cv2
import numpy as np
import pytest

from recon.evaluate import (MOTORCYCLE, MiddleburyCamera, SceneError, depth_error_mm, read_ground_truth,
                            read_scene, scene_max_disparity, score)

NAN = np.nan


def test_score_known_answer():
    gt = np.array([[10, 10, 10, NAN], [20, 20, 20, 20]], np.float32)        # 7 known pixels
    est = np.array([[10.5, 11.5, NAN, 3], [23, 20, NAN, 21]], np.float32)   # 5 estimated known, 1 on unknown
    s = score(est, gt)
    errors = np.array([0.5, 1.5, 3, 0, 1])
    assert s.density == pytest.approx(5 / 7)
    assert s.bad1 == pytest.approx(2 / 5)            # 1.5 and 3 are > 1; 1 is not
    assert s.bad2 == pytest.approx(1 / 5)
    assert s.mean_error_px == pytest.approx(errors.mean())


def test_score_with_nothing_estimated():
    s = score(np.full((2, 2), NAN, np.float32), np.ones((2, 2), np.float32))
    assert (s.density, s.bad1, s.bad2) == (0.0, 1.0, 1.0) and np.isnan(s.mean_error_px)


def test_scene_max_disparity_as_the_checks():
    assert scene_max_disparity(np.array([NAN, 3.0, 59.9])) == 80
    assert scene_max_disparity(np.array([64.0])) == 80
    assert scene_max_disparity(np.array([63.9])) == 80


def write_scene(folder, disparity_name, **extra):
    folder.mkdir(exist_ok=True)
    (folder / "scene.json").write_text(json.dumps({"left": "l.png", "right": "r.png", "disparity": disparity_name,
                                                   **extra}))
    return read_scene(folder)


def test_pgm_ground_truth_scaled_with_zero_unknown(tmp_path):
    cv2.imwrite(str(tmp_path / "gt.pgm"), np.array([[0, 8, 16], [80, 0, 255]], np.uint8))
    gt = read_ground_truth(write_scene(tmp_path, "gt.pgm", disparity_scale=8))
    np.testing.assert_array_equal(gt, np.array([[NAN, 1, 2], [10, NAN, 255 / 8]], np.float32))


def test_npz_ground_truth_with_non_finite_unknown(tmp_path):
    np.savez(tmp_path / "gt.npz", np.array([[1.5, np.inf], [NAN, 0.0]]))
    gt = read_ground_truth(write_scene(tmp_path, "gt.npz", disparity_scale=1))
    assert gt.dtype == np.float32
    np.testing.assert_array_equal(gt, np.array([[1.5, NAN], [NAN, 0.0]], np.float32))


def test_scene_errors_name_the_file(tmp_path):
    with pytest.raises(SceneError, match="scene.json: no such file"):
        read_scene(tmp_path)
    (tmp_path / "scene.json").write_text("{not json")
    with pytest.raises(SceneError, match="not valid JSON"):
        read_scene(tmp_path)
    with pytest.raises(SceneError, match="gt.npz: no such ground-truth file"):
        read_ground_truth(write_scene(tmp_path, "gt.npz"))


def ground_truth_cloud_mm(gt, camera):
    """The cloud (mm) of ground-truth disparity, computed here from the pinhole model."""
    v, u = np.nonzero(np.isfinite(gt))
    z = camera.depth_mm(gt[v, u])
    return np.c_[(u - camera.cx) * z / camera.focal_px, (v - camera.cy) * z / camera.focal_px, z]


def test_depth_error_of_the_ground_truth_cloud_is_zero_and_grows_with_offset():
    gt = np.full((50, 60), 40.0, np.float32)
    gt[:5] = NAN
    cloud = ground_truth_cloud_mm(gt, MOTORCYCLE)
    assert depth_error_mm(cloud, gt, MOTORCYCLE) == pytest.approx(0.0, abs=1e-6)
    shifted = cloud * np.array([1, 1, 1.01])        # 1 % too deep; ground truth is flat, so any pixel will do
    expected = MOTORCYCLE.depth_mm(40.0) * 0.01
    assert depth_error_mm(shifted, gt, MOTORCYCLE) == pytest.approx(expected, rel=1e-6)


def test_depth_rule_is_the_middlebury_one():
    camera = MiddleburyCamera(focal_px=1000, cx=0, cy=0, doffs_px=10, baseline_mm=100)
    assert camera.depth_mm(np.float32(90)) == pytest.approx(1000.0)


def test_motorcycle_ground_truth_matches_skimage(shared_data):
    from skimage.data import stereo_motorcycle

    scene = read_scene(shared_data / "stereo" / "middlebury" / "motorcycle")
    gt = read_ground_truth(scene)
    assert MiddleburyCamera.from_scene(scene) == MOTORCYCLE
    expected = stereo_motorcycle()[2].astype(np.float32)
    expected[~np.isfinite(expected)] = NAN
    np.testing.assert_array_equal(gt, expected)
