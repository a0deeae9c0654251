"""MAVLink telemetry logs (`.tlog`, QGroundControl / Mission Planner / MAVProxy) into the streams of a dive.

A tlog is each received MAVLink message behind an 8-byte big-endian receive time (Unix µs). Only messages of
the autopilot (the system and component whose HEARTBEAT names an ArduPilot autopilot) are taken; frames that
fail their checksum (BAD_DATA) are skipped and counted. Messages carry the vehicle's boot time; it is mapped
to Unix time by the smallest offset between receive time and boot time over the log (the least delayed
message), per boot (a boot time that steps back starts a new offset): the offline form of live mode's
visnav.devices.mavlink_in.BootClock, which can only take the least offset seen so far.
What is taken (ArduPilot's units): RAW_IMU / SCALED_IMU (mG, mrad/s; ArduPilot scales RAW_IMU too) or
HIGHRES_IMU (m/s^2, rad/s); SCALED_PRESSURE2 (the external sensor, hPa) to depth; ATTITUDE (rad); the
magnetometer of the IMU message (mGauss); GPS_RAW_INT with a 3D fix; VISION_POSITION_DELTA (the DVL, when the
log saw it) as derived velocity reports; LOCAL_POSITION_NED with ATTITUDE as the reference track.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from stereo_rig.core.errors import decoding
from stereo_rig.core.trajectory import Trajectory
from stereo_rig.dive.depth import SURFACE_PRESSURE_PA, pressure_to_depth_m
from stereo_rig.dive.gps import gga_sentence
from visnav.devices.mavlink_in import GPS_QUALITY, boot_time_s, imu_values
from visnav.importers.dive_writer import ImportedStreams, LogImportError, Series, add_delta_report, latest

ARDUPILOT = 3                  # MAV_AUTOPILOT_ARDUPILOTMEGA
UNIX_FIELD_S = 1e8            # a "boot time" beyond 3 years is a Unix time
IMU_TYPES = ("HIGHRES_IMU", "RAW_IMU", "SCALED_IMU")
TYPES = {*IMU_TYPES, "SCALED_PRESSURE2", "ATTITUDE", "GPS_RAW_INT", "DISTANCE_SENSOR", "LOCAL_POSITION_NED"}


class _BootClock:
    """Boot time (s) to Unix time (s): per boot, the smallest receive - boot offset seen."""

    def __init__(self):
        self.records = []       # (boot_s, receive_s)

    def add(self, boot_s: float, receive_s: float) -> int:
        self.records.append((boot_s, receive_s))
        return len(self.records) - 1

    def unix(self) -> np.ndarray:
        """Unix time (s) of every record; a time field already in Unix time (GPS_RAW_INT's time_usec with a GPS
        clock: beyond UNIX_FIELD_S) is taken as it is."""
        boot, recv = np.array(self.records).reshape(-1, 2).T
        absolute = boot > UNIX_FIELD_S
        out = boot.copy()
        if np.all(absolute):
            return out
        out[~absolute] = self._from_boot(boot[~absolute], recv[~absolute])
        return out

    @staticmethod
    def _from_boot(boot: np.ndarray, recv: np.ndarray) -> np.ndarray:
        order = np.argsort(recv, kind="stable")
        segment = np.zeros(len(boot), int)
        segment[order] = np.cumsum(np.r_[0, np.diff(boot[order]) < -1.0])    # a reboot: boot time steps back
        offset = np.array([np.min((recv - boot)[segment == k]) for k in range(segment.max() + 1)])
        return boot + offset[segment]


def _open(path: Path):
    from pymavlink import mavutil

    with open(path, "rb") as f:
        head = f.read(9)
    if len(head) < 9 or head[8] not in (0xFD, 0xFE):
        raise LogImportError(f"{path}: not a MAVLink telemetry log (expected an 8-byte time then a MAVLink 1/2 "
                             f"frame, 0xFE or 0xFD, found {head.hex()})")
    return mavutil.mavlink_connection(str(path), dialect="ardupilotmega")


def _messages(path: Path):
    """The log's messages; LogImportError naming the file for whatever pymavlink raises on damage."""
    with decoding(LogImportError, path, "MAVLink telemetry log (pymavlink)"):
        reader = _open(path)
        while (m := reader.recv_match()) is not None:
            yield m


class _Collector:
    """The messages of every source, with their index into that source's boot clock; the autopilot's are kept."""

    def __init__(self):
        self.sources, self.vehicle, self.viso = {}, None, []

    def add(self, m, s: ImportedStreams) -> None:
        kind = m.get_type()
        if kind == "BAD_DATA":
            s.skip("bad_data")
            return
        if kind == "VISION_POSITION_DELTA":         # from the DVL's driver, not the autopilot: at receive time
            self.viso.append((m._timestamp, m.time_delta_usec * 1e-6, *m.position_delta, m.confidence))
            return
        source = (m.get_srcSystem(), m.get_srcComponent())
        if kind == "HEARTBEAT":
            if m.autopilot == ARDUPILOT and self.vehicle is None:
                self.vehicle = source
            return
        if kind not in TYPES:
            return
        self.sources.setdefault(source, _Source()).add(kind, m)


