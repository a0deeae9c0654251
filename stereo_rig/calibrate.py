"""Stereo calibration from checkerboard (or ChArUco) image pairs, with view rejection and a report.

Corners are found in each image and refined to sub-pixel; each camera is calibrated alone, then
the rig (R, T) with both intrinsics refined jointly (cv2.stereoCalibrateExtended). Views whose
reprojection error stands out are rejected and the rig re-estimated. Because OpenCV's optimiser
can settle on a wrong translation on real sets, several camera models are fitted (free, square
pixels without tangential distortion, and, when views are few, no k3) and the one whose rectified
corners lie closest to their epipolar lines, with the most even squares, is kept.

Calibrate underwater: behind a flat port, refraction magnifies the focal length by about the
water's index (1.33-1.34) and adds radial distortion, so an in-air calibration is wrong in water
(`medium_warning`).
"""
from __future__ import annotations

import glob
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from stereo_rig.calibration import StereoCalibration
from stereo_rig.core.errors import VisnavError

SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
SOLVE = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 200, 1e-10)
MIN_VIEWS = 5                   # pairs needed for a calibration
FEW_VIEWS = 15                  # under this many pairs, k3 is also fixed
REJECT_FACTOR = 3.0             # a view is rejected above this many robust sigmas over the median error ...
REJECT_FLOOR_PX = 0.5           # ... and above this error (px, RMS), so good sets keep all views
MODELS = {
    "free": 0,
    "square-pixels": cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_ZERO_TANGENT_DIST,
    "square-pixels-no-k3": cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3,
}


class CalibrateError(VisnavError):
    """Images from which no calibration can be made; the message says which and why."""


@dataclass(frozen=True)
class Board:
    """A planar target: `cols` x `rows` inner corners (checkerboard) or squares (ChArUco), `square` side
    in the calibration's unit; ChArUco also needs `marker` (side) and an ArUco `dictionary` name."""
    cols: int
    rows: int
    square: float
    charuco: bool = False
    marker: float = 0.0
    dictionary: str = "DICT_4X4_50"

    def __post_init__(self):
        if self.cols < 2 or self.rows < 2 or not self.square > 0:
            raise CalibrateError(f"board {self.cols}x{self.rows} with square {self.square}: need at least 2x2 "
                                 "and a positive square size")
        if self.charuco and not 0 < self.marker < self.square:
            raise CalibrateError(f"ChArUco marker size {self.marker} must be between 0 and the square {self.square}")

    @property
    def object_points(self) -> np.ndarray:
        """(N, 3) float32 corner positions on the board plane, row by row, in the square's unit."""
        n_cols, n_rows = (self.cols - 1, self.rows - 1) if self.charuco else (self.cols, self.rows)
        grid = np.zeros((n_cols * n_rows, 3), np.float32)
        grid[:, :2] = np.mgrid[0:n_cols, 0:n_rows].T.reshape(-1, 2) * self.square
        return grid

    def detector(self):
        """cv2.aruco.CharucoDetector for a ChArUco board (None for a checkerboard)."""
        if not self.charuco:
            return None
        try:
            dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        except AttributeError:
            raise CalibrateError(f"unknown ArUco dictionary {self.dictionary!r}") from None
        board = cv2.aruco.CharucoBoard((self.cols, self.rows), self.square, self.marker, dictionary)
        return cv2.aruco.CharucoDetector(board)


def parse_board(text: str) -> tuple[int, int]:
    """'9x6' -> (9, 6)."""
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise CalibrateError(f"board {text!r}: expected COLSxROWS, e.g. 9x6") from None
    return cols, rows


