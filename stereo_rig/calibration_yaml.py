"""Readers of the plain-YAML calibrations other tools write: Kalibr's camchain and ROS camera_info.

Kalibr (`kalibr_calibrate_cameras`, camchain-*.yaml): cam0 and cam1 with camera_model, intrinsics
[fu, fv, pu, pv] px, distortion_model and distortion_coeffs, resolution [w, h] px, and in cam1 T_cn_cnm1, the
4x4 transform taking cam0 coordinates to cam1 coordinates: our R, T (X_2 = R X_1 + T), metres.

ROS camera_info, one file per camera: the camera_calibration_parsers layout (image_width, image_height,
camera_name, camera_matrix / distortion_coefficients / rectification_matrix / projection_matrix as
{rows, cols, data}, distortion_model), as `cameracalibrator.py` saves left.yaml and right.yaml, or the message
as `rostopic echo` / `ros2 topic echo` prints it (width, height, flat K, D, R, P, in upper or lower case). The rig
comes from the rectification: each camera's R takes its frame to the common rectified one and its P projects
from there with P = K' [I | t], t = K'^-1 P[:, 3] (the right camera's Tx = P[0, 3] = -fx' B), so
R = R2^T R1 and T = R2^T (t2 - t1), in the unit of the baseline (metres).

Only OpenCV's pinhole distortion is read (radtan, plumb_bob, rational_polynomial): rectification here runs
cv2.stereoRectify and cv2.initUndistortRectifyMap, which a fisheye (equidistant) model does not fit, so such a
file is refused naming its model.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from stereo_rig.calibration import CalibrationError, StereoCalibration, build_calibration, q_from_projections

_ROS_MODELS = {"plumb_bob": (4, 5), "rational_polynomial": (8,), "": (4, 5)}    # model -> accepted D lengths
_KALIBR_MODELS = {"radtan": 4, "none": 0}                                           # model -> D length
MAX_VALUES = 64                 # numbers in one key: a 3 x 4 projection, 14 distortion coefficients
_FISHEYE = "a fisheye model, which this project's rectification (OpenCV's pinhole model) cannot use"


def yaml_kind(path: Path) -> tuple[str, dict] | None:
    """("kalibr" | "camera_info", the document) for a plain-YAML calibration of these tools, None for anything
    else (an OpenCV FileStorage file, which starts with %YAML:1.0 and which PyYAML cannot read)."""
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        return None
    if text.lstrip().startswith("%YAML:") or "!!opencv-matrix" in text:
        return None
    try:
        doc = next((d for d in yaml.safe_load_all(text) if d is not None), None)   # `rostopic echo` ends with ---
    except yaml.YAMLError:
        return None
    if not isinstance(doc, dict):
        return None
    if "cam0" in doc:
        return "kalibr", doc
    if "camera_matrix" in doc or ({"K", "P"} <= doc.keys()) or ({"k", "p"} <= doc.keys()):
        return "camera_info", doc
    return None


# --- Kalibr ------------------------------------------------------------------------------------------------

def read_kalibr(path: Path, doc: dict) -> StereoCalibration:
    """The rig of cam0 (camera 1) and cam1 (camera 2) of a Kalibr camchain; other cameras are ignored."""
    if not isinstance(doc.get("cam1"), dict):
        raise CalibrationError(f"{path}: key cam1 missing: a camchain of one camera is not a stereo calibration")
    (K1, D1, size1), (K2, D2, size2) = (_kalibr_camera(path, doc, name) for name in ("cam0", "cam1"))
    if size1 != size2:
        raise CalibrationError(f"{path}: cam0 resolution {size1} and cam1 resolution {size2} differ")
    T_c1_c0 = _array(path, "cam1.T_cn_cnm1", doc["cam1"].get("T_cn_cnm1"), (4, 4))
    if not np.allclose(T_c1_c0[3], [0, 0, 0, 1]):
        raise CalibrationError(f"{path}: key cam1.T_cn_cnm1: last row {T_c1_c0[3].tolist()} is not [0, 0, 0, 1]")
    return build_calibration(path, size1, {"K1": K1, "D1": D1, "K2": K2, "D2": D2,
                                           "R": T_c1_c0[:3, :3], "T": T_c1_c0[:3, 3]})


def _kalibr_camera(path: Path, doc: dict, name: str):
    """(K, D in OpenCV order, (w, h)) of camera `name`."""
    cam = doc.get(name)
    if not isinstance(cam, dict):
        raise CalibrationError(f"{path}: key {name} is not a camera")
    model = _name(path, f"{name}.camera_model", cam.get("camera_model", "pinhole"))
    dist = _name(path, f"{name}.distortion_model", cam.get("distortion_model", "none"))
    if model != "pinhole":
        raise CalibrationError(f"{path}: key {name}.camera_model: {model!r} is not read, only pinhole")
    if dist in ("equidistant", "fov"):
        raise CalibrationError(f"{path}: key {name}.distortion_model: {dist!r} is {_FISHEYE}; calibrate with "
                               "pinhole-radtan")
    if dist not in _KALIBR_MODELS:
        raise CalibrationError(f"{path}: key {name}.distortion_model: {dist!r} is not read (radtan or none)")
    fu, fv, pu, pv = _array(path, f"{name}.intrinsics", cam.get("intrinsics"), (4,))
    D = _array(path, f"{name}.distortion_coeffs", cam.get("distortion_coeffs", []), (_KALIBR_MODELS[dist],))
    w, h = _array(path, f"{name}.resolution", cam.get("resolution"), (2,))
    return np.array([[fu, 0, pu], [0, fv, pv], [0, 0, 1]]), D, (int(w), int(h))


# --- ROS camera_info ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CameraInfo:
    """One camera of a ROS camera_info: image size (w, h) px, K, D (OpenCV order), rectification R, P 3x4."""
    path: Path
    size: tuple[int, int]
    K: np.ndarray
    D: np.ndarray
    R: np.ndarray
    P: np.ndarray


def read_camera_info(path: Path) -> CameraInfo:
    """One camera_info file, in the camera_calibration_parsers layout or as a printed message."""
    if not path.is_file():
        raise CalibrationError(f"{path}: no such camera_info file")
    kind = yaml_kind(path)
    if kind is None or kind[0] != "camera_info":
        raise CalibrationError(f"{path}: not a ROS camera_info YAML file (no camera_matrix, nor K and P)")
    doc = kind[1]
    parsers = "camera_matrix" in doc
    names = (("image_width", "image_height", "camera_matrix", "distortion_coefficients", "rectification_matrix",
              "projection_matrix") if parsers else
             ("width", "height") + tuple(k if k in doc else k.lower() for k in ("K", "D", "R", "P")))
    size = tuple(_integer(path, doc, key) for key in names[:2])
    model = _name(path, "distortion_model", doc.get("distortion_model") or "")
    if model in ("equidistant", "fisheye"):
        raise CalibrationError(f"{path}: key distortion_model: {model!r} is {_FISHEYE}")
    if model not in _ROS_MODELS:
        raise CalibrationError(f"{path}: key distortion_model: {model!r} is not read (plumb_bob or "
                               "rational_polynomial)")
    K, R, P = (_array(path, names[i], _data(path, doc, names[i], parsers), shape)
               for i, shape in ((2, (3, 3)), (4, (3, 3)), (5, (3, 4))))
    D = _array(path, names[3], _data(path, doc, names[3], parsers, required=False), None)
    if D.size and D.size not in _ROS_MODELS[model]:
        raise CalibrationError(f"{path}: key {names[3]}: {D.size} coefficients, {model or 'plumb_bob'} has "
                               f"{' or '.join(map(str, _ROS_MODELS[model]))}")
    return CameraInfo(path, size, K, D, R, P)


def read_camera_info_pair(left: Path, right: Path) -> StereoCalibration:
    """The rig of a stereo pair's two camera_info files (camera 1 = left), with their rectification."""
    c1, c2 = read_camera_info(left), read_camera_info(right)
    where = f"{left} and {right}"
    if c1.size != c2.size:
        raise CalibrationError(f"{where}: image sizes {c1.size} and {c2.size} differ")
    if not np.any(c2.P[:, 3] - c1.P[:, 3]):
        raise CalibrationError(f"{right}: key projection_matrix has no baseline (Tx = P[0][3] = 0, as in "
                               f"{left}): these are two single-camera calibrations, not a stereo calibration")
    t1, t2 = (_projection_offset(c) for c in (c1, c2))
    arrays = {"K1": c1.K, "D1": c1.D, "K2": c2.K, "D2": c2.D, "R": c2.R.T @ c1.R, "T": c2.R.T @ (t2 - t1),
              "R1": c1.R, "R2": c2.R, "P1": c1.P, "P2": c2.P}
    if abs(c2.P[1, 3]) < 1e-12 * abs(c2.P[0, 3]):                 # horizontal rig: Q as OpenCV gives it
        arrays["Q"] = q_from_projections(c1.P, c2.P)
    return build_calibration(where, c1.size, arrays)


