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


@nb.njit(cache=True, nogil=True, inline="always")
def _chained(a, b, step_px):
    """Two neighbours on one surface: both finite and less than step_px apart (False for NaN)."""
    return abs(a - b) < step_px


@nb.njit(cache=True, nogil=True)
def _line_starts(disp, weak, step_px):
    """Start values of the membrane: at each weak pixel, the mean of the linear interpolations along its row and
    its column between the nearest well-localised pixels, weighted by 1 / their distance, where both ends are
    well localised and no step (>= step_px) lies between; elsewhere disp."""
    h, w = disp.shape
    acc = np.zeros((h, w), np.float32)
    wsum = np.zeros((h, w), np.float32)
    for y in range(h):                          # rows
        last = -1                               # the last well-localised pixel chained to x
        for x in range(w):
            if x > 0 and not _chained(disp[y, x], disp[y, x - 1], step_px):
                last = -1
            if weak[y, x] or not np.isfinite(disp[y, x]):
                continue
            if last >= 0 and x - last > 1:
                n = x - last
                for m in range(last + 1, x):
                    acc[y, m] += (disp[y, last] + (disp[y, x] - disp[y, last]) * (m - last) / n) / n
                    wsum[y, m] += 1.0 / n
            last = x
    last = np.full(w, -1, np.int64)            # columns, streamed row by row
    for y in range(h):
        for x in range(w):
            if y > 0 and not _chained(disp[y, x], disp[y - 1, x], step_px):
                last[x] = -1
            if weak[y, x] or not np.isfinite(disp[y, x]):
                continue
            t = last[x]
            if t >= 0 and y - t > 1:
                n = y - t
                for m in range(t + 1, y):
                    acc[m, x] += (disp[t, x] + (disp[y, x] - disp[t, x]) * (m - t) / n) / n
                    wsum[m, x] += 1.0 / n
            last[x] = y
    start = disp.copy()
    for y in range(h):
        for x in range(w):
            if wsum[y, x] > 0:
                start[y, x] = acc[y, x] / wsum[y, x]
    return start


@nb.njit(cache=True, nogil=True)
def _membrane(disp, start, weak, step_px, sweeps):
    """`sweeps` SOR sweeps of the Laplace equation over the weak pixels, others fixed; float32 map."""
    h, w = disp.shape
    d, out = disp.ravel(), start.copy().ravel()
    n_weak = np.count_nonzero(weak)
    idx = np.empty(n_weak, np.int32)
    links = np.empty(n_weak, np.uint8)        # bits: up, down, left, right neighbour coupled
    n = 0
    for y in range(h):
        for x in range(w):
            if not weak[y, x]:
                continue
            p, c, b = y * w + x, disp[y, x], 0
            if y > 0 and abs(d[p - w] - c) < step_px:     # False for NaN
                b |= 1
            if y < h - 1 and abs(d[p + w] - c) < step_px:
                b |= 2
            if x > 0 and abs(d[p - 1] - c) < step_px:
                b |= 4
            if x < w - 1 and abs(d[p + 1] - c) < step_px:
                b |= 8
            if b:
                idx[n], links[n] = p, b
                n += 1
    inv = np.float32(1.0) / np.array([1, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3, 3, 4], np.float32)
    omega = np.float32(OMEGA)
    for _ in range(sweeps):
        for k in range(n):
            p, b = idx[k], links[k]
            s = np.float32(0.0)
            if b & 1:
                s += out[p - w]
            if b & 2:
                s += out[p + w]
            if b & 4:
                s += out[p - 1]
            if b & 8:
                s += out[p + 1]
            out[p] += omega * (s * inv[b] - out[p])
    return out.reshape(h, w)


def interpolate_weak(disp: np.ndarray, ratio: np.ndarray, min_ratio: float, step_px: float,
                     sweeps: int) -> np.ndarray:
    """`disp` (float32 px, NaN none) with its weakly localised pixels (peak ratio below min_ratio, or NaN:
    no curve, such as filled holes) interpolated from the well-localised ones; min_ratio 0 is off."""
    weak = np.isfinite(disp) & ~(ratio >= min_ratio)
    if min_ratio <= 0 or not weak.any():
        return disp
    step = np.float32(step_px)
    return _membrane(disp, _line_starts(disp, weak, step), weak, step, sweeps)
