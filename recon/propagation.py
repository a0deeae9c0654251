"""Dense stereo by best-first propagation from seed matches (Lhuillier & Quan).

The method of the shallow-water rig paper, on a rectified grey pair:
1. Harris points with an adaptive threshold in both images (`harris.py`);
2. seed matches by correlation along the epipolar band (`seed_matching.py`);
3. outliers removed by local flow statistics (`flow_filter.py`);
4. propagation: the best-scoring match is expanded first; each 4-neighbour of a
   matched pixel tries the disparities d-1, d, d+1 (disparity continuity), and the
   best of them is accepted when its ZNCC is high enough, the window has texture,
   and the right pixel is still free (uniqueness). Each accepted match is a new
   seed. Growth is limited to `radius_px` around the initial seeds, so no depth is
   invented in textureless water;
5. sub-pixel refinement by a parabola through the ZNCC at d-1, d, d+1; near depth steps
   each pixel is re-decided between the surfaces that meet there with adaptive support
   weights (`refine.py`: no foreground fattening); a left-right consistency check against
   the same propagation run from the right image; speckles removed, half-occluded runs given
   the background's disparity and small enclosed holes filled (`refine.py`).
Disparity follows x_right = x_left - d, NaN where there is no match.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field as dc_field
from functools import partial

import cv2
import numba as nb
import numpy as np

from recon.correlation import WindowStats, zncc, zncc3, zssd
from recon.flow_filter import FlowFilterConfig, flow_inliers
from recon.harris import HarrisConfig, detect_harris
from recon.interpolate import interpolate_weak, peak_ratio
from recon.refine import fill_occlusions, fill_small_holes, redecide_steps, step_band, support_lut
from recon.seed_matching import SeedMatchConfig, match_seeds
from stereo_rig.core.config import field, non_negative, positive


@dataclass(frozen=True)
class PropagationConfig:
    """All settings of the propagation method; sub-tables in configs/stereo.toml."""
    window_radius: int = field(2, lambda v: 1 <= v <= 7, "1 to 7 px")
    min_ncc: float = field(0.6, lambda v: -1 < v < 1, "in (-1, 1)")
    min_texture_std: float = field(1.5, lambda v: v >= 0, "grey levels, non-negative")
    radius_px: float = field(100.0, positive)
    flat_max_rms: float = field(3.0, lambda v: v >= 0, "grey levels, non-negative")
    # One right pixel per left pixel at integer resolution: strict, and too strict on slanted
    # surfaces (foreshortening maps two left pixels to one right pixel); the left-right
    # check does the job of uniqueness when it is off.
    unique: bool = False
    left_right_check: bool = True
    left_right_tolerance_px: float = field(2.0, non_negative)
    speckle_size_px: int = field(100, lambda v: v >= 0, "non-negative (0: off)")
    speckle_range_px: float = field(1.0, positive)
    # Matches within this many px (along the row) of a disparity step that lie on its near
    # side are dropped: a correlation window straddling an occlusion edge fattens the foreground.
    edge_trim_px: int = field(0, lambda v: v >= 0, "non-negative (0: off)")
    # Near disparity steps (4-neighbours at least step_px apart, within step_band_px) each
    # pixel is re-decided between the surfaces that meet there by ZNCC with adaptive support
    # weights (recon/refine.py): a (2 support_radius + 1)^2 window whose pixels count by
    # exp(-|grey difference to the centre| / support_gamma) in each image.
    step_band_px: int = field(4, lambda v: v >= 0, "non-negative (0: off)")
    step_px: int = field(2, lambda v: v >= 1, "at least 1")
    support_radius: int = field(3, lambda v: 1 <= v <= 10, "1 to 10 px")
    support_gamma: float = field(3.5, lambda v: v > 0, "grey levels, positive")
    # Empty runs along a row beside a nearer surface on their right, no wider than the disparity
    # jump + occlusion_slack_px, are half-occlusions: they get the background's disparity.
    fill_occlusions: bool = True
    occlusion_slack_px: int = field(5, non_negative)
    # Enclosed holes up to fill_max_area_px whose border spans <= fill_max_range_px are filled.
    fill_max_area_px: int = field(200, lambda v: v >= 0, "non-negative (0: off)")
    fill_max_range_px: float = field(4.0, non_negative)
    # Weakly localised pixels (NCC peak curvature over mismatch below min_peak_ratio; filled holes) take
    # the membrane interpolation of the well-localised ones around them (recon/interpolate.py).
    min_peak_ratio: float = field(10.0, non_negative)
    interpolation_sweeps: int = field(10, lambda v: 1 <= v <= 1000, "1 to 1000")
    harris: HarrisConfig = dc_field(default_factory=HarrisConfig)
    seeds: SeedMatchConfig = dc_field(default_factory=SeedMatchConfig)
    flow: FlowFilterConfig = dc_field(default_factory=FlowFilterConfig)


N_LEVELS = 64  # score levels of the best-first queue; level 0 holds flat-area continuations


@nb.njit(cache=True, nogil=True)
def _grow(A, mA, nA, B, mB, nB, r, sx, sy, sd, ss, allowed, d_min, d_max, min_ncc, min_norm, flat_mse, unique):
    """Best-first growth; returns integer disparity (-1 where none) on the grid of A.

    The queue is a bucket queue over N_LEVELS score levels (each pixel enters once),
    so growth order is best-first to 1/N_LEVELS of the NCC range. Where no candidate
    reaches min_ncc (flat or faint texture, norm below min_norm or noisy NCC), the
    pixel may still continue its parent's surface (its disparity first, then d -+ 1)
    if the zero-mean windows agree within flat_mse (grey levels^2; an offset between
    the cameras does not matter); such matches enter at level 0, after every
    well-correlated one. Also returns, per pixel, the NCC at d-1, d, d+1 of its accepted
    disparity d where the growth computed them (NaN elsewhere), for the sub-pixel step.
    """
    h, w = A.shape
    disp = np.full((h, w), -1, np.int32)
    curve = np.full((h, w, 3), np.nan, np.float32)
    cs = np.empty(3, np.float64)
    taken = np.zeros((h, w), np.bool_)
    cap = h * w + 1
    qx, qy, qd = np.empty(cap, np.int32), np.empty(cap, np.int32), np.empty(cap, np.int32)
    nxt = np.empty(cap, np.int32)
    head = np.full(N_LEVELS, -1, np.int32)
    n, top = 0, 0
    scale = (N_LEVELS - 2) / (1.0 - min_ncc)
    for k in range(sx.shape[0]):
        x, y, d = sx[k], sy[k], sd[k]
        if disp[y, x] >= 0 or taken[y, x - d]:
            continue
        disp[y, x] = d
        taken[y, x - d] = True
        b = min(N_LEVELS - 1, 1 + int((ss[k] - min_ncc) * scale))
        qx[n], qy[n], qd[n], nxt[n] = x, y, d, head[b]
        head[b] = n
        n += 1
        top = max(top, b)
    du = (1, -1, 0, 0)
    dv = (0, 0, 1, -1)
    while top >= 0:
        i = head[top]
        if i < 0:
            top -= 1
            continue
        head[top] = nxt[i]
        x, y, d = qx[i], qy[i], qd[i]
        for k in range(4):
            u, v = x + du[k], y + dv[k]
            if u < r or u >= w - r or v < r or v >= h - r or disp[v, u] >= 0 or not allowed[v, u]:
                continue
            best, best_d = min_ncc, -1
            cs[:] = np.nan                  # NCC at d-1, d, d+1
            if nA[v, u] >= min_norm and r < u - d < w - r - 1:
                zncc3(A, mA, nA, B, mB, nB, v, u, u - d, r, cs)
                for step in range(3):
                    dd = d + (0, -1, 1)[step]
                    if dd < d_min or dd > d_max or (unique and taken[v, u - dd]) or nB[v, u - dd] < min_norm:
                        continue
                    if cs[dd - d + 1] > best:
                        best, best_d = cs[dd - d + 1], dd
            level = min(N_LEVELS - 1, 1 + int((best - min_ncc) * scale))
            if best_d < 0:
                level = 0
                for step in range(3):
                    dd = d + (0, -1, 1)[step]
                    ur = u - dd
                    if dd < d_min or dd > d_max or ur < r or ur >= w - r or (unique and taken[v, ur]):
                        continue
                    if zssd(A, mA, nA, B, mB, nB, v, u, ur, r) <= flat_mse:
                        best_d = dd          # the parent's disparity first: continuity
                        break
            if best_d < 0:
                continue
            disp[v, u] = best_d
            taken[v, u - best_d] = True
            for j in range(3):
                e = best_d - d + j          # index in cs of best_d - 1 + j
                if 0 <= e <= 2:
                    curve[v, u, j] = cs[e]
            b = level
            qx[n], qy[n], qd[n], nxt[n] = u, v, best_d, head[b]
            head[b] = n
            n += 1
            top = max(top, b)
    return disp, curve


@nb.njit(cache=True, nogil=True)
def _subpixel(A, mA, nA, B, mB, nB, r, disp, curve):
    """(float disparity, peak ratio): parabola through the NCC at d-1, d, d+1 (NaN where disp < 0), and
    how well that curve localises the match (`interpolate.peak_ratio`; NaN where there is no curve).

    curve: NCC at d-1, d, d+1 already known from the growth (NaN: compute it here).
    """
    h, w = disp.shape
    out = np.full((h, w), np.nan, np.float32)
    ratio = np.full((h, w), np.nan, np.float32)
    for y in range(h):
        for x in range(w):
            d = disp[y, x]
            if d < 0:
                continue
            out[y, x] = d
            if x - d - 1 < r or x - d + 1 >= w - r:
                continue
            cm, c0, cp = curve[y, x, 0], curve[y, x, 1], curve[y, x, 2]
            if np.isnan(c0):
                c0 = zncc(A, mA, nA, B, mB, nB, y, x, x - d, r)
            if np.isnan(cm):
                cm = zncc(A, mA, nA, B, mB, nB, y, x, x - d + 1, r)
            if np.isnan(cp):
                cp = zncc(A, mA, nA, B, mB, nB, y, x, x - d - 1, r)
            ratio[y, x] = peak_ratio(cm, c0, cp)
            den = cm - 2.0 * c0 + cp
            if den < 0:
                out[y, x] = d + min(0.5, max(-0.5, 0.5 * (cm - cp) / den))
    return out, ratio


@nb.njit(cache=True, nogil=True)
def _peak_ratios_at(A, mA, nA, B, mB, nB, r, disp, where, ratio):
    """ratio[y, x] = the peak ratio of the NCC curve at the nearest integer of disp[y, x], where `where` holds."""
    h, w = disp.shape
    cs = np.empty(3, np.float64)
    for y in range(r, h - r):
        for x in range(r, w - r):
            if not where[y, x]:
                continue
            xb = x - int(np.rint(disp[y, x]))
            if r < xb < w - r - 1:
                zncc3(A, mA, nA, B, mB, nB, y, x, xb, r, cs)
                ratio[y, x] = peak_ratio(cs[0], cs[1], cs[2])
            else:
                ratio[y, x] = np.nan


def _reach(shape: tuple[int, int], x: np.ndarray, y: np.ndarray, radius_px: float) -> np.ndarray:
    """Pixels within radius_px of any seed (x, y)."""
    mask = np.full(shape, 255, np.uint8)
    mask[y, x] = 0
    return cv2.distanceTransform(mask, cv2.DIST_L2, 5) <= radius_px


def _propagate_one_way(sa: WindowStats, sb: WindowStats, x, y, *, d, s, d_min, d_max, cfg, ratios=True):
    """(float disparity, peak ratio) on the grid of `sa` grown from seeds (x, y, d, ncc) towards `sb`; the ratio
    is left stale where the step re-decision moved a pixel unless `ratios`."""
    order = np.argsort(-s, kind="stable")
    x, y, d, s = x[order], y[order], d[order], s[order]
    allowed = _reach(sa.image.shape, x, y, cfg.radius_px)
    min_norm = cfg.min_texture_std * (2 * cfg.window_radius + 1)
    disp, curve = _grow(sa.image, sa.mean, sa.norm, sb.image, sb.mean, sb.norm, cfg.window_radius,
                        x, y, d, s.astype(np.float64), allowed, d_min, d_max, cfg.min_ncc, min_norm,
                        cfg.flat_max_rms ** 2, cfg.unique)
    sub, ratio = _subpixel(sa.image, sa.mean, sa.norm, sb.image, sb.mean, sb.norm, cfg.window_radius, disp, curve)
    if cfg.step_band_px == 0:
        return sub, ratio
    lo, hi = step_band(disp, cfg.step_band_px, cfg.step_px)
    out = redecide_steps(sa.image, sb.image, disp, lo, hi, sub, cfg.step_px, cfg.support_radius,
                         support_lut(cfg.support_gamma), d_min, d_max)
    if ratios and cfg.min_peak_ratio > 0:
        _peak_ratios_at(sa.image, sa.mean, sa.norm, sb.image, sb.mean, sb.norm, cfg.window_radius, out,
                        np.isfinite(out) & (out != sub), ratio)
    return out, ratio


@nb.njit(cache=True, nogil=True)
def _left_right_consistent(dl, dr, tolerance_px):
    """Mask of left pixels whose match in the right map points back within tolerance."""
    h, w = dl.shape
    mask = np.zeros((h, w), np.bool_)
    for y in range(h):
        for x in range(w):
            d = dl[y, x]
            if np.isfinite(d):
                xr = int(np.rint(x - d))
                mask[y, x] = 0 <= xr < w and abs(dr[y, xr] - d) <= tolerance_px
    return mask


def seed_matches(stats_l: WindowStats, stats_r: WindowStats, d_min: int, d_max: int, cfg: PropagationConfig):
    """Steps 1-2: seed matches (x, y, d, ncc) of the Harris points, on the left grid."""
    pts_l = detect_harris(stats_l.image, cfg.harris)
    pts_r = detect_harris(stats_r.image, cfg.harris)
    return match_seeds(stats_l, stats_r, pts_l, pts_r, d_min, d_max, cfg.seeds)


def trim_edges(disp: np.ndarray, trim_px: int, step_px: float = 2.0) -> np.ndarray:
    """`disp` without matches more than step_px nearer than a match within trim_px on their row."""
    if trim_px <= 0:
        return disp
    far = cv2.erode(np.where(np.isfinite(disp), disp, np.inf).astype(np.float32), np.ones((1, 2 * trim_px + 1), np.uint8))
    disp[np.isfinite(disp) & (disp > far + step_px)] = np.nan
    return disp


def match_propagation(left: np.ndarray, right: np.ndarray, max_disparity: int,
                      cfg: PropagationConfig = PropagationConfig(), min_disparity: int = 0) -> np.ndarray:
    """Disparity (float32, NaN where unmatched, x_right = x_left - d) of a rectified grey pair."""
    r = cfg.window_radius
    stats_l, stats_r = WindowStats.of(left, r), WindowStats.of(right, r)
    x, y, d, s = seed_matches(stats_l, stats_r, min_disparity, max_disparity, cfg)
    return disparity_from_seeds(stats_l, stats_r, x, y, d, s, min_disparity, max_disparity, cfg)


def disparity_from_seeds(stats_l: WindowStats, stats_r: WindowStats, x, y, d, s, d_min: int, d_max: int,
                         cfg: PropagationConfig) -> np.ndarray:
    """Steps 3-5 from seed matches (x, y, d, ncc) on the left grid: outliers removed by local flow statistics,
    propagation both ways, the left-right check and cleaning; float32 disparity, NaN unmatched."""
    keep = flow_inliers(np.stack([x, y], 1), -d.astype(np.float64), cfg.flow) & (s >= cfg.min_ncc)
    x, y, d, s = x[keep], y[keep], d[keep], s[keep]
    grow = partial(_propagate_one_way, d=d, s=s, d_min=d_min, d_max=d_max, cfg=cfg)
    if not cfg.left_right_check:
        return _clean(*grow(stats_l, stats_r, x, y), cfg)
    w = stats_l.image.shape[1]
    with ThreadPoolExecutor(2) as pool:      # the numba kernels release the GIL: one core each
        right_run = pool.submit(grow, stats_r.mirrored(), stats_l.mirrored(), w - 1 - (x - d), y, ratios=False)
        dl, ratio = grow(stats_l, stats_r, x, y)
        dr = right_run.result()[0][:, ::-1]
    dl[~_left_right_consistent(dl, dr, cfg.left_right_tolerance_px)] = np.nan
    return _clean(dl, ratio, cfg)


def _clean(disp: np.ndarray, ratio: np.ndarray, cfg: PropagationConfig) -> np.ndarray:
    """Speckles removed, edges trimmed, half-occlusions and small enclosed holes filled, weakly localised
    pixels interpolated. `ratio`: the peak ratio of each pixel's NCC curve (changed here)."""
    disp = trim_edges(remove_speckles(disp, cfg.speckle_size_px, cfg.speckle_range_px), cfg.edge_trim_px)
    ratio[~np.isfinite(disp)] = np.nan                # what is filled in below is weak
    if cfg.fill_occlusions:
        disp = fill_occlusions(disp, cfg.occlusion_slack_px)
    disp = fill_small_holes(disp, cfg.fill_max_area_px, cfg.fill_max_range_px)
    return interpolate_weak(disp, ratio, cfg.min_peak_ratio, cfg.step_px, cfg.interpolation_sweeps)


def remove_speckles(disp: np.ndarray, size_px: int, range_px: float) -> np.ndarray:
    """`disp` with connected regions (disparity steps <= range_px) smaller than size_px set to NaN."""
    if size_px <= 0:
        return disp
    fixed = np.where(np.isfinite(disp), np.rint(disp * 16), -16).astype(np.int16)
    cv2.filterSpeckles(fixed, -16, size_px, int(round(range_px * 16)))
    disp[fixed == -16] = np.nan
    return disp