def camera_info_partner(path: Path) -> tuple[Path, Path]:
    """(left, right) files of the pair `path` belongs to: its name with left and right exchanged."""
    name = path.name
    found = list(re.finditer("left|right", name, re.IGNORECASE))
    if found:
        m = found[-1]
        word = m.group(0)
        other = "right" if word.lower() == "left" else "left"
        other = other.upper() if word.isupper() else other.title() if word[0].isupper() else other
        partner = path.with_name(name[:m.start()] + other + name[m.end():])
        if not partner.is_file():
            raise CalibrationError(f"{path}: a ROS camera_info holds one camera; its partner {partner} is missing")
        return (path, partner) if word.lower() == "left" else (partner, path)
    raise CalibrationError(f"{path}: a ROS camera_info holds one camera; give the folder holding left.yaml and "
                           "right.yaml, name the two files ...left... and ...right..., or pass [left, right]")


def _projection_offset(cam: CameraInfo) -> np.ndarray:
    """t of P = K' [I | t]: the camera's position offset in the rectified frame, in the baseline's unit."""
    KP = cam.P[:, :3]
    if not (KP[0, 0] > 0 and KP[1, 1] > 0):
        raise CalibrationError(f"{cam.path}: key projection_matrix: focal lengths {KP[0, 0]}, {KP[1, 1]} "
                               "are not positive")
    return np.linalg.solve(KP, cam.P[:, 3])


