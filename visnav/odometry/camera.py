"""The rectified stereo camera: triangulation and projection in the left camera frame.

Camera frame: x right, y down, z forward, metres; the right camera sits at x = +baseline_m.
A point's stereo measurement is (u_left, v, u_right) in px.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereo_rig.calibration import CalibrationError, StereoCalibration


@dataclass(frozen=True)
class StereoCamera:
    """Rectified pinhole pair: focal lengths and principal point (px) of both images, baseline (m)."""
    fx: float
    fy: float
    cx: float
    cy: float
    baseline_m: float
    cx_right: float | None = None

    @classmethod
    def from_calibration(cls, calib: StereoCalibration) -> "StereoCamera":
        """The rectified camera of a calibration (rectified here when its images are not)."""
        if not np.isfinite(calib.baseline) or calib.baseline <= 0:
            raise CalibrationError(f"{calib.source}: the calibration has no stereo baseline (|T| = {calib.baseline})")
        rect = calib.rectify()
        P1, P2 = rect.P1, rect.P2
        return cls(float(P1[0, 0]), float(P1[1, 1]), float(P1[0, 2]), float(P1[1, 2]),
                   float(abs(P2[0, 3] / P2[0, 0])), float(P2[0, 2]))

    @property
    def cxr(self) -> float:
        return self.cx if self.cx_right is None else self.cx_right

    def triangulate(self, xy: np.ndarray, disparity: np.ndarray) -> np.ndarray:
        """N x 3 points (m) of left-image points `xy` (px) with disparities x_left - x_right (px)."""
        d = disparity - (self.cx - self.cxr)
        z = self.fx * self.baseline_m / d
        return np.stack([(xy[:, 0] - self.cx) * z / self.fx, (xy[:, 1] - self.cy) * z / self.fy, z], axis=1)

    def measure(self, xy: np.ndarray, disparity: np.ndarray) -> np.ndarray:
        """N x 3 stereo measurements (u_left, v, u_right) in px."""
        return np.stack([xy[:, 0], xy[:, 1], xy[:, 0] - disparity], axis=1)

    def project(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) stereo measurements (u_left, v, u_right) of (..., 3) points in the left camera frame."""
        x, y, z = points[..., 0], points[..., 1], points[..., 2]
        iz = 1.0 / np.where(np.abs(z) < 1e-9, 1e-9, z)
        return np.stack([self.fx * x * iz + self.cx, self.fy * y * iz + self.cy,
                         self.fx * (x - self.baseline_m) * iz + self.cxr], axis=-1)

    def project_jacobian(self, points: np.ndarray) -> np.ndarray:
        """N x 3 x 3 derivative of `project` with respect to the point."""
        x, y, z = points[:, 0], points[:, 1], points[:, 2]
        iz = 1.0 / z
        J = np.zeros((len(points), 3, 3))
        J[:, 0, 0] = J[:, 2, 0] = self.fx * iz
        J[:, 0, 2] = -self.fx * x * iz * iz
        J[:, 1, 1] = self.fy * iz
        J[:, 1, 2] = -self.fy * y * iz * iz
        J[:, 2, 2] = -self.fx * (x - self.baseline_m) * iz * iz
        return J
