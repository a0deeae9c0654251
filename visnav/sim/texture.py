"""Surface albedo of the simulated world (numba): the material's colour modulated by noise.

Luminance: multi-octave value noise from texture_scale_m down to texture_detail_m
(persistence 0.85) with a grain of pebbles and shell grit (dark spots where a fine noise
exceeds a level) and a coarse tint, all in `visnav.sim.noise`. The floor (a height field) is
textured in north-east coordinates (planar noise: half the cost of 3D, no seams), structures
and walls in 3D. `texture_params` packs a world's settings into the array the kernels take.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from visnav.sim.noise import FAST, fractal_at, octaves
from visnav.sim.threads import run_rows

SAND, ROCK, MUD, STRUCTURE, WALL = range(5)
# Linear RGB albedo of each material (index as above).
ALBEDO_RGB = np.array([[0.62, 0.56, 0.42], [0.36, 0.35, 0.33], [0.30, 0.26, 0.20],
                       [0.45, 0.28, 0.18], [0.55, 0.55, 0.52]])


def texture_params(scale_m: float, detail_m: float, contrast: float, seed: int) -> np.ndarray:
    """The kernels' texture settings: rows [largest_m, n_octaves, total, persistence, seed]
    of the luminance, grain and tint noises, then [contrast, 0, 0, 0, 0]."""
    rows = []
    for k, (largest, smallest, persistence) in enumerate(
            [(scale_m, detail_m, 0.85), (4 * detail_m, detail_m, 0.6), (8 * scale_m, 4 * scale_m, 0.5)]):
        n_oct, total = octaves(largest, smallest, persistence)
        rows.append([largest, n_oct, total, persistence, seed * 31 + (1, 6, 2)[k]])
    rows.append([contrast, 0, 0, 0, 0])
    return np.array(rows, np.float64)


@nb.njit(cache=True, error_model="numpy", fastmath=FAST)
def _noise(tex, row, x, y, z, fp, planar):
    """The fractal noise of row `row` of `tex` at (x, y, z)."""
    return fractal_at(x, y, z, fp, tex[row, 0], int(tex[row, 1]), tex[row, 3], int(tex[row, 4]), tex[row, 2], planar)


@nb.njit(cache=True, error_model="numpy", fastmath=FAST)
def albedo_at(x, y, z, fp, material, planar, tex):
    """Linear RGB albedo (r, g, b) in [0, 1] at a surface point (x, y, z) world NED metres of
    `material`, pixel footprint fp metres (0: unfiltered), planar for the floor."""
    contrast = tex[3, 0]
    luma = _noise(tex, 0, x, y, z, fp, planar)
    grain = _noise(tex, 1, x, y, z, fp, planar)
    tint = _noise(tex, 2, x, y, z, 0.0, planar)
    spots = min(max((grain - 0.62) / 0.06, 0.0), 1.0)  # pebbles, shell grit
    gain = min(max(1.0 + 2.0 * contrast * (luma - 0.5), 0.1), 2.0)
    gain *= (1.0 - 0.5 * contrast * spots) * (1.0 + 0.8 * (tint - 0.5))
    r = min(max(ALBEDO_RGB[material, 0] * gain, 0.0), 1.0)
    g = min(max(ALBEDO_RGB[material, 1] * gain, 0.0), 1.0)
    b = min(max(ALBEDO_RGB[material, 2] * gain, 0.0), 1.0)
    return r, g, b


@nb.njit(cache=True, error_model="numpy", fastmath=FAST)
def body_albedo_at(x, y, z, fp, r, g, b, contrast, tex):
    """Linear RGB albedo of a moving body of colour (r, g, b) at (x, y, z) metres in its own frame (the
    texture moves with it): the world's luminance and grain noises in 3D, at `contrast`."""
    luma = _noise(tex, 0, x, y, z, fp, False)
    grain = _noise(tex, 1, x, y, z, fp, False)
    spots = min(max((grain - 0.62) / 0.06, 0.0), 1.0)
    gain = min(max(1.0 + 2.0 * contrast * (luma - 0.5), 0.1), 2.0) * (1.0 - 0.5 * contrast * spots)
    return min(max(r * gain, 0.0), 1.0), min(max(g * gain, 0.0), 1.0), min(max(b * gain, 0.0), 1.0)


@nb.njit(cache=True, error_model="numpy")
def terrain_material(material, n0, e0, spacing, north, east):
    """Material of the floor node nearest (north, east) metres; SAND beyond the grid."""
    u = int(np.rint((north - n0) / spacing))
    v = int(np.rint((east - e0) / spacing))
    if 0 <= u < material.shape[0] and 0 <= v < material.shape[1]:
        return material[u, v]
    return SAND


@nb.njit(cache=True, error_model="numpy", nogil=True)
def _albedo_rows(lo, hi, points, footprint_m, material, tex, out):
    """Rows lo..hi of `albedo` into out (N, 3)."""
    for i in range(lo, hi):
        fp = footprint_m[i] if footprint_m.shape[0] > 1 else footprint_m[0]
        m = material[i]
        out[i, 0], out[i, 1], out[i, 2] = albedo_at(points[i, 0], points[i, 1], points[i, 2], fp, m,
                                                    m != STRUCTURE and m != WALL, tex)


def albedo(points, footprint_m, material, tex) -> np.ndarray:
    """Linear RGB albedo (N, 3) of surface points (N, 3) of the given materials (N,), footprint
    (N,) or one value in metres (0: unfiltered), settings `tex` from `texture_params`."""
    points = np.ascontiguousarray(points, np.float64)
    fp = np.ascontiguousarray(np.ravel(footprint_m), np.float64)
    out = np.empty((len(points), 3))
    run_rows(_albedo_rows, len(points), points, fp, np.ascontiguousarray(material, np.int64), tex, out)
    return out
