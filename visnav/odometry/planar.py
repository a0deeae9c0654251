"""Planar odometry with one downward-looking camera and the altitude (Ahmad et al., ROV motion from vision).

Near the seabed the camera (z axis down) sees a roughly flat floor at the altitude h.
Matched image points of consecutive frames, scaled to metres on that floor by h and
the intrinsics (x = (u - cx) h / fx, y = (v - cy) h / fy), form two 2D point sets;
their rigid motion by the 2D Arun SVD (inside RANSAC) is the camera's translation in
its x-y plane and its rotation about its optical axis (yaw for a level vehicle). The
change of altitude gives the motion along z; roll and pitch rates are not observed
(NaN). Altitude: the dive's DVL (`nav/dvl.jsonl`), shifted by the height difference
of the DVL and camera mounts.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereo_rig.core.config import field
from visnav.odometry.features import Detector, FeatureConfig, Features, match_descriptors, track_points
from visnav.odometry.quality import quality_score
from visnav.odometry.rigid import RigidError, ransac_rigid
from visnav.odometry.sequences import SequenceError
from visnav.odometry.stereo import Motion, invalid_motion


OBSERVED = (True, True, True, False, False, True)      # vx, vy, vz (altitude change), yaw rate


@dataclass(frozen=True)
class PlanarConfig:
    """Planar motion settings."""
    ransac_iterations: int = field(200, lambda v: v >= 10, "at least 10")
    ransac_threshold_px: float = field(4.0, lambda v: v > 0, "positive px (converted to metres on the floor)")
    min_inliers: int = field(15, lambda v: v >= 3, "at least 3")
    good_inliers: int = field(150, lambda v: v >= 1, "inlier count at which the quality score saturates")
    quality_residual_px: float = field(2.0, lambda v: v > 0, "positive px: fit RMS above which the quality falls")
    altitude_sigma_m: float = field(0.02, lambda v: v > 0, "positive m: altitude noise for the z variance")
    # Model error of the flat, level floor (roll/pitch changes, relief), as image motion per frame: added
    # to the fit's covariance (x-y: this many px at the floor's scale; yaw: this many px over the half-width).
    model_sigma_px: float = field(5.0, lambda v: v >= 0, "non-negative px")


@dataclass(frozen=True)
class PlanarFrame:
    """A left image, its features, and the camera's height above the floor (m) at its time."""
    image: np.ndarray
    features: Features
    altitude_m: float


