"""Tests of stereo_rig.calibration: readers on the real data, YAML round trip, a synthetic
rig whose geometry is known, and the errors users meet."""

import json

import cv2
import numpy as np
import pytest

from calib_files import camera_info_docs, kalibr_doc, write_opencv_two_files, write_ros_pair, write_yaml
from stereo_rig.calibration import (CalibrationError, StereoCalibration, load_calibration,
                                    write_calibration_yaml)

MATRICES = ("K1", "D1", "K2", "D2", "R", "T", "R1", "R2", "P1", "P2", "Q")


def synthetic_rig(**changes) -> StereoCalibration:
    """A raw (unrectified) rig: 0.1 m baseline, camera 2 on the right, small rotation."""
    R, _ = cv2.Rodrigues(np.array([0.01, -0.02, 0.015]))
    K1 = np.array([[800.0, 0, 330], [0, 805, 235], [0, 0, 1]])
    K2 = np.array([[790.0, 0, 315], [0, 795, 245], [0, 0, 1]])
    fields = dict(image_size=(640, 480), K1=K1, D1=np.array([-0.1, 0.02, 0.001, -0.001, 0.0]),
                  K2=K2, D2=np.array([-0.08, 0.01, 0.0, 0.001, 0.0]), R=R,
                  T=np.array([-0.1, 0.002, 0.001]), source="synthetic")
    fields.update(changes)
    return StereoCalibration(**fields)


def rectified_pixels(calib, pts1, pts2):
    """Raw pixels of cameras 1 and 2 -> rectified pixels (N x 2 each)."""
    u1 = cv2.undistortPoints(pts1.reshape(-1, 1, 2), calib.K1, calib.D1, R=calib.R1, P=calib.P1)
    u2 = cv2.undistortPoints(pts2.reshape(-1, 1, 2), calib.K2, calib.D2, R=calib.R2, P=calib.P2)
    return u1.reshape(-1, 2), u2.reshape(-1, 2)


def assert_same(a: StereoCalibration, b: StereoCalibration):
    assert tuple(a.image_size) == tuple(b.image_size)
    assert a.rectified_input == b.rectified_input
    for key in MATRICES:
        x, y = getattr(a, key), getattr(b, key)
        assert (x is None) == (y is None), key
        if x is not None:
            np.testing.assert_allclose(np.asarray(x).reshape(np.asarray(y).shape), y,
                                       rtol=1e-12, atol=1e-12, err_msg=key)


# --- synthetic rig (no shared data) -----------------------------------------------------

def test_synthetic_rectification_gives_same_rows_and_true_depth():
    calib = synthetic_rig().rectify()
    assert calib.baseline == pytest.approx(np.linalg.norm([0.1, 0.002, 0.001]))
    assert not calib.roles_exchanged()
    X1 = np.array([[0.3, -0.2, 2.0], [-0.4, 0.1, 3.5], [0.05, 0.25, 1.2]])  # camera-1 frame, m
    p1, _ = cv2.projectPoints(X1, np.zeros(3), np.zeros(3), calib.K1, calib.D1)
    p2, _ = cv2.projectPoints(X1, cv2.Rodrigues(calib.R)[0], calib.T, calib.K2, calib.D2)
    u1, u2 = rectified_pixels(calib, p1, p2)
    np.testing.assert_allclose(u1[:, 1], u2[:, 1], atol=1e-3)
    disparity = u1[:, 0] - u2[:, 0]
    assert np.all(disparity > 0)
    X = cv2.perspectiveTransform(np.c_[u1, disparity].reshape(-1, 1, 3), calib.Q).reshape(-1, 3)
    np.testing.assert_allclose(X, X1 @ calib.R1.T, atol=1e-4)  # rectified camera-1 frame


def test_synthetic_rectify_maps_send_rectified_pixel_to_raw_pixel():
    calib = synthetic_rig().rectify()
    m1x, m1y, m2x, m2y = calib.rectify_maps()
    assert m1x.dtype == np.float32 and m1x.shape == (480, 640)
    X1 = np.array([[0.1, 0.05, 2.0]])
    p1, _ = cv2.projectPoints(X1, np.zeros(3), np.zeros(3), calib.K1, calib.D1)
    u1 = cv2.undistortPoints(p1, calib.K1, calib.D1, R=calib.R1, P=calib.P1).ravel()
    c, r = np.round(u1).astype(int)
    back = cv2.undistortPoints(np.array([[[m1x[r, c], m1y[r, c]]]]), calib.K1, calib.D1,
                               R=calib.R1, P=calib.P1).ravel()
    np.testing.assert_allclose(back, [c, r], atol=0.05)


