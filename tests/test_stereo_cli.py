"""Smoke tests of `visnav stereo`, `visnav stereo-bench` and `visnav demo`: synthetic pairs of known disparity
(no shared data), the Middlebury and StereoPi data, and every bad input the issue lists."""
import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from recon.dense import METHODS
from recon.evaluate import MiddleburyCamera, depth_error_mm, read_ground_truth, read_scene
from calib_files import kalibr_doc, write_opencv_two_files, write_ros_pair, write_yaml
from stereo_rig.calibration import StereoCalibration, load_calibration, write_calibration_yaml
from visnav.cli import main

SHIFT = 8                          # px, disparity of the synthetic pair
SIZE = (160, 120)                  # px, (width, height)
FOCAL, BASELINE = 200.0, 0.1       # px, m: synthetic rig, so depth = FOCAL * BASELINE / SHIFT = 2.5 m


def textured_pair(folder, shift=SHIFT, size=SIZE, colour=True):
    """A random-texture left image and the right image it gives at constant disparity `shift` (x_r = x_l - d)."""
    w, h = size
    rng = np.random.default_rng(7)
    base = cv2.GaussianBlur(rng.uniform(0, 255, (h, w + shift, 3)).astype(np.float32), (0, 0), 1.2)
    base = cv2.normalize(base, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    left, right = base[:, :w], base[:, shift:shift + w]
    if not colour:
        left, right = (cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) for img in (left, right))
    folder.mkdir(parents=True, exist_ok=True)
    paths = folder / "left.png", folder / "right.png"
    for path, img in zip(paths, (left, right)):
        cv2.imwrite(str(path), img)
    return tuple(map(str, paths))


def rig_yaml(path, T=(-BASELINE, 0, 0), size=SIZE):
    """A raw (not rectified) rig with ideal cameras, written in the project's calibration layout."""
    K = np.array([[FOCAL, 0, size[0] / 2], [0, FOCAL, size[1] / 2], [0, 0, 1]])
    write_calibration_yaml(StereoCalibration(size, K, np.zeros(5), K, np.zeros(5), np.eye(3),
                                             np.array(T, float), source="test"), path)
    return str(path)


def run(capsys, *argv):
    """(exit code, stdout, stderr) of `visnav argv...` run in this process."""
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def read_points(path):
    import open3d as o3d

    return np.asarray(o3d.io.read_point_cloud(str(path)).points)


# --- synthetic pairs -----------------------------------------------------------------------

@pytest.mark.parametrize("method", METHODS)
def test_synthetic_pair_gives_its_disparity(tmp_path, capsys, method):
    left, right = textured_pair(tmp_path / "in")
    code, out, _ = run(capsys, "stereo", left, right, "--method", method, "--max-disparity", 32, "--out", tmp_path / "o")
    assert code == 0 and out.startswith(f"{method}: density")
    d = np.load(tmp_path / "o" / "disparity.npy")
    assert d.dtype == np.float32 and d.shape == (SIZE[1], SIZE[0])
    found = d[np.isfinite(d)]
    assert found.size > 0.5 * d.size and np.all((found >= 0) & (found < 32))
    assert np.median(np.abs(found - SHIFT)) < 0.5
    assert not (tmp_path / "o" / "cloud.ply").exists()          # no calibration, no cloud


def test_raw_rig_is_rectified_and_gives_metric_depth(tmp_path, capsys):
    left, right = textured_pair(tmp_path / "in")
    code, _, _ = run(capsys, "stereo", left, right, "--calib", rig_yaml(tmp_path / "rig.yaml"), "--method", "sgbm",
                     "--max-disparity", 32, "--out", tmp_path / "o")
    assert code == 0
    assert (tmp_path / "o" / "rectification.yaml").is_file()
    points = read_points(tmp_path / "o" / "cloud.ply")
    assert len(points) > 0.3 * SIZE[0] * SIZE[1] and np.all(points[:, 2] > 0)
    assert np.median(points[:, 2]) == pytest.approx(FOCAL * BASELINE / SHIFT, rel=0.03)


