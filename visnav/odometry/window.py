"""Sliding-window stereo bundle adjustment over the last few frames (as in stereo ORB-SLAM's local BA, SOFT).

Each frame-to-frame motion's inlier matches link features into tracks; a track seen in
two or more of the last `frames` frames is a landmark. The window's poses (the oldest
`fixed` held: the gauge, and already reported) and the landmarks are then fitted to
every stereo measurement (u_left, v, u_right) px of those tracks by GTSAM's
Levenberg-Marquardt (stereo factors, Huber loss; the landmarks are eliminated first,
a Schur complement). Every frame's
u_right carries the stereo baseline, so each pose's scale is anchored by its own pair,
not only by the chain. The disparity offset (refine.py) is applied to every
measurement as the odometry estimates it. Poses: camera-to-window-world 4x4 (the
window's world: the first frame since the window last restarted).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereo_rig.core.config import field
from visnav.odometry.camera import StereoCamera


@dataclass(frozen=True)
class WindowConfig:
    """Sliding-window bundle adjustment settings (`enabled` False: frame-to-frame motion only; off by default
    for now: on the straight KITTI snippet it shortens the path by 0.24 % and costs 0.018 CPU s a pair, see
    docs/odometry.md)."""
    enabled: bool = False
    frames: int = field(8, lambda v: 3 <= v <= 30, "3 to 30 frames")
    fixed: int = field(1, lambda v: v >= 1, "at least 1 (the gauge)")
    max_points: int = field(400, lambda v: v >= 10, "at least 10 landmarks")
    huber_px: float = field(1.0, lambda v: v > 0, "positive px")
    iterations: int = field(2, lambda v: v >= 1, "at least 1 (Levenberg-Marquardt)")
    # an observation whose residual exceeds this after the fit leaves its track (a wrong link)
    outlier_px: float = field(3.0, lambda v: v > 0, "positive px")


DEPTH_BINS = 4             # disparity quantiles the landmarks are drawn from evenly


@dataclass
class _Entry:
    """A frame in the window: its StereoFrame, camera-to-world pose (4x4) and track id per feature (-1: none)."""
    frame: object
    T_w_c: np.ndarray
    tracks: np.ndarray


def select_landmarks(counts: np.ndarray, disparity_px: np.ndarray, n: int, bins: int = DEPTH_BINS) -> np.ndarray:
    """Indices of at most `n` landmarks among those seen `counts` >= 2 times: the longest tracks of each of
    `bins` disparity quantiles in turn. Ranking by track length alone keeps far points (they stay in view
    longest), which fix the rotation but leave the translation to few near points: on KITTI that shortened
    it by 0.24 %."""
    cand = np.flatnonzero(counts >= 2)
    if len(cand) <= n:
        return cand
    edges = np.quantile(disparity_px[cand], np.linspace(0, 1, bins + 1)[1:-1])
    b = np.searchsorted(edges, disparity_px[cand])
    order = np.lexsort((-disparity_px[cand], -counts[cand], b))      # by bin, longest first, nearest first
    rank = np.empty(len(cand), int)
    rank[order] = np.arange(len(cand)) - np.searchsorted(b[order], b[order], side="left")
    return cand[np.lexsort((-counts[cand], rank))[:n]]


class SlidingWindow:
    """Keeps the last frames, their tracks and poses; `update` refines the newest motion in the window."""

    def __init__(self, camera: StereoCamera, cfg: WindowConfig = WindowConfig()):
        self.camera, self.cfg = camera, cfg
        self.entries: list[_Entry] = []
        self._next_id = 0
        self._reported = np.eye(4)         # the last frame's pose as reported (window world)

    def reset(self) -> None:
        self.entries = []

    def update(self, prev, curr, T_p_c: np.ndarray, pairs: np.ndarray | None, offset_px: float) -> np.ndarray:
        """The motion T_p_c from `prev` to `curr` (StereoFrames) after the window's fit, relative to prev's
        reported pose. `pairs`: (K, 2) inlier feature indices (prev, curr) of the frame-to-frame fit, None
        when they refer to other frames (a retry): the window restarts at curr. `offset_px`: the disparity
        offset held for every measurement."""
        if pairs is None:
            self.reset()
            self.entries = [_Entry(curr, np.eye(4), np.full(len(curr.features), -1))]
            self._reported = np.eye(4)
            return T_p_c
        if not self.entries or self.entries[-1].frame is not prev:
            self.entries = [_Entry(prev, np.eye(4), np.full(len(prev.features), -1))]
            self._reported = np.eye(4)
        last = self.entries[-1]
        tracks = np.full(len(curr.features), -1)
        new = last.tracks[pairs[:, 0]] < 0
        last.tracks[pairs[new, 0]] = self._next_id + np.arange(int(new.sum()))
        self._next_id += int(new.sum())
        tracks[pairs[:, 1]] = last.tracks[pairs[:, 0]]
        self.entries.append(_Entry(curr, last.T_w_c @ T_p_c, tracks))
        self.entries = self.entries[-self.cfg.frames:]
        if len(self.entries) >= 3:
            self._fit(offset_px)
        T = np.linalg.inv(self._reported) @ self.entries[-1].T_w_c
        self._reported = self.entries[-1].T_w_c
        return T

    def _observations(self, offset_px: float):
        """(frame index, landmark index, measurement (u_left, v, u_right) px, landmark count, feature index) per
        observation of the landmarks: tracks seen in two or more window frames, at most max_points of them (see
        select_landmarks)."""
        frame_of = np.concatenate([np.full(np.count_nonzero(e.tracks >= 0), k) for k, e in enumerate(self.entries)])
        feature_of = np.concatenate([np.flatnonzero(e.tracks >= 0) for e in self.entries])
        ids = np.concatenate([e.tracks[e.tracks >= 0] for e in self.entries])
        disp = np.concatenate([e.frame.disparity[e.tracks >= 0] for e in self.entries]) + offset_px
        xy = np.concatenate([e.frame.features.xy[e.tracks >= 0] for e in self.entries]).astype(np.float64)
        uniq, inverse, counts = np.unique(ids, return_inverse=True, return_counts=True)
        nearest = np.zeros(len(uniq))
        np.maximum.at(nearest, inverse, disp)
        pick = np.sort(select_landmarks(counts, nearest, self.cfg.max_points))
        index = np.full(len(uniq), -1)
        index[pick] = np.arange(len(pick))
        keep = index[inverse] >= 0
        return (frame_of[keep], index[inverse[keep]], self.camera.measure(xy[keep], disp[keep]), len(pick),
                feature_of[keep])

    def _initial_points(self, frame_of, point_of, meas, n_points) -> np.ndarray:
        """Landmarks (world, m) triangulated from their observation with the largest disparity."""
        disp = meas[:, 0] - meas[:, 2]
        order = np.lexsort((-disp, point_of))
        first = order[np.r_[True, np.diff(point_of[order]) > 0]]
        X = np.empty((n_points, 3))
        for k, e in enumerate(self.entries):
            sel = first[frame_of[first] == k]
            X_c = self.camera.triangulate(meas[sel, :2], disp[sel])
            X[point_of[sel]] = X_c @ e.T_w_c[:3, :3].T + e.T_w_c[:3, 3]
        return X

    def _fit(self, offset_px: float) -> None:
        """Refine the window's free poses and its landmarks; cut the observations that do not fit."""
        import gtsam
        frame_of, point_of, meas, n_points, feature_of = self._observations(offset_px)
        if n_points < 10:
            return
        cam, n_fixed = self.camera, min(self.cfg.fixed, len(self.entries) - 1)
        K = gtsam.Cal3_S2Stereo(cam.fx, cam.fy, 0.0, cam.cx, cam.cy, cam.baseline_m)
        noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(self.cfg.huber_px),
                                               gtsam.noiseModel.Isotropic.Sigma(3, 1.0))
        held = gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)
        X, L = (lambda k: gtsam.symbol("x", k)), (lambda j: gtsam.symbol("l", j))
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for k, e in enumerate(self.entries):
            values.insert(X(k), gtsam.Pose3(e.T_w_c))
            if k < n_fixed:
                graph.add(gtsam.PriorFactorPose3(X(k), gtsam.Pose3(e.T_w_c), held))
        for j, x in enumerate(self._initial_points(frame_of, point_of, meas, n_points)):
            values.insert(L(j), x)
        ur = meas[:, 2] + (cam.cx - cam.cxr)           # gtsam's right image shares the left's principal point
        for k, j, m, r in zip(frame_of.tolist(), point_of.tolist(), meas.tolist(), ur.tolist()):
            graph.add(gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(m[0], r, m[1]), noise, X(k), L(j), K,
                                                  False, False))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(self.cfg.iterations)
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        T_c_w = []
        for k in range(len(self.entries)):
            self.entries[k].T_w_c = result.atPose3(X(k)).matrix()
            T_c_w.append(np.linalg.inv(self.entries[k].T_w_c))
        T_c_w = np.array(T_c_w)
        P = gtsam.utilities.extractPoint3(result)
        Y = np.einsum("nij,nj->ni", T_c_w[frame_of, :3, :3], P[point_of]) + T_c_w[frame_of, :3, 3]
        bad = np.linalg.norm(cam.project(Y) - meas, axis=1) > self.cfg.outlier_px
        for k in np.unique(frame_of[bad]):
            self.entries[k].tracks[feature_of[bad & (frame_of == k)]] = -1
