"""Stereo calibration: checkerboard pairs rendered from a known rig, view rejection, bad inputs, `visnav calibrate`,
and the real underwater StereoPi set against its reference calibration."""
import json

import cv2
import numpy as np
import pytest

from stereo_rig.calibrate import (Board, CalibrateError, calibrate_stereo, detect_views, medium_warning, pair_files,
                                  rectified_consistency)
from stereo_rig.calibration import StereoCalibration, load_calibration
from visnav.cli import main

SIZE = (320, 240)
K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
R_RIG = cv2.Rodrigues(np.array([0.0, 0.03, 0.0]))[0]
T_RIG = np.array([-3.0, 0.0, 0.0])          # squares: camera 2 three squares to the right
PX = 24                                      # texture pixels per square
POSES = [((0.2, -0.3, 0.05), (-4, -2.5, 16)), ((-0.25, 0.25, -0.1), (-5, -3, 18)), ((0.3, 0.2, 0.2), (-3, -3, 15)),
         ((-0.1, -0.35, 0.0), (-4.5, -2, 20)), ((0.35, 0.05, -0.15), (-3.5, -2.5, 17)), ((0.0, 0.3, 0.1), (-5, -2, 19)),
         ((-0.3, -0.1, 0.25), (-4, -3.5, 16)), ((0.15, 0.35, -0.05), (-4, -2, 21))]


def board_texture(cols=9, rows=6):
    """A checkerboard of (cols+1) x (rows+1) squares with a one-square white margin, PX pixels a square."""
    sq = (np.indices((rows + 1, cols + 1)).sum(0) % 2 * 255).astype(np.uint8)
    tex = cv2.resize(sq, None, fx=PX, fy=PX, interpolation=cv2.INTER_NEAREST)
    return cv2.copyMakeBorder(tex, PX, PX, PX, PX, cv2.BORDER_CONSTANT, value=255)


def charuco_texture(board: Board):
    """The ChArUco board's image, PX pixels a square, with a one-square white margin."""
    img = board.detector().getBoard().generateImage((board.cols * PX, board.rows * PX), marginSize=0)
    return cv2.copyMakeBorder(img, PX, PX, PX, PX, cv2.BORDER_CONSTANT, value=255)


def render(rvec, tvec, camera=1, texture=None):
    """The board at pose (rvec, tvec) of camera 1 (board origin at its first inner corner, 2 PX into the
    texture), seen by `camera`."""
    R = cv2.Rodrigues(np.asarray(rvec, float))[0]
    t = np.asarray(tvec, float)
    if camera == 2:
        R, t = R_RIG @ R, R_RIG @ t + T_RIG
    # texture pixel (u, v) -> board point ((u - 2 PX) / PX, (v - 2 PX) / PX, 0): first inner corner at 2 PX
    S = np.array([[1 / PX, 0, -2], [0, 1 / PX, -2], [0, 0, 1]])
    H = K @ np.column_stack([R[:, 0], R[:, 1], t]) @ S
    img = cv2.warpPerspective(board_texture() if texture is None else texture, H, SIZE, flags=cv2.INTER_AREA, borderValue=110)
    return cv2.GaussianBlur(img, (3, 3), 0.6)


@pytest.fixture(scope="module")
def board_set(tmp_path_factory):
    """Eight good pairs, one pair whose right image shows another pose, one without a board, one of the wrong size."""
    folder = tmp_path_factory.mktemp("boards")
    pairs = [(render(r, t, 1), render(r, t, 2)) for r, t in POSES]
    pairs.append((render(*POSES[0], 1), render(*POSES[3], 2)))                   # inconsistent pair
    pairs.append((np.full(SIZE[::-1], 120, np.uint8), np.full(SIZE[::-1], 120, np.uint8)))  # no board
    pairs.append((cv2.resize(pairs[1][0], (160, 120)), cv2.resize(pairs[1][1], (160, 120))))  # wrong size
    for i, (a, b) in enumerate(pairs):
        cv2.imwrite(str(folder / f"left_{i:02d}.png"), a)
        cv2.imwrite(str(folder / f"right_{i:02d}.png"), b)
    return folder


def test_known_rig_is_recovered_and_bad_views_are_counted(board_set):
    files = pair_files(str(board_set / "left_*.png"), str(board_set / "right_*.png"))
    calib, report = calibrate_stereo(files, Board(9, 6, 1.0))
    assert np.allclose(calib.T, T_RIG, atol=0.1)
    assert np.allclose(calib.R, R_RIG, atol=5e-3)
    assert calib.K1[0, 0] == pytest.approx(300.0, rel=0.02)
    status = {v.left.split("/")[-1]: v.status for v in report.views}
    assert status["left_08.png"] == "rejected"
    assert status["left_06.png"] == "no board right"      # the board leaves the right camera's view
    assert status["left_09.png"] == "no board both"
    assert status["left_10.png"] == "wrong size"
    assert sum(s == "used" for s in status.values()) == 7
    assert all(v.error_left_px < 0.5 for v in report.views if v.status == "used")
    assert len(report.warnings) == 4 and any("rejected" in w for w in report.warnings)
    # as consistent as the true rig on the good views
    used = [v for v in report.views if v.status == "used"]
    e_true, s_true, _ = rectified_consistency(StereoCalibration(SIZE, K, np.zeros(5), K, np.zeros(5), R_RIG, T_RIG),
                                           used, 9)
    assert report.epipolar_rms_px <= 1.5 * e_true + 0.02 and report.square_spread <= 1.1 * s_true


