"""Georeferenced clouds: LAS 1.4 compressed as LAZ (laspy, parallel lazrs backend), in the WGS-84 UTM zone of
the dive's origin. Input points are in the dive's local NED (m, float64); the file holds UTM easting,
northing and elevation up-positive (-z_down: the seabed is negative), at 1 mm resolution.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from stereo_rig.core.errors import VisnavError
from stereo_rig.core.files import atomic_path
from stereo_rig.core.geodesy import ned_to_utm, utm_crs

SCALE_M = 0.001
NORMAL_DIMS = ("NormalX", "NormalY", "NormalZ")   # extra bytes, float32: grid east, grid north, up


class GeorefError(VisnavError):
    """Points, colours, normals or origin that cannot be exported: the message names which."""


def _check_rows(name: str, a, n: int | None = None) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3 or (n is not None and len(a) != n):
        raise GeorefError(f"{name}: expected shape ({n if n is not None else 'N'}, 3), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise GeorefError(f"{name}: {int(np.sum(~np.isfinite(a).all(axis=1)))} rows are not finite")
    return a


def _points_utm(points_ned: np.ndarray, origin_lat_lon) -> tuple[np.ndarray, int]:
    """(N,3) easting, northing, elevation up (m) in the UTM zone of the origin, and its EPSG code."""
    e, n = ned_to_utm(points_ned[:, 0], points_ned[:, 1], origin_lat_lon)
    epsg = utm_crs(*origin_lat_lon)
    return np.column_stack([e, n, -points_ned[:, 2]]), epsg


def _grid_normals(normals_ned: np.ndarray, origin_lat_lon, epsg: int) -> np.ndarray:
    """NED normals turned into UTM grid east, north, up (by the grid convergence at the origin)."""
    e, n = ned_to_utm([0.0, 100.0], [0.0, 0.0], origin_lat_lon, epsg)
    theta = math.atan2(e[1] - e[0], n[1] - n[0])    # bearing of true north on the grid
    c, s = math.cos(theta), math.sin(theta)
    nn, ne, nd = normals_ned.T
    return np.column_stack([nn * s + ne * c, nn * c - ne * s, -nd])


def _header(xyz: np.ndarray, epsg: int, with_normals: bool):
    import laspy
    from laspy.vlrs.known import WktCoordinateSystemVlr
    from rasterio.crs import CRS

    header = laspy.LasHeader(point_format=7, version="1.4")
    header.scales = np.full(3, SCALE_M)
    header.offsets = np.floor(xyz.min(axis=0))
    header.vlrs.append(WktCoordinateSystemVlr(CRS.from_epsg(epsg).to_wkt()))
    header.global_encoding.wkt = True
    header.generating_software = "visnav map"
    if with_normals:
        header.add_extra_dims([laspy.ExtraBytesParams(name, "f4", f"unit normal, {axis}")
                               for name, axis in zip(NORMAL_DIMS, ("grid east", "grid north", "up"))])
    return header


def write_laz(points_ned, colours, normals, origin_lat_lon, path) -> dict:
    """Write (N,3) NED points (m) with (N,3) colours in [0, 1] and optional (N,3) NED unit normals as LAZ
    (point format 7, 16-bit RGB, normals as extra bytes in grid east/north/up, the CRS as an OGC WKT
    record). Returns the points written, the EPSG code and the UTM bounds (m)."""
    import laspy

    points = _check_rows("points_ned", points_ned)
    rgb = _check_rows("colours", colours, len(points))
    if len(points) == 0:
        raise GeorefError("points_ned: no points")
    if rgb.min() < 0 or rgb.max() > 1:
        raise GeorefError(f"colours: values {rgb.min():g}..{rgb.max():g} outside [0, 1]")
    xyz, epsg = _points_utm(points, origin_lat_lon)
    las = laspy.LasData(_header(xyz, epsg, normals is not None))
    las.x, las.y, las.z = xyz.T
    las.red, las.green, las.blue = np.round(rgb * 65535).astype(np.uint16).T
    if normals is not None:
        grid = _grid_normals(_check_rows("normals", normals, len(points)), origin_lat_lon, epsg)
        for name, column in zip(NORMAL_DIMS, grid.T):
            las[name] = column.astype(np.float32)
    with atomic_path(path) as temp:
        las.write(temp, do_compress=True, laz_backend=laspy.LazBackend.LazrsParallel)
    return {"path": Path(path).name, "points": len(points), "epsg": epsg,
            "bounds_m": {"min": xyz.min(axis=0).tolist(), "max": xyz.max(axis=0).tolist()},
            "axes": "UTM easting, northing, elevation up (m)"}
