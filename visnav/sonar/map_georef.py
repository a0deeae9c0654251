"""The sonar map georeferenced: map.tif (GeoTIFF) and map_preview.png beside map.npy, and what map.json says
of them.

With a geodetic origin (stereo_rig.dive.origin: dive.toml's [origin], else the first GPS fix) and a
navigation to map along, the map's world is the dive's local NED about that origin: map.tif is then the
map resampled (bilinear over seen pixels) onto a north-up grid of the same cell size (coarser by a whole
factor where it would pass georaster.MAX_CELLS) in the WGS-84 UTM zone of the origin, edges on whole cells,
with its CRS. Otherwise the map is local, and map.tif holds map.npy's pixels as they are, on a grid of local
metres (x east, y north) with no CRS, as `visnav map`'s layers.tif does without an origin. map_preview.png
draws the map with the optimised track, axes in metres from the origin (grid metres in UTM) and a scale bar.
"""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from stereo_rig.core.geodesy import crs_doc
from stereo_rig.core import georaster
from stereo_rig.core.georaster import Grid, write_geotiff
from stereo_rig.dive.origin import LocalOrigin
from visnav.mapping.layers import SonarGrid, sonar_layers, write_preview

GEOTIFF, PREVIEW = "map.tif", "map_preview.png"
BAND = "sonar_intensity (mean echo above the threshold, 0..1)"
PREVIEW_STRETCH_PERCENTILE = 99.5      # as map.png


def raster_grid(sonar: SonarGrid, track_ne: np.ndarray, origin: LocalOrigin | None) -> Grid:
    """The GeoTIFF's grid: the map's own pixels without an origin; with one, whole UTM cells covering the seen
    pixels and the track (N,2 north, east m), of the map's cell size, or the smallest whole multiple of it
    that keeps the grid within georaster.MAX_CELLS (the turn onto the UTM grid widens the box a little)."""
    if origin is None:
        return sonar.pixel_grid()
    extent = np.concatenate([sonar.seen_corners_ne(), track_ne])
    cell = sonar.metres_per_pixel
    rows, cols = (np.ptp(extent, axis=0) * 1.1 + 2 * cell) / cell
    factor = max(1, math.ceil(math.sqrt(rows * cols / georaster.MAX_CELLS)))
    return Grid.around(extent, cell * factor, origin.lat_lon)


def write_georeferenced(out: Path, sonar: SonarGrid, track_ne: np.ndarray, origin: LocalOrigin | None,
                        local_reason: str | None, title: str) -> dict:
    """OUT/map.tif and OUT/map_preview.png; returns map.json's entries: the origin, the projection (EPSG code,
    name, WKT) or why the map is local, and the GeoTIFF's grid."""
    grid = raster_grid(sonar, track_ne, origin)
    layers = sonar_layers(sonar, grid)
    doc = write_geotiff(out / GEOTIFF, grid, [layers.sonar_intensity], [BAND])
    seen = np.isfinite(layers.sonar_intensity)
    top = float(np.percentile(layers.sonar_intensity[seen], PREVIEW_STRETCH_PERCENTILE)) if seen.any() else 1.0
    stretched = np.clip(layers.sonar_intensity / max(top, 1e-6), 0, 1)
    write_preview(replace(layers, sonar_intensity=stretched), track_ne, out / PREVIEW,
                  title=title,
                  sonar_label=f"sonar intensity / {top:.3g} (its {PREVIEW_STRETCH_PERCENTILE}th percentile)")
    return {"georeferenced": origin is not None, "local_reason": None if origin is not None else local_reason,
            "origin": None if origin is None else origin.as_dict(),
            "projection": None if origin is None else crs_doc(grid.epsg),
            "geotiff": {"path": GEOTIFF, "band": BAND, "grid": doc}, "preview": PREVIEW}
