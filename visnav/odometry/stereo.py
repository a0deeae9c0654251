"""Stereo visual odometry between consecutive rectified pairs.

Per pair: features are detected once in the left image and matched along the
rectified rows of the right image (sub-pixel), giving 3D points in the left camera
frame. Between consecutive pairs the features are associated (SIFT descriptors, or
Lucas-Kanade tracking for Harris points); RANSAC on minimal Arun SVD solutions of the
3D-3D matches picks the inliers, scored by stereo reprojection error in both pairs so
that far points with poor depth are judged where they are accurate (in the image);
minimal samples are drawn from near points only. The motion is then refined by a
two-frame bundle adjustment on all inliers, far points included, which constrain the
rotation, with the pair's disparity offset estimated alongside where the scene spans
depths and carried from pair to pair (`refine.py`).
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field as dc_field, replace

import numpy as np

from recon.correlation import WindowStats
from stereo_rig.core.config import field
from visnav.odometry.camera import StereoCamera
from visnav.odometry.features import Detector, FeatureConfig, Features, match_descriptors, track_points
from visnav.odometry.quality import quality_score
from visnav.odometry.refine import OffsetPrior, StereoObservations, refine_motion
from visnav.odometry.rigid import RigidError, ransac_rigid
from visnav.odometry.stereo_match import StereoMatchConfig, match_rows
from visnav.odometry.window import SlidingWindow, WindowConfig


FULL_SIZE_SIFT = dict(sift_max_width_px=1 << 16, sift_contrast=0.04, max_features=1500)   # for retries


@dataclass(frozen=True)
class MotionConfig:
    """Motion estimation settings."""
    ransac_iterations: int = field(300, lambda v: v >= 10, "at least 10")
    ransac_threshold_px: float = field(2.0, lambda v: v > 0, "positive px")
    sample_depth_baselines: float = field(40.0, lambda v: v > 0, "positive: samples use points nearer than this many baselines")
    max_depth_baselines: float = field(400.0, lambda v: v > 0, "positive: points farther are ignored")
    huber_px: float = field(1.0, lambda v: v > 0, "positive px")
    min_inliers: int = field(20, lambda v: v >= 4, "at least 4")
    good_inliers: int = field(150, lambda v: v >= 1, "inlier count at which the quality score saturates")
    quality_residual_px: float = field(1.0, lambda v: v > 0,
                                       "positive px: reprojection RMS above which the quality falls")
    # Variance inflation for what the per-match error model leaves out (correlated matching errors,
    # calibration): without it, errors on simulated dives were 1.6-2.1 sigma RMS.
    covariance_scale: float = field(4.0, lambda v: v >= 1, "at least 1")
    # A motion that fails or has few inliers with SIFT on shrunk images is measured again with SIFT on the
    # full-size images (more, finer points: large motions between frames), at about three times the cost of
    # that pair; the one with more inliers is kept.
    retry_full_size: bool = True
    retry_below_inliers: int = field(60, lambda v: v >= 0, "non-negative inlier count")
    # The disparity offset of the pair (refine.py: a relative yaw error of the cameras that rectification
    # cannot see) is estimated with every motion, from a prior of 0 +- disparity_offset_sigma_px, each pair
    # adding its information (divided by covariance_scale); older pairs fade over about
    # disparity_offset_memory_pairs pairs, so a slow change (temperature) is followed.
    estimate_disparity_offset: bool = True
    disparity_offset_sigma_px: float = field(0.5, lambda v: v > 0, "positive px")
    disparity_offset_memory_pairs: float = field(100.0, lambda v: v >= 1, "at least 1 pair")
    # only pairs whose disparities spread (std / mean) at least this much say anything of the offset: in a
    # scene at one depth (a flat seabed below) an offset and a scale change look the same
    disparity_offset_min_spread: float = field(0.3, lambda v: v >= 0, "non-negative (std / mean of disparity)")


@dataclass(frozen=True)
class StereoOdometryConfig:
    """Settings of the stereo odometry: features, row matching, motion estimation."""
    features: FeatureConfig = dc_field(default_factory=FeatureConfig)
    stereo: StereoMatchConfig = dc_field(default_factory=StereoMatchConfig)
    motion: MotionConfig = dc_field(default_factory=MotionConfig)
    window: WindowConfig = dc_field(default_factory=WindowConfig)


@dataclass(frozen=True)
class StereoFrame:
    """One processed pair: left image, its features, disparities (px, NaN unmatched), 3D points (m) and the
    right image (kept for a retry with full-size SIFT)."""
    left: np.ndarray
    features: Features
    disparity: np.ndarray
    points: np.ndarray
    right: np.ndarray | None = None


@dataclass(frozen=True)
class Motion:
    """Estimated motion between two frames. T_p_c maps points of the later frame into the earlier one
    (so it is the later camera's pose in the earlier camera's frame); covariance: 6x6 of the left
    perturbation xi = (translation m, rotation vector rad) in the earlier frame; inliers: match count used;
    matches: candidates; rms_px: inlier reprojection RMS; valid: usable; score: quality in [0, 1];
    observed: which of (vx, vy, vz, wx, wy, wz) the method measures (the others are NaN in the velocities);
    disparity_offset: the stereo pair's disparity offset estimate updated by this motion (None: not estimated
    here: estimation off, or too little spread of depth); inlier_pairs: (K, 2) indices of the inlier matches
    into the earlier and later frame's features (None: they refer to other frames, as after a retry)."""
    T_p_c: np.ndarray
    covariance: np.ndarray
    inliers: int
    matches: int
    rms_px: float
    valid: bool
    score: float
    reason: str = ""
    observed: tuple[bool, ...] = (True,) * 6
    disparity_offset: OffsetPrior | None = None
    inlier_pairs: np.ndarray | None = None


