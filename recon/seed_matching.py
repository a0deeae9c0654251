"""Sparse stereo matching of interest points by correlation along the epipolar band.

Each left point is compared with the right points whose row lies within `band_px`
of its own and whose disparity (x_left - x_right) is in range; a match must be the
mutual best, pass the criterion's cost limit and be distinct (best cost below
`ratio` times the second best). Its disparity is then refined to the integer with
the best ZNCC on the left point's row, which is what propagation grows from.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numba as nb
import numpy as np

from recon.correlation import CRITERIA, WindowStats, window_cost, zncc
from stereo_rig.core.config import field, non_negative


@dataclass(frozen=True)
class SeedMatchConfig:
    """Seed matching settings; `max_cost` is in the criterion's own units (see correlation.py)."""
    criterion: Literal["ssd", "zncc", "znssd"] = "zncc"
    band_px: int = field(1, non_negative)
    max_cost_ssd: float = field(400.0, lambda v: v > 0, "positive, grey levels^2")
    max_cost_zncc: float = field(0.2, lambda v: 0 < v <= 2, "in (0, 2]")
    ratio: float = field(0.8, lambda v: 0 < v <= 1, "in (0, 1]")
    refine_px: int = field(2, non_negative)

    def max_cost(self) -> float:
        """The cost limit on the scale of the chosen criterion."""
        return {"ssd": self.max_cost_ssd, "zncc": self.max_cost_zncc, "znssd": 2 * self.max_cost_zncc}[self.criterion]


@nb.njit(cache=True)
def _candidate_costs(code, A, mA, nA, B, mB, nB, r, pl, pr, row_start, d_min, d_max, band):
    """(left index, right index, cost) of every admissible pair; right points sorted by row."""
    h, w = A.shape
    li, ri, cost = [], [], []
    for i in range(pl.shape[0]):
        xl, yl = pl[i, 0], pl[i, 1]
        for yr in range(max(r, yl - band), min(h - r - 1, yl + band) + 1):
            for j in range(row_start[yr], row_start[yr + 1]):
                xr = pr[j, 0]
                d = xl - xr
                if d < d_min or d > d_max or xr < r or xr >= w - r:
                    continue
                c = window_cost(code, A, mA, nA, B, mB, nB, yl, xl, yr, xr, r)
                if np.isfinite(c):
                    li.append(i)
                    ri.append(j)
                    cost.append(c)
    return np.array(li, np.int64), np.array(ri, np.int64), np.array(cost, np.float64)


@nb.njit(cache=True)
def _refine_on_row(A, mA, nA, B, mB, nB, r, xl, yl, d0, d_min, d_max, reach):
    """(disparity, NCC) of the best integer disparity within `reach` of each d0 on the left row."""
    w = A.shape[1]
    n = xl.shape[0]
    d_out = np.empty(n, np.int64)
    s_out = np.empty(n, np.float64)
    for k in range(n):
        best, best_d = -2.0, d0[k]
        for d in range(max(d_min, d0[k] - reach), min(d_max, d0[k] + reach) + 1):
            xr = xl[k] - d
            if xr < r or xr >= w - r:
                continue
            s = zncc(A, mA, nA, B, mB, nB, yl[k], xl[k], xr, r)
            if s > best:
                best, best_d = s, d
        d_out[k], s_out[k] = best_d, best
    return d_out, s_out


def _best_per(index: np.ndarray, cost: np.ndarray, n: int) -> np.ndarray:
    """Row in (index, cost) of the lowest cost for each value of index (-1 where none)."""
    order = np.lexsort((cost, index))
    first = np.full(n, -1, np.int64)
    idx_sorted = index[order]
    starts = np.r_[0, np.flatnonzero(np.diff(idx_sorted)) + 1] if len(order) else np.array([], np.int64)
    first[idx_sorted[starts]] = order[starts]
    return first


def _second_cost(li: np.ndarray, ri: np.ndarray, cost: np.ndarray, best: np.ndarray, pr: np.ndarray) -> np.ndarray:
    """For each left point, the lowest cost of a candidate more than 1 px from its best (inf if none)."""
    bx = pr[ri[best[li]], 0]
    far = np.abs(pr[ri, 0] - bx) > 1
    second = np.full(len(best), np.inf)
    np.minimum.at(second, li[far], cost[far])
    return second


def select_matches(li: np.ndarray, ri: np.ndarray, cost: np.ndarray, n_left: int, pr: np.ndarray,
                   cfg: SeedMatchConfig) -> np.ndarray:
    """Rows of the candidates (left point li, right point ri of pr, cost) kept as matches: each the mutual best
    of its two points, within the cost limit and distinct (below cfg.ratio times the next candidate more than
    1 px away)."""
    best_l = _best_per(li, cost, n_left)
    best_r = _best_per(ri, cost, len(pr))
    has = best_l >= 0
    rows = best_l[has]
    mutual = best_r[ri[rows]] == rows
    second = _second_cost(li, ri, cost, best_l, pr)[has]
    return rows[mutual & (cost[rows] <= cfg.max_cost()) & (cost[rows] < cfg.ratio * second)]


def match_seeds(stats_l: WindowStats, stats_r: WindowStats, pts_l: np.ndarray, pts_r: np.ndarray,
                d_min: int, d_max: int, cfg: SeedMatchConfig = SeedMatchConfig()):
    """Seed matches of interest points: (x, y, disparity, ncc) arrays, on the left grid.

    pts_l, pts_r: (x, y) int N x 2 in their images. Disparities are integers in [d_min, d_max].
    """
    h = stats_l.image.shape[0]
    pr = pts_r[np.argsort(pts_r[:, 1], kind="stable")]
    row_start = np.searchsorted(pr[:, 1], np.arange(h + 1)).astype(np.int64)
    A, B, r = stats_l, stats_r, stats_l.radius
    li, ri, cost = _candidate_costs(CRITERIA[cfg.criterion], A.image, A.mean, A.norm, B.image, B.mean, B.norm,
                                    r, pts_l.astype(np.int64), pr.astype(np.int64), row_start, d_min, d_max, cfg.band_px)
    empty = np.array([], np.int64)
    if len(li) == 0:
        return empty, empty, empty, np.array([], np.float64)
    rows = select_matches(li, ri, cost, len(pts_l), pr, cfg)
    xl, yl = pts_l[li[rows], 0].astype(np.int64), pts_l[li[rows], 1].astype(np.int64)
    d0 = xl - pr[ri[rows], 0]
    d, s = _refine_on_row(A.image, A.mean, A.norm, B.image, B.mean, B.norm, r, xl, yl, d0, d_min, d_max, cfg.refine_px)
    return xl, yl, d, s