class _Source:
    """One MAVLink component's messages: rows per stream, each row's first item its index into `clock`."""

    def __init__(self):
        self.clock = _BootClock()
        self.rows = {name: [] for name in ("imu", "pressure", "attitude", "gps", "range", "local")}
        self.imu_kind = None

    def add(self, kind: str, m) -> None:
        k = self.clock.add(boot_time_s(m), m._timestamp)
        if kind in IMU_TYPES:
            self._imu(kind, m, k)
        elif kind == "SCALED_PRESSURE2":
            self.rows["pressure"].append((k, m.press_abs * 100.0))
        elif kind == "ATTITUDE":
            self.rows["attitude"].append((k, *np.degrees([m.roll, m.pitch, m.yaw])))
        elif kind == "GPS_RAW_INT" and m.fix_type in GPS_QUALITY:
            self.rows["gps"].append((k, m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, GPS_QUALITY[m.fix_type],
                                     m.satellites_visible, m.eph / 100.0 if m.eph != 65535 else 1.0))
        elif kind == "DISTANCE_SENSOR" and m.orientation == 25:
            self.rows["range"].append((k, m.current_distance * 0.01))
        elif kind == "LOCAL_POSITION_NED":
            self.rows["local"].append((k, m.x, m.y, m.z))

    def _imu(self, kind: str, m, k: int) -> None:
        """One IMU stream only: HIGHRES_IMU when the log has it, else RAW_IMU, else SCALED_IMU."""
        if self.imu_kind is None or IMU_TYPES.index(kind) < IMU_TYPES.index(self.imu_kind):
            self.imu_kind, self.rows["imu"] = kind, []
        if kind != self.imu_kind or (kind == "HIGHRES_IMU" and getattr(m, "id", 0) != 0):
            return
        mag = [m.xmag, m.ymag, m.zmag]                # mGauss; HIGHRES_IMU's in gauss
        scale = 1e3 if kind == "HIGHRES_IMU" else 1.0
        self.rows["imu"].append((k, *imu_values(m), *(scale * b for b in mag)))


def _series(rows, unix: np.ndarray, columns: slice) -> Series:
    s = Series()
    for r in rows:
        s.add(unix[r[0]], *r[columns])
    return s


def _reference(c: "_Source", unix: np.ndarray) -> Trajectory | None:
    """LOCAL_POSITION_NED with the ATTITUDE interpolated to its times."""
    if len(c.rows["local"]) < 2 or len(c.rows["attitude"]) < 2:
        return None
    from scipy.spatial.transform import Rotation, Slerp

    t, p = _series(c.rows["local"], unix, slice(1, 4)).arrays()
    ta, rpy = _series(c.rows["attitude"], unix, slice(1, 4)).arrays()
    order = np.argsort(ta)
    ta, keep = np.unique(ta[order], return_index=True)
    rot = Rotation.from_euler("ZYX", rpy[order][keep][:, ::-1], degrees=True)
    inside = (t >= ta[0]) & (t <= ta[-1])
    return Trajectory(t[inside], p[inside], Slerp(ta, rot)(t[inside]).as_quat())


def read_tlog(path: str | Path, water_density_kg_m3: float) -> ImportedStreams:
    """The streams of a telemetry log (see the module text)."""
    path = Path(path)
    collector = _Collector()
    s = ImportedStreams(path, "tlog", "tlog receive times (the ground station's clock) at the least delayed "
                        "message, boot times of the autopilot between", water_density_kg_m3)
    for m in _messages(path):
        collector.add(m, s)
    if collector.vehicle is None:
        raise LogImportError(f"{path}: no HEARTBEAT of an ArduPilot autopilot: not a vehicle's telemetry log")
    c = collector.sources.get(collector.vehicle, _Source())
    if not c.rows["imu"]:
        raise LogImportError(f"{path}: the autopilot sent no IMU message (HIGHRES_IMU, RAW_IMU or SCALED_IMU): "
                             "enable its RAW_SENSORS stream (SRn_RAW_SENS)")
    unix = c.clock.unix()
    s.imu = _series(c.rows["imu"], unix, slice(1, 7))
    s.mag = _series(c.rows["imu"], unix, slice(7, 10))
    s.attitude = _series(c.rows["attitude"], unix, slice(1, 4))
    for k, p in c.rows["pressure"]:
        s.depth.add(unix[k], pressure_to_depth_m(p, water_density_kg_m3))
    s.gps = [(unix[k], gga_sentence(unix[k], lat, lon, alt, quality, sats, hdop))
             for k, lat, lon, alt, quality, sats, hdop in c.rows["gps"]]
    _dvl_reports(collector.viso, c.rows["range"], unix, s)
    s.reference = _reference(c, unix)
    s.notes.append(f"IMU from {c.imu_kind}; depth from SCALED_PRESSURE2 at {water_density_kg_m3:.0f} kg/m^3 "
                   f"(as given), surface pressure {SURFACE_PRESSURE_PA:.0f} Pa")
    return s


def _dvl_reports(viso: list, range_rows: list, unix: np.ndarray, s: ImportedStreams) -> None:
    """VISION_POSITION_DELTA (at receive time) as derived velocity reports, altitude from DISTANCE_SENSOR."""
    ranges = np.array(sorted((unix[k], d) for k, d in range_rows)).reshape(-1, 2)
    for t, dt, dx, dy, dz, conf in viso:
        add_delta_report(s, t, dt, (dx, dy, dz), conf, latest(ranges[:, 0], ranges[:, 1], t),
                         "VISION_POSITION_DELTA position delta / dt")