def test_rectify_maps_need_rectify():
    with pytest.raises(CalibrationError, match="synthetic"):
        synthetic_rig().rectify_maps()


def test_exchanged_swaps_cameras_and_inverts_the_rig():
    calib = synthetic_rig().rectify()
    swapped = calib.exchanged()
    assert swapped.roles_exchanged() and not calib.roles_exchanged()
    assert swapped.Q is None and swapped.P1 is None
    np.testing.assert_array_equal(swapped.K1, calib.K2)
    np.testing.assert_array_equal(swapped.D2, calib.D1)
    X1 = np.array([0.2, -0.1, 3.0])
    X2 = calib.R @ X1 + calib.T
    np.testing.assert_allclose(swapped.R @ X2 + swapped.T, X1, atol=1e-12)
    assert swapped.baseline == pytest.approx(calib.baseline)
    assert_same(swapped.exchanged(), synthetic_rig())


def test_roles_use_the_camera_centre_not_the_sign_of_T():
    """Camera 2 mounted upside down (rolled 180 deg) on the right: T has positive x, yet
    its centre -R.T @ T is at x > 0 in camera-1 coordinates, so the roles are not exchanged."""
    upside_down = np.diag([-1.0, -1.0, 1.0])
    calib = synthetic_rig(R=upside_down, T=np.array([0.1, 0.0, 0.0]))
    assert not calib.roles_exchanged()
    assert synthetic_rig(R=upside_down, T=np.array([-0.1, 0.0, 0.0])).roles_exchanged()


def test_check_image_size():
    calib = synthetic_rig()
    calib.check_image_size(640, 480, "frame.png")
    with pytest.raises(CalibrationError) as err:
        calib.check_image_size(320, 240, "frame.png")
    assert "frame.png" in str(err.value) and "320x240" in str(err.value) and "640x480" in str(err.value)


# --- YAML round trip ------------------------------------------------------------------

@pytest.mark.parametrize("suffix", [".yaml", ".xml", ".json"])
def test_write_read_round_trip(tmp_path, suffix):
    for calib in (synthetic_rig(), synthetic_rig().rectify(),
                  synthetic_rig(rectified_input=True, R=np.eye(3)).rectify()):
        path = tmp_path / f"calib{suffix}"
        write_calibration_yaml(calib, path)
        back = load_calibration(path)
        assert_same(back, calib)
        assert back.T.shape == (3,) and back.D1.ndim == 1
        assert str(path) == back.source


def test_reads_the_layout_the_project_checks_write(tmp_path):
    path = tmp_path / "rig.yml"
    K1, K2 = np.array([[700.0, 0, 320], [0, 700, 240], [0, 0, 1]]), np.eye(3) * 2
    K2[2, 2] = 1
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    for key, value in dict(K1=K1, D1=np.array([[0.1, 0.01, 0, 0]]), K2=K2,
                           D2=np.zeros((1, 5)), R=np.eye(3),
                           T=np.array([[-0.12, 0.0, 0.003]])).items():  # T as 1x3
        fs.write(key, value)
    fs.write("comment", "ignored")
    fs.release()
    calib = load_calibration(path)
    assert calib.image_size == (640, 480) and not calib.rectified_input
    np.testing.assert_array_equal(calib.K1, K1)
    np.testing.assert_array_equal(calib.D1, [0.1, 0.01, 0, 0])
    np.testing.assert_array_equal(calib.T, [-0.12, 0.0, 0.003])
    assert calib.R1 is None and calib.Q is None


def test_reads_opencv_sample_names_and_image_size_list(tmp_path):
    path = tmp_path / "sample.yml"
    path.write_text("%YAML:1.0\n---\nimageSize: [ 320, 200 ]\n" + "".join(
        f"{k}: !!opencv-matrix\n   rows: {r}\n   cols: {c}\n   dt: d\n   data: {v}\n"
        for k, r, c, v in [("M1", 3, 3, "[ 500., 0., 160., 0., 500., 100., 0., 0., 1. ]"),
                           ("D1", 1, 5, "[ 0., 0., 0., 0., 0. ]"),
                           ("M2", 3, 3, "[ 510., 0., 150., 0., 510., 90., 0., 0., 1. ]"),
                           ("D2", 1, 5, "[ 0.1, 0., 0., 0., 0. ]"),
                           ("R", 3, 3, "[ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]"),
                           ("T", 3, 1, "[ -3., 0., 0. ]")]))
    calib = load_calibration(path)
    assert calib.image_size == (320, 200)
    assert calib.K2[0, 0] == 510 and calib.D2[0] == 0.1 and calib.baseline == 3


