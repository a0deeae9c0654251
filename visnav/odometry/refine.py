"""Gauss-Newton refinement of a frame-to-frame motion on stereo reprojection errors.

The motion T_p_c (points of the current frame c into the previous frame p) is
refined on both directions at once: the current frame's triangulated points
projected into the previous pair, and the previous frame's points into the current
pair, each as (u_left, v, u_right) in px, with Huber weights (IRLS). Updates are
left-multiplied: T <- exp(xi) T with xi = (translation, rotation vector) in frame p,
so the covariance returned is that of xi (m, rad), from the Gauss-Newton normal
matrix scaled by the robust residual variance.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from visnav.odometry.camera import StereoCamera
from visnav.rotations import skew


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """4x4 transform of a twist xi = (translation m, rotation vector rad), first-order in translation
    coupling (adequate for the small Gauss-Newton steps it is used for)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(xi[3:]).as_matrix()
    T[:3, 3] = xi[:3]
    return T


def transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """N x 3 points mapped by the 4x4 transform T."""
    return points @ T[:3, :3].T + T[:3, 3]


def residuals_and_jacobian(T_p_c, cam: StereoCamera, X_c, m_c, X_p, m_p):
    """Stacked residuals (2N x 3, px) and Jacobians (2N x 3 x 6) for both projection directions."""
    Y_p = transform(T_p_c, X_c)
    r_f = cam.project(Y_p) - m_p
    J_f = cam.project_jacobian(Y_p) @ np.concatenate([np.broadcast_to(np.eye(3), Y_p.shape + (3,)), -skew(Y_p)], axis=2)
    R, t = T_p_c[:3, :3], T_p_c[:3, 3]
    Y_c = (X_p - t) @ R
    r_b = cam.project(Y_c) - m_c
    dY = R.T @ np.concatenate([-np.broadcast_to(np.eye(3), X_p.shape + (3,)), skew(X_p)], axis=2)
    J_b = cam.project_jacobian(Y_c) @ dY
    return np.concatenate([r_f, r_b]), np.concatenate([J_f, J_b])


def _normal_equations(J: np.ndarray, r: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """J^T W J (6x6) and J^T W r (6,) for per-measurement weights w of (N, 3, 6) Jacobians, (N, 3) residuals."""
    Jf = J.reshape(-1, 6)
    Jw = Jf * np.repeat(w, 3)[:, None]
    return Jw.T @ Jf, Jw.T @ r.reshape(-1)


def refine_motion(T_p_c: np.ndarray, cam: StereoCamera, X_c, m_c, X_p, m_p, huber_px: float = 1.0,
                  iterations: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(refined T_p_c, 6x6 covariance of xi, per-match reprojection error px: the larger direction's norm)."""
    T = T_p_c.copy()
    for _ in range(iterations):
        r, J = residuals_and_jacobian(T, cam, X_c, m_c, X_p, m_p)
        e = np.linalg.norm(r, axis=1)
        w = np.where(e <= huber_px, 1.0, huber_px / np.maximum(e, 1e-12))
        H, g = _normal_equations(J, r, w)
        try:
            xi = -np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            break
        T = se3_exp(xi) @ T
        if np.linalg.norm(xi[:3]) < 1e-7 and np.linalg.norm(xi[3:]) < 1e-9:
            break
    r, J = residuals_and_jacobian(T, cam, X_c, m_c, X_p, m_p)
    e = np.linalg.norm(r, axis=1)
    w = np.where(e <= huber_px, 1.0, huber_px / np.maximum(e, 1e-12))
    H, _ = _normal_equations(J, r, w)
    dof = max(1, r.size - 6)
    sigma2 = float(np.sum(w[:, None] * r * r)) / dof
    try:
        cov = np.linalg.inv(H) * sigma2
    except np.linalg.LinAlgError:
        cov = np.full((6, 6), np.inf)
    n = len(X_c)
    return T, cov, np.maximum(e[:n], e[n:])
