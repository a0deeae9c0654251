"""A dive folder (docs/dive-format.md): `dive.toml`, the sensor mounts, and where each stream lives.

Frames: body FRD (x forward, y right, z down); a mount gives the sensor's pose in the body frame, with
R_body_sensor = Rz(yaw) Ry(pitch) Rx(roll) from `rotation_rpy_deg` and the sensor origin at `position_m`.
"""
from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stereo_rig.core.config import ConfigError, Range, read_toml
from stereo_rig.core.files import write_text_atomic
from stereo_rig.core.rotations import euler_matrix
from stereo_rig.dive.manifest import check_complete

log = logging.getLogger(__name__)
FORMAT = "dive/1"
CALIBRATION = "calibration.yaml"
STEREO = "stereo"
IMU = "nav/imu.csv"
DVL = "nav/dvl.jsonl"
DEPTH = "nav/depth.csv"
GPS = "nav/gps.nmea"
MAG = "nav/mag.csv"
ATTITUDE = "nav/attitude.csv"
SONAR = "sonar/ping360.bin"
TRUTH = "truth/trajectory.tum"
EVENTS = "truth/events.csv"
SENSORS = ("stereo", "imu", "dvl", "depth", "gps", "mag", "sonar", "attitude")
TOP_LEVEL_KEYS = {"format", "name", "start_time_s", "start_time_source", "sound_speed_m_s", "water_density_kg_m3",
                  "origin", "sensors"}
LATITUDE_DEG, LONGITUDE_DEG = Range(-90, 90), Range(-180, 180)
SOUND_SPEED_M_S = Range(1300, 1800)       # sea and fresh water, any temperature, salinity and depth a vehicle sees
WATER_DENSITY_KG_M3 = Range(990, 1050)    # fresh water at 40 C to the densest sea water at depth


