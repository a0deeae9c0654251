"""Disparity of weakly localised pixels, interpolated from the well-localised ones around them.

ZNCC is blind to gain and offset, so it cannot localise a window whose grey levels are flat or a
linear ramp (a shifted ramp is the same ramp plus an offset): in low-contrast areas (the white and
black fields of a checkerboard, silt, sand under water) the scores at d-1, d, d+1 are all close
to 1 and the integer choice and the parabola follow noise and the small differences between the
two cameras. How well a match is localised shows in its NCC curve: the peak's curvature
2 c(d) - c(d-1) - c(d+1) against its mismatch 1 - c(d). Pixels whose ratio is below a threshold
keep their surface (the growth put them there) but get their value from their neighbours: the
disparity of each connected weak area is the membrane (discrete Laplace) solution with the
well-localised pixels around it fixed, which holds a plane exactly. Neighbours are coupled only
when they are less than `step_px` apart, so depth steps are not smoothed over.

The start values come from linear interpolation along rows and columns between well-localised
ends (exact on a plane), then a few sweeps of successive over-relaxation converge the membrane.
"""
from __future__ import annotations

import numba as nb
import numpy as np

MISMATCH_EPS = 1e-3   # added to 1 - c(d), so a perfect match of a flat curve is not divided by zero
OMEGA = 1.8           # over-relaxation factor of the sweeps


@nb.njit(cache=True, nogil=True, inline="always")
def peak_ratio(cm, c0, cp):
    """Curvature of the NCC peak over its mismatch, (2 c0 - cm - cp) / (1 - c0 + eps); 0 where c0 is not the
    highest of the three (the peak lies farther off), NaN without a curve."""
    if c0 < cm or c0 < cp:
        return 0.0
    return (2.0 * c0 - cm - cp) / (1.0 - c0 + MISMATCH_EPS)


@nb.njit(cache=True, nogil=True)
def _line_starts(disp, weak, step_px, acc, wsum, along_columns):
    """Add to acc / wsum the linear interpolation, weighted by 1 / run length, of each run of weak pixels
    along a row (column) between two well-localised ends, with no step (>= step_px) on the way."""
    h, w = disp.shape
    lines, length = (w, h) if along_columns else (h, w)
    for i in range(lines):
        j = 0
        while j < length:
            y, x = (j, i) if along_columns else (i, j)
            if weak[y, x] or not np.isfinite(disp[y, x]):
                j += 1
                continue
            k, closed = j + 1, False
            while k < length:
                y2, x2 = (k, i) if along_columns else (i, k)
                y1, x1 = (k - 1, i) if along_columns else (i, k - 1)
                if not np.isfinite(disp[y2, x2]) or abs(disp[y2, x2] - disp[y1, x1]) >= step_px:
                    break
                if not weak[y2, x2]:
                    closed = True
                    break
                k += 1
            if closed and k > j + 1:
                ya, xa = (j, i) if along_columns else (i, j)
                yb, xb = (k, i) if along_columns else (i, k)
                da, db, n = disp[ya, xa], disp[yb, xb], k - j
                for m in range(j + 1, k):
                    y3, x3 = (m, i) if along_columns else (i, m)
                    acc[y3, x3] += (da + (db - da) * (m - j) / n) / n
                    wsum[y3, x3] += 1.0 / n
            j = k if closed else max(k, j + 1)


@nb.njit(cache=True, nogil=True)
def _membrane(disp, start, weak, step_px, sweeps):
    """`sweeps` SOR sweeps of the Laplace equation over the weak pixels, others fixed; float32 map."""
    h, w = disp.shape
    flat_d, out = disp.ravel(), start.ravel().copy()
    idx = np.flatnonzero(weak.ravel())
    nbr = np.full((idx.shape[0], 4), -1, np.int64)
    count = np.zeros(idx.shape[0], np.int32)
    for k in range(idx.shape[0]):
        p = idx[k]
        y, x = p // w, p % w
        for q, inside in ((p - w, y > 0), (p + w, y < h - 1), (p - 1, x > 0), (p + 1, x < w - 1)):
            if inside and np.isfinite(flat_d[q]) and abs(flat_d[q] - flat_d[p]) < step_px:
                nbr[k, count[k]] = q
                count[k] += 1
    for _ in range(sweeps):
        for k in range(idx.shape[0]):
            c = count[k]
            if c == 0:
                continue
            s = 0.0
            for j in range(c):
                s += out[nbr[k, j]]
            p = idx[k]
            out[p] += OMEGA * (s / c - out[p])
    return out.reshape(h, w)


def interpolate_weak(disp: np.ndarray, ratio: np.ndarray, min_ratio: float, step_px: float,
                     sweeps: int) -> np.ndarray:
    """`disp` (float32 px, NaN none) with its weakly localised pixels (peak ratio below min_ratio, or NaN:
    no curve, such as filled holes) interpolated from the well-localised ones; min_ratio 0 is off."""
    weak = np.isfinite(disp) & ~(ratio >= min_ratio)
    if min_ratio <= 0 or not weak.any():
        return disp
    acc, wsum = np.zeros(disp.shape, np.float64), np.zeros(disp.shape, np.float64)
    _line_starts(disp, weak, step_px, acc, wsum, False)
    _line_starts(disp, weak, step_px, acc, wsum, True)
    start = disp.copy()
    seen = wsum > 0
    start[seen] = acc[seen] / wsum[seen]
    return _membrane(disp, start, weak, float(step_px), sweeps).astype(np.float32)
