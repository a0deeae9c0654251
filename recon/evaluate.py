"""Ground truth of Middlebury-style scene folders, disparity scores, and the metric depth comparison.

A scene folder holds `scene.json` naming `left`, `right`, `disparity` (left-image ground truth,
x_right = x_left - d) and `disparity_scale`, and optionally a `calibration` block (focal_px, cx,
cy, doffs_px, baseline_mm). Ground truth is read as the project's checks read it: an .npz file's
`arr_0` with non-finite values unknown, an image file's value / scale with 0 unknown.
"""
from __future__ import annotations

import json
import math
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numba
import numpy as np

from recon.cloud import disparity_cloud
from recon.dense import StereoConfig, compute_disparity
from recon.images import read_pair
from stereo_rig.calibration import load_calibration
from stereo_rig.core.arrays import load_arrays
from stereo_rig.core.errors import VisnavError


class SceneError(VisnavError):
    """A scene folder whose scene.json or ground truth cannot be used."""


@dataclass(frozen=True)
class Scene:
    """A Middlebury-style scene folder and what its scene.json says."""
    folder: Path
    info: dict

    @property
    def name(self) -> str:
        return self.folder.name

    def path(self, key: str) -> Path:
        """The file that scene.json names under `key` ("left", "right", "disparity")."""
        try:
            return self.folder / self.info[key]
        except (KeyError, TypeError):
            raise SceneError(f"{self.folder / 'scene.json'}: no {key!r} entry") from None


@dataclass(frozen=True)
class Scores:
    """Disparity scores against ground truth; bad-1, bad-2 and mean error over the estimated known pixels."""
    density: float          # estimated known pixels / known pixels
    bad1: float             # share off by more than 1 px (1.0 when nothing is estimated)
    bad2: float             # share off by more than 2 px (1.0 when nothing is estimated)
    mean_error_px: float    # mean absolute error, px (NaN when nothing is estimated)


@dataclass(frozen=True)
class MiddleburyCamera:
    """The rectified Middlebury rig: Z_mm = baseline_mm * focal_px / (d + doffs_px)."""
    focal_px: float
    cx: float
    cy: float
    doffs_px: float
    baseline_mm: float

    @classmethod
    def from_scene(cls, scene: Scene) -> MiddleburyCamera | None:
        """The camera of scene.json's calibration block, None without one."""
        block = scene.info.get("calibration")
        if block is None:
            return None
        try:
            return cls(*(float(block[k]) for k in ("focal_px", "cx", "cy", "doffs_px", "baseline_mm")))
        except (KeyError, TypeError, ValueError) as exc:
            raise SceneError(f"{scene.folder / 'scene.json'}: calibration block lacks or garbles {exc}") from None

    def depth_mm(self, disparity: np.ndarray) -> np.ndarray:
        """Depth (mm) of left-image disparities (px)."""
        return self.baseline_mm * self.focal_px / (disparity + self.doffs_px)


# The quarter-size Middlebury 2014 Motorcycle pair bundled with scikit-image (the dataset's published values).
MOTORCYCLE = MiddleburyCamera(focal_px=994.978, cx=311.193, cy=254.877, doffs_px=31.086, baseline_mm=193.001)


def read_scene(folder: str | Path) -> Scene:
    """The scene in `folder`, from its scene.json."""
    file = Path(folder) / "scene.json"
    try:
        info = json.loads(file.read_text())
    except FileNotFoundError:
        raise SceneError(f"{file}: no such file (a scene folder needs a scene.json)") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise SceneError(f"{file}: not valid JSON ({exc})") from None
    if not isinstance(info, dict):
        raise SceneError(f"{file}: expected a JSON object")
    return Scene(Path(folder), info)