def invalid_motion(matches: int, inliers: int, reason: str) -> Motion:
    """A motion that could not be estimated (identity placeholder, infinite covariance, score 0)."""
    return Motion(np.eye(4), np.full((6, 6), np.inf), inliers, matches, float("nan"), False, 0.0, reason)


class StereoOdometry:
    """Frame-to-frame stereo motion estimator: `frame(left, right)` prepares a pair, `motion(prev, curr)`
    gives the Motion between two prepared pairs."""

    def __init__(self, camera: StereoCamera, cfg: StereoOdometryConfig = StereoOdometryConfig()):
        self.camera, self.cfg = camera, cfg
        self.detector = Detector(cfg.features)
        full = cfg.features.detector == "sift" and cfg.motion.retry_full_size
        self._full_size = Detector(replace(cfg.features, **FULL_SIZE_SIFT)) if full else None
        self._pool = ThreadPoolExecutor(max_workers=1)
        m = cfg.motion
        self.offset = OffsetPrior(0.0, m.disparity_offset_sigma_px ** -2) if m.estimate_disparity_offset else None
        self.window = SlidingWindow(camera, cfg.window) if cfg.window.enabled else None

    def frame(self, left: np.ndarray, right: np.ndarray, detector: Detector | None = None) -> StereoFrame:
        """Detect features in the left image (while the window statistics of both images are computed in a
        second thread), match them along the rows of the right image and describe the matched ones."""
        r = self.cfg.stereo.radius_px
        stats = self._pool.submit(lambda: (WindowStats.of(left, r), WindowStats.of(right, r)))
        xy, features_of = (detector or self.detector).detect(left)
        disp = match_rows(left, right, xy, self.cfg.stereo, stats.result())
        keep = np.flatnonzero(self._usable(disp))
        return replace(self._stereo_frame(left, features_of(keep), disp[keep]), right=right)

    def _usable(self, disp: np.ndarray) -> np.ndarray:
        """Mask of matched disparities nearer than max_depth_baselines."""
        return np.isfinite(disp) & (disp > self.camera.fx / self.cfg.motion.max_depth_baselines)

    def _stereo_frame(self, left, feats: Features, disp: np.ndarray) -> StereoFrame:
        keep = self._usable(disp)
        feats, disp = feats.subset(keep), disp[keep]
        return StereoFrame(left, feats, disp, self.camera.triangulate(feats.xy, disp))

    def associate(self, prev: StereoFrame, curr: StereoFrame, right: np.ndarray | None = None):
        """Index pairs (i_prev, i_curr) of matched features; in Harris mode, `curr` is replaced by the
        tracked points (their stereo match needs the `right` image), returned as the third value."""
        if prev.features.descriptors is not None:
            ip, ic = match_descriptors(prev.features.descriptors, curr.features.descriptors, self.cfg.features.ratio)
            return ip, ic, curr
        if right is None:
            raise ValueError("Harris features are tracked into the current frame: motion() needs its right image")
        xy, ok = track_points(prev.left, curr.left, prev.features.xy, self.cfg.features)
        ip = np.flatnonzero(ok)
        disp = match_rows(curr.left, right, xy[ip], self.cfg.stereo)
        tracked = self._stereo_frame(curr.left, Features(xy[ip].astype(np.float32), None), disp)
        good = np.flatnonzero(self._usable(disp))
        return ip[good], np.arange(len(good)), tracked

    def motion(self, prev: StereoFrame, curr: StereoFrame, right: np.ndarray | None = None) -> Motion:
        """The Motion from `prev` to `curr` (`right`: curr's right image, needed in Harris mode); when it fails
        on shrunk images, measured again with full-size SIFT (see MotionConfig.retry_full_size). Updates the
        disparity offset estimate (`offset`) with what the kept motion says; with the sliding window on,
        the motion is the window's (see window.py)."""
        m = self._measure(prev, curr, right)
        weak = not m.valid or m.inliers < self.cfg.motion.retry_below_inliers
        shrunk = prev.left.shape[1] > self.cfg.features.sift_max_width_px
        if weak and self._full_size is not None and shrunk and prev.right is not None and curr.right is not None:
            again = self._measure(self.frame(prev.left, prev.right, self._full_size),
                                  self.frame(curr.left, curr.right, self._full_size), right)
            m = again if again.valid and (not m.valid or again.inliers > m.inliers) else m
            m = replace(m, inlier_pairs=None) if m is again else m
        if m.valid and m.disparity_offset is not None:
            self.offset = m.disparity_offset
        if self.window is not None and not m.valid:
            self.window.reset()
        elif self.window is not None:
            held = self.offset.value_px if self.offset else 0.0
            m = replace(m, T_p_c=self.window.update(prev, curr, m.T_p_c, m.inlier_pairs, held))
        return m

    def _offset_update(self, posterior: OffsetPrior) -> OffsetPrior:
        """The next pair's prior: this pair's information discounted by covariance_scale (the per-match
        model's optimism), all of it faded by the memory."""
        cfg, prior = self.cfg.motion, self.offset
        gained = max(0.0, posterior.information - prior.information) / cfg.covariance_scale
        fade = 1.0 - 1.0 / cfg.disparity_offset_memory_pairs
        info = prior.information + gained
        value = (prior.information * prior.value_px + gained * posterior.value_px) / info
        return OffsetPrior(value, info * fade)

    def _measure(self, prev: StereoFrame, curr: StereoFrame, right: np.ndarray | None) -> Motion:
        ip, ic, assoc = self.associate(prev, curr, right)
        same, curr = assoc is curr, assoc            # Harris mode: the tracked points are another frame
        cfg, cam = self.cfg.motion, self.camera
        n = len(ip)
        if n < cfg.min_inliers:
            return invalid_motion(n, 0, f"{n} matches (fewer than {cfg.min_inliers})")
        obs = StereoObservations(curr.features.xy[ic].astype(np.float64), curr.disparity[ic],
                                 prev.features.xy[ip].astype(np.float64), prev.disparity[ip])
        held = self.offset.value_px if self.offset else 0.0
        X_c, m_c, X_p, m_p = obs.points(cam, held)

        def residual(R, t):       # R (K,3,3), t (K,3): T_p_c hypotheses; both reprojection directions
            fwd = cam.project(np.einsum("kij,nj->kni", R, X_c) + t[:, None, :]) - m_p
            bwd = cam.project(np.einsum("kji,knj->kni", R, X_p[None] - t[:, None, :])) - m_c
            return np.maximum(np.abs(fwd).max(axis=-1), np.abs(bwd).max(axis=-1))

        near = np.maximum(X_p[:, 2], X_c[:, 2]) < cfg.sample_depth_baselines * cam.baseline_m
        try:
            R, t, inl = ransac_rigid(X_c, X_p, residual, cfg.ransac_threshold_px, cfg.ransac_iterations,
                                     sample_mask=near if near.sum() >= 3 else None)
        except RigidError as exc:
            return invalid_motion(n, 0, str(exc))
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        sel = np.flatnonzero(inl)
        inliers = obs.subset(sel)
        spread = inliers.disparity_spread() >= cfg.disparity_offset_min_spread
        offset = self.offset if self.offset and spread else held       # estimated, or held
        fit = refine_motion(T, cam, inliers, cfg.huber_px, offset)
        # re-select inliers with the refined motion (and offset) and refine once more on them
        if fit.offset is not None:
            X_c, m_c, X_p, m_p = obs.points(cam, fit.offset.value_px)
        R, t = fit.T_p_c[None, :3, :3], fit.T_p_c[None, :3, 3]
        sel = np.flatnonzero(residual(R, t)[0] < cfg.ransac_threshold_px)
        if len(sel) < cfg.min_inliers:
            return invalid_motion(n, len(sel), f"{len(sel)} inliers (fewer than {cfg.min_inliers})")
        fit = refine_motion(fit.T_p_c, cam, obs.subset(sel), cfg.huber_px, offset)
        T, cov, err = fit.T_p_c, fit.covariance, fit.error_px
        rms = float(np.sqrt(np.mean(err ** 2)))
        score = quality_score(len(sel), n, prev.features.xy[ip[sel]], prev.left.shape, rms, cfg.good_inliers,
                              cfg.quality_residual_px, int(np.count_nonzero(near[sel])))
        return Motion(T, cov * cfg.covariance_scale, len(sel), n, rms, bool(np.all(np.isfinite(cov))), float(score),
                      disparity_offset=self._offset_update(fit.offset) if fit.offset else None,
                      inlier_pairs=np.stack([ip[sel], ic[sel]], axis=1) if same else None)


