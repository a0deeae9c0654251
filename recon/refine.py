"""Refinement of a propagated disparity map at depth discontinuities, and filling of small holes.

A correlation window that straddles a depth edge is ruled by the side with more contrast, so
propagation fattens a high-contrast foreground into its background (along rows and columns),
and the left-right check does not see it: both one-way maps are fattened alike. Near every
disparity step each pixel is re-decided between its own disparity and the other surface that
meets there, by ZNCC with adaptive support weights (Yoon & Kweon 2006): a window pixel counts
by exp(-|I - I_centre| / gamma) in both images, so the window keeps to the centre pixel's own
surface. Where the other surface wins, a parabola through the weighted scores gives its
sub-pixel value; elsewhere the plain ZNCC parabola stays.

Runs along a row that the left-right check left empty, with a nearer surface at their right end
and no wider than the disparity jump (plus a slack), are half-occlusions: the left camera sees
background there that the foreground hides from the right camera. They get the background's
disparity.

Small enclosed holes (left by the left-right check and by speckle removal inside one surface)
are filled from their border when they are no larger than `max_area_px` and the border spans at
most `max_range_px` of disparity; holes that reach the image border stay empty, so no depth is
added in open water.
"""
from __future__ import annotations

import cv2
import numba as nb
import numpy as np


SLACK = 0.05  # NCC by which the other surface may trail before its disparity -+ 1 is tried


def support_lut(gamma: float) -> np.ndarray:
    """Weights exp(-k / gamma) of a grey-level difference k = 0..255 (float32)."""
    return np.exp(-np.arange(256, dtype=np.float64) / gamma).astype(np.float32)


@nb.njit(cache=True, nogil=True, fastmath=True, inline="always")
def support_ncc(A, B, Bi, wa, y, xa, xb, r, lut):
    """NCC of the windows at (xa, y) in A and (xb, y) in B with adaptive support weights.

    `wa` holds the left weights lut[|A - A(xa, y)|] of the window (row-major); the right ones
    come from `lut` around B(xb, y) (Bi: B as integers). Returns -1 for a flat weighted window.
    """
    b0 = Bi[y, xb]
    sw = sa = sb = saa = sbb = sab = 0.0
    k = 0
    for i in range(-r, r + 1):
        for j in range(-r, r + 1):
            a = A[y + i, xa + j]
            b = B[y + i, xb + j]
            wt = wa[k] * lut[abs(Bi[y + i, xb + j] - b0)]
            k += 1
            wb = wt * b
            sw += wt
            sa += wt * a
            sb += wb
            saa += wt * a * a
            sbb += wb * b
            sab += wb * a
    va = saa - sa * sa / sw
    vb = sbb - sb * sb / sw
    if va <= 1e-3 or vb <= 1e-3:
        return -1.0
    return (sab - sa * sb / sw) / np.sqrt(va * vb)


@nb.njit(cache=True, nogil=True, fastmath=True)
def redecide_steps(A, B, disp, lo, hi, sub, step_px, r, lut, d_min, d_max):
    """Re-decide integer disparities `disp` (-1: none) where hi - lo >= step_px; returns the float map.

    lo / hi: lowest / highest disparity near each pixel; sub: the plain sub-pixel map. The
    pixel's own disparity and the other surface's (lo or hi, whichever is farther) are scored by
    weighted NCC; where the other wins, its disparity -+ 1 and a parabola through the weighted
    scores refine it, else the plain sub-pixel value stays.
    """
    h, w = disp.shape
    Ai = A.astype(np.int32)
    Bi = B.astype(np.int32)
    out = sub.copy()
    wa = np.empty((2 * r + 1) ** 2, np.float32)
    for y in range(r, h - r):
        for x in range(r, w - r):
            d = disp[y, x]
            if d < 0 or hi[y, x] - lo[y, x] < step_px:
                continue
            c = lo[y, x] if d - lo[y, x] > hi[y, x] - d else hi[y, x]
            if c < d_min + 1 or c > d_max - 1 or x - c - 1 < r or x - c + 1 >= w - r or x - d < r or x - d >= w - r:
                continue
            a0 = Ai[y, x]
            k = 0
            for i in range(-r, r + 1):
                for j in range(-r, r + 1):
                    wa[k] = lut[abs(Ai[y + i, x + j] - a0)]
                    k += 1
            own = support_ncc(A, B, Bi, wa, y, x, x - d, r, lut)
            s0 = support_ncc(A, B, Bi, wa, y, x, x - c, r, lut)
            if s0 < own - SLACK:                # clearly the own surface: skip the neighbours
                continue
            sm = support_ncc(A, B, Bi, wa, y, x, x - c + 1, r, lut)
            sp = support_ncc(A, B, Bi, wa, y, x, x - c - 1, r, lut)
            if max(s0, sm, sp) <= own:
                continue
            if sm > s0 and sm >= sp:            # the optimum lies one step off the surface's disparity
                c, sp, s0 = c - 1, s0, sm
                sm = support_ncc(A, B, Bi, wa, y, x, x - c + 1, r, lut) if c - 1 >= d_min and x - c + 1 < w - r else -1.0
            elif sp > s0:
                c, sm, s0 = c + 1, s0, sp
                sp = support_ncc(A, B, Bi, wa, y, x, x - c - 1, r, lut) if c + 1 <= d_max and x - c - 1 >= r else -1.0
            out[y, x] = c
            den = sm - 2.0 * s0 + sp
            if den < 0:
                out[y, x] = c + min(0.5, max(-0.5, 0.5 * (sm - sp) / den))
    return out