def read_ground_truth(scene: Scene) -> np.ndarray:
    """Ground-truth disparity (float32 px, left image grid, NaN unknown)."""
    file = scene.path("disparity")
    if not file.is_file():
        raise SceneError(f"{file}: no such ground-truth file")
    if file.suffix == ".npz":
        try:
            gt = load_arrays(file)["arr_0"].astype(np.float32)
        except KeyError:
            raise SceneError(f"{file}: no arr_0 array (the ground-truth disparity)") from None
    else:
        raw = cv2.imread(str(file), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise SceneError(f"{file}: not a readable image")
        gt = raw.astype(np.float32)
        gt[gt == 0] = np.nan
        gt /= float(scene.info.get("disparity_scale", 1))
    gt[~np.isfinite(gt)] = np.nan
    return gt


def scene_max_disparity(gt: np.ndarray) -> int:
    """The search range for a scene, as the checks choose it: its largest disparity plus 16, rounded up to 16."""
    return int(math.ceil(np.nanmax(gt) / 16 + 1) * 16)


def score(disparity: np.ndarray, gt: np.ndarray) -> Scores:
    """Scores of `disparity` (px, NaN unmatched) against `gt` (px, NaN unknown), both in the left grid."""
    known = np.isfinite(gt)
    estimated = np.isfinite(disparity) & known
    if not estimated.any():
        return Scores(0.0, 1.0, 1.0, float("nan"))
    error = np.abs(disparity[estimated] - gt[estimated])
    return Scores(float(estimated.sum() / known.sum()), float((error > 1).mean()), float((error > 2).mean()),
                  float(error.mean()))


def depth_error_mm(points_mm: np.ndarray, gt: np.ndarray, camera: MiddleburyCamera) -> float:
    """Median |Z - Z_gt| (mm) of cloud points (N x 3, left camera frame, mm) against the ground-truth cloud.

    Each point is projected into the left image; Z_gt is the ground-truth depth at that pixel. Points
    projecting outside the image or onto unknown ground truth are not counted (NaN if none is left).
    """
    points_mm = np.asarray(points_mm, np.float64)
    x, y, z = points_mm[points_mm[:, 2] > 0].T
    u = np.rint(camera.focal_px * x / z + camera.cx).astype(np.int64)
    v = np.rint(camera.focal_px * y / z + camera.cy).astype(np.int64)
    inside = (u >= 0) & (u < gt.shape[1]) & (v >= 0) & (v < gt.shape[0])
    z_gt = camera.depth_mm(gt[v[inside], u[inside]])
    known = np.isfinite(z_gt)
    return float(np.median(np.abs(z[inside][known] - z_gt[known]))) if known.any() else float("nan")


def timed_disparity(left: np.ndarray, right: np.ndarray, method: str, max_disparity: int, config: StereoConfig,
                    repeats: int = 3) -> tuple[np.ndarray, float]:
    """(disparity, median seconds of `repeats` runs), after one untimed warm-up run (JIT compilation, caches)."""
    compute_disparity(left, right, method, max_disparity, config)
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        disparity = compute_disparity(left, right, method, max_disparity, config)
        seconds.append(time.perf_counter() - start)
    return disparity, float(np.median(seconds))


def evaluate_scene(scene: Scene, methods, config: StereoConfig = StereoConfig(), repeats: int = 3) -> list[dict]:
    """One row per method: method, density, bad1, bad2, mean_error_px, seconds (and depth_error_mm with a calibration)."""
    pair = read_pair(scene.path("left"), scene.path("right"))
    gt = read_ground_truth(scene)
    if gt.shape != pair.left.shape:
        raise SceneError(f"{scene.path('disparity')}: ground truth is {gt.shape[1]}x{gt.shape[0]} px, "
                         f"the images {pair.size[0]}x{pair.size[1]} px")
    max_disparity, camera = scene_max_disparity(gt), MiddleburyCamera.from_scene(scene)
    rows = []
    for method in methods:
        disparity, seconds = timed_disparity(pair.left, pair.right, method, max_disparity, config, repeats)
        row = {"method": method, **vars(score(disparity, gt)), "seconds": seconds}
        if camera is not None:
            row["depth_error_mm"] = depth_error_mm(scene_cloud_mm(scene, disparity), gt, camera)
        rows.append(row)
    return rows


def scene_cloud_mm(scene: Scene, disparity: np.ndarray) -> np.ndarray:
    """Cloud points (N x 3, mm, left camera frame) of a scene's disparity through the project's calibration reader."""
    calib = load_calibration(scene.folder).rectify()
    camera = MiddleburyCamera.from_scene(scene)
    cloud = disparity_cloud(disparity, calib.Q, np.zeros(disparity.shape, np.uint8), calib.R1.T)
    return cloud.points * (camera.baseline_mm / calib.baseline)


def machine_info() -> dict:
    """The machine and library versions a benchmark ran with."""
    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__,
            "opencv": cv2.__version__, "numba": numba.__version__}


def bench(scene_dirs, methods, config, repeats: int = 3, show=print) -> dict:
    """The benchmark document: every method on every scene, scored against ground truth; `show` gets table lines."""
    show(f"{'scene':12s} {'method':12s} {'density':>8s} {'bad-1':>7s} {'bad-2':>7s} {'err px':>7s} {'ms':>8s}")
    scenes = []
    for folder in scene_dirs:
        scene = read_scene(folder)
        rows = evaluate_scene(scene, methods, config, repeats)
        for r in rows:
            show(f"{scene.name:12s} {r['method']:12s} {r['density']:8.3f} {r['bad1']:7.3f} {r['bad2']:7.3f} "
                 f"{r['mean_error_px']:7.2f} {r['seconds'] * 1000:8.1f}"
                 + (f"  depth error {r['depth_error_mm']:.1f} mm" if "depth_error_mm" in r else ""))
        scenes.append({"scene": scene.name, "results": rows})
    return {"scenes": scenes, "machine": machine_info()}