def fast_config(equalize: bool = False) -> StereoOdometryConfig:
    """About three quarters of the default's CPU time on KITTI: SIFT on images shrunk to at most 613 px wide
    (half of KITTI's width: as SIFT without its initial doubling) with a lower contrast threshold to keep the
    point count up; fewer matches than the default."""
    return StereoOdometryConfig(features=FeatureConfig(sift_max_width_px=613, sift_contrast=0.01,
                                                       equalize=equalize))


def open_sequence(path, fmt: str):
    """The StereoSequence of a KITTI folder (`fmt` 'kitti') or a dive folder ('dive')."""
    from visnav.odometry.sequences import read_dive_stereo, read_kitti
    return read_kitti(path) if fmt == "kitti" else read_dive_stereo(path)


def odometry_config(fmt: str, detector: str = "sift", fast: bool = False, window: bool = False) -> StereoOdometryConfig:
    """The settings for a KITTI ('kitti') or dive ('dive': images contrast-equalised before detection)
    sequence; `fast`: see fast_config (SIFT only); `window`: the sliding-window bundle adjustment (window.py)."""
    underwater = fmt == "dive"
    cfg = (fast_config(underwater) if fast and detector == "sift"
           else StereoOdometryConfig(features=FeatureConfig(detector=detector, equalize=underwater)))
    return replace(cfg, window=WindowConfig(enabled=True)) if window else cfg


def open_stereo(path, fmt: str, detector: str = "sift", fast: bool = False, window: bool = False):
    """(frame count, frame times s, prepare(i), measure(prev, curr)) for `pipeline.run_odometry`, with the
    settings of `odometry_config`."""
    seq = open_sequence(path, fmt)
    vo = StereoOdometry(seq.camera, odometry_config(fmt, detector, fast, window))

    def prepare(i):
        left, right = seq.load(i)
        return vo.frame(left, right), right

    def measure(prev, curr):
        return vo.motion(prev[0], curr[0], curr[1])
    return len(seq), seq.t_s, prepare, measure