def test_exchanged_roles_are_swapped_and_the_cloud_stays_in_the_left_inputs_frame(tmp_path, capsys):
    left, right = textured_pair(tmp_path / "in")
    run(capsys, "stereo", left, right, "--calib", rig_yaml(tmp_path / "rig.yaml"), "--method", "sgbm",
        "--max-disparity", 32, "--out", tmp_path / "plain")
    # The same pair described the other way round: camera 1 took `right`, camera 2 (on its left) took `left`.
    code, _, err = run(capsys, "stereo", right, left, "--calib", rig_yaml(tmp_path / "swap.yaml", T=(BASELINE, 0, 0)),
                       "--method", "sgbm", "--max-disparity", 32, "--out", tmp_path / "swapped")
    assert code == 0 and "camera 2 to the left of camera 1" in err
    plain, swapped = read_points(tmp_path / "plain" / "cloud.ply"), read_points(tmp_path / "swapped" / "cloud.ply")
    np.testing.assert_allclose(swapped, plain - [BASELINE, 0, 0], atol=1e-6)   # camera 1 sits B to the right


@pytest.mark.parametrize("layout", ["kalibr", "ros", "opencv"])
def test_other_tools_calibrations_give_the_same_depth(tmp_path, capsys, layout):
    """The synthetic rig as a Kalibr camchain, a ROS camera_info pair (--calib left.yaml) and OpenCV's two files
    (--calib extrinsics.yml; the image size comes from the pair)."""
    left, right = textured_pair(tmp_path / "in")
    rig = load_calibration(rig_yaml(tmp_path / "rig.yaml")).rectify()
    calib = {"kalibr": lambda: write_yaml(tmp_path / "camchain-rig.yaml", kalibr_doc(rig)),
             "ros": lambda: write_ros_pair(rig, tmp_path / "ros")[0],
             "opencv": lambda: write_opencv_two_files(rig, tmp_path / "cv")[1]}[layout]()
    code, _, _ = run(capsys, "stereo", left, right, "--calib", calib, "--method", "sgbm", "--max-disparity", 32,
                     "--out", tmp_path / "o")
    assert code == 0
    points = read_points(tmp_path / "o" / "cloud.ply")
    assert len(points) > 0.3 * SIZE[0] * SIZE[1]
    assert np.median(points[:, 2]) == pytest.approx(FOCAL * BASELINE / SHIFT, rel=0.03)


def test_calibration_of_a_dive_folder_is_found(tmp_path, capsys):
    left, right = textured_pair(tmp_path / "dive" / "stereo" / "left")
    found = rig_yaml(tmp_path / "dive" / "calibration.yaml")
    code, out, err = run(capsys, "stereo", left, right, "--method", "sgbm", "--max-disparity", 32, "--out", tmp_path / "o")
    assert code == 0 and found in err and "points in cloud" in out
    assert (tmp_path / "o" / "cloud.ply").is_file()


