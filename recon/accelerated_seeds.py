"""The correlation stage of seed matching on torch: each left seed against every disparity of its band.

For a left seed (x, y), row offset o in [-band, band] and disparity d in [d_min, d_max], the volume holds
the criterion's cost of the left window at (x, y) against the right window at (x - d, y + o); the
integer-disparity refinement reads the NCC at o = 0 from the same pass. Seed matching then keeps, as
recon.seed_matching.match_seeds does, the pairs of Harris points: its costs are this volume sampled at the
right points, in the same order, so the selection is the same. Costs are computed with the CPU kernels'
operations (integer products summed exactly in float32 for uint8 images, then float64), so they are equal
to theirs bit for bit on such images.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from recon.accelerated_images import TorchStats
from recon.correlation import CRITERIA
from recon.seed_matching import SeedMatchConfig, select_matches

_CHUNK_ELEMENTS = 1 << 23       # float32 elements of one chunk's strips of right rows (32 MiB)


@dataclass(frozen=True)
class SeedScores:
    """Correlation of the left seeds of a batch, the seeds of all pairs one after the other.

    cost: (N, 2 band + 1, D) float64, the criterion's cost (recon/correlation.py) at disparity
    d = d_min + last index and row offset o = middle index - band; +inf where the right window leaves the
    image or, for the NCC criteria, a window is flat. ncc: (N, D) float64 NCC on the seed's own row, NaN
    where the right window leaves the image, -1 where a window is flat. start: (B + 1,) int, the seeds of
    pair b are start[b]:start[b + 1].
    """
    cost: torch.Tensor
    ncc: torch.Tensor
    start: np.ndarray
    d_min: int
    band: int


def seed_scores(stats_l: TorchStats, stats_r: TorchStats, seeds: list[np.ndarray], d_min: int, d_max: int,
                band_px: int, criterion: str = "zncc") -> SeedScores:
    """Costs of every seed (x, y) int px of the left images against disparities d_min..d_max (px,
    x_right = x_left - d) on the right rows y - band_px .. y + band_px; seeds[b] is an N_b x 2 array
    for pair b. Tensors on the device of the statistics."""
    code, r, dev = CRITERIA[criterion], stats_l.radius, stats_l.image.device
    start = np.r_[0, np.cumsum([len(s) for s in seeds])].astype(np.int64)
    pair = torch.as_tensor(np.repeat(np.arange(len(seeds)), np.diff(start)), device=dev)
    xy = torch.as_tensor(np.concatenate(seeds).reshape(-1, 2).astype(np.int64), device=dev)
    n_d = d_max - d_min + 1
    chunk = max(1, _CHUNK_ELEMENTS // ((2 * band_px + 2 * r + 1) * (n_d + 2 * r)))
    parts = [_chunk_scores(code, stats_l, stats_r, pair[i:i + chunk], xy[i:i + chunk], d_min, n_d, band_px)
             for i in range(0, len(xy), chunk)]
    if not parts:
        parts = [(torch.empty((0, 2 * band_px + 1, n_d), dtype=torch.float64, device=dev),
                  torch.empty((0, n_d), dtype=torch.float64, device=dev))]
    return SeedScores(torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts]), start, d_min, band_px)


def _gather(image: torch.Tensor, pair: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    """image[pair, rows, cols] of a (B, H, W) batch for (n, R) rows and (n, C) columns: (n, R, C);
    indices are clamped to the image (the windows that leave it are masked by the callers)."""
    _, h, w = image.shape
    rows, cols = rows.clamp(0, h - 1), cols.clamp(0, w - 1)
    return image.reshape(-1)[(pair * h)[:, None, None] * w + rows[:, :, None] * w + cols[:, None, :]]


def _windows_over(strips: torch.Tensor, kernels: torch.Tensor) -> torch.Tensor:
    """Per seed, sum of kernel * window of its strip at every valid position: (n, R, C) strips and (n, k, k)
    kernels give (n, R - k + 1, C - k + 1). Elementwise multiply-adds only (no convolution, whose algorithm
    and TF32 use the backend picks), so integer grey levels give exact float32 sums on any device."""
    n, rows, cols = strips.shape
    k = kernels.shape[-1]
    out = strips.new_zeros((n, rows - k + 1, cols - k + 1))
    for i in range(k):
        for j in range(k):
            out.addcmul_(strips[:, i:i + rows - k + 1, j:j + cols - k + 1], kernels[:, i, j, None, None])
    return out


def _chunk_scores(code, sl: TorchStats, sr: TorchStats, pair, xy, d_min, n_d, band):
    """(cost, ncc) of one chunk of seeds; see SeedScores."""
    r, (_, h, w) = sl.radius, sl.image.shape
    k, dev = 2 * r + 1, xy.device
    x, y = xy[:, 0], xy[:, 1]
    a = _gather(sl.image, pair, y[:, None] + torch.arange(-r, r + 1, device=dev),
                x[:, None] + torch.arange(-r, r + 1, device=dev))
    # Right rows y - band - r .. y + band + r, columns x - d_max - r .. x - d_min + r: output column m of a
    # window sum is disparity d_max - m.
    b = _gather(sr.image, pair, y[:, None] + torch.arange(-band - r, band + r + 1, device=dev),
                x[:, None] - (d_min + n_d - 1) - r + torch.arange(n_d + 2 * r, device=dev))
    cross = _windows_over(b, a).flip(-1).double()                      # (n, 2 band + 1, n_d)
    xr = x[:, None] - d_min - torch.arange(n_d, device=dev)
    yr = y[:, None] + torch.arange(-band, band + 1, device=dev)
    in_row = (xr >= r) & (xr < w - r)
    inside = in_row[:, None, :] & ((yr >= r) & (yr <= h - r - 1))[:, :, None]
    at_r = (pair * (h * w))[:, None, None] + yr.clamp(0, h - 1)[:, :, None] * w + xr.clamp(0, w - 1)[:, None, :]
    at_l = pair * (h * w) + y * w + x
    mean_l, norm_l = sl.mean.reshape(-1)[at_l][:, None, None], sl.norm.reshape(-1)[at_l][:, None, None]
    mean_r, norm_r = sr.mean.reshape(-1)[at_r], sr.norm.reshape(-1)[at_r]
    den = norm_l * norm_r                                   # float32, as in the CPU kernels
    flat = den <= 1e-6
    ncc = (cross - k * k * mean_l.double() * mean_r.double()) / den.double()
    if code == 0:           # sum (a - b)^2 = sum a^2 + sum b^2 - 2 sum ab, each sum exact for integer grey levels
        sq_a = (a * a).sum((1, 2)).double()[:, None, None]
        sq_b = _windows_over(b * b, torch.ones_like(a)).flip(-1).double()
        cost = (sq_a + sq_b - 2.0 * cross) / (k * k)
    else:
        cost = (2.0 * (1.0 - ncc) if code == 2 else 1.0 - ncc).masked_fill(flat, torch.inf)
    row_ncc = ncc[:, band].masked_fill(flat[:, band], -1.0).masked_fill(~in_row, torch.nan)
    return cost.masked_fill(~inside, torch.inf), row_ncc


def _candidates(pts_l: np.ndarray, pr: np.ndarray, h: int, w: int, r: int, d_min: int, d_max: int, band: int):
    """(left index, right index into pr, row offset index, disparity) of every admissible pair, in the order
    of recon.seed_matching._candidate_costs (left point, right row, right point); pr sorted by row."""
    row_start = np.searchsorted(pr[:, 1], np.arange(h + 1))
    yr = pts_l[:, 1, None] + np.arange(-band, band + 1)
    i, o = np.nonzero((yr >= r) & (yr <= h - r - 1))
    first, count = row_start[yr[i, o]], np.diff(row_start)[yr[i, o]]
    within = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    li, oi, ri = np.repeat(i, count), np.repeat(o, count), np.repeat(first, count) + within
    xr = pr[ri, 0]
    d = pts_l[li, 0] - xr
    keep = (d >= d_min) & (d <= d_max) & (xr >= r) & (xr < w - r)
    return li[keep], ri[keep], oi[keep], d[keep]


def match_seeds_batch(scores: SeedScores, pts_l: list[np.ndarray], pts_r: list[np.ndarray], shape: tuple[int, int],
                      radius: int, d_max: int, cfg: SeedMatchConfig = SeedMatchConfig()) -> list[tuple]:
    """Per pair, the seed matches (x, y, disparity, ncc) of recon.seed_matching.match_seeds, from `scores`.

    pts_l[b]: the seeds that `scores` was computed for; pts_r[b]: the right interest points, (x, y) int
    N x 2; shape: (H, W) px of the images. cfg.criterion and cfg.band_px must be those of `scores`.
    """
    h, w = shape
    pts_l = [p.astype(np.int64) for p in pts_l]
    pts_r = [p[np.argsort(p[:, 1], kind="stable")].astype(np.int64) for p in pts_r]
    found = [_candidates(pl, pr, h, w, radius, scores.d_min, d_max, scores.band) for pl, pr in zip(pts_l, pts_r)]
    seed, offset, d = (np.concatenate(parts) for parts in zip(*[(li + scores.start[b], oi, dd)
                                                               for b, (li, _, oi, dd) in enumerate(found)]))
    at = [torch.as_tensor(v, device=scores.cost.device) for v in (seed, offset, d - scores.d_min)]
    costs = np.split(scores.cost[at[0], at[1], at[2]].cpu().numpy(), np.cumsum([len(f[0]) for f in found])[:-1])
    ncc = scores.ncc.cpu().numpy()
    return [_select(pl, pr, li, ri, dd, cost, ncc[scores.start[b]:scores.start[b + 1]], scores.d_min, d_max, cfg)
            for b, (pl, pr, (li, ri, _, dd), cost) in enumerate(zip(pts_l, pts_r, found, costs))]


def _select(pl, pr, li, ri, d, cost, ncc, d_min, d_max, cfg: SeedMatchConfig):
    """match_seeds' selection (mutual best, cost limit, distinctiveness) and integer refinement on the row."""
    finite = np.isfinite(cost)
    li, ri, d, cost = li[finite], ri[finite], d[finite], cost[finite]
    if len(li) == 0:
        empty = np.array([], np.int64)
        return empty, empty, empty, np.array([], np.float64)
    rows = select_matches(li, ri, cost, len(pl), pr, cfg)
    # Refinement: the first best NCC among the integers within refine_px of d0 (in range, window on the image).
    d0, reach = d[rows], cfg.refine_px
    cand = d0[:, None] + np.arange(-reach, reach + 1)
    valid = (cand >= d_min) & (cand <= d_max)
    s = np.where(valid, ncc[li[rows][:, None], np.clip(cand, d_min, d_max) - d_min], np.nan)
    s = np.where(np.isnan(s), -np.inf, s)
    pick = np.argmax(s, axis=1)
    best = s[np.arange(len(rows)), pick]
    found = np.isfinite(best)
    d_out = np.where(found, cand[np.arange(len(rows)), pick], d0)
    return pl[li[rows], 0], pl[li[rows], 1], d_out, np.where(found, best, -2.0)
