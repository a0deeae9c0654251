"""Sliding-window stereo bundle adjustment over the last few frames (as in stereo ORB-SLAM's local BA, SOFT).

Each frame-to-frame motion's inlier matches link features into tracks; a track seen in
two or more of the last `frames` frames is a landmark. The window's poses (the oldest
`fixed` held: the gauge, and already reported) and the landmarks are then fitted to
every stereo measurement (u_left, v, u_right) px of those tracks by
scipy.optimize.least_squares with a sparse Jacobian and a Huber loss. Every frame's
u_right carries the stereo baseline, so each pose's scale is anchored by its own pair,
not only by the chain. The disparity offset (refine.py) is applied to every
measurement as the odometry estimates it. Poses: camera-to-window-world 4x4 (the
window's world: the first frame of the run of windows); pose parameters are a rotation
vector rv and translation t with T_c_w = (exp(rv) R0, t), rv about the pose's start.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from scipy.spatial.transform import Rotation

from stereo_rig.core.config import field
from stereo_rig.core.rotations import skew
from visnav.odometry.camera import StereoCamera


@dataclass(frozen=True)
class WindowConfig:
    """Sliding-window bundle adjustment settings (`enabled` False: frame-to-frame motion only)."""
    enabled: bool = True
    frames: int = field(5, lambda v: 3 <= v <= 30, "3 to 30 frames")
    fixed: int = field(1, lambda v: v >= 1, "at least 1 (the gauge)")
    max_points: int = field(800, lambda v: v >= 10, "at least 10 landmarks")
    huber_px: float = field(1.0, lambda v: v > 0, "positive px")
    max_evaluations: int = field(8, lambda v: v >= 1, "at least 1")
    # an observation whose residual exceeds this after the fit leaves its track (a wrong link)
    outlier_px: float = field(3.0, lambda v: v > 0, "positive px")


@dataclass
class _Entry:
    """A frame in the window: its StereoFrame, camera-to-world pose (4x4) and track id per feature (-1: none)."""
    frame: object
    T_w_c: np.ndarray
    tracks: np.ndarray


def _left_jacobian(rv: np.ndarray) -> np.ndarray:
    """(K, 3, 3) left Jacobians of SO(3) at rotation vectors rv (K, 3): d exp(rv) = [J dv]x exp(rv)."""
    theta = np.linalg.norm(rv, axis=1)[:, None, None]
    S = np.stack([skew(v) for v in rv]) if len(rv) else np.zeros((0, 3, 3))
    small = theta < 1e-8
    th = np.where(small, 1.0, theta)
    a = np.where(small, 0.5, (1 - np.cos(th)) / th ** 2)
    b = np.where(small, 1.0 / 6.0, (th - np.sin(th)) / th ** 3)
    return np.eye(3) + a * S + b * (S @ S)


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
        """(frame index, landmark index, measurement (u_left, v, u_right) px, entry, feature) per observation of
        the landmarks: tracks seen in two or more window frames, the longest first, at most max_points."""
        ids = np.concatenate([e.tracks[e.tracks >= 0] for e in self.entries])
        uniq, counts = np.unique(ids, return_counts=True)
        multi = counts >= 2
        uniq, counts = uniq[multi], counts[multi]
        chosen = uniq[np.argsort(-counts, kind="stable")[:self.cfg.max_points]]
        chosen.sort()
        frame_of, point_of, meas, feature_of = [], [], [], []
        for k, e in enumerate(self.entries):
            feat = np.flatnonzero(np.isin(e.tracks, chosen))
            xy, d = e.frame.features.xy[feat].astype(np.float64), e.frame.disparity[feat] + offset_px
            frame_of.append(np.full(len(feat), k))
            point_of.append(np.searchsorted(chosen, e.tracks[feat]))
            meas.append(self.camera.measure(xy, d))
            feature_of.append(feat)
        return (np.concatenate(frame_of), np.concatenate(point_of), np.concatenate(meas), len(chosen),
                np.concatenate(feature_of))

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
        params.setMaxIterations(self.cfg.max_evaluations)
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

    def _fit_scipy(self, offset_px: float) -> None:
        frame_of, point_of, meas, n_points, feature_of = self._observations(offset_px)
        if n_points < 10:
            return
        cam, n_fixed = self.camera, min(self.cfg.fixed, len(self.entries) - 1)
        T_c_w = np.array([np.linalg.inv(e.T_w_c) for e in self.entries])
        R0, free = T_c_w[n_fixed:, :3, :3], len(self.entries) - n_fixed
        x0 = np.concatenate([np.hstack([np.zeros((free, 3)), T_c_w[n_fixed:, :3, 3]]).ravel(),
                             self._initial_points(frame_of, point_of, meas, n_points).ravel()])
        fixed_obs = frame_of < n_fixed
        pose_col = np.where(fixed_obs, -1, 6 * (frame_of - n_fixed))
        n_obs = len(frame_of)

        def unpack(x):
            p = x[:6 * free].reshape(free, 6)
            R = np.concatenate([T_c_w[:n_fixed, :3, :3], Rotation.from_rotvec(p[:, :3]).as_matrix() @ R0])
            t = np.concatenate([T_c_w[:n_fixed, :3, 3], p[:, 3:]])
            return p, R, t, x[6 * free:].reshape(n_points, 3)

        def camera_points(x):
            p, R, t, X = unpack(x)
            return p, R, X, np.einsum("nij,nj->ni", R[frame_of], X[point_of]) + t[frame_of]

        def residual(x):
            return (cam.project(camera_points(x)[3]) - meas).ravel()

        def jacobian(x):
            p, R, X, Y = camera_points(x)
            P = cam.project_jacobian(Y)                                       # (n, 3, 3) d m / d Y
            J_X = P @ R[frame_of]
            rows = np.repeat(np.arange(3 * n_obs).reshape(n_obs, 3, 1), 3, axis=2)
            cols = 6 * free + 3 * point_of[:, None, None] + np.arange(3)[None, None, :]
            data, r_all, c_all = [J_X.ravel()], [rows.ravel()], [np.broadcast_to(cols, rows.shape).ravel()]
            mov = np.flatnonzero(~fixed_obs)
            if len(mov):
                k = frame_of[mov] - n_fixed
                Jl = _left_jacobian(p[:, :3])[k]
                RX = Y[mov] - p[k, 3:]                                        # R X (the rotated point)
                J_rot = -P[mov] @ np.stack([skew(v) for v in RX]) @ Jl         # d m / d rv
                J_pose = np.concatenate([J_rot, P[mov]], axis=2)              # (m, 3, 6): rv, t
                rows_p = np.repeat((3 * mov)[:, None, None] + np.arange(3)[None, :, None], 6, axis=2)
                cols_p = pose_col[mov][:, None, None] + np.arange(6)[None, None, :]
                data.append(J_pose.ravel())
                r_all.append(rows_p.ravel())
                c_all.append(np.broadcast_to(cols_p, rows_p.shape).ravel())
            return csr_matrix((np.concatenate(data), (np.concatenate(r_all), np.concatenate(c_all))),
                              shape=(3 * n_obs, len(x0)))

        fit = least_squares(residual, x0, jac=jacobian, method="trf", tr_solver="lsmr", loss="huber",
                            f_scale=self.cfg.huber_px, x_scale="jac", max_nfev=self.cfg.max_evaluations)
        _, R, t, _ = unpack(fit.x)
        for k in range(n_fixed, len(self.entries)):
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R[k].T, -R[k].T @ t[k]
            self.entries[k].T_w_c = T
        bad = np.linalg.norm(fit.fun.reshape(n_obs, 3), axis=1) > self.cfg.outlier_px
        for k in np.unique(frame_of[bad]):
            self.entries[k].tracks[feature_of[bad & (frame_of == k)]] = -1
