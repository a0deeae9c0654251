"""Deterministic procedural noise (multi-octave value noise, numba) for the simulated world.

A lattice hash of the integer cell and the seed gives each lattice point a value in [0, 1);
values are interpolated with a smoothstep, on a 2D lattice (`planar`: a function of north and
east only, for the height field's texture and the world's relief fields) or a 3D one (faces of
structures and walls). Octaves halve the wavelength each time; an octave whose wavelength is
below two `footprint_m` (the size of a pixel on the surface) fades out, so a distant surface
does not alias into noise.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from visnav.sim.threads import run_rows

_MASK = 0xFFFFFFFF
FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}  # fast float math that keeps inf and NaN
_PX, _PY, _PZ, _PS = 374761393, 668265263, 2147483647, 144665  # lattice hash multipliers


@nb.njit(cache=True, error_model="numpy", fastmath=FAST)
def _mix(h):
    """A value in [0, 1) from a lattice key (32-bit integer mixing)."""
    h &= _MASK
    h = ((h ^ (h >> 13)) * 1274126177) & _MASK
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF) * (1.0 / 16777216.0)


@nb.njit(cache=True, error_model="numpy", fastmath=FAST)
def _smooth(t):
    return t * t * (3.0 - 2.0 * t)


@nb.njit(cache=True, error_model="numpy", fastmath=FAST)
def _layer(ix, iy, tx, ty, key):
    """Bilinear blend of the 4 lattice values around cell (ix, iy) of the layer `key`."""
    k = ix * _PX + iy * _PY + key
    a = _mix(k) + tx * (_mix(k + _PX) - _mix(k))
    b = _mix(k + _PY) + tx * (_mix(k + _PX + _PY) - _mix(k + _PY))
    return a + ty * (b - a)


@nb.njit(cache=True, error_model="numpy", fastmath=FAST)
def _value(x, y, z, seed, planar):
    """Value noise at (x, y, z) in lattice units (z ignored when planar), in [0, 1)."""
    fx, fy = np.floor(x), np.floor(y)
    ix, iy = np.int64(fx), np.int64(fy)
    tx, ty = _smooth(x - fx), _smooth(y - fy)
    key = seed * _PS
    if planar:
        return _layer(ix, iy, tx, ty, key)
    fz = np.floor(z)
    key += np.int64(fz) * _PZ
    lo = _layer(ix, iy, tx, ty, key)
    return lo + _smooth(z - fz) * (_layer(ix, iy, tx, ty, key + _PZ) - lo)


@nb.njit(cache=True, error_model="numpy", fastmath=FAST)
def fractal_at(x0, y0, z0, fp, largest_m, n_oct, persistence, seed, total, planar):
    """One point of `fractal_noise` (numba callable): (x0, y0, z0) metres, footprint fp metres
    (0: no filtering), total the normalisation `octaves` gives."""
    acc = 0.0
    lam, s = largest_m, 1.0 / largest_m
    per_fp = 1.0 / fp if fp > 0 else np.inf
    amp = 1.0
    for k in range(n_oct):
        w = min(1.0, lam * per_fp - 1.0)
        if w <= 0:
            break  # finer octaves are filtered out too
        # A per-octave offset and rotation of the axes keep octaves' lattices unaligned.
        x, y = x0 * s, y0 * s
        u = 0.8 * x + 0.6 * y + 17.3 * k
        v = -0.6 * x + 0.8 * y + 5.1 * k
        acc += amp * w * (_value(u, v, z0 * s, seed + 7919 * k, planar) - 0.5)
        lam, s = 0.5 * lam, 2.0 * s
        amp *= persistence
    return 0.5 + acc / total


def octaves(largest_m: float, smallest_m: float, persistence: float) -> tuple[int, float]:
    """(number of octaves from largest_m halving down to smallest_m, the root sum of squared
    weights persistence**k that normalises their sum)."""
    n_oct = max(1, int(np.floor(np.log2(largest_m / smallest_m))) + 1)
    return n_oct, float(np.sqrt(np.sum(persistence ** (2.0 * np.arange(n_oct)))))


@nb.njit(cache=True, error_model="numpy", nogil=True)
def _fractal_rows(lo, hi, points, largest_m, n_oct, persistence, seed, footprint_m, total, planar, out):
    """Rows lo..hi of `fractal_noise` into out."""
    for i in range(lo, hi):
        fp = footprint_m[i] if footprint_m.shape[0] > 1 else footprint_m[0]
        out[i] = fractal_at(points[i, 0], points[i, 1], points[i, 2], fp, largest_m, n_oct, persistence, seed,
                            total, planar)


def fractal_noise(points, largest_m, smallest_m, persistence, seed, footprint_m=None, planar=False):
    """Multi-octave value noise at points (N, 3) metres, mean 0.5, mostly within [0, 1].

    Octave wavelengths run from `largest_m` halving down to `smallest_m`; each octave is
    weighted persistence**k and the sum is normalised by the root sum of squared weights (so
    the spread does not shrink as octaves are added; one octave has a std of about 0.17).
    Octave k fades linearly to 0 as its wavelength drops from 2 to 1 footprint (footprint_m:
    (N,) or one value; None: no filtering). planar: a function of the first two coordinates
    only (half the cost). Many points run on several threads."""
    points = np.ascontiguousarray(np.reshape(points, (-1, 3)), np.float64)
    fp = np.zeros(1) if footprint_m is None else np.ascontiguousarray(np.ravel(footprint_m), np.float64)
    n_oct, total = octaves(largest_m, smallest_m, persistence)
    out = np.empty(len(points))
    run_rows(_fractal_rows, len(points), points, float(largest_m), n_oct, float(persistence), int(seed), fp, total,
             bool(planar), out)
    return out


def noise_grid(north_m, east_m, largest_m, smallest_m, seed, persistence=0.5):
    """Planar fractal noise on the horizontal grid north_m (H,) x east_m (W,), shape (H, W)."""
    nn, ee = np.meshgrid(north_m, east_m, indexing="ij")
    pts = np.stack([nn.ravel(), ee.ravel(), np.zeros(nn.size)], axis=1)
    return fractal_noise(pts, largest_m, smallest_m, persistence, seed, planar=True).reshape(nn.shape)