def floor_points(xy: np.ndarray, altitude_m: float, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """N x 2 metric positions (m, camera x-y) on a floor `altitude_m` below a downward camera."""
    return np.stack([(xy[:, 0] - cx) * altitude_m / fx, (xy[:, 1] - cy) * altitude_m / fy], axis=1)


def planar_covariance(R: np.ndarray, a: np.ndarray, residuals: np.ndarray) -> np.ndarray:
    """3x3 covariance of (tx m, ty m, yaw rad) of the 2D fit b = R a + t from its inlier residuals (N x 2, m)."""
    ra = a @ R.T
    J = np.zeros((2 * len(a), 3))
    J[0::2, 0] = J[1::2, 1] = 1.0
    J[0::2, 2], J[1::2, 2] = -ra[:, 1], ra[:, 0]
    sigma2 = float(np.sum(residuals ** 2)) / max(1, residuals.size - 3)
    return np.linalg.inv(J.T @ J) * sigma2


class PlanarOdometry:
    """Frame-to-frame planar motion of a downward camera with intrinsics (fx, fy, cx, cy) px."""

    def __init__(self, intrinsics: tuple[float, float, float, float], feature_cfg: FeatureConfig = FeatureConfig(),
                 cfg: PlanarConfig = PlanarConfig()):
        self.intrinsics, self.feature_cfg, self.cfg = intrinsics, feature_cfg, cfg
        self.detector = Detector(feature_cfg)

    def frame(self, image: np.ndarray, altitude_m: float) -> PlanarFrame:
        return PlanarFrame(image, self.detector(image), altitude_m)

    def motion(self, prev: PlanarFrame, curr: PlanarFrame) -> Motion:
        """Motion T_p_c: rotation about the optical axis, x-y translation, z from the altitude change."""
        cfg = self.cfg
        if not (np.isfinite(prev.altitude_m) and np.isfinite(curr.altitude_m)):
            return invalid_motion(0, 0, "no altitude at one of the two frames")
        if prev.features.descriptors is not None:
            ip, ic = match_descriptors(prev.features.descriptors, curr.features.descriptors, self.feature_cfg.ratio)
            xy_c = curr.features.xy[ic]
        else:
            xy, ok = track_points(prev.image, curr.image, prev.features.xy, self.feature_cfg)
            ip = np.flatnonzero(ok)
            xy_c = xy[ip]
        n = len(ip)
        if n < cfg.min_inliers:
            return invalid_motion(n, 0, f"{n} matches (fewer than {cfg.min_inliers})")
        fx, fy, cx, cy = self.intrinsics
        a = floor_points(xy_c, curr.altitude_m, fx, fy, cx, cy)
        b = floor_points(prev.features.xy[ip], prev.altitude_m, fx, fy, cx, cy)
        threshold_m = cfg.ransac_threshold_px * prev.altitude_m / fx

        def residual(R, t):
            return np.linalg.norm(np.einsum("kij,nj->kni", R, a) + t[:, None, :] - b, axis=-1)
        try:
            R, t, inl = ransac_rigid(a, b, residual, threshold_m, cfg.ransac_iterations)
        except RigidError as exc:
            return invalid_motion(n, 0, str(exc))
        k = int(inl.sum())
        if k < cfg.min_inliers:
            return invalid_motion(n, k, f"{k} inliers (fewer than {cfg.min_inliers})")
        res = a[inl] @ R.T + t - b[inl]
        cov3 = planar_covariance(R, a[inl], res)
        s_xy, s_yaw = cfg.model_sigma_px * prev.altitude_m / fx, cfg.model_sigma_px / cx
        cov3 += np.diag([s_xy ** 2, s_xy ** 2, s_yaw ** 2])
        T = np.eye(4)
        T[:2, :2], T[:2, 3], T[2, 3] = R, t, prev.altitude_m - curr.altitude_m
        cov = np.full((6, 6), np.nan)
        idx = [0, 1, 5]
        cov[np.ix_(idx, idx)] = cov3
        cov[2, 2] = 2 * cfg.altitude_sigma_m ** 2
        rms_px = float(np.sqrt(np.mean(np.sum(res ** 2, axis=1)))) * fx / prev.altitude_m
        score = quality_score(k, n, prev.features.xy[ip[inl]], prev.image.shape, rms_px, cfg.good_inliers,
                              cfg.quality_residual_px)
        return Motion(T, cov, k, n, rms_px, True, float(score), observed=OBSERVED)


def dive_altitude(dive) -> tuple[np.ndarray, np.ndarray, float]:
    """(t_s, DVL altitude m) of the reports with a valid altitude, and the camera-minus-DVL height offset (m,
    positive when the camera sits lower, from the dive's mounts; 0 when not recorded)."""
    from stereo_rig.dive.dvl import read_dvl_jsonl
    from stereo_rig.dive.info import DVL
    path = dive.stream("dvl", DVL)
    if path is None:
        raise SequenceError(f"{dive.path(DVL)}: no DVL stream (the file, with [sensors.dvl] in dive.toml); planar "
                            "odometry needs the DVL altitude")
    log = read_dvl_jsonl(path, start_time_s=dive.info.start_time_s)
    t, alt = log.t_s, log.altitude_m
    ok = np.isfinite(alt) & (alt > 0)
    if ok.sum() < 1:
        raise SequenceError(f"{dive.path(DVL)}: no report with a valid altitude")
    cam, dvl = dive.info.sensors.get("stereo"), dive.info.sensors["dvl"]
    offset = float(cam.position_m[2] - dvl.position_m[2]) if cam is not None else 0.0
    return t[ok], alt[ok], offset


def open_planar(path, detector: str = "sift", cfg: PlanarConfig = PlanarConfig()):
    """(frame count, frame times s, prepare(i), measure(prev, curr)) of a dive's left camera in planar mode."""
    from stereo_rig.dive.info import Dive
    from visnav.odometry.sequences import read_dive_stereo
    seq = read_dive_stereo(path)
    t_alt, alt, offset = dive_altitude(Dive(path))
    cam = seq.camera
    vo = PlanarOdometry((cam.fx, cam.fy, cam.cx, cam.cy), FeatureConfig(detector=detector, equalize=True), cfg)
    max_gap_s = 2.0

    def altitude_at(t: float) -> float:
        j = np.searchsorted(t_alt, t)
        near = min(abs(t - t_alt[max(j - 1, 0)]), abs(t_alt[min(j, len(t_alt) - 1)] - t))
        return float(np.interp(t, t_alt, alt)) - offset if near <= max_gap_s else float("nan")

    def prepare(i):
        left, _ = seq.load(i)
        return vo.frame(left, altitude_at(seq.t_s[i]))

    return len(seq), seq.t_s, prepare, vo.motion