def test_square_size_sets_the_unit(board_set):
    files = pair_files(str(board_set / "left_0[0-7].png"), str(board_set / "right_0[0-7].png"))
    calib, report = calibrate_stereo(files, Board(9, 6, 25.0))      # mm
    assert calib.baseline == pytest.approx(75.0, rel=0.03)
    assert report.square_size == pytest.approx(25.0, rel=0.02)


def test_too_few_boards_and_bad_globs_are_errors(board_set, tmp_path):
    with pytest.raises(CalibrateError, match="only 2 of"):
        calibrate_stereo(pair_files(str(board_set / "left_0[0-1].png"), str(board_set / "right_0[0-1].png")),
                         Board(9, 6, 1.0))
    with pytest.raises(CalibrateError, match="no image matches"):
        pair_files(str(tmp_path / "none_*.png"), str(tmp_path / "x_*.png"))
    with pytest.raises(CalibrateError, match="matches 11 images but"):
        pair_files(str(board_set / "left_*.png"), str(board_set / "right_0*.png"))
    views, size, warnings = detect_views([(str(board_set / "left_00.png"), str(tmp_path / "gone.png"))], Board(9, 6, 1))
    assert views[0].status == "unreadable" and "not a readable image" in warnings[0]


def test_command_writes_calibration_and_report(board_set, tmp_path, capsys):
    out, rep = tmp_path / "calib.yaml", tmp_path / "report.json"
    assert main(["calibrate", "--left", str(board_set / "left_*.png"), "--right", str(board_set / "right_*.png"),
                 "--board", "9x6", "--square", "1.0", "--out", str(out), "--json", str(rep)]) == 0
    calib = load_calibration(out)
    assert calib.image_size == SIZE and calib.medium == "water" and calib.P1 is not None
    assert np.allclose(calib.T, T_RIG, atol=0.1)
    doc = json.loads(rep.read_text())
    assert doc["counts"] == {"used": 7, "rejected": 1, "no board right": 1, "no board both": 1, "wrong size": 1}
    assert doc["rejected"][0].endswith("left_08.png") and len(doc["views"]) == 11
    err = capsys.readouterr().err
    assert err.count("warning") >= 3
    assert main(["calibrate", "--left", str(board_set / "left_*.png"), "--right", str(board_set / "right_*.png"),
                 "--board", "9by6", "--square", "1", "--out", str(out)]) == 1


def test_in_air_calibration_is_flagged_on_a_dive(board_set, tmp_path):
    out = tmp_path / "air.yaml"
    assert main(["calibrate", "--left", str(board_set / "left_0[0-7].png"), "--right",
                 str(board_set / "right_0[0-7].png"), "--board", "9x6", "--square", "1", "--medium", "air",
                 "--out", str(out)]) == 0
    air = load_calibration(out)
    assert "in air" in medium_warning(air, underwater=True)
    assert medium_warning(air, underwater=False) is None
    water = load_calibration(tmp_path / "air.yaml")
    water.medium = "water"
    assert medium_warning(water) is None
    water.medium = ""  # not recorded (files from other tools): no warning
    assert medium_warning(water) is None


def test_stereopi_set_is_as_consistent_as_its_reference(shared_data):
    folder = shared_data / "underwater" / "stereopi_berm1"
    files = pair_files(str(folder / "pairs" / "left_*.png"), str(folder / "pairs" / "right_*.png"))
    calib, report = calibrate_stereo(files, Board(9, 6, 1.0))
    used = [v for v in report.views if v.status in ("used", "rejected")]   # every pair with a board in both
    ref = load_calibration(folder / "calib_reference", image_size=(320, 240))
    e_ref, s_ref, _ = rectified_consistency(ref, used, 9)
    e, s, square = rectified_consistency(calib, used, 9)
    assert e <= e_ref and s <= 1.1 * s_ref
    assert square == pytest.approx(1.0, abs=0.03)     # squares triangulate at their true size (the reference: 1.25)
    assert sum(v.status.startswith("no board") for v in report.views) > 0    # the set has pairs without a board


def test_charuco_pairs_calibrate_the_rig(tmp_path):
    board = Board(5, 4, 1.0, charuco=True, marker=0.75)
    tex = charuco_texture(board)
    for i, (r, t) in enumerate(POSES):
        t = (0.5 * t[0] + 0.5, 0.5 * t[1] + 0.8, 0.6 * t[2])     # a smaller board: bring it closer
        cv2.imwrite(str(tmp_path / f"l_{i}.png"), render(r, t, 1, tex))
        cv2.imwrite(str(tmp_path / f"r_{i}.png"), render(r, t, 2, tex))
    calib, report = calibrate_stereo(pair_files(str(tmp_path / "l_*.png"), str(tmp_path / "r_*.png")), board)
    assert sum(v.status == "used" for v in report.views) >= 5
    assert np.allclose(calib.T, T_RIG, atol=0.15)
    assert report.square_size == pytest.approx(1.0, rel=0.03)
