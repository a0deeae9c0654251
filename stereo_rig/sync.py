"""Time offset between the two cameras of a rig, measured from image content.

Offsets are `offset_s = t_right - t_left` for frames of the same index (positive: the right camera
captured later), so right frame j shows the scene at left time (j + offset_frames) / fps.

From two videos (`estimate_offset`): each video gives per-frame signals that do not depend on
which camera saw them, because both ride the same rig -- the global image motion between
consecutive frames (phase correlation refined by ECC, px) and the change of mean brightness.
Their cross-correlation over integer lags gives candidate lags; each is refined to a fraction of a
frame by least squares on the summed signals (image position, brightness) against a cubic
spline of the left's, with a gain and a drift per signal; the best fit wins (ties: the smallest
offset), a block jackknife gives the uncertainty. `stereo_residuals` checks the result on the
rig's geometry: corners matched between the two videos at a tested offset (right positions
interpolated between frames) fit one epipolar geometry best at the true offset while the rig moves.

From images of a fast-changing target (`flash_offset`, `moving_target_offset`) the offset is
read per pair. `sync_acceptance` applies the rule of Avanthey et al. (OCOSS 2013): the largest
image shift that can happen during the synchronisation error must stay under one pixel.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.interpolate import CubicSpline
from scipy.optimize import minimize_scalar

from stereo_rig.core.config import positive
from stereo_rig.core.errors import VisnavError

MAX_WIDTH_PX = 640              # videos are analysed at most this wide (motion signals are sub-pixel anyway)
CANDIDATES = 12                 # integer lags refined: the best-correlating local maxima ...
CANDIDATE_SHARE = 0.8           # ... reaching this share of the best correlation
TIE_COST = 3.0                  # refined fits within this factor of the best are ties: smallest offset wins
RIVAL_FACTOR = 3.0              # full confidence needs every other lag to fit this many times worse
TOLERANCE_S = 1e-3              # the confidence is the probability of an error under this
ECC_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-5)
SIGMA_FLOOR_FRAMES = 0.005      # model and interpolation bias seen in simulation, beyond the jackknife's reach
FLASH_FLOOR = 0.005             # a flash time is read to no better than this share of the exposure
STILL = 1e-3                    # px or grey levels per frame: signals varying less than this are flat
JACKKNIFE_BLOCKS = 8            # stretches of time left out in turn to get the uncertainty


class SyncError(VisnavError):
    """A video or image set from which no offset can be measured; the message names the file."""


@dataclass(frozen=True)
class VideoFrames:
    """Grey 8-bit frames of one video (downscaled to MAX_WIDTH_PX), its frame rate and size."""
    path: str
    frames: np.ndarray           # (N, h, w) uint8 (a minute at 640x360 is 0.4 GB)
    fps: float
    size: tuple[int, int]        # original (width, height) px


@dataclass(frozen=True)
class OffsetEstimate:
    """An offset (right minus left) with its 1-sigma uncertainty and a confidence in [0, 1]."""
    offset_s: float
    offset_frames: float
    uncertainty_s: float
    confidence: float
    integer_lag_frames: int
    correlation: float           # combined normalised cross-correlation of the signals at that lag
    rival_cost_ratio: float      # fit cost at the estimate / at the best other lag (0: none; near 1: ambiguous)
    fps: float
    frames_used: int

    def to_dict(self) -> dict:
        """JSON-ready dict; the four contract keys come first."""
        return asdict(self)


def read_video(path, max_frames: int | None = None, fps: float | None = None) -> VideoFrames:
    """The first `max_frames` frames (all if None) of the video at `path` (any format OpenCV reads), grey;
    `fps` overrides the file's frame rate."""
    path = str(path)
    if not Path(path).is_file():
        raise SyncError(f"{path}: no such video file")
    cap = cv2.VideoCapture(path)
    if not cap.isOpened():
        raise SyncError(f"{path}: OpenCV cannot open this video")
    file_fps = cap.get(cv2.CAP_PROP_FPS)
    frames, size = [], None
    while max_frames is None or len(frames) < max_frames:
        ok, img = cap.read()
        if not ok:
            break
        size = size or (img.shape[1], img.shape[0])
        frames.append(_grey(img))
    cap.release()
    if not frames:
        raise SyncError(f"{path}: the video holds no readable frame")
    rate = fps or file_fps
    if not rate or not math.isfinite(rate) or rate <= 0:
        raise SyncError(f"{path}: the video gives no frame rate; pass one (--fps)")
    return VideoFrames(path, np.stack(frames), float(rate), size)


