"""North-up rasters over a dive's local NED, georeferenced, and their GeoTIFF files.

A `Grid` of square cells lies in the WGS-84 UTM zone of the dive's origin (x easting, y northing, m) when
the dive has an origin, else in the local NED seen from above (x east, y north, m; the file then has no
CRS). The local NED is a tangent plane: its north is not the UTM grid's north (grid convergence) nor its
metre the grid's (scale factor), so a local map is resampled onto the grid's cell centres (`to_ned`), never
labelled with a rotated transform. rasterio (PROJ, GDAL) is imported only when a file is written.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stereo_rig.core.errors import VisnavError
from stereo_rig.core.files import atomic_path
from stereo_rig.core.geodesy import ned_to_utm, utm_crs, utm_to_ned

MAX_CELLS = 25_000_000


class RasterError(VisnavError):
    """A grid or bands that cannot make a raster: the message names which and why."""


@dataclass(frozen=True)
class Grid:
    """A north-up raster: cell (row, col) spans x in x0_m + [col, col + 1] cell_m, y in y0_m - [row, row + 1]
    cell_m; x, y are UTM easting, northing (m) when origin_lat_lon is given, else local NED east, north."""

    x0_m: float
    y0_m: float
    cell_m: float
    rows: int
    cols: int
    origin_lat_lon: tuple[float, float] | None = None

    @property
    def epsg(self) -> int | None:
        return utm_crs(*self.origin_lat_lon) if self.origin_lat_lon else None

    def transform(self):
        """The affine taking (col, row) pixel corners to x, y (m): north up, square cells."""
        from affine import Affine

        return Affine(self.cell_m, 0.0, self.x0_m, 0.0, -self.cell_m, self.y0_m)

    def centres_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) x, y (m) of the cell centres."""
        x = self.x0_m + (np.arange(self.cols) + 0.5) * self.cell_m
        y = self.y0_m - (np.arange(self.rows) + 0.5) * self.cell_m
        return np.meshgrid(x, y)

    def from_ned(self, north_m, east_m) -> tuple[np.ndarray, np.ndarray]:
        """Grid x, y (m) of world NED north, east (m)."""
        if self.origin_lat_lon is None:
            return np.asarray(east_m, float), np.asarray(north_m, float)
        return ned_to_utm(north_m, east_m, self.origin_lat_lon, self.epsg)

    def to_ned(self, x_m, y_m) -> tuple[np.ndarray, np.ndarray]:
        """World NED north, east (m) of grid x, y (m)."""
        if self.origin_lat_lon is None:
            return np.asarray(y_m, float), np.asarray(x_m, float)
        return utm_to_ned(x_m, y_m, self.origin_lat_lon, self.epsg)

    @classmethod
    def around(cls, ne: np.ndarray, cell_m: float, origin_lat_lon=None) -> "Grid":
        """The grid of whole cells (edges on multiples of cell_m) covering NED north/east points (N,2)."""
        if not (math.isfinite(cell_m) and cell_m > 0):
            raise RasterError(f"cell_m {cell_m}: must be a positive number of metres")
        probe = cls(0.0, 0.0, cell_m, 0, 0, origin_lat_lon)
        x, y = probe.from_ned(ne[:, 0], ne[:, 1])
        left, right = math.floor(x.min() / cell_m), math.ceil(x.max() / cell_m)   # in cells
        bottom, top = math.floor(y.min() / cell_m), math.ceil(y.max() / cell_m)
        rows, cols = max(top - bottom, 1), max(right - left, 1)
        if rows * cols > MAX_CELLS:
            raise RasterError(f"cell_m {cell_m}: {rows} x {cols} cells ({cols * cell_m:.0f} x "
                              f"{rows * cell_m:.0f} m) exceed {MAX_CELLS}; choose larger cells")
        return cls(left * cell_m, top * cell_m, cell_m, rows, cols, origin_lat_lon)

    def doc(self) -> dict:
        """The grid for a JSON document: size, cell, affine (a, b, c, d, e, f), bounds, CRS and frame."""
        epsg = self.epsg
        return {"rows": self.rows, "cols": self.cols, "cell_m": self.cell_m, "transform": list(self.transform())[:6],
                "bounds_m": {"x_min": self.x0_m, "x_max": self.x0_m + self.cols * self.cell_m,
                             "y_min": self.y0_m - self.rows * self.cell_m, "y_max": self.y0_m},
                "crs": f"EPSG:{epsg}" if epsg else None,
                "frame": (f"WGS 84 / UTM EPSG:{epsg}: x easting, y northing (m), north up" if epsg else
                          "local grid, no CRS: the dive's world NED seen from above, x east, y north (m), north up")}


def write_geotiff(path: str | Path, grid: Grid, bands, names, *, units: dict[int, str] | None = None,
                  tags: dict[str, str] | None = None) -> dict:
    """A float32 GeoTIFF of `bands` (each (rows, cols), NaN nodata), deflated, on `grid` (its CRS, none
    without an origin), with band descriptions `names`, band units {band number: unit} and `tags` (plus
    `frame`). Returns the grid's `doc`."""
    import rasterio
    from rasterio.crs import CRS

    stack = np.stack([np.asarray(b, dtype=np.float32) for b in bands])
    if stack.shape[1:] != (grid.rows, grid.cols) or len(names) != len(stack):
        raise RasterError(f"{path}: {len(stack)} bands of shape {stack.shape[1:]} and {len(names)} names for a "
                          f"grid of {grid.rows} x {grid.cols}")
    profile = dict(driver="GTiff", width=grid.cols, height=grid.rows, count=len(stack), dtype="float32",
                   nodata=np.nan, crs=CRS.from_epsg(grid.epsg) if grid.epsg else None, transform=grid.transform(),
                   compress="deflate", predictor=3)
    doc = grid.doc()
    with atomic_path(path) as temp, rasterio.open(temp, "w", **profile) as dst:
        dst.write(stack)
        for band, name in enumerate(names, start=1):
            dst.set_band_description(band, name)
        for band, unit in (units or {}).items():
            dst.set_band_unit(band, unit)
        dst.update_tags(frame=doc["frame"], **(tags or {}))
    return doc
