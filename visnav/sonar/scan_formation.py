"""Synthetic scan formation: scan lines attached to pose-graph nodes, rendered into scans and maps.

Every scan line is stored with the node it belongs to and its beam frame in that node's frame,
T_node_beam = (x, y, yaw): the dead-reckoning motion from the node's time to the line's time (zero with
one line per node) composed with the sonar's mounting and the beam angle. Its echo profile is kept on a
fixed radial grid (sample k at range (k + 0.5) radial_step_m along the beam's x axis). A scan is rendered
from any set of lines with the current estimates of their nodes, in the frame of a reference node, so a
scan formed again after the graph has changed uses the improved frames: the core of synthetic scan
formation (../shared/papers/sonar-synthetic-scan-formation-ping360.txt, Sec. II).
Scan image layout: as visnav.sonar.registration (img[ix, iy], axis 0 along x, origin at the centre).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from stereo_rig.core.config import field


@dataclass(frozen=True)
class ScanConfig:
    """How scan lines become scans ([map.scan] in configs/sonar.toml)."""
    size_px: int = field(128, lambda v: v in (64, 128, 256, 512), "64, 128, 256 or 512")
    range_m: float = field(0.0, lambda v: v >= 0, "non-negative (0: the sonar's range)")
    min_range_m: float = field(0.3, lambda v: v >= 0, "non-negative (near-field ringing blanked)")
    # Echo strength (0..1 of full scale) kept above this level; below it is background.
    intensity_threshold: float = field(0.15, lambda v: 0 <= v < 1, "in [0, 1)")


def compose_many(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise composition of 2D poses (x, y, yaw): a (K, 3) or (3,) with b (K, 3)."""
    a = np.broadcast_to(a, b.shape)
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    return np.stack([a[:, 0] + c * b[:, 0] - s * b[:, 1], a[:, 1] + s * b[:, 0] + c * b[:, 1], a[:, 2] + b[:, 2]], 1)


def inverse(p: np.ndarray) -> np.ndarray:
    """The inverse of one 2D pose (x, y, yaw)."""
    c, s = np.cos(p[2]), np.sin(p[2])
    return np.array([-c * p[0] - s * p[1], s * p[0] - c * p[1], -p[2]])


def box_resample(samples: np.ndarray, range_m: float, step_m: float, bins: int) -> np.ndarray:
    """Mean of `samples` (sample k at (k + 0.5) range_m / n) over radial bins [b, b + 1) * step_m:
    the exact box average of the piecewise-constant profile, so it works for coarser and finer grids."""
    n = len(samples)
    edges_raw = np.arange(n + 1) * (range_m / n)
    cum = np.concatenate([[0.0], np.cumsum(samples, dtype=np.float64)]) * (range_m / n)
    edges = np.arange(bins + 1) * step_m
    out = np.diff(np.interp(edges, edges_raw, cum)) / step_m
    out[edges[1:] > range_m] = 0.0
    return out