def _grey(img: np.ndarray) -> np.ndarray:
    """Grey 8-bit copy of `img`, halved until at most MAX_WIDTH_PX wide."""
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    while g.shape[1] > MAX_WIDTH_PX:
        g = cv2.pyrDown(g)
    return g if g.dtype == np.uint8 else cv2.normalize(g, None, 0, 255, cv2.NORM_MINMAX, cv2.CV_8U)


def motion_signals(frames: np.ndarray) -> np.ndarray:
    """(N-1, 3) per-frame signals: image motion dx, dy (px) from frame i-1 to i and the change of mean
    brightness; row i-1 belongs to the interval between frames i-1 and i. The motion is found by phase
    correlation, then refined by ECC (cv2.findTransformECC, translation), several times more precise."""
    window = cv2.createHanningWindow(frames.shape[1:][::-1], cv2.CV_32F)
    out = np.empty((len(frames) - 1, 3))
    prev = frames[0].astype(np.float32)
    for i in range(1, len(frames)):
        cur = frames[i].astype(np.float32)
        (dx, dy), _ = cv2.phaseCorrelate(prev, cur, window)
        out[i - 1] = (*_ecc_shift(prev, cur, dx, dy), cur.mean() - prev.mean())
        prev = cur
    return out


def _ecc_shift(a: np.ndarray, b: np.ndarray, dx: float, dy: float) -> tuple[float, float]:
    """Translation of `b` against `a` refined by ECC from (dx, dy); (dx, dy) when ECC does not converge."""
    warp = np.float32([[1, 0, dx], [0, 1, dy]])
    try:
        _, warp = cv2.findTransformECC(a, b, warp, cv2.MOTION_TRANSLATION, ECC_CRITERIA, None, 5)
    except cv2.error:
        return dx, dy
    return float(warp[0, 2]), float(warp[1, 2])


def _noise_weights(left: np.ndarray, right: np.ndarray, lag: int) -> np.ndarray:
    """Per-column weights 1 / noise of right[j] against a gain times left[j + lag], zero for columns the
    two videos do not share (correlation under 0.5, e.g. brightness noise under a steady light)."""
    j = np.arange(max(0, -lag), min(len(right), len(left) - lag))
    weights = np.zeros(left.shape[1])
    for c in range(left.shape[1]):
        a, b = left[j + lag, c] - left[j + lag, c].mean(), right[j, c] - right[j, c].mean()
        if a.std() == 0 or b.std() == 0 or np.corrcoef(a, b)[0, 1] < 0.5:
            continue
        gain = (a @ b) / (a @ a)
        weights[c] = 1.0 / max(np.std(b - gain * a), 1e-9)
    return weights


def lag_correlation(left: np.ndarray, right: np.ndarray, max_lag: int) -> np.ndarray:
    """Combined correlation of right[j] with left[j + k] for k = -max_lag..max_lag (NaN: too little
    overlap). Each column's normalised correlation curve counts with its signal-to-noise ratio
    rho / (1 - rho), rho its own peak, so a noisy signal cannot outvote a clean one."""
    n = min(len(left), len(right))
    curves = np.full((2 * max_lag + 1, left.shape[1]), np.nan)
    for idx, k in enumerate(range(-max_lag, max_lag + 1)):
        j = np.arange(max(0, -k), min(len(right), len(left) - k))
        if len(j) < 8 or len(j) < n // 4:
            continue
        a, b = left[j + k], right[j]
        a, b = a - a.mean(0), b - b.mean(0)
        denom = np.sqrt((a * a).sum(0) * (b * b).sum(0))
        curves[idx] = np.where(denom > 0, (a * b).sum(0) / np.maximum(denom, 1e-300), np.nan)
    if np.all(np.isnan(curves)):
        raise SyncError("the videos are too short for the lag range searched")
    rho = np.clip(np.nan_to_num(np.nanmax(curves, axis=0), nan=0.0), 0.0, 1.0 - 1e-6)
    snr = np.where(rho >= 0.5, rho / (1.0 - rho), 0.0)
    if not snr.any():
        raise SyncError("no motion nor brightness signal is shared by the two videos")
    corr = np.nansum(curves * snr, axis=1) / snr.sum()
    corr[np.all(np.isnan(curves), axis=1)] = np.nan
    return corr


