"""Stereo calibration: one type, readers for the formats in ../shared/data, a YAML writer.

Frames: camera x right, y down, z forward. `R`, `T` take points from the
camera-1 (left) frame to the camera-2 (right) frame: X_2 = R @ X_1 + T.
`T` is in the units of the calibration (metres for KITTI, Middlebury, Kalibr and ROS,
the square size given to the calibration for OpenCV's files, checkerboard squares for the StereoPi set).
Pixel sizes are (width, height). The plain-YAML formats of Kalibr and ROS are read in calibration_yaml.py.
"""

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from stereo_rig.core.arrays import load_array
from stereo_rig.core.errors import VisnavError
from stereo_rig.core.files import atomic_path


class CalibrationError(VisnavError):
    """A calibration that cannot be read or does not fit; the message names the file."""


@dataclass(eq=False)
class StereoCalibration:
    """Intrinsics (K 3x3, D OpenCV order) of both cameras, the rig X_2 = R @ X_1 + T, and
    optionally the rectification (R1, R2, P1, P2, Q as cv2.stereoRectify gives them)."""

    image_size: tuple[int, int]
    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray
    R1: np.ndarray | None = None
    R2: np.ndarray | None = None
    P1: np.ndarray | None = None
    P2: np.ndarray | None = None
    Q: np.ndarray | None = None
    rectified_input: bool = False
    source: str = ""
    medium: str = ""             # where it was calibrated: "water", "air" or "" (not recorded)

    @property
    def baseline(self) -> float:
        """Distance between the optical centres, |T|, in the calibration's units."""
        return float(np.linalg.norm(self.T))

    def roles_exchanged(self) -> bool:
        """True when camera 2 sits to the left of camera 1 (its centre -R.T @ T has x < 0)."""
        return bool((-self.R.T @ self.T)[0] < 0)

    def exchanged(self) -> "StereoCalibration":
        """The same rig with cameras 1 and 2 swapped; any rectification is dropped."""
        return replace(self, K1=self.K2, D1=self.D2, K2=self.K1, D2=self.D1,
                       R=self.R.T.copy(), T=-self.R.T @ self.T,
                       R1=None, R2=None, P1=None, P2=None, Q=None)

    def check_image_size(self, width: int, height: int, where: str) -> None:
        """Raise CalibrationError when a width x height image (named `where`) does not fit."""
        if (int(width), int(height)) != tuple(self.image_size):
            raise CalibrationError(
                f"{where}: image is {width}x{height} px but the calibration {self.source} "
                f"is for {self.image_size[0]}x{self.image_size[1]} px")

    def rectify(self, alpha: float = 0.0) -> "StereoCalibration":
        """Copy with R1, R2, P1, P2, Q filled. Raw rigs: cv2.stereoRectify with
        CALIB_ZERO_DISPARITY (alpha 0 keeps only valid pixels, 1 keeps all). Rectified
        inputs: R1 = R2 = I, P1 = K1 [I|0], P2 = K2 [I|T], Q in OpenCV's convention, so
        cx2 - cx1 (Middlebury's doffs) enters Q and reprojectImageTo3D gives true depth."""
        if self.rectified_input:
            P1 = np.hstack([self.K1, np.zeros((3, 1))])
            P2 = np.hstack([self.K2, (self.K2 @ self.T)[:, None]])
            return replace(self, R1=np.eye(3), R2=np.eye(3), P1=P1, P2=P2,
                           Q=q_from_projections(P1, P2))
        R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
            self.K1, self.D1, self.K2, self.D2, tuple(self.image_size), self.R, self.T.reshape(3, 1),
            flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha)
        return replace(self, R1=R1, R2=R2, P1=P1, P2=P2, Q=Q)

    def rectify_maps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(map1x, map1y, map2x, map2y) float32 for cv2.remap; needs rectify() first."""
        if self.P1 is None or self.P2 is None:
            raise CalibrationError(f"{self.source}: call rectify() before rectify_maps()")
        size = tuple(self.image_size)
        m1 = cv2.initUndistortRectifyMap(self.K1, self.D1, self.R1, self.P1, size, cv2.CV_32FC1)
        m2 = cv2.initUndistortRectifyMap(self.K2, self.D2, self.R2, self.P2, size, cv2.CV_32FC1)
        return m1[0], m1[1], m2[0], m2[1]


def q_from_projections(P1: np.ndarray, P2: np.ndarray) -> np.ndarray:
    """Disparity-to-depth matrix Q (OpenCV convention, horizontal rig) from rectified P1, P2:
    [x y d 1] -> [X Y Z W] in the rectified camera-1 frame, d = x_1 - x_2 in px."""
    f, cx1, cy, cx2 = P1[0, 0], P1[0, 2], P1[1, 2], P2[0, 2]
    tx = P2[0, 3] / P2[0, 0]
    return np.array([[1, 0, 0, -cx1], [0, 1, 0, -cy], [0, 0, 0, f],
                     [0, 0, -1 / tx, (cx1 - cx2) / tx]], dtype=np.float64)


def load_calibration(path, image_size: tuple[int, int] | None = None) -> StereoCalibration:
    """Read a stereo calibration, recognised by what `path` is: an OpenCV FileStorage file
    (.yaml/.yml/.xml/.json, also OpenCV's two files intrinsics.yml + extrinsics.yml, given either
    or their folder), a Kalibr camchain .yaml, a ROS camera_info .yaml of the left or the right camera
    (its partner found by exchanging left and right in its name; or the folder holding left.yaml and
    right.yaml, or a list [left, right] of two files), a StereoPi folder of .npy arrays, a KITTI
    calib.txt (or its folder), a Middlebury scene.json (or its folder). `image_size` (width, height)
    in px is used where the files do not give it. Whatever the format, the values are checked
    (`check_calibration`)."""
    if isinstance(path, (list, tuple)):
        from stereo_rig.calibration_yaml import read_camera_info_pair
        if len(path) != 2:
            raise CalibrationError(f"{list(map(str, path))}: give two camera_info files, left and right")
        calib = read_camera_info_pair(Path(path[0]), Path(path[1]))
        check_calibration(calib, calib.source)
        return calib
    calib = _read_calibration(Path(path), image_size)
    check_calibration(calib, str(path))
    return calib


_FOLDER_FILES = ("calib.txt", "scene.json", "cam_mats_left.npy", "left.yaml", "intrinsics.yml", "intrinsics.yaml",
                 "intrinsics.xml", "camchain*.yaml")


def _read_calibration(path: Path, image_size: tuple[int, int] | None) -> StereoCalibration:
    if path.is_dir():
        return _read_folder(path, image_size)
    if not path.is_file():
        raise CalibrationError(f"{path}: no such calibration file or folder")
    if path.name == "scene.json":
        return _read_middlebury(path, image_size)
    if path.suffix.lower() in (".yaml", ".yml"):
        from stereo_rig import calibration_yaml as plain      # PyYAML and the Kalibr / ROS readers
        kind = plain.yaml_kind(path)
        if kind is not None and kind[0] == "kalibr":
            return plain.read_kalibr(path, kind[1])
        if kind is not None:
            return plain.read_camera_info_pair(*plain.camera_info_partner(path))
    if path.suffix.lower() in (".yaml", ".yml", ".xml", ".json"):
        return _read_filestorage(path, image_size)
    if path.suffix.lower() == ".txt":
        return _read_kitti(path, image_size)
    if path.suffix.lower() == ".npy":
        return _read_stereopi(path.parent / "cam_mats_left.npy", image_size)
    raise CalibrationError(f"{path}: unknown calibration file type")


def check_calibration(calib: StereoCalibration, where: str) -> None:
    """CalibrationError naming `where` and the value unless: the image size is positive; each K is finite with
    positive focal lengths; R is a rotation (orthonormal, determinant +1, to 1e-3); T is finite and not zero
    (a zero baseline has no depth)."""
    if len(calib.image_size) != 2 or min(calib.image_size) <= 0:
        raise CalibrationError(f"{where}: image size {calib.image_size} is not a positive width and height")
    for name, K in (("K1", calib.K1), ("K2", calib.K2)):
        K = np.asarray(K, float)
        if K.shape != (3, 3) or not np.isfinite(K).all() or not (K[0, 0] > 0 and K[1, 1] > 0):
            raise CalibrationError(f"{where}: {name} is not a camera matrix with positive focal lengths: "
                                   f"{K.tolist()}")
    R = np.asarray(calib.R, float)
    if R.shape != (3, 3) or not np.isfinite(R).all() or not np.allclose(R @ R.T, np.eye(3), atol=1e-3) \
            or np.linalg.det(R) < 0:
        raise CalibrationError(f"{where}: R is not a rotation matrix (orthonormal, determinant +1): {R.tolist()}")
    T = np.asarray(calib.T, float).ravel()
    if T.shape != (3,) or not np.isfinite(T).all() or not np.linalg.norm(T) > 0:
        raise CalibrationError(f"{where}: T = {T.tolist()}: the baseline must be a finite, non-zero translation")


def write_calibration_yaml(calib: StereoCalibration, path) -> None:
    """Write the project layout (image_width, image_height, K1, D1, K2, D2, R, T as 3x1,
    rectified_input, and R1, R2, P1, P2, Q and medium when present) with cv2.FileStorage, atomically."""
    with atomic_path(path) as temp:
        fs = cv2.FileStorage(str(temp), cv2.FILE_STORAGE_WRITE)
        if not fs.isOpened():
            raise CalibrationError(f"{path}: cannot open for writing")
        fs.write("image_width", int(calib.image_size[0]))
        fs.write("image_height", int(calib.image_size[1]))
        for key in ("K1", "D1", "K2", "D2", "R", "T", "R1", "R2", "P1", "P2", "Q"):
            value = getattr(calib, key)
            if value is not None:
                shape = (-1, 1) if key == "T" else (1, -1) if key.startswith("D") else value.shape
                fs.write(key, np.asarray(value, np.float64).reshape(shape))
        fs.write("rectified_input", int(calib.rectified_input))
        if calib.medium:
            fs.write("medium", calib.medium)
        fs.release()


# --- helpers -------------------------------------------------------------------------

_ALIASES = {"K1": ("K1", "M1", "cameraMatrix1"), "D1": ("D1", "distCoeffs1"),
            "K2": ("K2", "M2", "cameraMatrix2"), "D2": ("D2", "distCoeffs2"),
            "R": ("R",), "T": ("T",)}
_SHAPES = {"K1": (3, 3), "K2": (3, 3), "R": (3, 3), "T": (3,), "R1": (3, 3), "R2": (3, 3),
           "P1": (3, 4), "P2": (3, 4), "Q": (4, 4)}


def build_calibration(source: Path | str, image_size, arrays: dict, rectified_input=False) -> StereoCalibration:
    """Check shapes and finiteness of `arrays` (keys as StereoCalibration) and build one."""
    if image_size is None:
        raise CalibrationError(f"{source}: image size is not in the calibration; pass image_size=(w, h)")
    out = {}
    for key, value in arrays.items():
        a = None if value is None else np.asarray(value, np.float64)
        if a is not None:
            a = a.reshape(-1) if key in ("T", "D1", "D2") else a
            if (key in _SHAPES and a.shape != _SHAPES[key]) or not np.all(np.isfinite(a)):
                raise CalibrationError(f"{source}: {key} has shape {a.shape} or non-finite values, "
                                       f"expected {_SHAPES.get(key, '1-D')}")
        out[key] = a
    for key in ("D1", "D2"):
        if out.get(key) is None or out[key].size == 0:
            out[key] = np.zeros(5)
    size = (int(image_size[0]), int(image_size[1]))
    return StereoCalibration(size, rectified_input=rectified_input, source=str(source), **out)


def _read_folder(folder: Path, image_size) -> StereoCalibration:
    """The calibration in `folder`, found by the first of _FOLDER_FILES it holds."""
    for pattern in _FOLDER_FILES:
        found = sorted(folder.glob(pattern))
        if len(found) > 1:
            raise CalibrationError(f"{folder}: holds several calibrations {[f.name for f in found]}: give one")
        if found:
            return _read_calibration(found[0], image_size)
    raise CalibrationError(f"{folder}: folder holds no calibration (looked for {', '.join(_FOLDER_FILES)})")


_TWO_FILES = {"intrinsics": "extrinsics", "extrinsics": "intrinsics"}   # OpenCV's stereo_calib sample output


def _read_filestorage(path: Path, image_size) -> StereoCalibration:
    """OpenCV FileStorage in the project layout or the stereo_calib sample names; intrinsics.yml (M1, D1,
    M2, D2) and extrinsics.yml (R, T, R1, R2, P1, P2, Q), as that sample writes them, are read together.
    Parsed by stereo_rig.filestorage (OpenCV's own parser crashes on damaged files)."""
    from stereo_rig.filestorage import FileStorageError, read_filestorage

    other = _TWO_FILES.get(path.stem.lower())
    partner = [p for p in sorted(path.parent.glob(f"{other}.*"), key=lambda p: p.suffix != path.suffix)
               if p.suffix.lower() in (".yml", ".yaml", ".xml", ".json")] if other else []
    paths = [path] + partner[:1]
    try:
        docs = [read_filestorage(p) for p in paths]
        return _from_filestorage(docs, " and ".join(map(str, paths)), image_size)
    except FileStorageError as exc:
        raise CalibrationError(str(exc)) from None
    except CalibrationError as exc:
        if other and not partner:
            raise CalibrationError(f"{exc}; OpenCV's stereo_calib writes the rest to {other}.yml, "
                                   "which is not beside it") from None
        raise


def _from_filestorage(docs: list[dict], path: str, image_size) -> StereoCalibration:
    """Arrays and image size from parsed FileStorage files (`path` names them); `image_size` when they have
    none."""
    def node(*names):
        return next((doc[n] for n in names for doc in docs if n in doc), None)

    def matrix(key, names, required):
        n = node(*names)
        if n is None and required:
            raise CalibrationError(f"{path}: missing key {key} (also tried {', '.join(names[1:]) or 'no alias'})")
        if n is not None and not isinstance(n, np.ndarray):
            raise CalibrationError(f"{path}: key {key} is not a matrix")
        return n

    def number(key, value):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise CalibrationError(f"{path}: key {key}: {value!r} is not a number")
        return value

    arrays = {k: matrix(k, names, True) for k, names in _ALIASES.items()}
    arrays.update({k: matrix(k, (k,), False) for k in ("R1", "R2", "P1", "P2", "Q")})
    w, h, size = node("image_width"), node("image_height"), node("image_size", "imageSize")
    if w is not None and h is not None:
        image_size = (number("image_width", w), number("image_height", h))
    elif size is not None:
        values = np.ravel(size).tolist() if isinstance(size, (list, np.ndarray)) else []
        if len(values) < 2:
            raise CalibrationError(f"{path}: key image_size: {size!r} is not a width and a height")
        image_size = tuple(number("image_size", v) for v in values[:2])
    rect, medium = node("rectified_input"), node("medium")
    rect = rect is not None and bool(number("rectified_input", rect))
    if image_size is not None and not all(math.isfinite(v) and v == int(v) for v in image_size):
        raise CalibrationError(f"{path}: image size {image_size} is not a whole number of pixels")
    calib = build_calibration(path, image_size, arrays, rect)
    calib.medium = medium if isinstance(medium, str) else ""
    return calib


def _read_stereopi(path: Path, image_size) -> StereoCalibration:
    """StereoPi folder of .npy arrays (T in checkerboard squares). Its disp_to_depth_mat is
    a generic hand-made Q that does not match proj_mats_*; Q is derived from those instead."""
    folder = path.parent
    names = {"K1": "cam_mats_left", "D1": "dist_coefs_left", "K2": "cam_mats_right",
             "D2": "dist_coefs_right", "R": "rot_mat", "T": "trans_vec",
             "R1": "rect_trans_left", "R2": "rect_trans_right",
             "P1": "proj_mats_left", "P2": "proj_mats_right"}
    arrays = {}
    for key, name in names.items():
        file = folder / f"{name}.npy"
        if not file.is_file():
            if key in _ALIASES:
                raise CalibrationError(f"{file}: missing (key {key})")
            continue
        arrays[key] = load_array(file, CalibrationError)
    calib = build_calibration(folder, image_size, arrays)
    if calib.P1 is not None and calib.P2 is not None:
        calib.Q = q_from_projections(calib.P1, calib.P2)
    return calib


def _read_kitti(path: Path, image_size) -> StereoCalibration:
    """KITTI calib.txt: rows P0, P1 (3x4, with or without 'P0:' labels) of rectified images."""
    try:
        rows = {}
        for i, line in enumerate(l for l in path.read_text().splitlines() if l.strip()):
            label, _, rest = line.partition(":") if ":" in line else (f"P{i}", "", line)
            rows[label.strip()] = np.array(rest.split(), np.float64).reshape(3, 4)
        P0, P1 = rows["P0"], rows["P1"]
    except (ValueError, KeyError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: not a KITTI calib.txt with rows P0 and P1 of 12 numbers ({exc})")
    baseline = -(P1[0, 3] - P0[0, 3]) / P1[0, 0]
    if image_size is None:
        images = sorted((path.parent / "image_0").glob("*.png"))
        image_size = _image_size(images[0]) if images else None
    return build_calibration(path, image_size, {"K1": P0[:, :3], "K2": P1[:, :3], "R": np.eye(3),
                                                "T": [-baseline, 0.0, 0.0]}, rectified_input=True)


def _read_middlebury(path: Path, image_size) -> StereoCalibration:
    """Middlebury scene.json with a calibration block (f, cx, cy, doffs px; baseline mm).
    T is in metres; camera 2's cx is cx + doffs, so Q gives Z = B f / (d + doffs)."""
    try:
        scene = json.loads(path.read_text())
        cal = scene["calibration"]
    except (ValueError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: not valid JSON ({exc})")
    except (KeyError, TypeError):
        raise CalibrationError(f"{path}: scene.json has no calibration block")
    try:
        f, cx, cy, doffs = (float(cal[k]) for k in ("focal_px", "cx", "cy", "doffs_px"))
        baseline_m = float(cal["baseline_mm"]) / 1000.0
    except (KeyError, TypeError, ValueError) as exc:
        raise CalibrationError(f"{path}: calibration block needs numbers focal_px, cx, cy, "
                               f"doffs_px, baseline_mm ({exc!r})")
    if image_size is None and "left" in scene:
        image_size = _image_size(path.parent / scene["left"])
    K1 = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]])
    K2 = np.array([[f, 0, cx + doffs], [0, f, cy], [0, 0, 1]])
    return build_calibration(path, image_size, {"K1": K1, "K2": K2, "R": np.eye(3),
                                                "T": [-baseline_m, 0.0, 0.0]}, rectified_input=True)


def _image_size(image: Path) -> tuple[int, int]:
    """(width, height) of an image file."""
    img = cv2.imread(str(image), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CalibrationError(f"{image}: cannot read image to get the calibration's image size")
    return img.shape[1], img.shape[0]