class ScanLines:
    """Growable store of scan lines: node index, beam frame in the node's frame, radial echo profile."""

    def __init__(self, radial_step_m: float, max_range_m: float, cfg: ScanConfig = ScanConfig()):
        self.step_m = radial_step_m
        self.bins = int(np.ceil(max_range_m / radial_step_m))
        self.cfg = cfg
        self._n = 0
        self._node = np.zeros(1024, dtype=np.int64)
        self._beam = np.zeros((1024, 3))
        self._profile = np.zeros((1024, self.bins), dtype=np.float32)

    def __len__(self) -> int:
        return self._n

    @property
    def node(self) -> np.ndarray:
        return self._node[:self._n]

    @property
    def beam(self) -> np.ndarray:
        return self._beam[:self._n]

    def add(self, node: int, T_node_beam, samples: np.ndarray, range_m: float) -> int:
        """Store one line: `samples` are echo strengths 0..1 over [0, range_m]; returns the line's index."""
        if self._n == len(self._node):
            grow = len(self._node)
            self._node = np.concatenate([self._node, np.zeros(grow, dtype=np.int64)])
            self._beam = np.concatenate([self._beam, np.zeros((grow, 3))])
            self._profile = np.concatenate([self._profile, np.zeros((grow, self.bins), dtype=np.float32)])
        prof = box_resample(np.asarray(samples, dtype=np.float64), range_m, self.step_m, self.bins)
        prof[: int(self.cfg.min_range_m / self.step_m)] = 0.0
        prof = np.maximum(prof - self.cfg.intensity_threshold, 0.0) / (1 - self.cfg.intensity_threshold)
        i = self._n
        self._node[i], self._beam[i], self._profile[i] = node, T_node_beam, prof
        self._n += 1
        return i

    def frames(self, lines: np.ndarray, nodes_est: np.ndarray, ref_pose=None) -> np.ndarray:
        """(K, 3) beam frames of `lines` from node estimates (N, 3), in the frame of `ref_pose` (world if None)."""
        world = compose_many(nodes_est[self._node[lines]], self._beam[lines])
        return world if ref_pose is None else compose_many(inverse(np.asarray(ref_pose, dtype=float)), world)

    def points(self, lines: np.ndarray, nodes_est: np.ndarray, ref_pose=None, max_range_m: float = np.inf):
        """(x (M,), y (M,), value (M,)) of every radial bin of `lines` within max_range_m, in the ref frame."""
        f = self.frames(lines, nodes_est, ref_pose)
        nb = self.bins if not np.isfinite(max_range_m) else min(self.bins, int(np.ceil(max_range_m / self.step_m)))
        r = (np.arange(nb) + 0.5) * self.step_m
        x = f[:, 0:1] + np.cos(f[:, 2:3]) * r
        y = f[:, 1:2] + np.sin(f[:, 2:3]) * r
        return x.ravel(), y.ravel(), self._profile[lines, :nb].ravel()

    def render(self, lines: np.ndarray, nodes_est: np.ndarray, ref_node: int, n: int, cell_m: float) -> np.ndarray:
        """The n x n scan (mean echo per cell, 0 where unseen) of `lines` in the frame of node `ref_node`."""
        x, y, v = self.points(lines, nodes_est, nodes_est[ref_node], max_range_m=n * cell_m / 2)
        c = (n - 1) / 2
        ix, iy = np.rint(x / cell_m + c).astype(np.int64), np.rint(y / cell_m + c).astype(np.int64)
        ok = (ix >= 0) & (ix < n) & (iy >= 0) & (iy < n)
        flat = ix[ok] * n + iy[ok]
        total = np.bincount(flat, weights=v[ok], minlength=n * n)
        count = np.bincount(flat, minlength=n * n)
        return (total / np.maximum(count, 1)).reshape(n, n)


@dataclass(frozen=True)
class SonarMap:
    """A world map: `mean` echo per cell (float32, NaN unseen), rows north to south, columns west to east.
    Cell (row, col) is centred at north = north0_m - row * cell_m, east = east0_m + col * cell_m."""
    mean: np.ndarray
    north0_m: float
    east0_m: float
    cell_m: float


def render_map(store: ScanLines, nodes_est: np.ndarray, cell_m: float) -> SonarMap:
    """Every line placed with the node estimates, averaged on a north-up grid of `cell_m`. Cells between
    neighbouring lines (far out, consecutive beams lie further apart than a cell) take the mean of the
    samples within half the widest gap (`fill_radius_cells`); cells a sample fell in keep their own mean."""
    x, y, v = store.points(np.arange(len(store)), nodes_est)
    north0 = np.ceil(x.max() / cell_m) * cell_m
    east0 = np.floor(y.min() / cell_m) * cell_m
    rows = int(round((north0 - x.min()) / cell_m)) + 1
    cols = int(round((y.max() - east0) / cell_m)) + 1
    r, c = np.rint((north0 - x) / cell_m).astype(np.int64), np.rint((y - east0) / cell_m).astype(np.int64)
    ok = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
    flat = r[ok] * cols + c[ok]
    total = np.bincount(flat, weights=v[ok], minlength=rows * cols).reshape(rows, cols)
    count = np.bincount(flat, minlength=rows * cols).reshape(rows, cols).astype(np.float64)
    k = 2 * fill_radius_cells(store, nodes_est, cell_m) + 1
    near_total, near_count = (cv2.boxFilter(a, -1, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)
                              for a in (total, count))
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, total / count, np.where(near_count > 0, near_total / near_count, np.nan))
    return SonarMap(mean.astype(np.float32), float(north0), float(east0), cell_m)


def fill_radius_cells(store: ScanLines, nodes_est: np.ndarray, cell_m: float, cap: int = 10) -> int:
    """Half the arc (cells, at most `cap`) between consecutive beams at the full range: the median world
    yaw step of the lines times the range."""
    if len(store) < 2:
        return 0
    yaw = store.frames(np.arange(len(store)), nodes_est)[:, 2]
    step = np.median(np.abs(np.angle(np.exp(1j * np.diff(yaw)))))
    return int(min(cap, np.ceil(step * store.bins * store.step_m / (2 * cell_m))))