def candidate_lags(corr: np.ndarray, count: int = CANDIDATES) -> list[int]:
    """Lags (frames) of the `count` highest local maxima of `corr` (index 0 = lag -max_lag) reaching
    CANDIDATE_SHARE of the best: a half-frame offset of fast motion can correlate best at a whole period."""
    c = np.nan_to_num(corr, nan=-np.inf)
    peaks = [i for i in range(len(c)) if np.isfinite(c[i]) and c[i] >= CANDIDATE_SHARE * c.max()
             and (i == 0 or c[i - 1] <= c[i]) and (i == len(c) - 1 or c[i + 1] <= c[i])]
    max_lag = (len(c) - 1) // 2
    return [i - max_lag for i in sorted(peaks, key=lambda i: -c[i])[:count]]


class LevelFit:
    """Fits right[j] = g L(j + d) + a + b j per column, L the cubic interpolation of the level signals
    `left` (positions, brightness): gain g and linear drift a + b j absorb focal, exposure and
    integration differences; columns count with `weights` (1 / noise)."""

    def __init__(self, left: np.ndarray, right: np.ndarray, weights: np.ndarray, blocks: int = JACKKNIFE_BLOCKS):
        self.n_left, self.right, self.weights = len(left), right, weights
        self.spline = CubicSpline(np.arange(len(left), dtype=float), left, axis=0)
        self.jj = np.arange(len(right), dtype=float)
        self.cols = np.flatnonzero(weights > 0)
        self.blocks = blocks
        self.block_of = np.minimum((self.jj * blocks / len(self.jj)).astype(int), blocks - 1)

    def usable(self, d: float) -> np.ndarray:
        """Right indices whose shifted time lies inside the left signal."""
        return (self.jj + d >= 1) & (self.jj + d <= self.n_left - 2)

    def cost(self, d: float, skip: int = -1, per_frame: bool = False) -> float:
        """Mean weighted squared residual at lag `d`, leaving out time block `skip`. `per_frame`: of the
        residual's frame-to-frame changes, which, unlike the integrated levels' drift, do not grow with
        the length of the overlap, so lags with different overlaps compare fairly."""
        j = self.jj[self.usable(d) & (self.block_of != skip)]
        model, total = self.spline(j + d), 0.0
        for c in self.cols:
            A = np.column_stack([model[:, c], np.ones_like(j), j])
            y = self.right[j.astype(int), c]
            coef, *_ = np.linalg.lstsq(A, y, rcond=None)
            r = (y - A @ coef) * self.weights[c]
            total += ((np.diff(r) if per_frame else r) ** 2).mean()
        return total

    def solve(self, lo: float, hi: float, skip: int = -1) -> tuple[float, float]:
        """(d, cost) minimising the cost over [lo, hi]."""
        r = minimize_scalar(self.cost, bounds=(lo, hi), args=(skip,), method="bounded", options={"xatol": 1e-5})
        return float(r.x), float(r.fun)

    def jackknife_sigma(self, d: float) -> float:
        """1-sigma of d by leaving out each time block in turn (the residuals are far from independent)."""
        partial = np.array([self.solve(d - 0.5, d + 0.5, k)[0] for k in range(self.blocks)])
        return math.sqrt((self.blocks - 1) / self.blocks * ((partial - partial.mean()) ** 2).sum())


