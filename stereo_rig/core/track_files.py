"""A trajectory's files: TUM text with its source line (`write_tum`) and, when its world is the local NED of
a known geodetic origin, the same track for GIS tools beside it:

- TRAJ.geojson: one Feature, a LineString of (longitude, latitude) in WGS-84 degrees (RFC 7946; a Point for a
  single pose), with per-point properties `t_s` (Unix s) and `depth_m` (z down of the local NED), the
  `source`, the origin and the first and last times in ISO 8601 UTC;
- TRAJ.gpx: GPX 1.1, one track of one segment, a point per pose with `ele` = -depth (m, up from the sea
  surface, the local NED's z = 0) and `time` in ISO 8601 UTC (milliseconds, `Z`).

Latitude and longitude come from stereo_rig.core.geodesy's local tangent plane about the origin.
"""
from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from stereo_rig.core.files import atomic_path
from stereo_rig.core.geodesy import ned_to_geodetic
from stereo_rig.core.jsonio import write_json
from stereo_rig.core.trajectory import Trajectory, write_tum

GPX_NS = "http://www.topografix.com/GPX/1/1"


def geo_paths(tum_path: str | os.PathLike) -> tuple[Path, Path]:
    """TRAJ.geojson and TRAJ.gpx beside TRAJ.tum."""
    path = Path(tum_path)
    stem = path.with_suffix("") if path.suffix else path
    return stem.with_name(stem.name + ".geojson"), stem.with_name(stem.name + ".gpx")


def iso_utc(t_s) -> np.ndarray:
    """ISO 8601 UTC text (`2026-01-01T00:00:00.000Z`) of Unix times (s), to the millisecond."""
    ms = np.round(np.asarray(t_s, dtype=float) * 1e3).astype(np.int64).astype("datetime64[ms]")
    return np.char.add(np.datetime_as_string(ms, unit="ms"), "Z")


def _lat_lon(traj: Trajectory, origin_lat_lon) -> tuple[np.ndarray, np.ndarray]:
    return ned_to_geodetic(traj.position_m[:, 0], traj.position_m[:, 1], origin_lat_lon)


def write_geojson(path: str | os.PathLike, traj: Trajectory, origin_lat_lon, source: str) -> Path:
    """TRAJ.geojson of `traj` (body positions in the local NED about `origin_lat_lon`, deg), atomically."""
    lat, lon = _lat_lon(traj, origin_lat_lon)
    coordinates = np.round(np.column_stack([lon, lat]), 8).tolist()
    geometry = ({"type": "LineString", "coordinates": coordinates} if len(traj) > 1 else
                {"type": "Point", "coordinates": coordinates[0]})
    times = iso_utc(traj.t_s[[0, -1]])
    properties = {"name": Path(path).stem, "source": source,
                  "origin": {"lat_deg": float(origin_lat_lon[0]), "lon_deg": float(origin_lat_lon[1])},
                  "time_start": str(times[0]), "time_end": str(times[1]),
                  "t_s": np.round(traj.t_s, 6).tolist(), "depth_m": np.round(traj.position_m[:, 2], 4).tolist()}
    doc = {"type": "FeatureCollection",
           "features": [{"type": "Feature", "geometry": geometry, "properties": properties}]}
    return write_json(doc, path, indent=None)


def write_gpx(path: str | os.PathLike, traj: Trajectory, origin_lat_lon, source: str) -> Path:
    """TRAJ.gpx of `traj` (body positions in the local NED about `origin_lat_lon`, deg), atomically."""
    lat, lon = _lat_lon(traj, origin_lat_lon)
    times = iso_utc(traj.t_s)
    name = Path(path).stem
    gpx = ET.Element("gpx", {"version": "1.1", "creator": "visnav", "xmlns": GPX_NS})
    meta = ET.SubElement(gpx, "metadata")
    ET.SubElement(meta, "name").text = name
    ET.SubElement(meta, "desc").text = source
    ET.SubElement(meta, "time").text = str(times[0])
    trk = ET.SubElement(gpx, "trk")
    ET.SubElement(trk, "name").text = name
    ET.SubElement(trk, "desc").text = (f"{source}; ele: minus the depth (m, up from the sea surface); origin "
                                       f"{origin_lat_lon[0]:.8f}, {origin_lat_lon[1]:.8f}")
    segment = ET.SubElement(trk, "trkseg")
    for la, lo, z, t in zip(lat, lon, traj.position_m[:, 2], times):
        point = ET.SubElement(segment, "trkpt", {"lat": f"{la:.8f}", "lon": f"{lo:.8f}"})
        ET.SubElement(point, "ele").text = f"{-z:.3f}"
        ET.SubElement(point, "time").text = str(t)
    ET.indent(gpx, space=" ")
    with atomic_path(path) as temp:
        ET.ElementTree(gpx).write(temp, encoding="UTF-8", xml_declaration=True)
    return Path(path)


def write_trajectory(path: str | os.PathLike, traj: Trajectory, source: str,
                     origin_lat_lon: tuple[float, float] | None = None) -> list[Path]:
    """TRAJ.tum (its first line `# SOURCE`, with the origin when known) and, with an origin (WGS-84 deg of
    the local NED's north = east = 0), TRAJ.geojson and TRAJ.gpx beside it; returns the paths written."""
    if origin_lat_lon is None:
        write_tum(path, traj, source=f"{source}; local frame, no geodetic origin")
        return [Path(path)]
    lat0, lon0 = origin_lat_lon
    write_tum(path, traj, source=f"{source}; origin lat {lat0:.8f} lon {lon0:.8f} deg (WGS-84)")
    geojson, gpx = geo_paths(path)
    return [Path(path), write_geojson(geojson, traj, origin_lat_lon, source),
            write_gpx(gpx, traj, origin_lat_lon, source)]
