"""Deterministic procedural noise (multi-octave value noise, numba) for the simulated world.

A lattice hash of the integer cell and the seed gives each lattice point a value in [0, 1);
values are interpolated with a smoothstep. Octaves halve the wavelength each time; an octave
whose wavelength is below `footprint_m` (the size of a pixel on the surface) fades out, so a
distant surface does not alias into noise.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from visnav.sim.threads import run_rows


@nb.njit(cache=True)
def _hash(ix, iy, iz, seed):
    """A value in [0, 1) from integer lattice coordinates and a seed (32-bit integer mixing)."""
    h = (ix * 374761393 + iy * 668265263 + iz * 2147483647 + seed * 144665) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF) / 16777216.0


@nb.njit(cache=True)
def _smooth(t):
    return t * t * (3.0 - 2.0 * t)


@nb.njit(cache=True)
def _value3(x, y, z, seed):
    """Value noise at (x, y, z) in lattice units, in [0, 1)."""
    fx, fy, fz = np.floor(x), np.floor(y), np.floor(z)
    ix, iy, iz = np.int64(fx), np.int64(fy), np.int64(fz)
    tx, ty, tz = _smooth(x - fx), _smooth(y - fy), _smooth(z - fz)
    acc = 0.0
    for dz in range(2):
        wz = tz if dz else 1.0 - tz
        for dy in range(2):
            wy = ty if dy else 1.0 - ty
            for dx in range(2):
                wx = tx if dx else 1.0 - tx
                acc += wx * wy * wz * _hash(ix + dx, iy + dy, iz + dz, seed)
    return acc


@nb.njit(cache=True)
def _fractal_at(x0, y0, z0, fp, largest_m, n_oct, persistence, seed, total):
    """One point of `fractal_noise`."""
    acc = 0.0
    lam = largest_m
    amp = 1.0
    for k in range(n_oct):
        w = min(1.0, max(0.0, lam / fp - 1.0)) if fp > 0 else 1.0
        if w > 0:
            # A per-octave offset and rotation of the axes keep octaves' lattices unaligned.
            s = 1.0 / lam
            x, y, z = x0 * s, y0 * s, z0 * s
            u = 0.8 * x + 0.6 * y + 17.3 * k
            v = -0.6 * x + 0.8 * y + 5.1 * k
            acc += amp * w * (_value3(u, v, z, seed + 7919 * k) - 0.5)
        lam *= 0.5
        amp *= persistence
    return 0.5 + acc / total


@nb.njit(cache=True, nogil=True)
def _fractal_rows(lo, hi, points, largest_m, n_oct, persistence, seed, footprint_m, total, out):
    """Rows lo..hi of `fractal_noise` into out."""
    for i in range(lo, hi):
        fp = footprint_m[i] if footprint_m.shape[0] > 1 else footprint_m[0]
        out[i] = _fractal_at(points[i, 0], points[i, 1], points[i, 2], fp, largest_m, n_oct, persistence, seed, total)


def fractal_noise(points, largest_m, smallest_m, persistence, seed, footprint_m=None):
    """Multi-octave value noise at points (N, 3) metres, mean 0.5, mostly within [0, 1].

    Octave wavelengths run from `largest_m` halving down to `smallest_m`; each octave is
    weighted persistence**k and the sum is normalised by the root sum of squared weights (so
    the spread does not shrink as octaves are added; one octave has a std of about 0.17).
    Octave k fades linearly to 0 as its wavelength drops from 2 to 1 footprint (footprint_m:
    (N,) or one value; None: no filtering). Many points run on several threads."""
    points = np.ascontiguousarray(np.reshape(points, (-1, 3)), np.float64)
    fp = np.zeros(1) if footprint_m is None else np.ascontiguousarray(np.ravel(footprint_m), np.float64)
    n_oct = max(1, int(np.floor(np.log2(largest_m / smallest_m))) + 1)
    total = float(np.sqrt(np.sum(persistence ** (2.0 * np.arange(n_oct)))))
    out = np.empty(len(points))
    run_rows(_fractal_rows, len(points), points, float(largest_m), n_oct, float(persistence), int(seed), fp, total, out)
    return out


def noise_grid(north_m, east_m, largest_m, smallest_m, seed, persistence=0.5):
    """Fractal noise on the horizontal grid north_m (H,) x east_m (W,) at z = 0, shape (H, W)."""
    nn, ee = np.meshgrid(north_m, east_m, indexing="ij")
    pts = np.stack([nn.ravel(), ee.ravel(), np.zeros(nn.size)], axis=1)
    return fractal_noise(pts, largest_m, smallest_m, persistence, seed).reshape(nn.shape)