def estimate_offset(left: VideoFrames, right: VideoFrames, max_lag_s: float = 2.0,
                    tolerance_s: float = TOLERANCE_S) -> OffsetEstimate:
    """Offset of `right` against `left` from their motion and brightness signals (see module doc): the
    best-correlating integer lags are each refined; the best fit wins, ties going to the smallest offset."""
    if len(left.frames) < 10 or len(right.frames) < 10:
        raise SyncError(f"{left.path}, {right.path}: at least 10 frames are needed in each video")
    if abs(left.fps - right.fps) > 1e-3 * left.fps:
        raise SyncError(f"{right.path}: frame rate {right.fps:g} differs from {left.path}'s {left.fps:g}")
    ml, mr = motion_signals(left.frames), motion_signals(right.frames)
    if max(ml.std(0).max(), mr.std(0).max()) < STILL:
        raise SyncError(f"{left.path}, {right.path}: the videos show neither motion nor brightness change: "
                        "nothing to synchronise on (move the rig, or switch a light on while recording)")
    max_lag = max(1, min(int(round(max_lag_s * left.fps)), min(len(ml), len(mr)) // 2))
    corr = lag_correlation(ml, mr, max_lag)
    lags = candidate_lags(corr)
    weights = _noise_weights(ml, mr, lags[0])
    if not weights.any():
        raise SyncError(f"{left.path}, {right.path}: no motion nor brightness signal is shared by the two videos")
    fit = LevelFit(*(np.vstack([np.zeros(3), np.cumsum(m, 0)]) for m in (ml, mr)), weights)
    fits = [(d, fit.cost(d, per_frame=True)) for d, _ in (fit.solve(k - 1.5, k + 1.5) for k in lags)]
    low = min(c for _, c in fits)
    d, cost = min((f for f in fits if f[1] <= TIE_COST * low), key=lambda f: abs(f[0]))
    rival = min((c for dd, c in fits if abs(dd - d) > 1.5), default=math.inf)
    sigma = max(fit.jackknife_sigma(d), SIGMA_FLOOR_FRAMES)
    lag = int(round(d))
    best = float(corr[lag + max_lag]) if abs(lag) <= max_lag else math.nan
    fps = left.fps
    conf = _confidence(sigma / fps, best, cost / rival if rival > 0 else 1.0, tolerance_s)
    return OffsetEstimate(d / fps, d, sigma / fps, conf, lag, best, float(cost / rival) if math.isfinite(rival) else 0.0,
                          fps, int(fit.usable(d).sum()))


def _confidence(sigma_s: float, best_corr: float, rival_ratio: float, tolerance_s: float) -> float:
    """P(|error| < tolerance) under the jackknife's Gaussian error, scaled by the correlation and down
    to 0 as another lag fits nearly as well (`rival_ratio` = best cost / rival's cost -> 1: periodic motion)."""
    p = math.erf(tolerance_s / (math.sqrt(2.0) * max(sigma_s, 1e-12)))
    distinct = float(np.clip((1.0 - rival_ratio) / (1.0 - 1.0 / RIVAL_FACTOR), 0.0, 1.0))
    return float(np.clip(p * max(np.nan_to_num(best_corr), 0.0) * distinct, 0.0, 1.0))


def estimate_video_offset(left_path, right_path, max_lag_s: float = 2.0, fps: float | None = None,
                          max_frames: int | None = None) -> OffsetEstimate:
    """`estimate_offset` of two video files."""
    return estimate_offset(read_video(left_path, max_frames, fps), read_video(right_path, max_frames, fps), max_lag_s)


# --- the stereo-geometry check ------------------------------------------------------------------

@dataclass(frozen=True)
class GeometryCheck:
    """Epipolar residual (px, RMS) of corners matched across the two videos, against the offset tested."""
    offsets_frames: list
    residuals_px: list
    best_offset_frames: float
    consistent: bool             # the residual is smallest within CONSISTENT_FRAMES of the estimate
    matches: int

    def to_dict(self) -> dict:
        return asdict(self)


def _track(src: np.ndarray, dst: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pyramidal Lucas-Kanade from `src` to `dst` with a forward-backward check; (points, ok mask)."""
    fwd, ok1, _ = cv2.calcOpticalFlowPyrLK(src, dst, pts, None, winSize=(21, 21), maxLevel=4)
    back, ok2, _ = cv2.calcOpticalFlowPyrLK(dst, src, fwd, None, winSize=(21, 21), maxLevel=4)
    ok = (ok1.ravel() == 1) & (ok2.ravel() == 1) & (np.linalg.norm(back - pts, axis=-1).ravel() < 0.3)
    return fwd.reshape(-1, 2), ok


def affine_epipolar_rms(x1: np.ndarray, x2: np.ndarray, iterations: int = 3) -> float:
    """RMS distance (px) of matches to the best affine epipolar geometry a x2 + b y2 + c x1 + d y1 + e = 0
    (one geometry for all, outliers beyond 3 robust sigmas dropped): right for a rig whose scene is far
    compared with its depth range, and needing no calibration."""
    rows = np.hstack([x2, x1])
    keep = np.ones(len(rows), bool)
    for _ in range(iterations):
        centre = rows[keep].mean(0)
        normal = np.linalg.svd(rows[keep] - centre, full_matrices=False)[2][-1]
        dist = (rows - centre) @ normal / max(np.linalg.norm(normal[:2]), 1e-9)
        sigma = 1.4826 * np.median(np.abs(dist[keep])) + 1e-6
        keep = np.abs(dist) < 3 * sigma
    return float(np.sqrt(np.mean(dist[keep] ** 2)))


CONSISTENT_FRAMES = 0.25


def stereo_residuals(left: VideoFrames, right: VideoFrames, offset_frames: float, span_frames: float = 1.0,
                     step_frames: float = 0.1, samples: int = 40, corners: int = 150) -> GeometryCheck:
    """Epipolar residuals of corners of `samples` left frames matched into the right video, with the right
    positions interpolated to the left frame's time for each offset tested around `offset_frames`."""
    taus = np.round(np.arange(offset_frames - span_frames, offset_frames + span_frames + 1e-9, step_frames), 6)
    n_r = len(right.frames)
    first = int(math.ceil(max(0.0, taus.max() + 1)))
    last = int(math.floor(min(len(left.frames) - 1, n_r - 2 + taus.min())))
    if last <= first:
        raise SyncError(f"{left.path}: the videos overlap too little at offset {offset_frames:.2f} frames")
    pooled = {t: ([], []) for t in taus}
    for i in np.unique(np.linspace(first, last, samples).astype(int)):
        pts = cv2.goodFeaturesToTrack(left.frames[i], corners, 0.01, 8)
        if pts is None:
            continue
        js = range(int(math.floor(i - taus.max())), int(math.floor(i - taus.min())) + 2)
        tracked = {j: _track(left.frames[i], right.frames[j], pts) for j in js if 0 <= j < n_r}
        for t in taus:
            j0, frac = int(math.floor(i - t)), (i - t) - math.floor(i - t)
            if j0 not in tracked or j0 + 1 not in tracked:
                continue
            (p0, ok0), (p1, ok1) = tracked[j0], tracked[j0 + 1]
            ok = ok0 & ok1
            pooled[t][0].append(pts.reshape(-1, 2)[ok])
            pooled[t][1].append(((1 - frac) * p0 + frac * p1)[ok])
    res = [affine_epipolar_rms(np.vstack(a), np.vstack(b)) if a and len(np.vstack(a)) >= 10 else math.nan
           for a, b in pooled.values()]
    if np.all(np.isnan(res)):
        raise SyncError(f"{left.path}, {right.path}: no corners could be matched between the two videos")
    best = _parabola_minimum(taus, np.asarray(res) ** 2)   # mean square: parabolic near the minimum
    n = min(len(np.vstack(a)) for a, _ in pooled.values() if a)
    return GeometryCheck(taus.tolist(), [float(r) for r in res], best,
                         abs(best - offset_frames) <= CONSISTENT_FRAMES, int(n))


def _parabola_minimum(x: np.ndarray, y: np.ndarray) -> float:
    """Where the parabola through the lowest sample of y(x) and its two neighbours has its minimum."""
    k = int(np.nanargmin(y))
    if 0 < k < len(y) - 1 and np.all(np.isfinite(y[k - 1:k + 2])):
        a, b, _ = np.polyfit(x[k - 1:k + 2], y[k - 1:k + 2], 2)
        if a > 0:
            return float(np.clip(-b / (2 * a), x[k - 1], x[k + 1]))
    return float(x[k])


# --- fast-changing targets -----------------------------------------------------------------------

@dataclass(frozen=True)
class TargetOffset:
    """An offset (right minus left, s) read from a target, with its 1-sigma uncertainty."""
    offset_s: float
    uncertainty_s: float


def flash_time_s(brightness: np.ndarray, fps: float, exposure_s: float) -> tuple[float, float]:
    """When a light switched on (s, in frame-index time i / fps) from the mean brightness of frames whose
    exposure spans [i / fps, i / fps + exposure_s]: the frame caught mid-step gives it to a fraction of the
    exposure; a step between frames only to the gap between exposures. Returns (time, 1-sigma)."""
    b = np.asarray(brightness, float)
    if len(b) < 3:
        raise SyncError("a flash needs at least 3 frames")
    k = int(np.argmax(np.diff(b))) + 1                      # first frame brighter than the one before
    low, high = np.median(b[:k]), np.median(b[k:])
    noise = 0.5 * (np.std(b[:max(k - 1, 1)]) + np.std(b[k + 1:])) if len(b) > k + 1 else np.std(b[:k])
    if high - low <= 5 * noise + 1e-9:
        raise SyncError("no flash: the brightness rises no more than its noise")
    period = 1.0 / fps
    exposure = min(exposure_s, period)
    sigma = exposure * max(noise / (high - low), FLASH_FLOOR)  # a brightness error is a timing error
    frac_k = np.clip((b[k] - low) / (high - low), 0.0, 1.0)
    if frac_k < 0.95 and exposure > 0:                       # frame k was caught mid-step
        return k * period + exposure * (1.0 - frac_k), sigma
    frac_prev = np.clip((b[k - 1] - low) / (high - low), 0.0, 1.0)
    if frac_prev > 0.05 and exposure > 0:                    # frame k-1 saw the start
        return (k - 1) * period + exposure * (1.0 - frac_prev), sigma
    gap = period - exposure                                  # the light came on between exposures
    return (k - 1) * period + exposure + gap / 2, max(gap / math.sqrt(12.0), sigma)


def flash_offset(brightness_left, brightness_right, fps: float, exposure_s: float) -> TargetOffset:
    """Offset of the right camera from a light switched on while both record at `fps` (see flash_time_s)."""
    t_l, s_l = flash_time_s(brightness_left, fps, exposure_s)
    t_r, s_r = flash_time_s(brightness_right, fps, exposure_s)
    return TargetOffset(t_l - t_r, math.hypot(s_l, s_r))


def target_centroid(image: np.ndarray) -> np.ndarray:
    """(x, y) px of the largest bright blob (Otsu threshold): a light or a bright marker."""
    g = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    g = cv2.GaussianBlur(cv2.normalize(g, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8), (5, 5), 0)
    _, mask = cv2.threshold(g, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask)
    if n < 2:
        raise SyncError("no bright target found in the image")
    return centroids[1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))]


def moving_target_offset(left: np.ndarray, right: np.ndarray, velocity_px_s, disparity_px=(0.0, 0.0),
                         locate_px: float = 0.1) -> TargetOffset:
    """Offset of one pair from a target moving at `velocity_px_s` (vx, vy) in both images: the right
    image sees it at x_left + disparity + velocity * offset. `locate_px` is the centroid's 1-sigma."""
    v = np.asarray(velocity_px_s, float)
    speed2 = float(v @ v)
    if speed2 <= 0:
        raise SyncError("the target's velocity must not be zero")
    shift = target_centroid(right) - target_centroid(left) - np.asarray(disparity_px, float)
    return TargetOffset(float(shift @ v) / speed2, math.sqrt(2.0) * locate_px / math.sqrt(speed2))


# --- the acceptance rule ------------------------------------------------------------------------------

@dataclass(frozen=True)
class SyncAcceptance:
    """The paper's rule: the largest image shift during the sync error stays under `max_shift_px`."""
    sync_error_s: float
    shift_px: float
    max_shift_px: float
    meets: bool
    max_speed_m_s: float         # the highest vehicle speed meeting the rule with this sync error
    gsd_mm: float

    def to_dict(self) -> dict:
        return asdict(self)


def sync_acceptance(sync_error_s: float, speed_m_s: float, distance_m: float, focal_px: float,
                    rotation_deg_s: float = 0.0, max_shift_px: float = 1.0) -> SyncAcceptance:
    """Worst image shift (px) during `sync_error_s` for a vehicle at `speed_m_s` over a scene `distance_m`
    away, seen by a camera of focal `focal_px`, plus the sweep of a turn at `rotation_deg_s`."""
    for name, value in (("distance_m", distance_m), ("focal_px", focal_px), ("max_shift_px", max_shift_px)):
        positive.check(value, name, SyncError)
    dt = abs(sync_error_s)
    gsd_mm = distance_m * 1000.0 / focal_px
    turn_px_s = math.radians(abs(rotation_deg_s)) * focal_px
    shift = dt * (abs(speed_m_s) * 1000.0 / gsd_mm + turn_px_s)
    room_px_s = max_shift_px / dt - turn_px_s if dt > 0 else math.inf
    return SyncAcceptance(dt, shift, max_shift_px, shift < max_shift_px, max(room_px_s, 0.0) * gsd_mm / 1000.0, gsd_mm)
