"""Hard- and soft-iron calibration of the magnetometer from the dive's own turns (offline, before the filter).

A magnetometer on a vehicle measures m = S R_bn h + b + noise: the Earth's field h turned into the body
frame, distorted by the vehicle's soft iron S and offset by its hard iron b. Over turns, the samples lie on an
ellipsoid; a least-squares quadric fit (a x^2 + b y^2 + c z^2 + 2f yz + 2g xz + 2h xy + 2p x + 2q y + 2r z = 1)
gives its centre b and shape A, and W = A^(1/2) (scaled to keep the volume) maps it back to a sphere:
m_cal = W (m - b). That needs samples spread in three dimensions (rolls and pitches as well as turns).
A vehicle that only turns about its vertical sees a circle's worth of directions: then the horizontal
components are fitted as an ellipse (hard iron x, y and the 2 x 2 soft iron) and z is left as measured.
Either fit needs turns over at least `MIN_HEADING_SPAN_DEG` of headings; it is applied only when it makes the
field's magnitude steadier, and steady (`MAX_SPREAD_AFTER`): a field still varying after the fit is disturbed
from outside the vehicle, and fitting those disturbances would only bend the headings. The result (offset, matrix, magnitude spread before and after) is reported.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

MIN_SAMPLES = 100
MIN_HEADING_SPAN_DEG = 240.0       # turns needed before the ellipse is trusted (in 30-degree bins)
PLANAR_RATIO = 0.05                # smallest over largest principal variance: below, the samples span a plane
MAX_SPREAD_AFTER = 0.05            # relative std of the magnitude left by a fit that describes the vehicle's iron


@dataclass
class MagCalibration:
    """m_cal = matrix (m - offset); `kind` 3d, 2d (horizontal axes only) or none (with `reason`)."""
    kind: str
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    matrix: np.ndarray = field(default_factory=lambda: np.eye(3))
    spread_before: float = float("nan")
    spread_after: float = float("nan")
    heading_span_deg: float = 0.0
    samples: int = 0
    applied: bool = False
    reason: str = ""

    def apply(self, m: np.ndarray) -> np.ndarray:
        """Calibrated samples (N,3) of raw samples m (N,3)."""
        return (np.asarray(m, float) - self.offset) @ self.matrix.T

    def as_dict(self) -> dict:
        return {"kind": self.kind, "applied": self.applied, "reason": self.reason, "samples": self.samples,
                "heading_span_deg": round(self.heading_span_deg, 1), "offset": [round(float(x), 5) for x in self.offset],
                "matrix": [[round(float(x), 5) for x in row] for row in self.matrix],
                "magnitude_spread_before": round(self.spread_before, 5),
                "magnitude_spread_after": round(self.spread_after, 5)}


def _spread(m: np.ndarray) -> float:
    """Relative standard deviation of the samples' magnitude."""
    n = np.linalg.norm(m, axis=1)
    return float(n.std() / n.mean())


def heading_span_deg(m: np.ndarray, centre_xy=(0.0, 0.0)) -> float:
    """Degrees of body-frame field azimuth covered, in 30-degree bins, about `centre_xy`."""
    az = np.degrees(np.arctan2(m[:, 1] - centre_xy[1], m[:, 0] - centre_xy[0]))
    counts = np.histogram(az, bins=12, range=(-180, 180))[0]
    return 30.0 * float((counts >= max(3, len(m) // 200)).sum())


def _sqrt_spd(A: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(A)
    return (V * np.sqrt(w)) @ V.T


def _fit_3d(m: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    x, y, z = m.T
    D = np.stack([x * x, y * y, z * z, 2 * y * z, 2 * x * z, 2 * x * y, 2 * x, 2 * y, 2 * z], axis=1)
    v = np.linalg.lstsq(D, np.ones(len(m)), rcond=None)[0]
    A = np.array([[v[0], v[5], v[4]], [v[5], v[1], v[3]], [v[4], v[3], v[2]]])
    if np.linalg.eigvalsh(A).min() <= 0:
        return None
    centre = -np.linalg.solve(A, v[6:9])
    A = A / (1.0 + centre @ A @ centre)
    if np.linalg.eigvalsh(A).min() <= 0:
        return None
    W = _sqrt_spd(A)
    return centre, W / np.cbrt(np.linalg.det(W))


def _fit_2d(m: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    x, y = m[:, 0], m[:, 1]
    D = np.stack([x * x, y * y, 2 * x * y, 2 * x, 2 * y], axis=1)
    v = np.linalg.lstsq(D, np.ones(len(m)), rcond=None)[0]
    A = np.array([[v[0], v[2]], [v[2], v[1]]])
    if np.linalg.eigvalsh(A).min() <= 0:
        return None
    c = -np.linalg.solve(A, v[3:5])
    A = A / (1.0 + c @ A @ c)
    if np.linalg.eigvalsh(A).min() <= 0:
        return None
    W2 = _sqrt_spd(A)
    W = np.eye(3)
    W[:2, :2] = W2 / np.sqrt(np.linalg.det(W2))
    return np.array([c[0], c[1], 0.0]), W


def calibrate(m: np.ndarray) -> MagCalibration:
    """The calibration of raw samples m (N,3) (body frame, any unit), applied (`applied`) only when the turns
    cover enough headings and the fit makes the magnitude steadier."""
    m = np.asarray(m, float)
    m = m[np.all(np.isfinite(m), axis=1)]
    if len(m) < MIN_SAMPLES:
        return MagCalibration("none", samples=len(m), reason=f"{len(m)} samples, {MIN_SAMPLES} needed")
    var = np.linalg.eigvalsh(np.cov((m - m.mean(0)).T))
    planar = var[0] < PLANAR_RATIO * var[-1]
    fitted = _fit_2d(m) if planar else _fit_3d(m)
    before = _spread(m[:, :2]) if planar else _spread(m)
    if fitted is None:
        span = heading_span_deg(m, m[:, :2].mean(axis=0))
        why = (f"turns over {span:.0f} deg of heading, {MIN_HEADING_SPAN_DEG:.0f} needed" if span < MIN_HEADING_SPAN_DEG
               else "the samples do not lie on an ellipsoid (iron nearby)")
        return MagCalibration("2d" if planar else "3d", samples=len(m), spread_before=before, heading_span_deg=span,
                              reason=why)
    offset, W = fitted
    cal = MagCalibration("2d" if planar else "3d", offset, W, before, samples=len(m),
                         heading_span_deg=heading_span_deg(m, offset[:2]))
    calibrated = cal.apply(m)
    cal.spread_after = _spread(calibrated[:, :2]) if planar else _spread(calibrated)
    if cal.heading_span_deg < MIN_HEADING_SPAN_DEG:
        cal.reason = f"turns over {cal.heading_span_deg:.0f} deg of heading, {MIN_HEADING_SPAN_DEG:.0f} needed"
    elif not cal.spread_after < 0.9 * cal.spread_before:
        cal.reason = "the fit does not make the field's magnitude steadier"
    elif cal.spread_after > MAX_SPREAD_AFTER:
        cal.reason = (f"the magnitude still varies by {100 * cal.spread_after:.0f} % after the fit: the field is "
                      "disturbed from outside the vehicle (iron nearby), which no calibration removes")
    else:
        cal.applied = True
        cal.reason = ("rolls, pitches and turns: hard and soft iron in 3D" if not planar else
                      "turns about the vertical only: horizontal hard and soft iron, z as measured")
    return cal
