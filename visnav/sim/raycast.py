"""Ray casting (numba kernels) against a height field, upright boxes and cylinders, and an
optional box of vertical walls seen from inside.

The height field is z_down (H, W) on a regular north-east grid (row i at north0 + i*spacing,
column j at east0 + j*spacing), bilinear between nodes and flat at `outside_z` beyond the grid.
The march is accelerated by two tile maps: for each tile of `tile` x `tile` cells, the
shallowest z and the steepest slope of the tile and its 8 neighbours. Above that depth a ray may
advance one tile horizontally (or down to that depth, or to the shallowest z of the whole
field) without meeting the floor; below it, it advances by its height above the floor over the
fastest rate at which that height can shrink (the slope bound), at least half a cell, and
refines a crossing by regula falsi (Illinois) to 0.1 um.
Boxes (rows: north, east, cos heading, sin heading, half length, half width, z top, z bottom)
and cylinders (rows: north, east, radius, z top, z bottom) are intersected exactly, so their
edges stay straight and sharp. `cast_one` (one ray, numba callable) also says what was hit, for
the camera's fused kernel. Moving bodies (`visnav.sim.moving`: ellipsoids) are not part of the
world's geometry: only the camera's kernel intersects them (`ellipsoid_hit`), the DVL and the
sonar do not. Kernels are compiled with nogil and run over row ranges in threads
(`visnav.sim.threads`).
"""
from __future__ import annotations

import numba as nb
import numpy as np

from visnav.sim.threads import run_rows

HIT_NONE, HIT_TERRAIN, HIT_STRUCTURE, HIT_WALL, HIT_BODY = range(5)  # what a ray hit (cast_one, bodies)


@nb.njit(cache=True, error_model="numpy")
def height(grid, n0, e0, spacing, outside_z, north, east):
    """z_down of the bilinear height field at (north, east) metres."""
    inv = 1.0 / spacing
    u = (north - n0) * inv
    v = (east - e0) * inv
    h, w = grid.shape
    if u < 0.0 or v < 0.0 or u > h - 1 or v > w - 1:
        return outside_z
    i = min(int(u), h - 2)
    j = min(int(v), w - 2)
    a, b = u - i, v - j
    return ((1 - a) * ((1 - b) * grid[i, j] + b * grid[i, j + 1])
            + a * ((1 - b) * grid[i + 1, j] + b * grid[i + 1, j + 1]))


@nb.njit(cache=True, error_model="numpy")
def up_normal(grid, n0, e0, spacing, north, east):
    """Unit normal (n, e, z), facing up (z < 0), of the bilinear height field at (north, east);
    straight up beyond the grid."""
    u = (north - n0) / spacing
    v = (east - e0) / spacing
    h, w = grid.shape
    if u < 0.0 or v < 0.0 or u > h - 1 or v > w - 1:
        return 0.0, 0.0, -1.0
    i = min(int(u), h - 2)
    j = min(int(v), w - 2)
    a, b = u - i, v - j
    z00, z01, z10, z11 = grid[i, j], grid[i, j + 1], grid[i + 1, j], grid[i + 1, j + 1]
    gn = ((1 - b) * (z10 - z00) + b * (z11 - z01)) / spacing
    ge = ((1 - a) * (z01 - z00) + a * (z11 - z10)) / spacing
    s = 1.0 / np.sqrt(gn * gn + ge * ge + 1.0)
    return gn * s, ge * s, -s


@nb.njit(cache=True, error_model="numpy")
def heights(grid, n0, e0, spacing, outside_z, north, east):
    """Vectorised `height` over arrays north, east (same shape, flattened)."""
    out = np.empty(north.size)
    nf, ef = north.ravel(), east.ravel()
    for k in range(north.size):
        out[k] = height(grid, n0, e0, spacing, outside_z, nf[k], ef[k])
    return out


