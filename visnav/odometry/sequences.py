"""Readers of stereo sequences: a KITTI odometry folder and the stereo part of a dive folder.

Both give the rectified stereo camera, the number of frames, frame times (s) and
`load(i) -> (left, right)` grey uint8 images; a frame that cannot be read raises
FrameError (the odometry skips it and reports it).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stereo_rig.calibration import StereoCalibration, load_calibration
from stereo_rig.core.errors import VisnavError
from visnav.odometry.camera import StereoCamera

KITTI_PERIOD_S = 0.1      # the KITTI odometry sequences are recorded at 10 Hz (used when times.txt is absent)


class SequenceError(VisnavError):
    """A sequence folder that cannot be used as a whole (missing parts, too few frames)."""


class FrameError(SequenceError):
    """One frame of a sequence that cannot be read or does not fit; the sequence goes on without it."""


def _grey(img: np.ndarray, path: str) -> np.ndarray:
    """The image as grey uint8 (colour converted, 16-bit scaled)."""
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.dtype != np.uint8:
        raise FrameError(f"{path}: unsupported pixel type {img.dtype}")
    return img


@dataclass
class StereoSequence:
    """A rectified stereo sequence: camera, frame times t_s (s), a loader, and the calibration used."""
    name: str
    camera: StereoCamera
    t_s: np.ndarray
    calib: StereoCalibration
    _load: object
    maps: tuple | None = None
    _refresh: object = None

    def __len__(self) -> int:
        return len(self.t_s)

    def refresh(self) -> int:
        """Read the frame list again (a dive's stereo/ being written by a capture) and return the frame
        count; a sequence that cannot grow (KITTI) keeps its frames."""
        if self._refresh is not None:
            self.t_s = self._refresh()
        return len(self.t_s)

    def load(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Grey (left, right) of frame i, rectified; FrameError when unreadable or of the wrong size."""
        left, right = self._load(i)
        w, h = self.calib.image_size
        for img, side in ((left, "left"), (right, "right")):
            if img.shape[:2] != (h, w):
                raise FrameError(f"{self.name} frame {i} ({side}): image is {img.shape[1]}x{img.shape[0]} px, "
                                 f"calibration {self.calib.source} is for {w}x{h} px")
        if self.maps is not None:
            m1x, m1y, m2x, m2y = self.maps
            left = cv2.remap(left, m1x, m1y, cv2.INTER_LINEAR)
            right = cv2.remap(right, m2x, m2y, cv2.INTER_LINEAR)
        return left, right


def read_kitti(folder: str | Path) -> StereoSequence:
    """A KITTI odometry folder: image_0/ (left), image_1/ (right), calib.txt (P0, P1), optional times.txt."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SequenceError(f"{folder}: no such sequence folder")
    names = sorted(p.name for p in (folder / "image_0").glob("*.png"))
    if not names:
        raise SequenceError(f"{folder / 'image_0'}: no PNG images (a KITTI folder has image_0/, image_1/, calib.txt)")
    right_names = {p.name for p in (folder / "image_1").glob("*.png")}
    missing = [n for n in names if n not in right_names]
    if len(missing) == len(names):
        raise SequenceError(f"{folder / 'image_1'}: no right images matching image_0/")
    if not (folder / "calib.txt").is_file():
        raise SequenceError(f"{folder / 'calib.txt'}: missing")
    calib = load_calibration(folder / "calib.txt")
    camera = StereoCamera.from_calibration(calib)
    t_s = _kitti_times(folder, names)

    def load(i):
        paths = [folder / "image_0" / names[i], folder / "image_1" / names[i]]
        return tuple(_read(p) for p in paths)
    return StereoSequence(folder.name, camera, t_s, calib, load)


def _kitti_times(folder: Path, names: list[str]) -> np.ndarray:
    """Frame times from times.txt (one per frame of the sequence, s), else at KITTI's 10 Hz; numbered files
    (000123.png) take the time of their number, so a gap in the numbering is a gap in time, not consecutive
    frames."""
    numbers = [int(Path(n).stem) for n in names] if all(Path(n).stem.isdigit() for n in names) else None
    path = folder / "times.txt"
    if not path.is_file():
        return (np.array(numbers, float) if numbers else np.arange(len(names))) * KITTI_PERIOD_S
    try:
        t = np.loadtxt(path, ndmin=1, dtype=np.float64)
    except ValueError as exc:
        raise SequenceError(f"{path}: not one time in seconds per line ({exc})")
    if numbers and max(numbers) < len(t):
        return t[numbers]
    if len(t) != len(names):
        raise SequenceError(f"{path}: {len(t)} times for {len(names)} frames in image_0/")
    return t


def _read(path: Path) -> np.ndarray:
    """A grey uint8 image, FrameError when missing or unreadable."""
    if not path.is_file():
        raise FrameError(f"{path}: missing")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise FrameError(f"{path}: unreadable image")
    return _grey(img, str(path))


def read_dive_stereo(folder: str | Path) -> StereoSequence:
    """The stereo pairs of a dive folder (stereo/ through stereo_rig.dive.pairs, calibration.yaml), rectified
    on loading when the calibration is for raw images. Frame time: mean of the left and right times."""
    from stereo_rig.dive.info import CALIBRATION, STEREO, Dive
    from stereo_rig.dive.pairs import PairReader, PairsError, read_frames
    dive = Dive(folder)
    if not dive.has(CALIBRATION):
        raise SequenceError(f"{dive.path(CALIBRATION)}: missing (the dive's stereo calibration)")
    if not dive.has(STEREO):
        raise SequenceError(f"{dive.path(STEREO)}: missing (the dive's stereo pairs)")
    reader = PairReader(dive.path(STEREO))
    calib = load_calibration(dive.path(CALIBRATION))
    camera = StereoCamera.from_calibration(calib)
    rect = calib.rectify()
    maps = None if calib.rectified_input else rect.rectify_maps()

    def times():
        return np.array([(r.t_left_s + r.t_right_s) / 2 for r in reader.records]).reshape(-1)

    def refresh():
        reader.records = read_frames(reader.folder)
        return times()

    def load(i):
        try:
            left, right = reader.load(i)
        except (PairsError, OSError) as exc:
            raise FrameError(str(exc)) from None
        return _grey(left, f"{dive.path(STEREO)} pair {i}"), _grey(right, f"{dive.path(STEREO)} pair {i}")
    return StereoSequence(Path(folder).name, camera, times(), calib, load, maps, refresh)
