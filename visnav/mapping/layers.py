"""The combined raster layers of a dive's map: layers.tif and its preview layers.png.

One north-up grid holds three bands: the seabed elevation from the fused mesh (up positive, m: -z_down of
the shallowest surface under each cell centre, by vertical ray casting), the sonar intensity resampled onto
the grid, and the source of each cell (SOURCE_CODES). With an origin the grid is in the WGS-84 UTM zone of
the origin (x easting, y northing, m); without one it is the dive's local NED seen from above (x east,
y north, m, no CRS). The sonar map is brought into the map's world NED by `register_sonar`.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from stereo_rig.core.arrays import load_array
from stereo_rig.core.files import atomic_path
from stereo_rig.core.georaster import Grid, RasterError, write_geotiff as write_geotiff_bands
from stereo_rig.core.trajectory import Trajectory, TrajectoryError

SOURCE_NONE, SOURCE_STEREO, SOURCE_SONAR = 0, 1, 2
SOURCE_CODES = {SOURCE_NONE: "none", SOURCE_STEREO: "stereo", SOURCE_SONAR: "sonar only"}
BANDS = ("elevation_up_m", "sonar_intensity", "source (0 none, 1 stereo, 2 sonar only)")
MIN_SPREAD_M = 0.1   # below this the vehicle has not moved enough to fix the sonar map's rotation
PREVIEW_MAX_PX = 1500


class LayersError(RasterError):
    """Inputs that cannot make the layers: the message names which and why."""


@dataclass(frozen=True)
class SonarGrid:
    """A sonar map in its own world NED (`visnav sonar map`'s map.npy and map.json): pixel (row, col) is
    centred at north = origin_north_m - row * metres_per_pixel, east = origin_east_m + col * metres_per_pixel;
    intensity NaN where unseen."""

    intensity: np.ndarray
    origin_north_m: float
    origin_east_m: float
    metres_per_pixel: float

    def __post_init__(self):
        if np.ndim(self.intensity) != 2:
            raise LayersError(f"sonar map: expected a 2-D array, got shape {np.shape(self.intensity)}")
        if not (math.isfinite(self.origin_north_m) and math.isfinite(self.origin_east_m)):
            raise LayersError("sonar map: origin_north_m and origin_east_m must be finite")
        if not (math.isfinite(self.metres_per_pixel) and self.metres_per_pixel > 0):
            raise LayersError(f"sonar map: metres_per_pixel {self.metres_per_pixel} must be positive")

    @classmethod
    def read(cls, map_dir: str | Path) -> "SonarGrid":
        """map.npy and map.json of a `visnav sonar map` output folder."""
        info = json.loads((Path(map_dir) / "map.json").read_text())
        try:
            return cls(load_array(Path(map_dir) / "map.npy"), float(info["origin_north_m"]),
                       float(info["origin_east_m"]), float(info["metres_per_pixel"]))
        except KeyError as exc:
            raise LayersError(f"{map_dir}/map.json: no {exc.args[0]}") from None

    def pixel_grid(self) -> Grid:
        """The local Grid (no origin: x east, y north, m) whose cells are this map's pixels."""
        rows, cols = self.intensity.shape
        half = self.metres_per_pixel / 2
        return Grid(self.origin_east_m - half, self.origin_north_m + half, self.metres_per_pixel, rows, cols)

    def seen_corners_ne(self) -> np.ndarray:
        """(4,2) north, east (m) of the corners of the box around the seen pixels; empty when none is."""
        rows, cols = np.nonzero(np.isfinite(self.intensity))
        if len(rows) == 0:
            return np.empty((0, 2))
        n = self.origin_north_m - (np.array([rows.min(), rows.max()]) + [-0.5, 0.5]) * self.metres_per_pixel
        e = self.origin_east_m + (np.array([cols.min(), cols.max()]) + [-0.5, 0.5]) * self.metres_per_pixel
        return np.array([[n[i], e[j]] for i in (0, 1) for j in (0, 1)])

    def sample(self, north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
        """Intensity at north/east (m): bilinear over the seen pixels, NaN where under half the weight is."""
        from scipy.ndimage import map_coordinates

        at = np.stack([(self.origin_north_m - north_m) / self.metres_per_pixel,
                       (east_m - self.origin_east_m) / self.metres_per_pixel])
        seen = np.isfinite(self.intensity)
        v = map_coordinates(np.where(seen, self.intensity, 0.0), at, order=1, mode="constant", cval=0.0)
        w = map_coordinates(seen.astype(float), at, order=1, mode="constant", cval=0.0)
        return np.where(w >= 0.5, v / np.maximum(w, 0.5), np.nan)


@dataclass(frozen=True)
class Rigid2D:
    """T_map_sonar on the horizontal plane: p_map = R(yaw_rad) p_sonar + (north_m, east_m), positions as
    (north, east) m, yaw about down (north towards east); rms_m over the `pairs` poses it was fitted to."""

    yaw_rad: float
    north_m: float
    east_m: float
    rms_m: float = 0.0
    pairs: int = 0

    @property
    def R(self) -> np.ndarray:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return np.array([[c, -s], [s, c]])

    def apply(self, ne: np.ndarray) -> np.ndarray:
        """(..., 2) sonar-frame north, east to the map frame."""
        return np.asarray(ne) @ self.R.T + [self.north_m, self.east_m]

    def inverse(self, ne: np.ndarray) -> np.ndarray:
        """(..., 2) map-frame north, east to the sonar frame."""
        return (np.asarray(ne) - [self.north_m, self.east_m]) @ self.R

    def as_dict(self) -> dict:
        return {"yaw_deg": math.degrees(self.yaw_rad), "north_m": self.north_m, "east_m": self.east_m,
                "rms_m": self.rms_m, "pairs": self.pairs}


def register_sonar(sonar_traj: Trajectory, map_traj: Trajectory) -> Rigid2D:
    """T_map_sonar fitted by least squares (2-D Kabsch, no scale) taking the sonar mapping's body positions
    onto the map's refined trajectory at the sonar poses' times inside the map trajectory's span."""
    if len(map_traj) < 2:
        raise LayersError(f"map trajectory: {len(map_traj)} pose(s), the sonar map needs 2 to be registered")
    try:
        inside, at = map_traj.associate(sonar_traj.t_s, "sonar trajectory")
    except TrajectoryError as exc:
        raise LayersError(str(exc)) from None
    a, b = sonar_traj.position_m[inside, :2], at.position_m[:, :2]
    ac, bc = a - a.mean(axis=0), b - b.mean(axis=0)
    if math.sqrt(np.mean(np.sum(ac ** 2, axis=1))) < MIN_SPREAD_M:
        raise LayersError(f"sonar trajectory: the vehicle moved under {MIN_SPREAD_M} m over the common times, "
                          "so the sonar map's rotation is undetermined")
    yaw = math.atan2(np.sum(ac[:, 0] * bc[:, 1] - ac[:, 1] * bc[:, 0]), np.sum(ac * bc))
    turn = Rigid2D(yaw, 0.0, 0.0)
    north, east = b.mean(axis=0) - turn.apply(a.mean(axis=0))
    rms = math.sqrt(np.mean(np.sum((turn.apply(a) + [north, east] - b) ** 2, axis=1)))
    return Rigid2D(yaw, float(north), float(east), rms, int(inside.sum()))


@dataclass(frozen=True)
class Layers:
    """The bands on `grid`: elevation (up, m) and sonar intensity (NaN where none), source codes (uint8)."""

    grid: Grid
    elevation_up_m: np.ndarray
    sonar_intensity: np.ndarray
    source: np.ndarray

    def areas_m2(self) -> dict:
        cell = self.grid.cell_m ** 2
        return {"stereo": float(np.sum(self.source == SOURCE_STEREO) * cell),
                "sonar_only": float(np.sum(self.source == SOURCE_SONAR) * cell),
                "sonar": float(np.sum(np.isfinite(self.sonar_intensity)) * cell)}


def _mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    if mesh is None or not mesh.has_triangles():
        return np.empty((0, 3)), np.empty((0, 3), np.uint32)
    vertices = np.asarray(mesh.vertices)
    if not np.all(np.isfinite(vertices)):
        raise LayersError("mesh: vertices are not all finite")
    return vertices, np.asarray(mesh.triangles).astype(np.uint32)


def mesh_elevation(vertices: np.ndarray, triangles: np.ndarray, north_m, east_m) -> np.ndarray:
    """Elevation up (m) of the shallowest mesh surface straight below NED north/east (m); NaN where none."""
    import open3d as o3d

    centre = (vertices.min(axis=0) + vertices.max(axis=0)) / 2   # float32 rays, kept near the mesh
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((vertices - centre).astype(np.float32)), o3d.core.Tensor(triangles))
    top = float(vertices[:, 2].min() - centre[2] - 1.0)
    rays = np.zeros(np.shape(north_m) + (6,), np.float32)
    rays[..., 0], rays[..., 1], rays[..., 2], rays[..., 5] = north_m - centre[0], east_m - centre[1], top, 1.0
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    return np.where(np.isfinite(t), -(centre[2] + top + t.astype(float)), np.nan)


def _check_track(track_ne, low_visibility) -> tuple[np.ndarray, np.ndarray]:
    track = np.asarray(track_ne, dtype=float)
    if track.ndim != 2 or track.shape[1] != 2 or len(track) == 0 or not np.all(np.isfinite(track)):
        raise LayersError(f"track: expected finite (N, 2) north, east (m), got shape {track.shape}")
    low = np.zeros(len(track), bool) if low_visibility is None else np.asarray(low_visibility, bool)
    if low.shape != (len(track),):
        raise LayersError(f"low_visibility: expected shape ({len(track)},), got {low.shape}")
    return track, low


def build_layers(mesh, track_ne, cell_m: float, *, sonar: SonarGrid | None = None,
                 T_map_sonar: Rigid2D | None = None, origin_lat_lon=None) -> Layers:
    """The bands on a grid of `cell_m` covering the mesh (open3d legacy TriangleMesh in world NED; None or
    empty: no stereo cells), the sonar map's seen pixels (taken into the world by T_map_sonar, identity
    when None) and the track (N,2) north, east (m)."""
    vertices, triangles = _mesh_arrays(mesh)
    track, _ = _check_track(track_ne, None)
    T = T_map_sonar or Rigid2D(0.0, 0.0, 0.0)
    extent = [track, vertices[:, :2]] + ([T.apply(sonar.seen_corners_ne())] if sonar is not None else [])
    grid = Grid.around(np.concatenate(extent), cell_m, origin_lat_lon)
    north, east = grid.to_ned(*grid.centres_xy())
    elevation = (mesh_elevation(vertices, triangles, north, east) if len(triangles)
                 else np.full(north.shape, np.nan))
    intensity = (sonar.sample(*np.moveaxis(T.inverse(np.stack([north, east], axis=-1)), -1, 0))
                 if sonar is not None else np.full(north.shape, np.nan))
    source = np.where(np.isfinite(elevation), SOURCE_STEREO,
                      np.where(np.isfinite(intensity), SOURCE_SONAR, SOURCE_NONE)).astype(np.uint8)
    return Layers(grid, elevation.astype(np.float32), intensity.astype(np.float32), source)


def sonar_layers(sonar: SonarGrid, grid: Grid) -> Layers:
    """The sonar map alone on `grid` (whose world NED is the sonar map's): its pixels as they are on its own
    `pixel_grid`, else its intensity resampled at the cell centres (`SonarGrid.sample`); no elevation, source
    sonar where seen."""
    if grid == sonar.pixel_grid():
        intensity = np.asarray(sonar.intensity, dtype=np.float32)
    else:
        intensity = sonar.sample(*grid.to_ned(*grid.centres_xy())).astype(np.float32)
    source = np.where(np.isfinite(intensity), SOURCE_SONAR, SOURCE_NONE).astype(np.uint8)
    return Layers(grid, np.full(intensity.shape, np.nan, np.float32), intensity, source)


def write_geotiff(layers: Layers, path: str | Path) -> dict:
    """layers.tif: three float32 bands (BANDS; nodata NaN, source codes as whole numbers), deflated.
    Returns the bands, source codes, grid (transform, bounds, CRS or none) and the area of each source."""
    doc = write_geotiff_bands(path, layers.grid, [layers.elevation_up_m, layers.sonar_intensity,
                                                  layers.source.astype(np.float32)], BANDS,
                              units={1: "metre"}, tags={"source_codes": json.dumps(SOURCE_CODES)})
    return {"path": Path(path).name, "bands": list(BANDS), "source_codes": SOURCE_CODES, "grid": doc,
            "areas_m2": layers.areas_m2()}


def _scale_bar_m(width_m: float) -> float:
    """1, 2 or 5 times a power of ten, near a fifth of the width."""
    p = 10 ** math.floor(math.log10(width_m / 5))
    return max(k * p for k in (1, 2, 5) if k * p <= width_m / 5)


def add_scale_bar(ax, width_m: float) -> None:
    """A scale bar (lower right) on axes in metres that span `width_m` across."""
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    bar = _scale_bar_m(width_m)
    ax.add_artist(AnchoredSizeBar(ax.transData, bar, f"{bar:g} m", "lower right", frameon=True,
                                  size_vertical=bar / 30))


def _for_preview(layers: Layers) -> Layers:
    """The layers sampled every `step` cells, near each coarse cell's centre: at most PREVIEW_MAX_PX a side."""
    step = max(1, math.ceil(max(layers.source.shape) / PREVIEW_MAX_PX))
    if step == 1:
        return layers
    cut = (slice(step // 2, None, step),) * 2
    bands = [band[cut] for band in (layers.elevation_up_m, layers.sonar_intensity, layers.source)]
    grid = replace(layers.grid, cell_m=layers.grid.cell_m * step, rows=bands[0].shape[0], cols=bands[0].shape[1])
    return Layers(grid, *bands)


def _picture(layers: Layers) -> np.ndarray:
    """(rows, cols, 4) RGBA: shaded elevation on stereo cells, grey sonar intensity on sonar-only ones."""
    from matplotlib import colormaps
    from matplotlib.colors import LightSource
    from scipy.ndimage import distance_transform_edt

    rgba = np.zeros(layers.source.shape + (4,))
    stereo, sonar = layers.source == SOURCE_STEREO, layers.source == SOURCE_SONAR
    if sonar.any():
        rgba[sonar] = colormaps["gray"](np.clip(layers.sonar_intensity[sonar], 0, 1))
    if stereo.any():
        z = layers.elevation_up_m.astype(float)
        nearest = distance_transform_edt(~stereo, return_distances=False, return_indices=True)
        filled = z[tuple(nearest)]   # no false slopes at the edges of the stereo cover
        lo, hi = float(z[stereo].min()), float(z[stereo].max())
        shaded = LightSource(azdeg=315, altdeg=45).shade(
            filled, colormaps["viridis"], vmin=lo, vmax=max(hi, lo + 1e-3), blend_mode="soft",
            dx=layers.grid.cell_m, dy=layers.grid.cell_m)
        rgba[stereo] = shaded[stereo]
    return rgba


def write_preview(layers: Layers, track_ne, path: str | Path, *, low_visibility=None,
                  title: str = "Dive map", sonar_label: str = "sonar intensity: sonar only") -> Path:
    """layers.png: the picture of the layers with the track (N,2) north, east (m) over it, low-visibility
    points (N,) bool in another colour; axes in grid metres from the dive origin, north up, a scale bar;
    the sonar's colour bar labelled `sonar_label`."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    track, low = _check_track(track_ne, low_visibility)
    layers = _for_preview(layers)
    g = layers.grid
    ref_x, ref_y = (float(v) for v in g.from_ned(0.0, 0.0))
    x, y = g.from_ned(track[:, 0], track[:, 1])
    xy = np.column_stack([x - ref_x, y - ref_y])
    extent = (g.x0_m - ref_x, g.x0_m + g.cols * g.cell_m - ref_x,
              g.y0_m - g.rows * g.cell_m - ref_y, g.y0_m - ref_y)
    fig = Figure(figsize=(9, 8), layout="constrained")
    ax = fig.add_subplot()
    ax.set_facecolor("0.92")
    ax.imshow(_picture(layers), extent=extent, origin="upper", interpolation="nearest")
    segments, bad = np.stack([xy[:-1], xy[1:]], axis=1), low[:-1] | low[1:]
    if (~bad).any():
        ax.add_collection(LineCollection(segments[~bad], colors="tab:orange", linewidths=1.2, label="track"))
    if bad.any():
        ax.add_collection(LineCollection(segments[bad], colors="tab:red", linewidths=1.2, linestyles="--",
                                         label="track, low visibility"))
    ax.plot(*xy[0], "o", color="tab:orange", markeredgecolor="k", label="start")
    ax.set(xlim=extent[:2], ylim=extent[2:], aspect="equal", title=title,
           xlabel=f"east of the dive origin (m{', UTM grid' if g.epsg else ''})",
           ylabel=f"north of the dive origin (m{', UTM grid' if g.epsg else ''})")
    add_scale_bar(ax, extent[1] - extent[0])
    ax.legend(loc="upper left", fontsize="small")
    stereo = layers.source == SOURCE_STEREO
    if stereo.any():
        z = layers.elevation_up_m[stereo]
        fig.colorbar(ScalarMappable(Normalize(z.min(), max(z.max(), z.min() + 1e-3)), "viridis"), ax=ax,
                     shrink=0.6, label="seabed elevation, up (m): stereo")
    if (layers.source == SOURCE_SONAR).any():
        fig.colorbar(ScalarMappable(Normalize(0, 1), "gray"), ax=ax, shrink=0.6, label=sonar_label)
    with atomic_path(path) as temp:
        fig.savefig(temp, dpi=120)
    return Path(path)


def write_layers(out_dir: str | Path, mesh, track_ne, cell_m: float, *, sonar: SonarGrid | None = None,
                 T_map_sonar: Rigid2D | None = None, low_visibility=None, origin_lat_lon=None,
                 title: str = "Dive map") -> dict:
    """OUT/layers.tif and OUT/layers.png (see `build_layers`, `write_preview`); returns what was written."""
    _check_track(track_ne, low_visibility)
    layers = build_layers(mesh, track_ne, cell_m, sonar=sonar, T_map_sonar=T_map_sonar,
                          origin_lat_lon=origin_lat_lon)
    doc = write_geotiff(layers, Path(out_dir) / "layers.tif")
    write_preview(layers, track_ne, Path(out_dir) / "layers.png", low_visibility=low_visibility, title=title)
    return {**doc, "preview": "layers.png",
            "sonar_registration": T_map_sonar.as_dict() if T_map_sonar else None}