# --- real data --------------------------------------------------------------------------

def test_kitti_calib(shared_data):
    folder = shared_data / "vo" / "kitti_seq_a"
    calib = load_calibration(folder)
    assert calib.rectified_input and calib.image_size == (1226, 370)
    assert calib.K1[0, 0] == pytest.approx(707.0912)
    assert calib.baseline == pytest.approx(379.8145 / 707.0912)
    assert not calib.roles_exchanged()
    assert load_calibration(folder / "calib.txt", image_size=(10, 20)).image_size == (10, 20)
    rect = calib.rectify()
    P1 = np.loadtxt(folder / "calib.txt")[1].reshape(3, 4)
    np.testing.assert_allclose(rect.P2, P1, atol=1e-6)  # rebuilds KITTI's own P1
    m1x, m1y, _, _ = rect.rectify_maps()
    xs, ys = np.meshgrid(np.arange(1226), np.arange(370))
    np.testing.assert_allclose(m1x, xs, atol=1e-3)  # already rectified: identity maps
    np.testing.assert_allclose(m1y, ys, atol=1e-3)


def test_middlebury_motorcycle_depth(shared_data):
    calib = load_calibration(shared_data / "stereo" / "middlebury" / "motorcycle").rectify()
    assert calib.image_size == (741, 500) and calib.rectified_input
    w, h = calib.image_size
    for d in (10.0, 50.0, 120.0):
        xyz = cv2.reprojectImageTo3D(np.full((h, w), d, np.float32), calib.Q)
        X, Y, Z = xyz[h // 2, w // 2]
        assert Z == pytest.approx(0.193001 * 994.978 / (d + 31.086), rel=1e-5)
        assert X == pytest.approx((w // 2 - 311.193) * Z / 994.978, rel=1e-4)
        assert Y == pytest.approx((h // 2 - 254.877) * Z / 994.978, rel=1e-4)


def test_middlebury_without_calibration(shared_data):
    path = shared_data / "stereo" / "middlebury" / "venus"
    with pytest.raises(CalibrationError, match="scene.json has no calibration block") as err:
        load_calibration(path)
    assert str(path / "scene.json") in str(err.value)


STEREOPI = ("underwater", "stereopi_berm1")


def chessboard_pair(shared_data, n=10):
    """Chessboard corners (9x6, N x 2, raw px) in pairs/left_NN.png and right_NN.png."""
    corners = []
    for side in ("left", "right"):
        image = cv2.imread(str(shared_data.joinpath(*STEREOPI, "pairs", f"{side}_{n:02d}.png")), 0)
        found, c = cv2.findChessboardCorners(image, (9, 6))
        assert found, f"{side}_{n:02d}.png: chessboard not found"
        corners.append(c.reshape(-1, 2))
    return corners


def test_stereopi_reads_and_needs_image_size(shared_data):
    folder = shared_data.joinpath(*STEREOPI, "calib_reference")
    with pytest.raises(CalibrationError, match="image_size") as err:
        load_calibration(folder)
    assert str(folder) in str(err.value)
    calib = load_calibration(folder, image_size=(320, 240))
    assert calib.K1.shape == (3, 3) and calib.D1.shape == (5,) and calib.T.shape == (3,)
    assert calib.baseline == pytest.approx(np.linalg.norm(np.load(folder / "trans_vec.npy")))
    assert calib.P2 is not None and calib.Q is not None
    # Q matches the stored projections (not the generic disp_to_depth_mat in the folder)
    assert calib.Q[2, 3] == pytest.approx(calib.P1[0, 0])
    assert 1 / calib.Q[3, 2] == pytest.approx(-calib.P2[0, 3] / calib.P2[0, 0])


@pytest.mark.parametrize("which", ["stored", "recomputed"])
def test_stereopi_rectification_on_chessboard(shared_data, which):
    """The rig as stored has camera 2 on the right, and the left images are camera 1:
    chessboard corners land on the same rows and with positive disparity, and the
    reconstructed board has equal squares."""
    calib = load_calibration(shared_data.joinpath(*STEREOPI, "calib_reference"), (320, 240))
    assert not calib.roles_exchanged()
    calib = calib.rectify() if which == "recomputed" else calib
    left, right = chessboard_pair(shared_data)
    u1, u2 = rectified_pixels(calib, left, right)
    assert np.abs(u1[:, 1] - u2[:, 1]).max() < 1.0
    disparity = u1[:, 0] - u2[:, 0]
    assert np.all(disparity > 0)
    X = cv2.perspectiveTransform(np.c_[u1, disparity].reshape(-1, 1, 3), calib.Q).reshape(6, 9, 3)
    along, across = (np.linalg.norm(np.diff(X, axis=a), axis=2).ravel() for a in (1, 0))
    assert np.all(X[..., 2] > 0)
    assert along.std() / along.mean() < 0.03 and across.mean() == pytest.approx(along.mean(), rel=0.02)


def test_stereopi_exchanged_rig_with_swapped_images(shared_data):
    calib = load_calibration(shared_data.joinpath(*STEREOPI, "calib_reference"), (320, 240))
    swapped = calib.exchanged()
    assert swapped.roles_exchanged()
    rect = swapped.rectify()
    left, right = chessboard_pair(shared_data)
    u1, u2 = rectified_pixels(rect, right, left)  # camera 1 of the swapped rig sees right_NN
    assert np.abs(u1[:, 1] - u2[:, 1]).max() < 1.0
    assert np.all(u1[:, 0] - u2[:, 0] < 0)  # camera 2 on the left: negative disparity
    back = swapped.exchanged()
    for key in ("K1", "D1", "K2", "D2", "R", "T"):
        np.testing.assert_allclose(getattr(back, key), getattr(calib, key), atol=1e-12, err_msg=key)


# --- errors ---------------------------------------------------------------------------

def test_missing_key(tmp_path):
    path = tmp_path / "nokey.yaml"
    write_calibration_yaml(synthetic_rig(), path)
    text = path.read_text()
    start = text.index("R: !!opencv-matrix")
    path.write_text(text[:start] + text[text.index("T: !!opencv-matrix"):])
    with pytest.raises(CalibrationError, match="missing key R") as err:
        load_calibration(path)
    assert "nokey.yaml" in str(err.value)


def test_missing_image_size_uses_argument(tmp_path):
    path = tmp_path / "nosize.yaml"
    write_calibration_yaml(synthetic_rig(), path)
    text = path.read_text()
    path.write_text("\n".join(l for l in text.splitlines() if not l.startswith("image_")) + "\n")
    with pytest.raises(CalibrationError, match="image_size") as err:
        load_calibration(path)
    assert "nosize.yaml" in str(err.value)
    assert load_calibration(path, image_size=(640, 480)).image_size == (640, 480)


def test_nonexistent_path(tmp_path):
    with pytest.raises(CalibrationError, match="nowhere.yaml"):
        load_calibration(tmp_path / "nowhere.yaml")
    with pytest.raises(CalibrationError, match="empty_dir"):
        (tmp_path / "empty_dir").mkdir()
        load_calibration(tmp_path / "empty_dir")


@pytest.mark.parametrize("name, content", [
    ("garbage.yaml", "K1: [1, 2\n::: }"),
    ("garbage.json", "{not json"),
    ("garbage.xml", "<opencv_storage><K1>"),
    ("calib.txt", "P0: 1 2 3\nP1: a b c\n"),
    ("scene.json", "{\"calibration\": {\"focal_px\": \"x\"}}"),
    ("calib.bin", "\x00\x01"),
    ("badshape.yaml", "%YAML:1.0\n---\nimage_width: 4\nimage_height: 3\n" + "".join(
        f"{k}: !!opencv-matrix\n   rows: 1\n   cols: 2\n   dt: d\n   data: [ 1., 2. ]\n"
        for k in ("K1", "D1", "K2", "D2", "R", "T"))),
])
def test_garbage_files(tmp_path, name, content):
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(CalibrationError) as err:
        load_calibration(path, image_size=(4, 3))
    assert name in str(err.value)


def test_stereopi_folder_missing_array(tmp_path):
    for name in ("cam_mats_left", "cam_mats_right", "dist_coefs_left", "dist_coefs_right"):
        np.save(tmp_path / f"{name}.npy", np.eye(3) if "cam" in name else np.zeros((1, 5)))
    np.save(tmp_path / "rot_mat.npy", np.eye(3))
    with pytest.raises(CalibrationError, match="trans_vec.npy"):
        load_calibration(tmp_path, image_size=(320, 240))
    np.save(tmp_path / "trans_vec.npy", np.array([[-1.0], [0], [0]]))
    calib = load_calibration(tmp_path, image_size=(320, 240))
    assert calib.P1 is None and calib.Q is None and calib.baseline == 1.0


def test_scene_json_from_a_folder_needs_its_left_image(tmp_path):
    (tmp_path / "scene.json").write_text(json.dumps({"left": "left.png", "calibration": {
        "focal_px": 100, "cx": 50, "cy": 40, "doffs_px": 5, "baseline_mm": 100}}))
    with pytest.raises(CalibrationError, match="left.png"):
        load_calibration(tmp_path)
    cv2.imwrite(str(tmp_path / "left.png"), np.zeros((80, 100), np.uint8))
    calib = load_calibration(tmp_path)
    assert calib.image_size == (100, 80) and calib.T[0] == pytest.approx(-0.1)
    assert calib.K2[0, 2] - calib.K1[0, 2] == pytest.approx(5)


@pytest.mark.parametrize("changes, words", [
    (dict(T=np.zeros(3)), r"T = \[0.0, 0.0, 0.0\]: the baseline must be a finite, non-zero translation"),
    (dict(K1=np.array([[-800.0, 0, 330], [0, 805, 235], [0, 0, 1]])), "K1 is not a camera matrix with positive focal"),
    (dict(K2=np.array([[0.0, 0, 315], [0, 795, 245], [0, 0, 1]])), "K2 is not a camera matrix with positive focal"),
    (dict(R=2 * np.eye(3)), "R is not a rotation matrix"),
    (dict(R=np.diag([1.0, 1.0, -1.0])), "R is not a rotation matrix"),
    (dict(R=np.zeros((3, 3))), "R is not a rotation matrix"),
])
def test_a_calibration_that_cannot_be_a_rig_is_refused_naming_the_file(tmp_path, changes, words):
    """Checked where it enters: a zero baseline used to reach OpenCV's stereoRectify as an assertion."""
    path = tmp_path / "calibration.yaml"
    write_calibration_yaml(synthetic_rig(**changes), path)
    with pytest.raises(CalibrationError, match=f"calibration.yaml: {words}"):
        load_calibration(path)
    write_calibration_yaml(synthetic_rig(), path)
    assert load_calibration(path).baseline == pytest.approx(np.linalg.norm([-0.1, 0.002, 0.001]))


# --- other tools' formats: Kalibr, ROS camera_info, OpenCV's two files ------------------------------------

def assert_rig(calib, rig, d_len=5):
    """`calib` read from another format is `rig`: image size, K, D (first d_len), R, T."""
    assert calib.image_size == rig.image_size and not calib.rectified_input
    for key in ("K1", "K2", "R", "T"):
        np.testing.assert_allclose(getattr(calib, key), getattr(rig, key), rtol=1e-9, atol=1e-12, err_msg=key)
    for key in ("D1", "D2"):
        np.testing.assert_allclose(getattr(calib, key), getattr(rig, key)[:d_len], atol=1e-15, err_msg=key)


def test_kalibr_camchain(tmp_path):
    rig = synthetic_rig()
    path = write_yaml(tmp_path / "camchain-stereo.yaml", kalibr_doc(rig))
    calib = load_calibration(path)
    assert_rig(calib, rig, d_len=4)
    assert calib.source == str(path) and calib.R1 is None
    assert calib.baseline == pytest.approx(rig.baseline)
    # a dive's calibration.yaml may be a camchain; a folder holding one is read too
    assert_rig(load_calibration(write_yaml(tmp_path / "dive" / "calibration.yaml", kalibr_doc(rig))), rig, 4)
    assert_rig(load_calibration(tmp_path), rig, 4)
    write_yaml(tmp_path / "camchain-imucam-stereo.yaml", kalibr_doc(rig))
    with pytest.raises(CalibrationError, match="several calibrations"):
        load_calibration(tmp_path)


def test_kalibr_none_distortion_and_other_cameras(tmp_path):
    rig = synthetic_rig(D1=np.zeros(5), D2=np.zeros(5))
    doc = kalibr_doc(rig, "none")
    for cam in ("cam0", "cam1"):
        doc[cam]["distortion_coeffs"] = []
    doc["cam2"] = dict(doc["cam0"], camera_model="omni")           # a third camera is ignored
    calib = load_calibration(write_yaml(tmp_path / "camchain.yaml", doc))
    assert_rig(calib, rig, d_len=5)
    np.testing.assert_array_equal(calib.D1, np.zeros(5))


@pytest.mark.parametrize("change, words", [
    (lambda d: d["cam0"].update(distortion_model="equidistant"), "cam0.distortion_model: 'equidistant' is a fisheye"),
    (lambda d: d["cam1"].update(camera_model="omni"), "cam1.camera_model: 'omni' is not read"),
    (lambda d: d["cam1"].update(distortion_model="fov"), "cam1.distortion_model: 'fov' is a fisheye"),
    (lambda d: d.pop("cam1"), "key cam1 missing"),
    (lambda d: d["cam0"].update(intrinsics=[800, 805, 330]), "cam0.intrinsics: 3 values, expected 4"),
    (lambda d: d["cam0"].update(distortion_coeffs=[0.1, 0.2]), "cam0.distortion_coeffs: 2 values, expected 4"),
    (lambda d: d["cam0"].pop("resolution"), "cam0.resolution: None is not a list of numbers"),
    (lambda d: d["cam1"].update(resolution=[320, 240]), "resolution .640, 480. and cam1 resolution .320, 240. differ"),
    (lambda d: d["cam1"].update(T_cn_cnm1=d["cam1"]["T_cn_cnm1"][:3]), "cam1.T_cn_cnm1: 12 values, expected 4 x 4"),
    (lambda d: d["cam1"]["T_cn_cnm1"][3].__setitem__(0, 1.0), r"cam1.T_cn_cnm1: last row \[1.0, 0.0, 0.0, 1.0\]"),
    (lambda d: d["cam1"]["T_cn_cnm1"][0].__setitem__(0, 2.0), "R is not a rotation matrix"),
    (lambda d: d["cam0"].update(intrinsics=[800, "x", 1, 2]), "cam0.intrinsics: .* is not a list of numbers"),
])
def test_bad_kalibr_files_name_the_file_and_key(tmp_path, change, words):
    doc = kalibr_doc(synthetic_rig())
    change(doc)
    path = write_yaml(tmp_path / "camchain.yaml", doc)
    with pytest.raises(CalibrationError, match=f"camchain.yaml: .*{words}"):
        load_calibration(path)


@pytest.mark.parametrize("layout", ["parsers", "ros1", "ros2"])
def test_ros_camera_info_pair(tmp_path, layout):
    """Both cameras' files with the rectification cv2.stereoRectify gave: the rig comes back from R1, R2, P2."""
    rig = synthetic_rig().rectify()
    left, right = write_ros_pair(rig, tmp_path / "ros", layout=layout)
    for given in (tmp_path / "ros", left, right, [left, right]):
        calib = load_calibration(given)
        assert_rig(calib, rig)
        for key in ("R1", "R2", "P1", "P2", "Q"):
            np.testing.assert_allclose(getattr(calib, key), getattr(rig, key), atol=1e-9, err_msg=key)
        assert str(left) in calib.source and str(right) in calib.source
    names = write_ros_pair(rig, tmp_path / "named", names=("cam_Left_info.yaml", "cam_Right_info.yaml"), layout=layout)
    assert_rig(load_calibration(names[1]), rig)


def test_ros_rational_polynomial_and_vertical_rig(tmp_path):
    D = np.array([-0.1, 0.02, 0.001, -0.001, 0.0, 0.01, 0.002, 0.0003])
    R, _ = cv2.Rodrigues(np.array([0.01, -0.02, 0.015]))
    rig = synthetic_rig(D1=D, D2=D * 0.5, R=R, T=np.array([0.002, -0.12, 0.001])).rectify()
    assert abs(rig.P2[1, 3]) > abs(rig.P2[0, 3])                        # stereoRectify made it a vertical rig
    left, right = write_ros_pair(rig, tmp_path)
    for path in (left, right):
        text = path.read_text().replace("plumb_bob", "rational_polynomial")
        path.write_text(text)
    calib = load_calibration(tmp_path)
    assert_rig(calib, rig, d_len=8)
    assert calib.Q is None                                              # Q is for horizontal rigs only


@pytest.mark.parametrize("change, which, words", [
    (lambda d: d.update(distortion_model="equidistant"), 0, "key distortion_model: 'equidistant' is a fisheye"),
    (lambda d: d.update(distortion_model="tilted"), 1, "key distortion_model: 'tilted' is not read"),
    (lambda d: d.pop("projection_matrix"), 0, "missing key projection_matrix"),
    (lambda d: d["camera_matrix"].update(rows=2), 1, "key camera_matrix: rows 2 x cols 3 does not match its 9 values"),
    (lambda d: d.update(camera_matrix=[1, 2, 3]), 0, "key camera_matrix is not a matrix block"),
    (lambda d: d["distortion_coefficients"].update(cols=3, data=[0.1, 0.2, 0.3]), 1,
     "key distortion_coefficients: 3 coefficients, plumb_bob has 4 or 5"),
    (lambda d: d.update(image_width=320), 1, r"image sizes \(640, 480\) and \(320, 480\) differ"),
    (lambda d: d.update(image_height="480"), 0, "key image_height: '480' is not a positive number of pixels"),
    (lambda d: d["projection_matrix"]["data"].__setitem__(3, 0.0), 1,
     "right.yaml: key projection_matrix has no baseline"),
    (lambda d: d["projection_matrix"]["data"].__setitem__(0, 0.0), 0, "key projection_matrix: focal lengths 0.0"),
    (lambda d: d["rectification_matrix"].update(data=[2, 0, 0, 0, 1, 0, 0, 0, 1]), 0, "R is not a rotation matrix"),
])
def test_bad_ros_files_name_the_file_and_key(tmp_path, change, which, words):
    docs = camera_info_docs(synthetic_rig().rectify())
    change(docs[which])
    for name, doc in zip(("left.yaml", "right.yaml"), docs):
        write_yaml(tmp_path / name, doc)
    with pytest.raises(CalibrationError, match=words) as err:
        load_calibration(tmp_path / "left.yaml")
    assert ("left.yaml", "right.yaml")[which] in str(err.value)


def test_a_lone_camera_info_is_a_clear_error(tmp_path):
    docs = camera_info_docs(synthetic_rig().rectify())
    with pytest.raises(CalibrationError, match="mono.yaml: a ROS camera_info holds one camera; give the folder"):
        load_calibration(write_yaml(tmp_path / "mono.yaml", docs[0]))
    with pytest.raises(CalibrationError, match="its partner .*right_cam.yaml is missing"):
        load_calibration(write_yaml(tmp_path / "left_cam.yaml", docs[0]))
    (tmp_path / "left.yaml").write_text((tmp_path / "left_cam.yaml").read_text())
    with pytest.raises(CalibrationError, match="right.yaml is missing"):
        load_calibration(tmp_path)
    with pytest.raises(CalibrationError, match="no such camera_info file"):
        load_calibration([tmp_path / "left.yaml", tmp_path / "nowhere.yaml"])
    with pytest.raises(CalibrationError, match="not a ROS camera_info"):
        load_calibration([tmp_path / "left.yaml", write_yaml(tmp_path / "k.yaml", kalibr_doc(synthetic_rig()))])


@pytest.mark.parametrize("suffix", [".yml", ".xml"])
def test_opencv_two_files(tmp_path, suffix):
    rig = synthetic_rig().rectify()
    intrinsics, extrinsics = write_opencv_two_files(rig, tmp_path / "cv", suffix)
    for given in (intrinsics, extrinsics, tmp_path / "cv"):
        with pytest.raises(CalibrationError, match="image size is not in the calibration") as err:
            load_calibration(given)
        assert intrinsics.name in str(err.value) and extrinsics.name in str(err.value)
        calib = load_calibration(given, image_size=(640, 480))
        assert_same(calib, rig)
    extrinsics.unlink()
    with pytest.raises(CalibrationError, match=f"intrinsics{suffix}: missing key R .*writes the rest to extrinsics"):
        load_calibration(intrinsics, image_size=(640, 480))


def test_calib_convert_writes_our_layout(tmp_path, capsys):
    from visnav.cli import main
    rig = synthetic_rig().rectify()
    left, right = write_ros_pair(rig, tmp_path / "ros", names=("l_left.yaml", "l_right.yaml"))
    out = tmp_path / "dive" / "calibration.yaml"
    assert main(["calib-convert", str(left), str(right), "--medium", "water", "--out", str(out)]) == 0
    assert "written to" in capsys.readouterr().out
    back = load_calibration(out)
    assert_rig(back, rig) and back.medium == "water"
    cv_dir = write_opencv_two_files(rig, tmp_path / "cv")[0].parent
    assert main(["calib-convert", str(cv_dir), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "intrinsics.yml" in err[0] and "image_size" in err[0]
    assert main(["calib-convert", str(cv_dir), "--image-size", "640x480", "--out", str(out)]) == 0
    assert_same(load_calibration(out), rig)
    with pytest.raises(SystemExit) as exit_:
        main(["calib-convert", str(cv_dir), "--image-size", "640-480", "--out", str(out)])
    assert exit_.value.code == 1 and "'640-480' is not WIDTHxHEIGHT" in capsys.readouterr().err


def test_filestorage_files_are_parsed_without_opencv(tmp_path, monkeypatch):
    """Found by fuzzing: OpenCV 5's FileStorage parser corrupted its heap on damaged .yaml and .json calibrations
    ("free(): invalid next size", then abort): outside files are parsed by stereo_rig.filestorage instead."""
    from stereo_rig.calibration import CalibrationError, write_calibration_yaml
    K = np.array([[700.0, 0, 320], [0, 700, 240], [0, 0, 1]])
    calib = StereoCalibration((640, 480), K, np.zeros(5), K, np.zeros(5), np.eye(3), np.array([-0.1, 0, 0]),
                              medium="water")
    reader = cv2.FileStorage

    def no_reading(path, flags, *args):
        assert flags == cv2.FILE_STORAGE_WRITE, "an outside file read by OpenCV's FileStorage"
        return reader(path, flags, *args)
    monkeypatch.setattr(cv2, "FileStorage", no_reading)
    for ext in ("yaml", "xml", "json"):
        path = tmp_path / f"rig.{ext}"
        write_calibration_yaml(calib, path)
        back = load_calibration(path)
        assert back.image_size == (640, 480) and back.medium == "water"
        np.testing.assert_array_equal(back.K1, K)
        np.testing.assert_array_equal(back.T, [-0.1, 0, 0])
        text = path.read_text()
        for damaged in (text[:len(text) // 2], text.replace("rows", "ro\x00ws", 1),
                        text.replace("3", "30000000000", 1)):
            path.write_text(damaged)
            with pytest.raises(CalibrationError, match=f"rig.{ext}"):
                load_calibration(path)


def test_yaml_calibrations_with_values_of_the_wrong_type_are_named(tmp_path):
    """Found by fuzzing: a distortion_model given as a list raised TypeError (unhashable); a .npy whose header is
    damaged raised numpy's tokenize.TokenError."""
    calib = synthetic_rig()
    doc = kalibr_doc(calib)
    doc["cam1"]["distortion_model"] = ["radtan"]
    path = write_yaml(tmp_path / "camchain.yaml", doc)
    with pytest.raises(CalibrationError, match=r"cam1.distortion_model: \['radtan'\] is not a name"):
        load_calibration(path)
    doc = kalibr_doc(calib)
    doc["cam0"]["intrinsics"] = [[[1.0] * 10] * 10] * 10       # too many numbers to be intrinsics
    with pytest.raises(CalibrationError, match="cam0.intrinsics"):
        load_calibration(write_yaml(tmp_path / "camchain.yaml", doc))
    folder = tmp_path / "stereopi"
    folder.mkdir()
    for name in ("cam_mats_left", "cam_mats_right"):
        np.save(folder / f"{name}.npy", calib.K1)
    for name in ("dist_coefs_left", "dist_coefs_right"):
        np.save(folder / f"{name}.npy", calib.D1)
    np.save(folder / "rot_mat.npy", calib.R)
    np.save(folder / "trans_vec.npy", calib.T)
    raw = (folder / "rot_mat.npy").read_bytes()
    (folder / "rot_mat.npy").write_bytes(raw.replace(b"'descr'", b"('descr'", 1))
    with pytest.raises(CalibrationError, match="rot_mat.npy: not a readable .npy array"):
        load_calibration(folder / "cam_mats_left.npy", calib.image_size)
