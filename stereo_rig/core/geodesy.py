"""WGS-84 geodesy: the dive's local NED tangent plane about an origin (lat_deg, lon_deg), and UTM.

Local north/east use the meridian and prime-vertical radii of curvature at the origin: fine for surveys a
few km across. UTM goes through rasterio (PROJ), imported only when used.
"""
from __future__ import annotations

import math

import numpy as np

from stereo_rig.core.errors import VisnavError

WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3


class GeodesyError(VisnavError):
    """A latitude, longitude or offset out of range or not finite: the message names which."""


def check_lat_lon(lat_deg, lon_deg, what: str = "position") -> tuple[np.ndarray, np.ndarray]:
    """Latitude and longitude (deg) as float arrays, checked finite, in [-90, 90] and [-180, 180]."""
    lat, lon = np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float)
    if not (np.all(np.isfinite(lat)) and np.all(np.isfinite(lon))):
        raise GeodesyError(f"{what}: latitude and longitude must be finite")
    if np.any(np.abs(lat) > 90):
        raise GeodesyError(f"{what}: latitude {lat[np.abs(lat) > 90].flat[0]:g} deg is outside [-90, 90]")
    if np.any(np.abs(lon) > 180):
        raise GeodesyError(f"{what}: longitude {lon[np.abs(lon) > 180].flat[0]:g} deg is outside [-180, 180]")
    return lat, lon


def _origin(origin_lat_lon) -> tuple[float, float]:
    lat0, lon0 = check_lat_lon(*origin_lat_lon, what="origin")
    if abs(lat0) == 90:
        raise GeodesyError("origin: a local north/east frame is undefined at a pole")
    return float(lat0), float(lon0)


def radii_m(lat0_deg: float) -> tuple[float, float]:
    """WGS-84 meridian and prime-vertical radii of curvature (m) at a latitude."""
    s2 = math.sin(math.radians(lat0_deg)) ** 2
    r_n = WGS84_A_M / math.sqrt(1 - WGS84_E2 * s2)
    return r_n * (1 - WGS84_E2) / (1 - WGS84_E2 * s2), r_n


def geodetic_to_ned(lat_deg, lon_deg, origin_lat_lon) -> tuple[np.ndarray, np.ndarray]:
    """North, east (m) in the local tangent plane about the origin of latitudes/longitudes (deg)."""
    lat0, lon0 = _origin(origin_lat_lon)
    lat, lon = check_lat_lon(lat_deg, lon_deg)
    r_m, r_n = radii_m(lat0)
    dlon = (np.radians(lon - lon0) + math.pi) % (2 * math.pi) - math.pi
    return np.radians(lat - lat0) * r_m, dlon * r_n * math.cos(math.radians(lat0))


def ned_to_geodetic(north_m, east_m, origin_lat_lon) -> tuple[np.ndarray, np.ndarray]:
    """Latitudes, longitudes (deg) of local north/east offsets (m) about the origin: the inverse of
    `geodetic_to_ned`."""
    lat0, lon0 = _origin(origin_lat_lon)
    north, east = np.asarray(north_m, dtype=float), np.asarray(east_m, dtype=float)
    if not (np.all(np.isfinite(north)) and np.all(np.isfinite(east))):
        raise GeodesyError("local offsets: north and east must be finite")
    r_m, r_n = radii_m(lat0)
    lat = lat0 + np.degrees(north / r_m)
    lon = lon0 + np.degrees(east / (r_n * math.cos(math.radians(lat0))))
    lon = np.where(lon >= 180, lon - 360, np.where(lon < -180, lon + 360, lon))
    return check_lat_lon(lat, lon, what="local offsets")


def utm_zone(lat_deg: float, lon_deg: float) -> tuple[int, bool]:
    """UTM zone number (1..60, with the Norway and Svalbard exceptions) and whether it is northern."""
    lat, lon = (float(v) for v in check_lat_lon(lat_deg, lon_deg))
    if not -80 <= lat <= 84:
        raise GeodesyError(f"latitude {lat:g} deg: UTM covers -80..84 deg only")
    zone = min(int((lon + 180) // 6) + 1, 60)
    if 56 <= lat < 64 and 3 <= lon < 12:
        zone = 32
    elif lat >= 72 and 0 <= lon < 42:
        zone = 31 + 2 * int((lon + 3) // 12)   # zones 31, 33, 35, 37 only
    return zone, lat >= 0


def utm_crs(lat_deg: float, lon_deg: float) -> int:
    """EPSG code of the WGS-84 UTM zone holding a position: 326zz north, 327zz south."""
    zone, north = utm_zone(lat_deg, lon_deg)
    return (32600 if north else 32700) + zone


def _check_epsg(epsg: int) -> int:
    if not (32601 <= epsg <= 32660 or 32701 <= epsg <= 32760):
        raise GeodesyError(f"EPSG {epsg} is not a WGS-84 UTM zone (32601..32660, 32701..32760)")
    return int(epsg)


def to_utm(lat_deg, lon_deg, epsg: int) -> tuple[np.ndarray, np.ndarray]:
    """Easting, northing (m) in the WGS-84 UTM zone `epsg` of latitudes/longitudes (deg)."""
    from rasterio.crs import CRS
    from rasterio.warp import transform

    lat, lon = check_lat_lon(lat_deg, lon_deg)
    e, n = transform(CRS.from_epsg(4326), CRS.from_epsg(_check_epsg(epsg)), lon.ravel(), lat.ravel())
    return np.reshape(e, lat.shape), np.reshape(n, lat.shape)


def from_utm(easting_m, northing_m, epsg: int) -> tuple[np.ndarray, np.ndarray]:
    """Latitudes, longitudes (deg) of eastings/northings (m) in the WGS-84 UTM zone `epsg`."""
    from rasterio.crs import CRS
    from rasterio.warp import transform

    e, n = np.asarray(easting_m, dtype=float), np.asarray(northing_m, dtype=float)
    if not (np.all(np.isfinite(e)) and np.all(np.isfinite(n))):
        raise GeodesyError("UTM coordinates: easting and northing must be finite")
    lon, lat = transform(CRS.from_epsg(_check_epsg(epsg)), CRS.from_epsg(4326), e.ravel(), n.ravel())
    return np.reshape(lat, e.shape), np.reshape(lon, e.shape)


def ned_to_utm(north_m, east_m, origin_lat_lon, epsg: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Easting, northing (m) in UTM zone `epsg` (default: the origin's, `utm_crs`) of local north/east
    offsets (m) about the origin."""
    lat, lon = ned_to_geodetic(north_m, east_m, origin_lat_lon)      # checks the origin first
    return to_utm(lat, lon, utm_crs(*origin_lat_lon) if epsg is None else epsg)


def utm_to_ned(easting_m, northing_m, origin_lat_lon, epsg: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Local north, east (m) about the origin of eastings/northings (m) in UTM zone `epsg` (default: the
    origin's): the inverse of `ned_to_utm`."""
    epsg = utm_crs(*origin_lat_lon) if epsg is None else epsg
    return geodetic_to_ned(*from_utm(easting_m, northing_m, epsg), origin_lat_lon)


def crs_doc(epsg: int) -> dict:
    """A WGS-84 UTM zone described for a JSON document: EPSG code, "EPSG:n", its name and its OGC WKT."""
    from rasterio.crs import CRS

    epsg = _check_epsg(epsg)
    name = f"WGS 84 / UTM zone {epsg % 100}{'N' if epsg < 32700 else 'S'}"
    return {"epsg": epsg, "crs": f"EPSG:{epsg}", "name": name, "wkt": CRS.from_epsg(epsg).to_wkt()}
