"""Digitise the SONIA team's own INS path (reference_path_from_source_ins.jpg of the shared pool run) into
benchmarks/sonia_pool_reference_path.csv, once; benchmarks/nav_pool.py compares tracks with it.

How: the plot's frame is the longest dark row and column runs of the picture (pixels 146..1014 x 63..748 in
this 1120 x 840 JPEG), and its tick labels put x = -3..2 m on the frame's left..right and y = 0..-7 m on its
top..bottom. The path is the picture's blue line: pixels inside the frame whose blue exceeds their red by 25
and that are not near-white. Each column's and row's blue pixels are thinned to their centres, those points
are ordered into a path by a greedy walk from the start (0, 0) that prefers going straight on (the path
crosses itself once), and written as x, y in metres. The picture's x is east and its y north, as the
filter's own tracks of this run show (first leg south-west, then south-east, north-east, north-west). The
line is 1-2 px wide: about 1 cm; the picture's scale is 5.8 mm per pixel.

usage: python benchmarks/pool_reference_path.py [--out CSV]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PICTURE = ROOT.parent / "shared" / "data" / "nav" / "sonia_pool_2016-03-05_square" / "reference_path_from_source_ins.jpg"
OUT = ROOT / "benchmarks" / "sonia_pool_reference_path.csv"
X_RANGE_M, Y_RANGE_M = (-3.0, 2.0), (0.0, -7.0)     # the axes' limits at the frame's left/right and top/bottom


def frame(img: np.ndarray) -> tuple[int, int, int, int]:
    """(left, right, top, bottom) pixel of the plot frame: the columns and rows with the longest dark runs."""
    dark = img.sum(axis=2) < 240
    cols = np.flatnonzero(dark.sum(axis=0) > 0.4 * img.shape[0])
    rows = np.flatnonzero(dark.sum(axis=1) > 0.4 * img.shape[1])
    return int(cols.min()), int(cols.max()), int(rows.min()), int(rows.max())


def line_points(img: np.ndarray, box) -> np.ndarray:
    """(N, 2) pixel centres (x, y) of the blue line inside the frame, thinned per column and per row."""
    left, right, top, bottom = box
    b, g, r = (img[..., k].astype(int) for k in range(3))
    blue = (b - r > 25) & (b + g + r < 720)
    blue[:, :left + 2] = blue[:, right - 1:] = False
    blue[:top + 2] = blue[bottom - 1:] = False
    points = set()
    for axis in (0, 1):
        m = blue if axis == 0 else blue.T
        for i in range(m.shape[1]):
            runs = np.flatnonzero(m[:, i])
            for run in np.split(runs, np.flatnonzero(np.diff(runs) > 1) + 1) if len(runs) else []:
                c = int(round(run.mean()))
                points.add((i, c) if axis == 0 else (c, i))
    return np.array(sorted(points), float)


def order_path(pts: np.ndarray, start: np.ndarray, step_px: float = 3.0) -> np.ndarray:
    """The points as a path: a greedy walk from the point nearest `start`, each step to the nearby point
    (within 10 steps: the JPEG line has gaps) that best continues the heading, dropping the points passed over."""
    left = np.ones(len(pts), bool)
    k = int(np.argmin(np.linalg.norm(pts - start, axis=1)))
    path, heading = [pts[k]], None
    while True:
        d = np.linalg.norm(pts - pts[k], axis=1)
        left &= d > step_px * 0.99
        near = np.flatnonzero(left & (d < 10 * step_px))
        if len(near) == 0:
            break
        v = pts[near] - pts[k]
        cost = np.linalg.norm(v, axis=1)
        if heading is not None:
            cost = cost * (2.0 - (v @ heading) / np.maximum(np.linalg.norm(v, axis=1), 1e-9))
        k = int(near[np.argmin(cost)])
        heading = (pts[k] - path[-1]) / max(np.linalg.norm(pts[k] - path[-1]), 1e-9)
        path.append(pts[k])
    return np.array(path)


def main(argv=None) -> int:
    import cv2

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args(argv)
    img = cv2.imread(str(PICTURE))
    if img is None:
        raise SystemExit(f"{PICTURE}: cannot read the picture")
    box = frame(img)
    left, right, top, bottom = box
    sx, sy = (X_RANGE_M[1] - X_RANGE_M[0]) / (right - left), (Y_RANGE_M[1] - Y_RANGE_M[0]) / (bottom - top)
    px = line_points(img, box)
    start_px = np.array([left + (0.0 - X_RANGE_M[0]) / sx, top + (0.0 - Y_RANGE_M[0]) / sy])
    path = order_path(px, start_px)
    xy = np.stack([X_RANGE_M[0] + (path[:, 0] - left) * sx, Y_RANGE_M[0] + (path[:, 1] - top) * sy], axis=1)
    header = (f"SONIA pool run 2016-03-05: the team's INS path digitised from reference_path_from_source_ins.jpg "
              f"by benchmarks/pool_reference_path.py (frame px {box}); x east, y north, m; in path order\n"
              "x_east_m,y_north_m")
    np.savetxt(args.out, xy, fmt="%.3f", delimiter=",", header=header, comments="# ")
    length = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())
    print(f"{len(xy)} points over {length:.1f} m, from {xy[0].round(2)} to {xy[-1].round(2)} -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
