"""Window correlation between two grey images: SSD, ZNSSD and ZNCC.

All three are costs (lower is better) over a (2r+1)^2 window:
- SSD   = mean of (a - b)^2, in grey levels^2: cheapest, for colour-consistent rigs;
- ZNCC  = 1 - normalised cross-correlation, in [0, 2]: robust to gain and offset
          differences between the two cameras;
- ZNSSD = sum of squared differences of the zero-mean, unit-norm windows, which
          equals 2 * (1 - NCC): the same ranking as ZNCC on its own scale.
Window means and norms come from box filters once per image (`WindowStats`), so a
cost at one pixel pair needs only the cross term.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba as nb
import numpy as np

CRITERIA = {"ssd": 0, "zncc": 1, "znssd": 2}


@dataclass(frozen=True)
class WindowStats:
    """Per-pixel window mean and zero-mean norm sqrt(sum (a - mean)^2) of a float32 image."""
    image: np.ndarray
    mean: np.ndarray
    norm: np.ndarray
    radius: int

    @classmethod
    def of(cls, image: np.ndarray, radius: int) -> "WindowStats":
        img = np.ascontiguousarray(image, np.float32)
        k = (2 * radius + 1, 2 * radius + 1)
        n = float(k[0] * k[1])
        mean = cv2.boxFilter(img, cv2.CV_32F, k, borderType=cv2.BORDER_REFLECT)
        sq = cv2.boxFilter(img * img, cv2.CV_32F, k, borderType=cv2.BORDER_REFLECT)
        var = np.maximum(sq - mean * mean, 0.0) * n
        return cls(img, mean, np.sqrt(var).astype(np.float32), radius)

    def mirrored(self) -> "WindowStats":
        """The statistics of the left-right mirrored image (exact: the window is symmetric)."""
        flip = lambda a: np.ascontiguousarray(a[:, ::-1])
        return WindowStats(flip(self.image), flip(self.mean), flip(self.norm), self.radius)


@nb.njit(cache=True, inline="always")
def _centred_cross(A, mA, B, mB, y, xa, yb, xb, r):
    """sum (a - mean_a)(b - mean_b) over the windows at (xa, y) in A and (xb, yb) in B."""
    acc = 0.0
    for i in range(-r, r + 1):
        for j in range(-r, r + 1):
            acc += A[y + i, xa + j] * B[yb + i, xb + j]
    return acc - (2 * r + 1) * (2 * r + 1) * mA[y, xa] * mB[yb, xb]


@nb.njit(cache=True, inline="always")
def window_cost(code, A, mA, nA, B, mB, nB, y, xa, yb, xb, r):
    """Cost of the window at (xa, y) in A against (xb, yb) in B; +inf on flat windows for NCC."""
    if code == 0:
        acc = 0.0
        for i in range(-r, r + 1):
            for j in range(-r, r + 1):
                d = A[y + i, xa + j] - B[yb + i, xb + j]
                acc += d * d
        return acc / ((2 * r + 1) * (2 * r + 1))
    den = nA[y, xa] * nB[yb, xb]
    if den <= 1e-6:
        return np.inf
    ncc = _centred_cross(A, mA, B, mB, y, xa, yb, xb, r) / den
    return 2.0 * (1.0 - ncc) if code == 2 else 1.0 - ncc


@nb.njit(cache=True, inline="always")
def zncc(A, mA, nA, B, mB, nB, y, xa, xb, r):
    """Normalised cross-correlation in [-1, 1] of two windows on the same row; -1 when flat."""
    den = nA[y, xa] * nB[y, xb]
    if den <= 1e-6:
        return -1.0
    return _centred_cross(A, mA, B, mB, y, xa, y, xb, r) / den


@nb.njit(cache=True, inline="always")
def zssd(A, mA, nA, B, mB, nB, y, xa, xb, r):
    """Mean squared difference of two zero-mean windows on the same row (offset-invariant), grey levels^2."""
    cross = _centred_cross(A, mA, B, mB, y, xa, y, xb, r)
    return (nA[y, xa] ** 2 + nB[y, xb] ** 2 - 2.0 * cross) / ((2 * r + 1) * (2 * r + 1))


@nb.njit(cache=True, inline="always")
def zncc3(A, mA, nA, B, mB, nB, y, xa, xb, r, out):
    """NCC of the window at (xa, y) in A against (xb + 1, y), (xb, y), (xb - 1, y) in B, into out[0:3].

    For xb = xa - d these are the disparities d - 1, d, d + 1, in one pass over the window; -1
    where a window is flat. Needs r < xb < width - r - 1.
    """
    s0 = sm = sp = 0.0
    for i in range(-r, r + 1):
        for j in range(-r, r + 1):
            a = A[y + i, xa + j]
            sm += a * B[y + i, xb + 1 + j]
            s0 += a * B[y + i, xb + j]
            sp += a * B[y + i, xb - 1 + j]
    n = (2 * r + 1) * (2 * r + 1)
    for k, (acc, x) in enumerate(((sm, xb + 1), (s0, xb), (sp, xb - 1))):
        den = nA[y, xa] * nB[y, x]
        out[k] = (acc - n * mA[y, xa] * mB[y, x]) / den if den > 1e-6 else -1.0