def rpy_to_matrix(rpy_deg) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) for (roll, pitch, yaw) in degrees."""
    return euler_matrix(np.radians(np.asarray(rpy_deg, dtype=float)))[0]


@dataclass(frozen=True)
class Mount:
    """Pose of a sensor in the body frame: origin `position_m` (body FRD, m), attitude `rotation_rpy_deg`."""

    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def R_body_sensor(self) -> np.ndarray:
        return rpy_to_matrix(self.rotation_rpy_deg)

    @property
    def T_body_sensor(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R_body_sensor, self.position_m
        return T


@dataclass(frozen=True)
class DiveInfo:
    """The contents of dive.toml. `origin_lat_lon` (deg) is the local NED origin when given; `start_time_source`
    says where `start_time_s` came from (an importer's note: "gps", "log clock", "file time"), None if not said;
    `water_density_kg_m3` turns pressure into depth."""

    name: str
    start_time_s: float
    sound_speed_m_s: float = 1500.0
    origin_lat_lon: tuple[float, float] | None = None
    sensors: dict[str, Mount] = field(default_factory=dict)
    sonar_log_start_time_s: float | None = None
    water_density_kg_m3: float = 1025.0
    start_time_source: str | None = None

    @property
    def sonar_log_start(self) -> float:
        """Unix time (s) at which the Ping360 log's record times start."""
        return self.start_time_s if self.sonar_log_start_time_s is None else self.sonar_log_start_time_s


def _number(table: dict, key: str, where: str, default=None) -> float:
    value = table.get(key, default)
    if value is None:
        raise ConfigError(f"{where}: missing key {key!r}")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{where}.{key}: expected a finite number, got {value!r}")
    return float(value)


def _vector(table: dict, key: str, where: str) -> tuple[float, float, float]:
    value = table.get(key, [0.0, 0.0, 0.0])
    if not isinstance(value, list) or len(value) != 3:
        raise ConfigError(f"{where}.{key}: expected a list of 3 numbers, got {value!r}")
    return tuple(_number({key: v}, key, f"{where}", None) for v in value)


def _mount(name: str, table, path: Path) -> tuple[Mount, float | None]:
    where = f"{path}: [sensors.{name}]"
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table")
    allowed = {"position_m", "rotation_rpy_deg"} | ({"log_start_time_s"} if name == "sonar" else set())
    extra = sorted(set(table) - allowed)
    if extra:
        raise ConfigError(f"{where}: unknown key {extra[0]!r} (known: {', '.join(sorted(allowed))})")
    log_start = _number(table, "log_start_time_s", where) if "log_start_time_s" in table else None
    return Mount(_vector(table, "position_m", where), _vector(table, "rotation_rpy_deg", where)), log_start


def read_dive_info(folder: str | os.PathLike) -> DiveInfo:
    """Parse `folder/dive.toml`; errors name the file and key."""
    path = Path(folder) / "dive.toml"
    doc = read_toml(path)
    if doc.get("format") != FORMAT:
        raise ConfigError(f"{path}: format must be {FORMAT!r}, found {doc.get('format')!r}")
    unknown = sorted(set(doc) - TOP_LEVEL_KEYS)
    if unknown:
        raise ConfigError(f"{path}: unknown key {unknown[0]!r} (known: {', '.join(sorted(TOP_LEVEL_KEYS))})")
    sensors, log_start = {}, None
    if not isinstance(doc.get("sensors", {}), dict):
        raise ConfigError(f"{path}: sensors: expected tables [sensors.NAME], got {doc['sensors']!r}")
    for name, table in doc.get("sensors", {}).items():
        if name not in SENSORS:
            raise ConfigError(f"{path}: [sensors.{name}]: unknown sensor (known: {', '.join(SENSORS)})")
        sensors[name], start = _mount(name, table, path)
        log_start = start if name == "sonar" else log_start
    name = doc.get("name", Path(folder).resolve().name)
    sound_speed = SOUND_SPEED_M_S.check(_number(doc, "sound_speed_m_s", str(path), 1500.0),
                                        f"{path}: sound_speed_m_s (in water)")
    density = WATER_DENSITY_KG_M3.check(_number(doc, "water_density_kg_m3", str(path), 1025.0),
                                        f"{path}: water_density_kg_m3")
    source = doc.get("start_time_source")
    if source is not None and not isinstance(source, str):
        raise ConfigError(f"{path}: start_time_source: expected a string, got {source!r}")
    return DiveInfo(name=str(name), start_time_s=_number(doc, "start_time_s", str(path)),
                    sound_speed_m_s=sound_speed, water_density_kg_m3=density, start_time_source=source,
                    origin_lat_lon=_origin(doc.get("origin"), path), sensors=sensors, sonar_log_start_time_s=log_start)


def _origin(table, path: Path) -> tuple[float, float] | None:
    """[origin] lat_deg, lon_deg (WGS84 degrees, checked), or None without the table."""
    if table is None:
        return None
    where = f"{path}: [origin]"
    if not isinstance(table, dict) or set(table) - {"lat_deg", "lon_deg"}:
        raise ConfigError(f"{where}: expected a table of lat_deg and lon_deg, got {table!r}")
    return (LATITUDE_DEG.check(_number(table, "lat_deg", where), f"{where}.lat_deg"),
            LONGITUDE_DEG.check(_number(table, "lon_deg", where), f"{where}.lon_deg"))


def _toml_list(values) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def write_dive_info(folder: str | os.PathLike, info: DiveInfo) -> Path:
    """Write `folder/dive.toml` for `info` (the layout read_dive_info reads)."""
    lines = [f'format = "{FORMAT}"', f"name = {info.name!r}".replace("'", '"'),
             f"start_time_s = {float(info.start_time_s)!r}", f"sound_speed_m_s = {float(info.sound_speed_m_s)!r}",
             f"water_density_kg_m3 = {float(info.water_density_kg_m3)!r}"]
    if info.start_time_source is not None:
        lines.insert(3, f"start_time_source = {json.dumps(info.start_time_source)}")
    if info.origin_lat_lon is not None:
        lines += ["", "[origin]", f"lat_deg = {info.origin_lat_lon[0]!r}", f"lon_deg = {info.origin_lat_lon[1]!r}"]
    for name, mount in info.sensors.items():
        lines += ["", f"[sensors.{name}]", f"position_m = {_toml_list(mount.position_m)}",
                  f"rotation_rpy_deg = {_toml_list(mount.rotation_rpy_deg)}"]
        if name == "sonar" and info.sonar_log_start_time_s is not None:
            lines.append(f"log_start_time_s = {info.sonar_log_start_time_s!r}")
    return write_text_atomic(Path(folder) / "dive.toml", "\n".join(lines) + "\n")


class Dive:
    """A dive folder: its info and the paths of its streams (each optional)."""

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise ConfigError(f"{self.folder}: no such dive folder")
        check_complete(self.folder)
        self.info = read_dive_info(self.folder)

    def path(self, rel: str) -> Path:
        return self.folder / rel

    def has(self, rel: str) -> bool:
        return (self.folder / rel).exists()

    def stream(self, sensor: str, rel: str) -> Path | None:
        """The file `rel` of `sensor`'s stream when the dive has that stream: the file exists and dive.toml
        declares the sensor (`[sensors.NAME]`, the format's rule); a file without its table is left out, with
        a warning naming both."""
        if not self.has(rel):
            return None
        if sensor not in self.info.sensors:
            log.warning(f"{self.path(rel)}: not read: {self.folder / 'dive.toml'} has no [sensors.{sensor}] "
                        "(a stream belongs to the dive only with its sensor's table)")
            return None
        return self.path(rel)
