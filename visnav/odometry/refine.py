"""Two-frame stereo bundle adjustment of a frame-to-frame motion.

The matched points are unknowns too: each point X (m, previous camera frame p) is
observed as (u_left, v, u_right) px in the previous pair and, through the motion
T_p_c (the current camera's pose in frame p), in the current pair. Gauss-Newton on
all of them with Huber weights (IRLS), the points eliminated per point (Schur
complement of their 3x3 blocks), so a step costs O(N). Optimising the points, not
holding them at their noisy triangulations, is the maximum-likelihood estimate:
holding them fixed lets the noise of far points' depths pull the translation.
Updates are left-multiplied: T <- exp(xi) T with xi = (translation, rotation vector)
in frame p, and the covariance returned is that of xi (m, rad).

Optionally a seventh unknown: a constant offset delta (px) of every measured
disparity (true disparity = measured + delta). It is what a small error in the
relative yaw of the two cameras does to a rectified pair: rows stay aligned, so
rectification and the epipolar error cannot see it, but depth is biased in
proportion to depth, so near and far points no longer move rigidly, which two
frames see when the scene spans a range of depths. A prior (value, information)
carries what earlier pairs said of it; the covariance of xi then includes its
uncertainty.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy.spatial.transform import Rotation

from visnav.odometry.camera import StereoCamera


MIN_SIGMA_PX = 0.02     # floor of the measurement sigma: no matcher is better (identical frames fit exactly)


@dataclass(frozen=True)
class StereoObservations:
    """Matched features of two frames: left-image points (N x 2 px) and measured disparities (N px) of the
    current (c) and previous (p) frame."""
    xy_c: np.ndarray
    d_c: np.ndarray
    xy_p: np.ndarray
    d_p: np.ndarray

    def subset(self, sel) -> "StereoObservations":
        return StereoObservations(self.xy_c[sel], self.d_c[sel], self.xy_p[sel], self.d_p[sel])

    def points(self, cam: StereoCamera, offset_px: float = 0.0):
        """(X_c, m_c, X_p, m_p): triangulated points (m) and stereo measurements (px) of both frames, the
        disparity offset applied."""
        return (cam.triangulate(self.xy_c, self.d_c + offset_px), cam.measure(self.xy_c, self.d_c + offset_px),
                cam.triangulate(self.xy_p, self.d_p + offset_px), cam.measure(self.xy_p, self.d_p + offset_px))

    def disparity_spread(self) -> float:
        """Spread of the previous frame's disparities (std / mean): 0 for a scene at one depth, where a
        disparity offset cannot be told from a scale change."""
        return float(np.std(self.d_p) / max(np.mean(self.d_p), 1e-9))


@dataclass(frozen=True)
class OffsetPrior:
    """What is known of the disparity offset: value (px) and information (1/px^2; 0: nothing)."""
    value_px: float = 0.0
    information: float = 0.0

    @property
    def sigma_px(self) -> float:
        return 1.0 / np.sqrt(self.information) if self.information > 0 else float("inf")


@dataclass(frozen=True)
class Refined:
    """Result of refine_motion: T_p_c, 6x6 covariance of xi, per-match reprojection error (px, the larger
    frame's norm) and the offset's posterior (None when it was held)."""
    T_p_c: np.ndarray
    covariance: np.ndarray
    error_px: np.ndarray
    offset: OffsetPrior | None


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """4x4 transform of a twist xi = (translation m, rotation vector rad), first-order in translation
    coupling (adequate for the small Gauss-Newton steps it is used for)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(xi[3:]).as_matrix()
    T[:3, 3] = xi[:3]
    return T


@nb.njit(cache=True, nogil=True)
def _project(X, cam, m, P):
    """Stereo measurement m = (u_left, v, u_right) px of point X and its 3x3 derivative P, in place."""
    fx, fy, cx, cy, cxr, B = cam
    iz = 1.0 / X[2]
    m[0], m[1], m[2] = fx * X[0] * iz + cx, fy * X[1] * iz + cy, fx * (X[0] - B) * iz + cxr
    P[:] = 0.0
    P[0, 0] = P[2, 0] = fx * iz
    P[0, 2] = -fx * X[0] * iz * iz
    P[1, 1] = fy * iz
    P[1, 2] = -fy * X[1] * iz * iz
    P[2, 2] = -fx * (X[0] - B) * iz * iz


@nb.njit(cache=True, nogil=True)
def _add_AtB(out, A, B, w):
    """out += w A^T B (small matrices, no allocation)."""
    for i in range(A.shape[1]):
        for j in range(B.shape[1]):
            acc = 0.0
            for r in range(A.shape[0]):
                acc += A[r, i] * B[r, j]
            out[i, j] += w * acc


@nb.njit(cache=True, nogil=True)
def _schur_system(X, R, t, delta, m_p, m_c, cam, huber_px, k):
    """Normal equations of the motion/offset with the points eliminated, for unit measurement variance:
    (S k x k, b k, Hxx^-1 N x 3 x 3, Hxm N x 3 x k, gx N x 3, residual norms N x 2 px, weighted squared
    residual sum). Residuals of point X (frame p): prev pair project(X) - m_p, current pair
    project(R^T (X - t)) - m_c, u_right of both + delta; Huber weights per pair."""
    n = X.shape[0]
    S, b = np.zeros((k, k)), np.zeros(k)
    Hinv, Hxm, gx = np.zeros((n, 3, 3)), np.zeros((n, 3, k)), np.zeros((n, 3))
    norms, ssq = np.zeros((n, 2)), 0.0
    Y, mp, mc, rp, rc = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros((3, 1)), np.zeros((3, 1))
    Pp, Pc, JXc, Hxx = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3))
    Jm, Jp, HtI = np.zeros((3, k)), np.zeros((3, k)), np.zeros((k, 3))
    g = np.zeros((3, 1))
    if k == 7:                                   # the offset moves both pairs' u_right by +1 px per px
        Jm[2, 6] = Jp[2, 6] = 1.0
    for i in range(n):
        x = X[i]
        for r in range(3):
            Y[r] = R[0, r] * (x[0] - t[0]) + R[1, r] * (x[1] - t[1]) + R[2, r] * (x[2] - t[2])
        _project(x, cam, mp, Pp)
        _project(Y, cam, mc, Pc)
        for r in range(3):
            rp[r, 0], rc[r, 0] = mp[r] - m_p[i, r], mc[r] - m_c[i, r]
            for c in range(3):                   # JXc = Pc R^T
                JXc[r, c] = Pc[r, 0] * R[c, 0] + Pc[r, 1] * R[c, 1] + Pc[r, 2] * R[c, 2]
        rp[2, 0] += delta
        rc[2, 0] += delta
        for r in range(3):                       # current pair: d/d(translation, rotation vector) in frame p
            Jm[r, 0], Jm[r, 1], Jm[r, 2] = -JXc[r, 0], -JXc[r, 1], -JXc[r, 2]
            Jm[r, 3] = JXc[r, 1] * x[2] - JXc[r, 2] * x[1]      # JXc @ skew(x)
            Jm[r, 4] = JXc[r, 2] * x[0] - JXc[r, 0] * x[2]
            Jm[r, 5] = JXc[r, 0] * x[1] - JXc[r, 1] * x[0]
        ep = np.sqrt(rp[0, 0] ** 2 + rp[1, 0] ** 2 + rp[2, 0] ** 2)
        ec = np.sqrt(rc[0, 0] ** 2 + rc[1, 0] ** 2 + rc[2, 0] ** 2)
        wp = 1.0 if ep <= huber_px else huber_px / ep
        wc = 1.0 if ec <= huber_px else huber_px / ec
        norms[i, 0], norms[i, 1] = ep, ec
        ssq += wp * ep * ep + wc * ec * ec
        Hxx[:] = 0.0
        g[:] = 0.0
        _add_AtB(Hxx, Pp, Pp, wp)
        _add_AtB(Hxx, JXc, JXc, wc)
        _add_AtB(Hxm[i], Pp, Jp, wp)
        _add_AtB(Hxm[i], JXc, Jm, wc)
        _add_AtB(g, Pp, rp, wp)
        _add_AtB(g, JXc, rc, wc)
        gx[i] = g[:, 0]
        Hinv[i] = np.linalg.inv(Hxx)
        HtI[:] = 0.0
        _add_AtB(HtI, Hxm[i], Hinv[i], 1.0)      # Hxm^T Hxx^-1 (Hxx^-1 is symmetric)
        _add_AtB(S, Jp, Jp, wp)
        _add_AtB(S, Jm, Jm, wc)
        _add_AtB(S, HtI.T, Hxm[i], -1.0)
        for r in range(k):
            acc = 0.0
            for c in range(3):
                acc += wp * Jp[c, r] * rp[c, 0] + wc * Jm[c, r] * rc[c, 0] - HtI[r, c] * g[c, 0]
            b[r] += acc
    return S, b, Hinv, Hxm, gx, norms, ssq


