"""The geodetic origin of a dive's local NED frame (docs/dive-format.md): dive.toml's `[origin]`, else the
dive's first GPS position fix (nav/gps.nmea), else none (the frame is local: north = east = 0 at the start,
not tied to the Earth). `visnav nav` navigates about this origin; the sonar map, the fused map and the
trajectories are georeferenced with it.
"""
from __future__ import annotations

from dataclasses import dataclass

from stereo_rig.dive.gps import GpsLog, first_position_fix, read_gps_nmea
from stereo_rig.dive.info import GPS, Dive


@dataclass(frozen=True)
class LocalOrigin:
    """WGS-84 latitude and longitude (deg) of north = east = 0, and where they come from."""
    lat_deg: float
    lon_deg: float
    source: str

    @property
    def lat_lon(self) -> tuple[float, float]:
        return self.lat_deg, self.lon_deg

    def as_dict(self) -> dict:
        return {"lat_deg": self.lat_deg, "lon_deg": self.lon_deg, "source": self.source}


def origin_of(info_origin: tuple[float, float] | None, gps: GpsLog | None) -> LocalOrigin | None:
    """dive.toml's origin (lat, lon deg) when given, else the first position fix of `gps`, else None."""
    if info_origin is not None:
        return LocalOrigin(*info_origin, "dive.toml [origin]")
    fix = None if gps is None else first_position_fix(gps.position_fixes)
    if fix is None:
        return None
    return LocalOrigin(fix.lat_deg, fix.lon_deg, f"first GPS fix (nav/gps.nmea line {fix.line}, t {fix.t_s:.3f} s)")


def local_origin(dive: Dive) -> LocalOrigin | None:
    """The dive's origin: dive.toml's [origin], else its first GPS position fix, else None."""
    if dive.info.origin_lat_lon is not None:
        return origin_of(dive.info.origin_lat_lon, None)
    path = dive.stream("gps", GPS)
    return origin_of(None, read_gps_nmea(path) if path is not None else None)
