"""Tests of recon.cloud: reprojection depth, frames, colours, points behind the camera, PLY round trip."""
import json

import numpy as np
import pytest

from recon.cloud import Cloud, disparity_cloud, reproject, write_ply
from stereo_rig.calibration import load_calibration

F, CX, CY, B = 500.0, 40.0, 30.0, 0.2          # px, px, px, m
Q = np.array([[1, 0, 0, -CX], [0, 1, 0, -CY], [0, 0, 0, F], [0, 0, 1 / B, 0]])


def test_constant_disparity_gives_the_expected_depth():
    disparity = np.full((60, 80), 25.0, np.float32)
    xyz = reproject(disparity, Q)
    np.testing.assert_allclose(xyz[..., 2], F * B / 25.0, rtol=1e-6)
    np.testing.assert_allclose(xyz[30, 40], [0, 0, 4.0], atol=1e-6)           # the principal point
    np.testing.assert_allclose(xyz[30, 65, 0], 25 * 4.0 / F, rtol=1e-6)       # x = (u - cx) Z / f


def test_nan_disparity_gives_no_point_and_colours_follow_pixels():
    disparity = np.full((2, 3), np.nan, np.float32)
    disparity[1, 2] = 10.0
    image = np.zeros((2, 3, 3), np.uint8)
    image[1, 2] = (255, 0, 51)                                              # BGR
    cloud = disparity_cloud(disparity, Q, image)
    assert len(cloud) == 1
    np.testing.assert_allclose(cloud.colours, [[0.2, 0, 1.0]])             # RGB in [0, 1]
    grey = disparity_cloud(disparity, Q, np.full((2, 3), 102, np.uint8))
    np.testing.assert_allclose(grey.colours, [[0.4, 0.4, 0.4]])


def test_points_move_to_the_output_frame_and_none_lies_behind():
    disparity = np.full((4, 4), 20.0, np.float32)
    flip = np.diag([1.0, -1.0, -1.0])                                       # half a turn about x
    behind = disparity_cloud(disparity, Q, np.zeros((4, 4), np.uint8), flip)
    assert len(behind) == 0 and behind.behind == 16
    moved = disparity_cloud(disparity, Q, np.zeros((4, 4), np.uint8), np.eye(3), np.array([1.0, 0, -2.0]))
    plain = disparity_cloud(disparity, Q, np.zeros((4, 4), np.uint8))
    np.testing.assert_allclose(moved.points, plain.points + [1.0, 0, -2.0])
    assert np.all(moved.points[:, 2] > 0)


def test_middlebury_calibration_reprojects_with_doffs(tmp_path):
    (tmp_path / "scene.json").write_text(json.dumps({"left": "l.png", "calibration": {
        "focal_px": 1000.0, "cx": 40.0, "cy": 30.0, "doffs_px": 10.0, "baseline_mm": 100.0}}))
    calib = load_calibration(tmp_path / "scene.json", (80, 60)).rectify()
    xyz = reproject(np.full((60, 80), 90.0, np.float32), calib.Q)
    np.testing.assert_allclose(xyz[..., 2], 100.0 * 1000.0 / (90.0 + 10.0) / 1000.0, rtol=1e-5)   # metres


def test_ply_round_trip(tmp_path):
    import open3d as o3d

    rng = np.random.default_rng(1)
    cloud = Cloud(rng.uniform(0.5, 3, (100, 3)), rng.uniform(0, 1, (100, 3)))
    write_ply(cloud, tmp_path / "c.ply")
    back = o3d.io.read_point_cloud(str(tmp_path / "c.ply"))
    np.testing.assert_allclose(np.asarray(back.points), cloud.points, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(back.colors), cloud.colours, atol=1 / 255)
    with pytest.raises(ValueError, match="empty cloud"):
        write_ply(Cloud(np.zeros((0, 3)), np.zeros((0, 3))), tmp_path / "e.ply")
