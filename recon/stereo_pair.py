"""Dense stereo of one pair, as a library function: rectify when the calibration says so, match, and write
the disparity map and the metric, coloured cloud (in the frame of the left input's camera)."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from recon.cloud import Cloud, disparity_cloud, write_ply
from recon.dense import check_disparity_range, compute_disparity
from recon.images import StereoPair
from stereo_rig.calibration import CalibrationError, StereoCalibration, load_calibration, write_calibration_yaml
from stereo_rig.core.files import atomic_path

log = logging.getLogger(__name__)


# Looked for beside the left image and up to two folders above it (KITTI sequence, dive folder, StereoPi set).
CALIBRATION_NAMES = ("calibration.yaml", "calib.txt", "calib_reference")
BEHIND_WARNING_SHARE = 0.01      # warn when more than this share of reprojected points lies behind the camera


@dataclass(frozen=True)
class StereoResult:
    """What `run_stereo` computed: disparity (float32 px, NaN unmatched) in the grid of `calib`'s rectified
    camera 1 (the left input's grid when there is no calibration), the cloud (None without a calibration)
    in the frame of the left input's camera, and the rectified calibration used (roles exchanged if need be)."""
    disparity: np.ndarray
    cloud: Cloud | None
    calib: StereoCalibration | None
    seconds: float


def find_calibration(left_path: Path) -> Path | None:
    """A calibration file or folder beside the left image or up to two folders above it, None if there is none."""
    for folder in left_path.resolve().parents[:3]:
        for name in CALIBRATION_NAMES:
            if (folder / name).exists():
                return folder / name
    return None


def load_rig(path: Path, pair: StereoPair) -> StereoCalibration:
    """The calibration at `path`, checked against the pair's image size (and, for formats that do not
    record a size, by its principal point lying inside the images)."""
    calib = load_calibration(path, pair.size)
    calib.check_image_size(*pair.size, where=str(pair.left_path))
    (cx, cy), (w, h) = calib.K1[:2, 2], pair.size
    if not (0 <= cx < w and 0 <= cy < h):
        raise CalibrationError(f"{path}: principal point ({cx:.1f}, {cy:.1f}) px lies outside the {w}x{h} images "
                               f"of {pair.left_path}: the calibration is for another image size")
    return calib


def run_stereo(pair: StereoPair, calib: StereoCalibration | None, method: str, max_disparity: int,
               config, out: Path) -> StereoResult:
    """Disparity of `pair` by `method` (rectifying first when `calib` says so) and its cloud, written to `out`.

    Writes disparity.npy, cloud.ply (with a calibration) and rectification.yaml (when the pair was rectified here),
    each atomically.
    """
    check_disparity_range(max_disparity, pair.size[0])
    out.mkdir(parents=True, exist_ok=True)
    swapped = calib is not None and calib.roles_exchanged()
    if swapped:
        log.warning(f"the calibration puts camera 2 to the left of camera 1: matching with {pair.right_path} as the left "
             f"image (disparity.npy is in its grid); the cloud stays in the frame of {pair.left_path}'s camera")
        pair, calib = pair.swapped(), calib.exchanged()
    rect = calib.rectify() if calib is not None else None
    left, right, colour = pair.left, pair.right, pair.left_colour
    if rect is not None and not rect.rectified_input:
        m1x, m1y, m2x, m2y = rect.rectify_maps()
        left, colour = (cv2.remap(img, m1x, m1y, cv2.INTER_LINEAR) for img in (left, colour))
        right = cv2.remap(right, m2x, m2y, cv2.INTER_LINEAR)
        write_calibration_yaml(rect, out / "rectification.yaml")
    start = time.perf_counter()
    disparity = compute_disparity(left, right, method, max_disparity, config)
    seconds = time.perf_counter() - start
    with atomic_path(out / "disparity.npy") as temp:
        np.save(temp, disparity)
    cloud = None if rect is None else _write_cloud(disparity, rect, colour, swapped, out)
    return StereoResult(disparity, cloud, rect, seconds)


def _write_cloud(disparity, rect: StereoCalibration, colour, swapped: bool, out: Path) -> Cloud:
    """The cloud in the left input's unrectified camera frame, written to out/cloud.ply when it has points.

    With swapped roles `rect`'s camera 1 is the right input's camera, whose points X map to the left
    input's camera as rect.R X + rect.T (X_2 = R X_1 + T of the exchanged rig).
    """
    R_out_rect, t_out = (rect.R @ rect.R1.T, rect.T) if swapped else (rect.R1.T, np.zeros(3))
    cloud = disparity_cloud(disparity, rect.Q, colour, R_out_rect, t_out)
    if cloud.behind > BEHIND_WARNING_SHARE * max(len(cloud) + cloud.behind, 1):
        log.warning(f"{out}: dropped {cloud.behind} of {len(cloud) + cloud.behind} points that lay behind the camera")
    if len(cloud):
        write_ply(cloud, out / "cloud.ply")
    else:
        log.warning(f"{out}: no point in front of the camera: cloud.ply not written")
    return cloud