def test_console_script_runs_without_traceback(tmp_path):
    left, right = textured_pair(tmp_path / "in")
    r = subprocess.run([sys.executable, "-m", "visnav.cli", "stereo", left, right, "--method", "sgbm",
                        "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-m", "visnav.cli", "stereo", left, str(tmp_path / "nope.png"),
                        "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and "nope.png" in r.stderr and "Traceback" not in r.stderr


def test_a_second_run_into_an_output_folder_being_written_is_refused(tmp_path, capsys):
    from stereo_rig.core.files import FolderLock

    left, right = textured_pair(tmp_path / "in")
    with FolderLock(tmp_path / "o"):                      # another `visnav stereo` writing there
        code, _, err = run(capsys, "stereo", left, right, "--method", "sgbm", "--out", tmp_path / "o")
    assert code == 1 and "being written by another writer" in err and not (tmp_path / "o" / "disparity.npy").exists()
    assert run(capsys, "stereo", left, right, "--method", "sgbm", "--out", tmp_path / "o")[0] == 0


# --- bad input -------------------------------------------------------------------------------

def stereopi_folder(folder, cx):
    """A StereoPi-style calibration folder (.npy arrays, no image size) with principal point x `cx` px."""
    folder.mkdir()
    K = np.array([[FOCAL, 0, cx], [0, FOCAL, 60], [0, 0, 1]])
    for name, value in (("cam_mats_left", K), ("cam_mats_right", K), ("dist_coefs_left", np.zeros(5)),
                        ("dist_coefs_right", np.zeros(5)), ("rot_mat", np.eye(3)), ("trans_vec", [-1.0, 0, 0])):
        np.save(folder / f"{name}.npy", np.asarray(value, float))
    return folder


def bad_inputs(tmp):
    """(argv, text the message must hold) for each bad input of the issue."""
    left, right = textured_pair(tmp / "in")
    small = textured_pair(tmp / "small", size=(120, 90))[1]
    grey = textured_pair(tmp / "grey", colour=False)[1]
    (tmp / "broken.png").write_bytes(b"not a png at all")
    (tmp / "bad.toml").write_text("[sgbm]\nblok_size = 5\n")
    return [
        (["stereo", left, tmp / "missing.png"], "missing.png: no such image file"),
        (["stereo", tmp / "broken.png", right], "broken.png: not a readable image"),
        (["stereo", left, small], "differs from the left image"),
        (["stereo", left, grey], "is grey but"),
        (["stereo", left, right, "--calib", rig_yaml(tmp / "big.yaml", size=(640, 480))], "for 640x480 px"),
        (["stereo", left, right, "--calib", stereopi_folder(tmp / "pi", cx=320)], "lies outside the 160x120 images"),
        (["stereo", left, right, "--calib", tmp / "none.yaml"], "none.yaml"),
        (["stereo", left, right, "--max-disparity", 0], "maximum disparity 0 px does not fit"),
        (["stereo", left, right, "--max-disparity", SIZE[0]], f"maximum disparity {SIZE[0]} px does not fit"),
        (["stereo", tmp], "scene.json: no such file"),
        (["stereo", left, right, "--config", tmp / "bad.toml"], "unknown key 'blok_size'"),
        (["stereo-bench", tmp, "--json", tmp / "b.json"], "scene.json: no such file"),
    ]


def test_each_bad_input_is_one_clear_error(tmp_path, capsys):
    for argv, message in bad_inputs(tmp_path):
        code, _, err = run(capsys, *argv, *(["--out", tmp_path / "o"] if argv[0] == "stereo" else []))
        assert code == 1, argv
        assert message in err and "Traceback" not in err, (argv, err)
        assert err.count("\n") == 1, err


# --- real data ---------------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["propagation", "sgbm"])
def test_middlebury_scene_gives_a_metric_cloud(shared_data, tmp_path, capsys, method):
    folder = shared_data / "stereo" / "middlebury" / "motorcycle"
    code, _, _ = run(capsys, "stereo", folder, "--method", method, "--max-disparity", 80, "--out", tmp_path)
    assert code == 0
    scene = read_scene(folder)
    gt = read_ground_truth(scene)
    d = np.load(tmp_path / "disparity.npy")
    assert d.shape == gt.shape and d.dtype == np.float32
    points_mm = read_points(tmp_path / "cloud.ply") * 1000.0       # metres in the calibration
    assert np.all(points_mm[:, 2] > 0)
    assert depth_error_mm(points_mm, gt, MiddleburyCamera.from_scene(scene)) < 20.0


@pytest.mark.parametrize("method", ["propagation", "sgbm"])
def test_stereopi_pair_gives_a_cloud_in_front_of_the_camera(shared_data, tmp_path, capsys, method):
    folder = shared_data / "underwater" / "stereopi_berm1"
    code, out, _ = run(capsys, "stereo", folder / "pairs" / "left_11.png", folder / "pairs" / "right_11.png",
                       "--calib", folder / "calib_reference", "--method", method, "--out", tmp_path)
    assert code == 0, out
    assert np.load(tmp_path / "disparity.npy").shape == (240, 320)
    assert (tmp_path / "rectification.yaml").is_file()
    points = read_points(tmp_path / "cloud.ply")
    assert len(points) > 1000 and np.all(points[:, 2] > 0)


def test_stereo_bench_json_has_one_row_per_scene_and_method(shared_data, tmp_path, capsys):
    folders = [shared_data / "stereo" / "middlebury" / name for name in ("tsukuba", "venus")]
    code, out, _ = run(capsys, "stereo-bench", *folders, "--method", "sgbm", "--method", "propagation",
                       "--repeats", 1, "--json", tmp_path / "b.json")
    assert code == 0 and "tsukuba" in out
    doc = json.loads((tmp_path / "b.json").read_text())
    assert [s["scene"] for s in doc["scenes"]] == ["tsukuba", "venus"]
    assert doc["machine"]["cpu_count"] >= 1
    for scene in doc["scenes"]:
        assert [r["method"] for r in scene["results"]] == ["sgbm", "propagation"]
        for r in scene["results"]:
            assert set(r) == {"method", "density", "bad1", "bad2", "mean_error_px", "seconds"}
            assert 0 < r["density"] <= 1 and 0 <= r["bad1"] <= 1 and r["bad2"] <= r["bad1"] and r["seconds"] > 0
