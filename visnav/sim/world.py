"""The simulated world: a seabed height field with relief, or a tank with walls and structures.

Frames: world NED metres (north, east, z down), z = 0 the water surface. The world is centred
on north = east = 0 and spans size_m = (north extent, east extent). The floor is a height
field z_down(north, east) (seabed: undulation, sand ripples, rocks; tank: flat), bilinear on a
grid of grid_spacing_m and flat at depth_m beyond it. Structures standing on it (the seabed's
wreck-like box, configured boxes and upright cylinders) are exact primitives, and a tank has four
vertical walls at north = +-size_m[0]/2, east = +-size_m[1]/2. Surfaces carry a procedural
colour texture (`visnav.sim.texture`: multi-octave value noise plus a fine grain, deterministic
from the seed) per material: sand, rock, soft mud, structure and wall.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from stereo_rig.core.config import ConfigError, field, non_negative, positive
from stereo_rig.core.files import atomic_path
from visnav.sim.noise import fractal_noise, noise_grid
from visnav.sim.raycast import cast_rays, heights, tile_maps
from visnav.sim.texture import MUD, ROCK, SAND, STRUCTURE, WALL, albedo, texture_params  # materials re-exported

MAX_GRID_SIDE = 2048  # nodes per side at most; the spacing grows for large worlds
TILE = 8              # cells per tile of the ray-march acceleration map


def _pair_in(lo, hi):
    return lambda v: len(v) == 2 and all(lo <= x <= hi for x in v)


def _range_pair(v):
    return len(v) == 2 and 0 <= v[0] <= v[1]


def _rows(width):
    return lambda rows: all(len(r) == width for r in rows)


@dataclass(frozen=True)
class WorldConfig:
    """The `[world]` section of a scenario. Lengths in metres, headings in degrees from north
    towards east, positions (north, east) relative to the world centre."""
    kind: Literal["seabed", "tank"] = "seabed"
    seed: int = 0
    size_m: tuple[float, ...] = field((40.0, 40.0), _pair_in(1.0, 1000.0), "[north, east], 1 to 1000 m each")
    depth_m: float = field(10.0, lambda v: 0.5 <= v <= 6000, "floor depth (seabed: mean), 0.5 to 6000 m")
    grid_spacing_m: float = field(0.05, lambda v: 0.005 <= v <= 2.0, "0.005 to 2 m")
    # seabed relief
    undulation_m: float = field(0.4, non_negative)
    undulation_scale_m: float = field(10.0, positive, "positive")
    ripple_height_m: float = field(0.03, non_negative)
    ripple_wavelength_m: float = field(0.6, positive, "positive")
    ripple_heading_deg: float = 30.0
    rocks_per_100m2: float = field(4.0, lambda v: 0 <= v <= 500, "0 to 500")
    rock_radius_m: tuple[float, ...] = field((0.1, 0.6), _range_pair, "[min, max], 0 <= min <= max")
    rock_height_m: tuple[float, ...] = field((0.05, 0.35), _range_pair, "[min, max], 0 <= min <= max")
    wreck: bool = True
    wreck_position_m: tuple[float, ...] = field((0.0, 0.0), lambda v: len(v) == 2, "[north, east]")
    wreck_size_m: tuple[float, ...] = field((6.0, 2.0, 1.2), lambda v: len(v) == 3 and all(x > 0 for x in v),
                                            "[length, width, height], positive")
    wreck_heading_deg: float = 20.0
    soft_fraction: float = field(0.15, lambda v: 0 <= v <= 1, "0 to 1")
    soft_scale_m: float = field(6.0, positive, "positive")
    # soft patches at chosen places too (seabed only): [north, east, radius]
    soft_patches: tuple[tuple[float, ...], ...] = field((), lambda rows: all(len(r) == 3 and r[2] > 0 for r in rows),
                                                        "rows [north, east, radius], radius positive")
    # structures standing on the floor (both kinds): [north, east, length, width, height, heading_deg]
    boxes: tuple[tuple[float, ...], ...] = field((), _rows(6), "rows [north, east, length, width, height, heading_deg]")
    # [north, east, radius, height]
    cylinders: tuple[tuple[float, ...], ...] = field((), _rows(4), "rows [north, east, radius, height]")
    # texture: feature sizes from texture_scale_m down to texture_detail_m
    texture_scale_m: float = field(0.5, positive, "positive")
    texture_detail_m: float = field(0.004, positive, "positive")
    texture_contrast: float = field(1.0, lambda v: 0 <= v <= 2, "0 to 2")

    def validate(self, where: str = "") -> None:
        """Cross-field checks, ConfigError naming the key."""
        pre = f"{where}." if where else ""
        if self.texture_detail_m >= self.texture_scale_m:
            raise ConfigError(f"{pre}texture_detail_m: {self.texture_detail_m} must be below texture_scale_m")
        for name in ("boxes", "cylinders"):
            for k, row in enumerate(getattr(self, name)):
                dims = row[2:5] if name == "boxes" else row[2:4]
                if any(x <= 0 for x in dims):
                    raise ConfigError(f"{pre}{name}[{k}]: sizes must be positive, got {list(row)}")


class World:
    """A built world (see the module docstring); use `make_world`. Arrays in world NED metres.

    terrain_z (H, W): the floor height field without structures, node (i, j) at north =
    origin_ne_m[0] + i * spacing_m, east = origin_ne_m[1] + j * spacing_m; boxes (M, 8) rows
    [north, east, cos heading, sin heading, half length, half width, z top, z bottom] and
    cylinders (K, 5) rows [north, east, radius, z top, z bottom], exact primitives; walls_ne_m
    [north min, north max, east min, east max] (tank) or None. For numba kernels: `geometry`,
    the arguments of `raycast.cast_one` after (origin, direction, max_range), and `texture`,
    the settings `texture.albedo_at` takes."""

    def __init__(self, cfg: WorldConfig, seed: int, terrain_z: np.ndarray, material: np.ndarray,
                 origin_ne_m: tuple[float, float], spacing_m: float, boxes: np.ndarray, cylinders: np.ndarray):
        self.cfg, self.seed = cfg, int(seed)
        self.terrain_z = np.ascontiguousarray(terrain_z, np.float64)
        self.material = material
        self.origin_ne_m = (float(origin_ne_m[0]), float(origin_ne_m[1]))
        self.spacing_m = float(spacing_m)
        self.boxes = np.ascontiguousarray(boxes, np.float64).reshape(-1, 8)
        self.cylinders = np.ascontiguousarray(cylinders, np.float64).reshape(-1, 5)
        self.outside_z = float(cfg.depth_m)
        half_n, half_e = cfg.size_m[0] / 2, cfg.size_m[1] / 2
        self.walls_ne_m = np.array([-half_n, half_n, -half_e, half_e]) if cfg.kind == "tank" else None
        self._tiles, self._slopes = tile_maps(self.terrain_z, TILE, self.outside_z)
        self._soft_level, self._soft_threshold = _soft_field(cfg, self.seed)
        self.texture = texture_params(cfg.texture_scale_m, cfg.texture_detail_m, cfg.texture_contrast, self.seed)
        walls = self.walls_ne_m if self.walls_ne_m is not None else np.zeros(4)
        # the arguments of raycast.cast_one after (origin, direction, max_range), in order
        self.geometry = (self.terrain_z, *self.origin_ne_m, self.spacing_m, self.outside_z, self._tiles,
                         self._slopes, TILE, self.boxes, self.cylinders, walls, self.walls_ne_m is not None,
                         min(float(self._tiles.min()), self.outside_z))

    def seabed_depth_m(self, north_m, east_m) -> np.ndarray:
        """z_down of the floor (terrain, or the top of a structure standing there) at the positions."""
        n, e = np.broadcast_arrays(np.asarray(north_m, np.float64), np.asarray(east_m, np.float64))
        out = self._terrain_at(n, e)
        for top, inside in self._footprints(n, e):
            out = np.where(inside, np.minimum(out, top), out)
        return out

    def _terrain_at(self, north, east):
        """z_down of the terrain height field (no structures), shaped like north."""
        return heights(self.terrain_z, *self.origin_ne_m, self.spacing_m, self.outside_z,
                       np.ascontiguousarray(north), np.ascontiguousarray(east)).reshape(np.shape(north))

    def _footprints(self, north, east, margin_m=0.0):
        """(z top, mask of points inside the footprint grown by margin_m) of each structure."""
        for bn, be, c, s, hl, hw, top, _ in self.boxes:
            dn, de = north - bn, east - be
            along, across = c * dn + s * de, -s * dn + c * de
            yield top, (np.abs(along) <= hl + margin_m) & (np.abs(across) <= hw + margin_m)
        for cn, ce, radius, top, _ in self.cylinders:
            yield top, np.hypot(north - cn, east - ce) <= radius + margin_m

    def raycast(self, origins_ned, dirs_ned, max_range_m: float) -> tuple[np.ndarray, np.ndarray]:
        """(range_m (N,), normal_ned (N, 3)) of the first hit along each ray (one origin or N;
        dirs need not be unit); range inf and normal 0 where nothing is hit within max_range_m.
        Normals are unit and face the water."""
        d = np.reshape(np.asarray(dirs_ned, np.float64), (-1, 3))
        d = np.ascontiguousarray(d / np.linalg.norm(d, axis=1, keepdims=True))
        o = np.ascontiguousarray(np.broadcast_to(np.reshape(np.asarray(origins_ned, np.float64), (-1, 3)), d.shape))
        return cast_rays(o, d, float(max_range_m), *self.geometry)

    def material_at(self, points_ned) -> np.ndarray:
        """Material index (SAND, ROCK, MUD, STRUCTURE, WALL) of surface points (N, 3)."""
        p = np.reshape(points_ned, (-1, 3))
        u = np.rint((p[:, 0] - self.origin_ne_m[0]) / self.spacing_m).astype(np.int64)
        v = np.rint((p[:, 1] - self.origin_ne_m[1]) / self.spacing_m).astype(np.int64)
        h, w = self.material.shape
        inside = (u >= 0) & (u < h) & (v >= 0) & (v < w)
        out = np.full(len(p), SAND, np.int64)
        out[inside] = self.material[u[inside], v[inside]]
        above = p[:, 2] < self._terrain_at(p[:, 0], p[:, 1]) - 1e-3
        if self.walls_ne_m is not None:
            out[above] = WALL
        for top, on in self._footprints(p[:, 0], p[:, 1], margin_m=1e-3):
            out[on & above & (p[:, 2] >= top - 1e-3)] = STRUCTURE
        return out

    def reflectance(self, points_ned, footprint_m=None) -> np.ndarray:
        """Linear RGB albedo (N, 3) in [0, 1] of surface points (N, 3): the material's colour
        modulated by fine multi-octave noise (luminance) and a coarse tint (`visnav.sim.texture`;
        the floor's texture is planar, structures' and walls' 3D). `footprint_m` (scalar or
        (N,)): the size a pixel covers there; finer texture is filtered out."""
        p = np.ascontiguousarray(np.reshape(points_ned, (-1, 3)), np.float64)
        return albedo(p, 0.0 if footprint_m is None else footprint_m, self.material_at(p), self.texture)

    def is_soft(self, north_m, east_m) -> np.ndarray:
        """True where the floor is soft mud (a DVL loses bottom lock there): the noise patches
        covering soft_fraction and the soft_patches circles; never in a tank."""
        n, e = np.broadcast_arrays(np.asarray(north_m, np.float64), np.asarray(east_m, np.float64))
        soft = np.zeros(n.shape, bool)
        if self.cfg.kind != "seabed":
            return soft
        if self._soft_level is not None:
            pts = np.stack([n.ravel(), e.ravel(), np.zeros(n.size)], axis=1)
            level = fractal_noise(pts, *self._soft_level, 0.5, self.seed * 31 + 3, planar=True)
            soft |= (level > self._soft_threshold).reshape(n.shape)
        for cn, ce, radius in self.cfg.soft_patches:
            soft |= np.hypot(n - cn, e - ce) <= radius
        return soft

    def save_truth(self, folder) -> tuple[Path, Path]:
        """Write `truth/seabed.npz` and `truth/seabed.ply` under the dive `folder`; returns both paths.

        seabed.npz: z_down_m (H, W) float32, the floor depth (structures included) at north =
        origin_ne_m[0] + i * spacing_m (row i), east = origin_ne_m[1] + j * spacing_m (column j);
        spacing_m; origin_ne_m; material (H, W) uint8 (0 sand, 1 rock, 2 mud, 3 structure);
        walls_ne_m [north_min, north_max, east_min, east_max] (tank) or empty; kind.
        seabed.ply: the same floor as a binary triangle mesh (world NED, metres), subsampled to
        at most 512 x 512 vertices (the npz is the full-resolution truth)."""
        truth = Path(folder) / "truth"
        truth.mkdir(parents=True, exist_ok=True)
        npz, ply = truth / "seabed.npz", truth / "seabed.ply"
        h, w = self.terrain_z.shape
        nn, ee = np.meshgrid(self.origin_ne_m[0] + self.spacing_m * np.arange(h),
                             self.origin_ne_m[1] + self.spacing_m * np.arange(w), indexing="ij")
        z = self.seabed_depth_m(nn, ee)
        material = self.material.copy()
        for _, inside in self._footprints(nn, ee):
            material[inside] = STRUCTURE
        with atomic_path(npz) as temp:
            np.savez_compressed(temp, z_down_m=z.astype(np.float32), spacing_m=self.spacing_m,
                                origin_ne_m=np.array(self.origin_ne_m), material=material.astype(np.uint8),
                                walls_ne_m=self.walls_ne_m if self.walls_ne_m is not None else np.zeros(0),
                                kind=self.cfg.kind)
        _write_grid_ply(ply, z, self.origin_ne_m, self.spacing_m)
        return npz, ply


def make_world(cfg: WorldConfig, seed: int | None = None) -> World:
    """Build the world of `cfg`; `seed` (default cfg.seed) fixes every random choice."""
    seed = cfg.seed if seed is None else int(seed)
    size_n, size_e = cfg.size_m
    spacing = max(cfg.grid_spacing_m, max(size_n, size_e) / (MAX_GRID_SIDE - 1))
    h, w = int(math.ceil(size_n / spacing)) + 1, int(math.ceil(size_e / spacing)) + 1
    origin = (-(h - 1) * spacing / 2, -(w - 1) * spacing / 2)
    north = origin[0] + spacing * np.arange(h)
    east = origin[1] + spacing * np.arange(w)
    rng = np.random.default_rng(seed)
    relief = np.zeros((h, w))
    material = np.full((h, w), SAND, np.uint8)
    if cfg.kind == "seabed":
        relief += _undulation(cfg, north, east, seed) + _ripples(cfg, north, east, seed)
        _add_rocks(cfg, relief, material, north, east, rng)
        level, threshold = _soft_field(cfg, seed)
        soft = np.zeros((h, w), bool)
        if level is not None:
            soft = noise_grid(north, east, *level, seed * 31 + 3) > threshold
        for cn, ce, radius in cfg.soft_patches:
            soft |= np.hypot(north[:, None] - cn, east[None, :] - ce) <= radius
        material[soft & (material == SAND)] = MUD
    structures = list(cfg.boxes)
    if cfg.kind == "seabed" and cfg.wreck:
        structures.append((*cfg.wreck_position_m, *cfg.wreck_size_m, cfg.wreck_heading_deg))
    terrain = cfg.depth_m - relief
    boxes = [_standing_box(terrain, north, east, row) for row in structures]
    cylinders = [_standing_cylinder(terrain, north, east, row) for row in cfg.cylinders]
    return World(cfg, seed, terrain, material, origin, spacing, np.array(boxes), np.array(cylinders))


# --- building blocks -------------------------------------------------------------------

def _soft_field(cfg: WorldConfig, seed: int):
    """((largest_m, smallest_m), threshold) of the soft-mud noise field, or (None, None)."""
    if cfg.kind != "seabed" or cfg.soft_fraction <= 0:
        return None, None
    # Threshold at the (1 - fraction) quantile of the noise, measured on a fixed sample grid.
    probe = np.linspace(-0.5, 0.5, 96) * max(cfg.size_m)
    level = (cfg.soft_scale_m, cfg.soft_scale_m / 4)
    values = noise_grid(probe, probe, *level, seed * 31 + 3)
    return level, float(np.quantile(values, 1.0 - cfg.soft_fraction)) if cfg.soft_fraction < 1 else -np.inf


def _undulation(cfg, north, east, seed):
    """Large, smooth hills and hollows of +-undulation_m (relief, positive up)."""
    if cfg.undulation_m == 0:
        return 0.0
    g = noise_grid(north, east, cfg.undulation_scale_m, cfg.undulation_scale_m / 8, seed * 31 + 4)
    return 4.0 * cfg.undulation_m * (g - 0.5)


def _ripples(cfg, north, east, seed):
    """Sand ripples: crests across ripple_heading_deg, slightly sinuous, asymmetric; left out
    where the grid is too coarse to carry them (wavelength under 3 cells: large worlds)."""
    if cfg.ripple_height_m == 0 or cfg.ripple_wavelength_m < 3 * (north[1] - north[0]):
        return 0.0
    a = math.radians(cfg.ripple_heading_deg)
    along = north[:, None] * math.cos(a) + east[None, :] * math.sin(a)
    wobble = noise_grid(north, east, 4 * cfg.ripple_wavelength_m, cfg.ripple_wavelength_m, seed * 31 + 5)
    phase = 2 * math.pi * (along / cfg.ripple_wavelength_m + 0.8 * wobble)
    return 0.5 * cfg.ripple_height_m * (np.sin(phase) + 0.25 * np.sin(2 * phase))


def _add_rocks(cfg, relief, material, north, east, rng):
    """Rounded rocks at random positions (count from rocks_per_100m2), raised on `relief`."""
    spacing = north[1] - north[0]
    area = cfg.size_m[0] * cfg.size_m[1]
    count = rng.poisson(cfg.rocks_per_100m2 * area / 100.0)
    for _ in range(count):
        cn = rng.uniform(north[0], north[-1])
        ce = rng.uniform(east[0], east[-1])
        radius = rng.uniform(*cfg.rock_radius_m)
        top = rng.uniform(*cfg.rock_height_m)
        elong = rng.uniform(0.6, 1.0)
        turn = rng.uniform(0, math.pi)
        i0, i1 = np.searchsorted(north, [cn - radius, cn + radius])
        j0, j1 = np.searchsorted(east, [ce - radius, ce + radius])
        if i1 <= i0 or j1 <= j0:
            continue
        dn = north[i0:i1, None] - cn
        de = east[None, j0:j1] - ce
        u = (dn * math.cos(turn) + de * math.sin(turn)) / radius
        v = (-dn * math.sin(turn) + de * math.cos(turn)) / (radius * elong)
        q = 1.0 - (u ** 2 + v ** 2)
        bump = top * np.clip(q, 0.0, None) ** 0.8
        relief[i0:i1, j0:j1] += bump
        material[i0:i1, j0:j1][bump > 0.2 * spacing] = ROCK


def _standing_box(terrain, north, east, row):
    """Box primitive row for config row [north, east, length, width, height, heading_deg]:
    top `height` above the mean floor under it, bottom buried below the deepest floor there."""
    n0, e0, length, width, height, heading = row
    a = math.radians(heading)
    c, s = math.cos(a), math.sin(a)
    dn, de = north[:, None] - n0, east[None, :] - e0
    inside = (np.abs(c * dn + s * de) <= length / 2) & (np.abs(-s * dn + c * de) <= width / 2)
    top, bottom = _footing(terrain, inside, height, n0, e0, north, east)
    return [n0, e0, c, s, length / 2, width / 2, top, bottom]


def _standing_cylinder(terrain, north, east, row):
    """Cylinder primitive row for config row [north, east, radius, height] (as `_standing_box`)."""
    n0, e0, radius, height = row
    inside = np.hypot(north[:, None] - n0, east[None, :] - e0) <= radius
    top, bottom = _footing(terrain, inside, height, n0, e0, north, east)
    return [n0, e0, radius, top, bottom]


def _footing(terrain, inside, height, n0, e0, north, east):
    """(z top, z bottom) of a structure standing on `terrain` over the footprint mask `inside`
    (the node nearest its centre when the footprint holds no node)."""
    if not inside.any():
        inside = np.zeros_like(inside)
        inside[min(np.searchsorted(north, n0), len(north) - 1), min(np.searchsorted(east, e0), len(east) - 1)] = True
    floor = terrain[inside]
    return floor.mean() - height, floor.max() + 0.25


def _write_grid_ply(path: Path, z_down, origin_ne_m, spacing_m, max_side=512) -> None:
    """Binary little-endian PLY triangle mesh of the height field, vertices in world NED."""
    step = max(1, int(math.ceil(max(z_down.shape) / max_side)))
    z = z_down[::step, ::step]
    h, w = z.shape
    nn, ee = np.meshgrid(origin_ne_m[0] + spacing_m * step * np.arange(h),
                         origin_ne_m[1] + spacing_m * step * np.arange(w), indexing="ij")
    verts = np.stack([nn, ee, z], axis=-1).reshape(-1, 3).astype("<f4")
    idx = np.arange(h * w).reshape(h, w)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    tris = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    faces = np.zeros(len(tris), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    faces["n"], faces["v"] = 3, tris
    header = (f"ply\nformat binary_little_endian 1.0\ncomment visnav sim seabed, world NED metres\n"
              f"element vertex {len(verts)}\nproperty float x\nproperty float y\nproperty float z\n"
              f"element face {len(tris)}\nproperty list uchar int vertex_indices\nend_header\n")
    with atomic_path(path) as temp, open(temp, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(verts.tobytes())
        f.write(faces.tobytes())