# --- values ------------------------------------------------------------------------------------------------

def _data(path: Path, doc: dict, key: str, parsers: bool, required: bool = True):
    """The numbers of `key`: its {rows, cols, data} block's data (checked against rows x cols), or the list."""
    value = doc.get(key)
    if value is None:
        if required:
            raise CalibrationError(f"{path}: missing key {key}")
        return []
    if not parsers:
        return value
    if not isinstance(value, dict) or "data" not in value:
        raise CalibrationError(f"{path}: key {key} is not a matrix block with rows, cols and data")
    rows, cols, data = value.get("rows"), value.get("cols"), value["data"]
    if not isinstance(data, list) or not (isinstance(rows, int) and isinstance(cols, int)) \
            or rows * cols != len(data):
        raise CalibrationError(f"{path}: key {key}: rows {rows} x cols {cols} does not match its "
                               f"{len(data) if isinstance(data, list) else 'missing'} values")
    return data


def _name(path: Path, key: str, value) -> str:
    """`value` if it is a string (a model's name), else an error naming the key."""
    if not isinstance(value, str):
        raise CalibrationError(f"{path}: key {key}: {value!r} is not a name")
    return value


def _numbers(value, depth: int = 2) -> int:
    """How many numbers a list of numbers (or of lists of them, `depth` levels) holds; -1 when it is not one.
    Counted before NumPy sees it: YAML aliases can nest a few lines into billions of elements."""
    if not isinstance(value, list) or depth == 0:
        return -1
    counts = [1 if isinstance(v, (int, float)) and not isinstance(v, bool) else _numbers(v, depth - 1)
              for v in value[:MAX_VALUES + 1]]
    return -1 if -1 in counts or len(value) > MAX_VALUES else sum(counts)


def _array(path: Path, key: str, value, shape: tuple[int, ...] | None) -> np.ndarray:
    """`value` as a finite float array of `shape` (any 1-D length when None), or an error naming the key."""
    try:
        a = np.asarray(value, dtype=np.float64) if 0 <= _numbers(value) <= MAX_VALUES else None
    except (TypeError, ValueError):
        a = None
    if a is None or value is None or not np.all(np.isfinite(a)):
        raise CalibrationError(f"{path}: key {key}: {value!r} is not a list of numbers")
    if shape is None:
        return a.reshape(-1)
    if a.size != int(np.prod(shape)):
        raise CalibrationError(f"{path}: key {key}: {a.size} values, expected {' x '.join(map(str, shape))}")
    return a.reshape(shape)


def _integer(path: Path, doc: dict, key: str) -> int:
    value = doc.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise CalibrationError(f"{path}: key {key}: {value!r} is not a positive number of pixels")
    return value