def step_band(disp: np.ndarray, band_px: int, step_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Lowest and highest integer disparity within band_px along the row and the column of each pixel.

    disp < 0 is none. Only pixels within band_px of a step get a range (elsewhere hi = lo): a
    step is a pair of valid 4-neighbours of the 3 x 3 median map (single outliers make none)
    that differ by at least step_px, so a slanted surface whose disparity climbs by one pixel
    every few pixels has none.
    """
    k = cv2.getStructuringElement(cv2.MORPH_CROSS, (2 * band_px + 1, 2 * band_px + 1))
    valid = disp >= 0
    f = cv2.medianBlur(disp.astype(np.float32), 3)
    hi = cv2.dilate(np.where(valid, f, -1e6).astype(np.float32), k)
    lo = cv2.erode(np.where(valid, f, 1e6).astype(np.float32), k)
    jx = (np.abs(np.diff(f, axis=1)) >= step_px) & valid[:, 1:] & valid[:, :-1]
    jy = (np.abs(np.diff(f, axis=0)) >= step_px) & valid[1:] & valid[:-1]
    step = np.zeros(disp.shape, np.uint8)
    step[:, 1:] |= jx
    step[:, :-1] |= jx
    step[1:] |= jy
    step[:-1] |= jy
    hi = np.where(cv2.dilate(step, k) > 0, hi, lo)
    return lo.astype(np.int32), hi.astype(np.int32)


@nb.njit(cache=True, nogil=True)
def fill_occlusions(disp, slack_px):
    """`disp` with half-occluded runs along each row given the background disparity (in place).

    A run of NaN [a, b) between valid pixels whose right end is nearer (jump = disp[b] -
    disp[a - 1] > 0) and whose width is at most jump + slack_px is what the left image sees and
    the right one does not (the foreground hides it). It takes the farther of disp[a - 2] and
    disp[a - 1]: the window of the pixel next to the run overlaps the occluded texture, which
    biases it towards the foreground. Runs at the image border stay empty.
    """
    h, w = disp.shape
    for y in range(h):
        x = 0
        while x < w:
            if np.isfinite(disp[y, x]):
                x += 1
                continue
            a = x
            while x < w and not np.isfinite(disp[y, x]):
                x += 1
            if a == 0 or x == w:
                continue
            jump = disp[y, x] - disp[y, a - 1]
            if 0 < jump and x - a <= jump + slack_px:
                back = disp[y, a - 1]
                if a >= 2 and disp[y, a - 2] < back:     # False for NaN
                    back = disp[y, a - 2]
                disp[y, a:x] = back
    return disp


@nb.njit(cache=True, nogil=True)
def _border_spans(disp, label, n):
    """Lowest and highest valid disparity 4-adjacent to each labelled hole (inf / -inf: none)."""
    h, w = disp.shape
    lo, hi = np.full(n, np.inf), np.full(n, -np.inf)
    for y in range(h):
        for x in range(w):
            if np.isfinite(disp[y, x]):
                continue
            k = label[y, x]
            for v, u in ((y, x - 1), (y, x + 1), (y - 1, x), (y + 1, x)):
                if 0 <= v < h and 0 <= u < w and np.isfinite(disp[v, u]):
                    lo[k] = min(lo[k], disp[v, u])
                    hi[k] = max(hi[k], disp[v, u])
    return lo, hi


def fill_small_holes(disp: np.ndarray, max_area_px: int, max_range_px: float) -> np.ndarray:
    """`disp` with enclosed NaN regions of <= max_area_px filled from their border.

    A hole is filled when its 4-connected border spans at most max_range_px of disparity and
    it does not touch the image border; values are the Gaussian-weighted (sigma 2 px) mean of
    the valid pixels around.
    """
    hole = ~np.isfinite(disp)
    if max_area_px <= 0 or not hole.any():
        return disp
    n, label, stats, _ = cv2.connectedComponentsWithStats(hole.astype(np.uint8), connectivity=4)
    lo, hi = _border_spans(disp, label, n)
    ok = (stats[:, cv2.CC_STAT_AREA] <= max_area_px) & (hi - lo <= max_range_px)
    ok[np.unique(np.concatenate([label[0], label[-1], label[:, 0], label[:, -1]]))] = False
    ok[0] = False                                   # label 0: the valid pixels
    fill = ok[label] & hole
    if not fill.any():
        return disp
    valid = (~hole).astype(np.float32)
    num = cv2.GaussianBlur(np.where(hole, 0, disp).astype(np.float32), (0, 0), 2.0)
    den = cv2.GaussianBlur(valid, (0, 0), 2.0)
    fill &= den > 1e-3
    disp[fill] = num[fill] / den[fill]
    return disp