def find_corners(image: np.ndarray, board: Board) -> tuple[np.ndarray, np.ndarray] | None:
    """(corner ids, (N, 1, 2) float32 sub-pixel corners) of `board` in a grey image, or None."""
    if board.charuco:
        corners, ids, _, _ = board.detector().detectBoard(image)
        if ids is None or len(ids) < 6:
            return None
        return ids.ravel().astype(int), corners.reshape(-1, 1, 2).astype(np.float32)
    pattern = (board.cols, board.rows)
    ok, corners = cv2.findChessboardCorners(image, pattern, cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        ok, corners = cv2.findChessboardCornersSB(image, pattern, cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not ok:
            return None
    win = max(3, int(round(min(image.shape) / 48)))
    corners = cv2.cornerSubPix(image, corners.astype(np.float32), (win, win), (-1, -1), SUBPIX)
    return np.arange(len(corners)), corners


@dataclass(eq=False)
class View:
    """One image pair and what became of it; errors are RMS reprojection errors in px."""
    left: str
    right: str
    status: str = "used"         # used, rejected, no board (left/right/both), wrong size, unreadable
    error_left_px: float | None = None
    error_right_px: float | None = None
    object_points: np.ndarray | None = field(default=None, repr=False)
    corners_left: np.ndarray | None = field(default=None, repr=False)
    corners_right: np.ndarray | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        return {"left": self.left, "right": self.right, "status": self.status,
                "error_left_px": self.error_left_px, "error_right_px": self.error_right_px}


@dataclass
class CalibrationReport:
    """The chosen model, its errors and consistency, and every view's fate."""
    model: str
    rms_px: float
    epipolar_rms_px: float
    square_spread: float
    square_size: float           # triangulated, calibration unit; compare with board_square
    board_square: float
    baseline: float
    image_size: tuple[int, int]
    views: list[View]
    models_tried: dict
    warnings: list[str]

    def to_dict(self) -> dict:
        counts = {}
        for v in self.views:
            counts[v.status] = counts.get(v.status, 0) + 1
        return {"model": self.model, "rms_px": self.rms_px, "epipolar_rms_px": self.epipolar_rms_px,
                "square_spread": self.square_spread, "square_size": self.square_size,
                "board_square": self.board_square, "baseline": self.baseline, "image_size": list(self.image_size),
                "counts": counts, "rejected": [v.left for v in self.views if v.status == "rejected"],
                "models_tried": self.models_tried, "warnings": self.warnings,
                "views": [v.to_dict() for v in self.views]}


def pair_files(left_glob: str, right_glob: str) -> list[tuple[str, str]]:
    """Left and right image paths, paired in sorted order; the counts must agree."""
    lefts, rights = sorted(glob.glob(left_glob)), sorted(glob.glob(right_glob))
    if not lefts:
        raise CalibrateError(f"{left_glob}: no image matches")
    if len(lefts) != len(rights):
        raise CalibrateError(f"{left_glob} matches {len(lefts)} images but {right_glob} matches {len(rights)}")
    return list(zip(lefts, rights))


def detect_views(files: list[tuple[str, str]], board: Board) -> tuple[list[View], tuple[int, int], list[str]]:
    """A View per pair with the corners both images share, the image size (of the first readable
    image) and warnings for pairs left out (unreadable, wrong size, no board)."""
    views, size, warnings = [], None, []
    for lf, rf in files:
        view = View(lf, rf)
        views.append(view)
        imgs = [cv2.imread(f, cv2.IMREAD_GRAYSCALE) for f in (lf, rf)]
        if any(i is None for i in imgs):
            view.status = "unreadable"
            warnings.append(f"{lf if imgs[0] is None else rf}: not a readable image, pair skipped")
            continue
        size = size or imgs[0].shape[::-1]
        if any(i.shape[::-1] != size for i in imgs):
            view.status = "wrong size"
            warnings.append(f"{lf}, {rf}: {imgs[0].shape[1]}x{imgs[0].shape[0]} and {imgs[1].shape[1]}x"
                            f"{imgs[1].shape[0]} px, not {size[0]}x{size[1]} like the first pair: skipped")
            continue
        found = [find_corners(i, board) for i in imgs]
        if found[0] is None or found[1] is None:
            view.status = "no board " + ("both" if found[0] is None and found[1] is None
                                         else "left" if found[0] is None else "right")
            warnings.append(f"{lf}: board not found ({view.status[9:]}), pair skipped")
            continue
        (ids_l, c_l), (ids_r, c_r) = found
        if not board.charuco:
            c_r = _same_order(c_l, c_r)
        common, il, ir = np.intersect1d(ids_l, ids_r, return_indices=True)
        if len(common) < 6:
            view.status = "no board both"
            warnings.append(f"{lf}: fewer than 6 corners seen by both cameras, pair skipped")
            continue
        view.object_points = board.object_points[common]
        view.corners_left, view.corners_right = c_l[il], c_r[ir]
    return views, size, warnings


def _same_order(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """`right`'s checkerboard corners in the order of `left`'s: the detector may start a symmetric
    board from either end, which for a rig of near-parallel cameras shows as opposite first-to-last
    directions in the two images."""
    a, b = (c.reshape(-1, 2) for c in (left, right))
    return right[::-1].copy() if np.dot(a[-1] - a[0], b[-1] - b[0]) < 0 else right


def _fit(views: list[View], size, flags: int):
    """Per-camera then joint stereo calibration of `views` with model `flags`; per-view errors set."""
    obj = [v.object_points for v in views]
    a, b = [v.corners_left for v in views], [v.corners_right for v in views]
    _, K1, D1, _, _ = cv2.calibrateCamera(obj, a, size, None, None, flags=flags, criteria=SOLVE)
    _, K2, D2, _, _ = cv2.calibrateCamera(obj, b, size, None, None, flags=flags, criteria=SOLVE)
    rms, K1, D1, K2, D2, R, T, _, _, _, _, per_view = cv2.stereoCalibrateExtended(
        obj, a, b, K1, D1, K2, D2, size, np.eye(3), np.zeros((3, 1)),
        flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS, criteria=SOLVE)
    for v, (el, er) in zip(views, per_view.reshape(-1, 2)):
        v.error_left_px, v.error_right_px = float(el), float(er)
    return float(rms), StereoCalibration(tuple(size), K1, D1.ravel(), K2, D2.ravel(), R, T.ravel())


def rectified_consistency(calib: StereoCalibration, views: list[View], cols: int,
                          full: int | None = None) -> tuple[float, float, float]:
    """Epipolar RMS (px) of the views' corners after rectification (alpha 0), the median spread
    (std / mean) of the triangulated corner spacings along rows and columns of the board, and their
    median mean (the square size as triangulated, in the calibration's unit: a wrong |T| shows here).
    Squares are measured on views holding the `full` board's corners (any whole rows of `cols` if None)."""
    rect = calib.rectify(alpha=0.0)
    dy, spread, square = [], [], []
    for v in views:
        ua = cv2.undistortPoints(v.corners_left, rect.K1, rect.D1, R=rect.R1, P=rect.P1).reshape(-1, 2)
        ub = cv2.undistortPoints(v.corners_right, rect.K2, rect.D2, R=rect.R2, P=rect.P2).reshape(-1, 2)
        dy.append(ua[:, 1] - ub[:, 1])
        X = cv2.triangulatePoints(rect.P1, rect.P2, ua.T, ub.T)
        X = (X[:3] / X[3]).T
        if (len(X) == full) if full else (len(X) % cols == 0 and len(X) >= 2 * cols):
            grid = X.reshape(-1, cols, 3)
            d = np.r_[np.linalg.norm(np.diff(grid, axis=1), axis=2).ravel(),
                      np.linalg.norm(np.diff(grid, axis=0), axis=2).ravel()]
            spread.append(d.std() / d.mean())
            square.append(d.mean())
    dy = np.concatenate(dy)
    if not spread:
        return float(np.sqrt((dy ** 2).mean())), float("nan"), float("nan")
    return float(np.sqrt((dy ** 2).mean())), float(np.median(spread)), float(np.median(square))


def _worst_outlier(views: list[View]) -> View | None:
    """The view with the largest worse-camera error if that is above the median of the others by
    REJECT_FACTOR robust sigmas and above REJECT_FLOOR_PX, else None."""
    err = np.array([max(v.error_left_px, v.error_right_px) for v in views])
    k = int(np.argmax(err))
    rest = np.delete(err, k)
    med = np.median(rest)
    sigma = 1.4826 * np.median(np.abs(rest - med)) + 1e-9
    return views[k] if err[k] > med + REJECT_FACTOR * sigma and err[k] > REJECT_FLOOR_PX else None


def _fit_with_rejection(views: list[View], size, flags: int):
    """`_fit`, then refits without the worst outlying view, one at a time, while one stands out and
    more than MIN_VIEWS remain (a bad view skews the others' errors); (rms, calib, used, rejected)."""
    used, rejected = list(views), []
    rms, calib = _fit(used, size, flags)
    while len(used) > MIN_VIEWS:
        bad = _worst_outlier(used)
        if bad is None:
            break
        rejected.append(bad)
        used = [v for v in used if v is not bad]
        rms, calib = _fit(used, size, flags)
    return rms, calib, used, rejected


def calibrate_stereo(files: list[tuple[str, str]], board: Board, medium: str = "water"):
    """Calibrate the rig from image pairs; returns (StereoCalibration, CalibrationReport).

    Each model of MODELS (the one without k3 only under FEW_VIEWS pairs) is fitted with view rejection;
    the one kept minimises epipolar RMS * (1 + square spread) on its used views. `medium` ("water" or
    "air") is recorded in the calibration."""
    views, size, warnings = detect_views(files, board)
    good = [v for v in views if v.status == "used"]
    if len(good) < MIN_VIEWS:
        raise CalibrateError(f"board {board.cols}x{board.rows} found in both images of only {len(good)} of "
                             f"{len(files)} pairs (first: {files[0][0]}); at least {MIN_VIEWS} are needed")
    models = MODELS if len(good) < FEW_VIEWS else {k: f for k, f in MODELS.items() if not f & cv2.CALIB_FIX_K3}
    cols = board.cols - 1 if board.charuco else board.cols
    results, tried = {}, {}
    for name, flags in models.items():
        try:
            rms, calib, used, rejected = _fit_with_rejection([replace(v) for v in good], size, flags)
        except cv2.error as exc:
            tried[name] = {"failed": str(exc).strip().splitlines()[-1][:200]}
            continue
        epi, spread, square = rectified_consistency(calib, used, cols, len(board.object_points))
        score = epi * (1.0 + spread)
        results[name] = (score, rms, calib, used, rejected, epi, spread, square)
        tried[name] = {"rms_px": rms, "epipolar_rms_px": epi, "square_spread": spread, "square_size": square,
                       "views_used": len(used), "score": score}
    if not results:
        raise CalibrateError(f"OpenCV could not calibrate from {len(good)} pairs: {tried}")
    name = min(results, key=lambda k: results[k][0])
    _, rms, calib, used, rejected, epi, spread, square = results[name]
    by_pair = {v.left: v for v in used + rejected}
    for i, v in enumerate(views):
        if v.left in by_pair:
            views[i] = by_pair[v.left]
            views[i].status = "used" if by_pair[v.left] in used else "rejected"
    if rejected:
        warnings.append(f"{len(rejected)} view(s) rejected for their reprojection error: "
                        + ", ".join(Path(v.left).name for v in rejected))
    calib = replace(calib, source=f"visnav calibrate ({medium})", medium=medium).rectify(alpha=0.0)
    report = CalibrationReport(name, rms, epi, spread, square, board.square, calib.baseline, tuple(size), views,
                               tried, warnings)
    return calib, report


def medium_warning(calib: StereoCalibration, underwater: bool = True) -> str | None:
    """A warning when a calibration recorded as made in air is used on an underwater dive (a calibration
    that does not record its medium, like most files from other tools, is taken as it is)."""
    if not underwater or calib.medium != "air":
        return None
    return (f"{calib.source}: calibration made in air used under water: refraction at a flat port multiplies "
            "the focal length by about 1.33 and changes the distortion; calibrate under water")