def tile_maps(grid: np.ndarray, tile: int, outside_z: float) -> tuple[np.ndarray, np.ndarray]:
    """(shallowest z, steepest rise per cell in metres) over each tile of `tile` x `tile` cells
    and its 8 neighbours (the outside level counted at the border), the maps `cast_rays` uses."""
    h, w = grid.shape
    th, tw = -(-(h - 1) // tile), -(-(w - 1) // tile)
    g = np.full((th * tile + 1, tw * tile + 1), np.nan)
    g[:h, :w] = grid
    top = np.fmin(np.fmin(g[:-1, :-1], g[1:, :-1]), np.fmin(g[:-1, 1:], g[1:, 1:]))
    dn = np.fmax(np.abs(g[1:, :-1] - g[:-1, :-1]), np.abs(g[1:, 1:] - g[:-1, 1:]))
    de = np.fmax(np.abs(g[:-1, 1:] - g[:-1, :-1]), np.abs(g[1:, 1:] - g[1:, :-1]))
    slope = np.sqrt(np.nan_to_num(dn) ** 2 + np.nan_to_num(de) ** 2)
    # Clamped to the outside level too: the last, partial tiles reach beyond the grid.
    tops = np.full((th + 2, tw + 2), outside_z)
    tops[1:-1, 1:-1] = np.fmin(np.nanmin(top.reshape(th, tile, tw, tile), axis=(1, 3)), outside_z)
    slopes = np.zeros((th + 2, tw + 2))
    slopes[1:-1, 1:-1] = slope.reshape(th, tile, tw, tile).max(axis=(1, 3))
    out_top, out_slope = tops[1:-1, 1:-1].copy(), slopes[1:-1, 1:-1].copy()
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            out_top = np.minimum(out_top, tops[1 + di:th + 1 + di, 1 + dj:tw + 1 + dj])
            out_slope = np.maximum(out_slope, slopes[1 + di:th + 1 + di, 1 + dj:tw + 1 + dj])
    return out_top, out_slope


@nb.njit(cache=True, error_model="numpy")
def _walls_hit(o, d, walls):
    """(range, inward normal n, e) of the first of the 4 vertical walls north in [walls[0],
    walls[1]], east in [walls[2], walls[3]] seen from inside."""
    best, nn, ne = np.inf, 0.0, 0.0
    for k in range(2):
        if d[k] > 1e-12:
            t, s = (walls[2 * k + 1] - o[k]) / d[k], -1.0
        elif d[k] < -1e-12:
            t, s = (walls[2 * k] - o[k]) / d[k], 1.0
        else:
            continue
        if 0.0 <= t < best:
            best = t
            nn, ne = (s, 0.0) if k == 0 else (0.0, s)
    return best, nn, ne


@nb.njit(cache=True, error_model="numpy")
def _slab(o, d, lo, hi):
    """(t entry, t exit, sign of the entry face's outward normal) of a ray against lo <= x <= hi."""
    if abs(d) < 1e-12:
        return (-np.inf, np.inf, 0.0) if lo <= o <= hi else (np.inf, -np.inf, 0.0)
    ta, tb = (lo - o) / d, (hi - o) / d
    return (ta, tb, -1.0) if d > 0 else (tb, ta, 1.0)


@nb.njit(cache=True, error_model="numpy")
def _box_hit(o, d, boxes, k):
    """(range, normal n, e, z) of the ray against an upright box, row k of `boxes`, seen from outside."""
    c, s = boxes[k, 2], boxes[k, 3]
    on, oe = o[0] - boxes[k, 0], o[1] - boxes[k, 1]
    ax, bx, sx = _slab(c * on + s * oe, c * d[0] + s * d[1], -boxes[k, 4], boxes[k, 4])
    ay, by, sy = _slab(-s * on + c * oe, -s * d[0] + c * d[1], -boxes[k, 5], boxes[k, 5])
    az, bz, sz = _slab(o[2], d[2], boxes[k, 6], boxes[k, 7])
    t0 = max(ax, max(ay, az))
    t1 = min(bx, min(by, bz))
    if t0 > t1 or t0 < 0.0:
        return np.inf, 0.0, 0.0, 0.0
    if t0 == az:
        return t0, 0.0, 0.0, sz
    lx, ly = (sx, 0.0) if t0 == ax else (0.0, sy)
    return t0, c * lx - s * ly, s * lx + c * ly, 0.0


@nb.njit(cache=True, error_model="numpy")
def _cylinder_hit(o, d, cylinders, k):
    """(range, normal n, e, z) of the ray against an upright cylinder, row k of `cylinders`, from
    outside."""
    on, oe = o[0] - cylinders[k, 0], o[1] - cylinders[k, 1]
    r2 = cylinders[k, 2] * cylinders[k, 2]
    best, nn, ne, nz = np.inf, 0.0, 0.0, 0.0
    a = d[0] * d[0] + d[1] * d[1]
    if a > 1e-12:  # the side
        bq = on * d[0] + oe * d[1]
        disc = bq * bq - a * (on * on + oe * oe - r2)
        if disc >= 0.0:
            t = (-bq - np.sqrt(disc)) / a
            z = o[2] + t * d[2]
            if t >= 0.0 and cylinders[k, 3] <= z <= cylinders[k, 4]:
                best = t
                nn, ne = (on + t * d[0]) / cylinders[k, 2], (oe + t * d[1]) / cylinders[k, 2]
    if d[2] > 1e-12 and o[2] < cylinders[k, 3]:  # the top, seen from above
        t = (cylinders[k, 3] - o[2]) / d[2]
        pn, pe = on + t * d[0], oe + t * d[1]
        if t < best and pn * pn + pe * pe <= r2:
            best, nn, ne, nz = t, 0.0, 0.0, -1.0
    return best, nn, ne, nz


@nb.njit(cache=True, error_model="numpy")
def ellipsoid_hit(o, d, bodies, k):
    """(range, unit normal n, e, z) of the ray o + t d (tuples, d unit, world NED) against the ellipsoid of
    row k of `bodies` (`visnav.sim.moving.body_rows`: centre, R_world_body row-major, semi-axes, ...),
    seen from outside; range inf when missed or when o lies inside it."""
    on, oe, oz = o[0] - bodies[k, 0], o[1] - bodies[k, 1], o[2] - bodies[k, 2]
    ia, ib, ic = 1.0 / bodies[k, 12], 1.0 / bodies[k, 13], 1.0 / bodies[k, 14]
    # into the body frame (R^T), scaled to the unit sphere
    lx = (bodies[k, 3] * on + bodies[k, 6] * oe + bodies[k, 9] * oz) * ia
    ly = (bodies[k, 4] * on + bodies[k, 7] * oe + bodies[k, 10] * oz) * ib
    lz = (bodies[k, 5] * on + bodies[k, 8] * oe + bodies[k, 11] * oz) * ic
    dx = (bodies[k, 3] * d[0] + bodies[k, 6] * d[1] + bodies[k, 9] * d[2]) * ia
    dy = (bodies[k, 4] * d[0] + bodies[k, 7] * d[1] + bodies[k, 10] * d[2]) * ib
    dz = (bodies[k, 5] * d[0] + bodies[k, 8] * d[1] + bodies[k, 11] * d[2]) * ic
    a = dx * dx + dy * dy + dz * dz
    b = lx * dx + ly * dy + lz * dz
    c = lx * lx + ly * ly + lz * lz - 1.0
    disc = b * b - a * c
    if c <= 0.0 or disc < 0.0 or b >= 0.0:
        return np.inf, 0.0, 0.0, 0.0
    t = (-b - np.sqrt(disc)) / a
    # normal: the gradient of the implicit surface, (local point / radii^2) back in the world
    gx, gy, gz = (lx + t * dx) * ia, (ly + t * dy) * ib, (lz + t * dz) * ic
    nn = bodies[k, 3] * gx + bodies[k, 4] * gy + bodies[k, 5] * gz
    ne = bodies[k, 6] * gx + bodies[k, 7] * gy + bodies[k, 8] * gz
    nz = bodies[k, 9] * gx + bodies[k, 10] * gy + bodies[k, 11] * gz
    s = 1.0 / np.sqrt(nn * nn + ne * ne + nz * nz)
    return t, nn * s, ne * s, nz * s


@nb.njit(cache=True, error_model="numpy")
def _refine(o, d, a, fa, b, fb, grid, n0, e0, spacing, outside_z):
    """Range of the floor crossing in the bracket [a, b] (heights above the floor fa > 0 > fb),
    by regula falsi (Illinois), to 0.1 um or 4 steps."""
    side = 0
    for _k in range(4):
        m = a + fa / (fa - fb) * (b - a)
        fm = height(grid, n0, e0, spacing, outside_z, o[0] + m * d[0], o[1] + m * d[1]) - (o[2] + m * d[2])
        if abs(fm) < 1e-7:
            return m
        if fm > 0.0:
            a, fa = m, fm
            fb = 0.5 * fb if side == 1 else fb
            side = 1
        else:
            b, fb = m, fm
            fa = 0.5 * fa if side == -1 else fa
            side = -1
    return a + fa / (fa - fb) * (b - a) if fa != fb else b


@nb.njit(cache=True, error_model="numpy")
def _march(o, d, t_end, grid, n0, e0, spacing, outside_z, tiles, slopes, tile, z_top):
    """Range to the height field along the ray within t_end, inf where not hit."""
    tile_m = tile * spacing
    per_tile = 1.0 / tile_m
    per_cell = 1.0 / spacing
    fine = 0.5 * spacing
    th, tw = tiles.shape
    dh = np.sqrt(d[0] * d[0] + d[1] * d[1])
    per_dh = 1.0 / dh if dh > 1e-9 else np.inf
    per_dz = 1.0 / d[2] if d[2] > 1e-9 else np.inf
    t, f = 0.0, np.nan  # above all the field, f at the start is needed only for a crossing
    if o[2] >= z_top:
        f = height(grid, n0, e0, spacing, outside_z, o[0], o[1]) - o[2]
        if f <= 0.0:
            return np.inf  # starts inside the ground
    for _ in range(1000000):
        if t >= t_end:
            return np.inf
        pn, pe, pz = o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]
        if d[2] <= 0.0 and pz < z_top:
            return np.inf  # above everything and not descending
        ti = min(max(int((pn - n0) * per_tile), 0), th - 1)
        tj = min(max(int((pe - e0) * per_tile), 0), tw - 1)
        top = tiles[ti, tj]
        big = tile_m * per_dh
        if pz < top:  # above everything near: down to the top or a tile across
            if d[2] > 1e-9:
                # or down to the shallowest z of all, anywhere
                big = max(min(big, (top - pz) * per_dz), (z_top - pz) * per_dz)
        else:  # the height above the floor, f, shrinks at most this fast per metre of ray
            rate = slopes[ti, tj] * per_cell * dh + d[2]
            big = min(big, f / rate) if rate > 1e-9 else big
        t_prev, f_prev = t, f
        t = min(t + max(fine, big), t_end)
        f = height(grid, n0, e0, spacing, outside_z, o[0] + t * d[0], o[1] + t * d[1]) - (o[2] + t * d[2])
        if f <= 0.0:
            if f == 0.0:
                return t
            if np.isnan(f_prev):
                f_prev = height(grid, n0, e0, spacing, outside_z, o[0], o[1]) - o[2]
            return _refine(o, d, t_prev, f_prev, t, f, grid, n0, e0, spacing, outside_z)
    return np.inf