def refine_motion(T_p_c: np.ndarray, cam: StereoCamera, obs: StereoObservations, huber_px: float = 1.0,
                  offset: OffsetPrior | float = 0.0, iterations: int = 10) -> Refined:
    """Refine T_p_c and the points by Gauss-Newton. `offset`: the disparity offset, estimated too from an
    OffsetPrior, or held at a given value (px)."""
    prior = offset if isinstance(offset, OffsetPrior) else None
    T, delta = T_p_c.copy(), (prior.value_px if prior else float(offset))
    k = 7 if prior else 6
    m_p, m_c = cam.measure(obs.xy_p, obs.d_p), cam.measure(obs.xy_c, obs.d_c)      # as measured
    X_c, _, X_p, _ = obs.points(cam, delta)
    X = 0.5 * (X_p + X_c @ T[:3, :3].T + T[:3, 3])       # start: both triangulations, in frame p
    dof = max(1, 3 * len(X) - k)                         # 6 measurements less 3 unknowns per point
    params = np.array([cam.fx, cam.fy, cam.cx, cam.cy, cam.cxr, cam.baseline_m])

    def system(T, delta, X):
        S, b, *back, norms, ssq = _schur_system(X, T[:3, :3].copy(), T[:3, 3].copy(), delta, m_p, m_c, params,
                                                huber_px, k)
        sigma2 = max(ssq / dof, MIN_SIGMA_PX ** 2)   # the robust residual variance scales the information
        S, b = S / sigma2, b / sigma2
        if prior:
            S[6, 6] += prior.information
            b[6] += prior.information * (delta - prior.value_px)
        return S, b, back, norms

    for _ in range(iterations):
        S, b, (Hxx_inv, Hxm, gx), _ = system(T, delta, X)
        try:
            step = -np.linalg.solve(S, b)
        except np.linalg.LinAlgError:
            break
        X = X - (Hxx_inv @ (gx + Hxm @ step)[:, :, None])[:, :, 0]
        T = se3_exp(step[:6]) @ T
        delta += step[6] if prior else 0.0
        if np.linalg.norm(step[:3]) < 1e-6 and np.linalg.norm(step[3:6]) < 1e-7 and abs(step[6:].sum()) < 1e-4:
            break
    S, _, _, norms = system(T, delta, X)
    try:
        cov = np.linalg.inv(S)
    except np.linalg.LinAlgError:
        cov = np.full((k, k), np.inf)
    posterior = OffsetPrior(delta, 1.0 / cov[6, 6]) if prior and 0 < cov[6, 6] < np.inf else prior
    return Refined(T, cov[:6, :6], norms.max(axis=1), posterior)