@nb.njit(cache=True, error_model="numpy")
def cast_one(o, d, max_range, grid, n0, e0, spacing, outside_z, tiles, slopes, tile, boxes,
             cylinders, walls, has_walls, z_top):
    """(range, normal n, e, z, what) of one ray, o and d tuples (d unit): the nearest of walls,
    boxes, cylinders and terrain; what is HIT_NONE, HIT_TERRAIN, HIT_STRUCTURE or HIT_WALL. z_top: the
    shallowest z of the height field (min of tiles and outside_z)."""
    best, bn, be, bz = max_range, 0.0, 0.0, 0.0
    what = HIT_NONE
    if has_walls:
        t, a, b = _walls_hit(o, d, walls)
        if t <= best:
            best, bn, be, bz, what = t, a, b, 0.0, HIT_WALL
    for k in range(boxes.shape[0]):
        t, a, b, c = _box_hit(o, d, boxes, k)
        if t <= best:
            best, bn, be, bz, what = t, a, b, c, HIT_STRUCTURE
    for k in range(cylinders.shape[0]):
        t, a, b, c = _cylinder_hit(o, d, cylinders, k)
        if t <= best:
            best, bn, be, bz, what = t, a, b, c, HIT_STRUCTURE
    t = _march(o, d, best, grid, n0, e0, spacing, outside_z, tiles, slopes, tile, z_top)
    if t <= best:
        best, what = t, HIT_TERRAIN
        bn, be, bz = up_normal(grid, n0, e0, spacing, o[0] + t * d[0], o[1] + t * d[1])
    return (best if what != HIT_NONE else np.inf), bn, be, bz, what


@nb.njit(cache=True, error_model="numpy", nogil=True)
def _cast_rows(lo, hi, origins, dirs, max_range, grid, n0, e0, spacing, outside_z, tiles, slopes, tile,
               boxes, cylinders, walls, has_walls, z_top, rng_out, nrm_out):
    """Rows lo..hi of `cast_rays` into rng_out, nrm_out."""
    for r in range(lo, hi):
        # tuples, not row views: no reference counting per ray
        o = (origins[r, 0], origins[r, 1], origins[r, 2])
        d = (dirs[r, 0], dirs[r, 1], dirs[r, 2])
        rng_out[r], nrm_out[r, 0], nrm_out[r, 1], nrm_out[r, 2], _ = cast_one(
            o, d, max_range, grid, n0, e0, spacing, outside_z, tiles, slopes, tile,
            boxes, cylinders, walls, has_walls, z_top)


def cast_rays(origins, dirs, max_range, grid, n0, e0, spacing, outside_z, tiles, slopes, tile,
              boxes, cylinders, walls, has_walls, z_top):
    """(range (N,), normal (N, 3)) of rays origins + t * dirs (unit) against the height field,
    the boxes, the cylinders and, when has_walls, the walls (z_top as `cast_one`); range inf
    and normal 0 where nothing is hit within max_range. Normals are unit and face the water."""
    n = len(dirs)
    rng, nrm = np.empty(n), np.empty((n, 3))
    run_rows(_cast_rows, n, origins, dirs, max_range, grid, n0, e0, spacing, outside_z, tiles, slopes, tile,
             boxes, cylinders, walls, has_walls, z_top, rng, nrm)
    return rng, nrm
