"""ArduPilot DataFlash logs (`.BIN`, ArduSub) into the streams of a dive, read with pymavlink's DFReader.

What is taken (units as ArduPilot logs them; frames body FRD, the autopilot's board orientation applied):
- IMU (instance 0): AccX..Z m/s^2 (specific force, AccZ about -9.8 level at rest) and GyrX..Z rad/s;
- BARO instance 1 (or BAR2), the external pressure sensor of a BlueROV2 (Bar30): Press Pa to depth with the
  log's BARO_SPEC_GRAV (x 1000 kg/m^3) when it has the parameter, else the density given; surface pressure
  from BARO2_GND_PRESS when logged, else 101325 Pa (a constant offset either way);
- ATT: Roll, Pitch, Yaw deg, the autopilot's attitude;
- MAG (instance 0): MagX..Z mGauss;
- GPS (instance 0) with a 3D fix (Status >= 3): GGA sentences of its fix quality (DGPS, RTK);
- VISO, the DVL as ArduPilot received it (VISION_POSITION_DELTA from the Water Linked extension): PosDX..Z m
  over dt s in the body frame become velocity reports, PosD / dt, marked derived, their fom from the
  extension's confidence (conf = 100 (1 - fom / 0.4)); altitude from the latest downward RFND (Orient 25);
- XKF1 (core 0) with XKQ: the EKF3's own pose, written as the dive's reference (not truth).
Time: TimeUS (since boot) plus the GPS time base when a GPS record has a week (GWk > 0); else the file's
modification time is taken as the last record's time (said in dive.toml's start_time_source).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from stereo_rig.core.errors import decoding
from stereo_rig.core.trajectory import Trajectory
from stereo_rig.dive.depth import GRAVITY_M_S2, SURFACE_PRESSURE_PA, pressure_to_depth_m
from stereo_rig.dive.gps import gga_sentence
from visnav.devices.mavlink_in import GPS_QUALITY
from visnav.importers.dive_writer import ImportedStreams, LogImportError, Series, add_delta_report, latest

GPS_EPOCH_UNIX_S = 315964800.0      # 1980-01-06
GPS_LEAP_S = 18.0                   # GPS - UTC since 2017
RFND_DOWN = 25                      # MAV_SENSOR_ROTATION_PITCH_270
TYPES = ["IMU", "BARO", "BAR2", "ATT", "MAG", "GPS", "VISO", "RFND", "XKF1", "XKQ", "PARM"]


def gps_to_unix_s(week: int, ms: float) -> float:
    """Unix time (s, UTC) of a GPS week and time of week (ms)."""
    return GPS_EPOCH_UNIX_S + week * 604800.0 + ms * 1e-3 - GPS_LEAP_S


def _open(path: Path):
    from pymavlink import DFReader

    with open(path, "rb") as f:
        head = f.read(3)
    if head[:2] != b"\xa3\x95":
        raise LogImportError(f"{path}: not a DataFlash log (first bytes {head.hex()}, expected a3 95: a binary "
                             "ArduPilot .BIN)")
    return DFReader.DFReader_binary(str(path), zero_time_base=True)


def _records(path: Path):
    """The log's records of TYPES; LogImportError naming the file for whatever pymavlink raises on damage."""
    with decoding(LogImportError, path, "DataFlash log (pymavlink)"):
        reader = _open(path)
        while (m := reader.recv_match(type=TYPES)) is not None:
            yield m


class _Collector:
    """Records of one pass over the log, in boot time (s), before the time base is known."""

    def __init__(self):
        self.imu, self.baro, self.att, self.mag = Series(), Series(), Series(), Series()
        self.gps, self.viso, self.rfnd, self.ekf, self.ekf_q = [], [], Series(), Series(), Series()
        self.params, self.gps_time_base = {}, None

    def add(self, m) -> None:
        kind, t = m.get_type(), boot_time_s(m)
        instance = getattr(m, "I", 0)
        if kind == "IMU" and instance == 0:
            self.imu.add(t, m.AccX, m.AccY, m.AccZ, m.GyrX, m.GyrY, m.GyrZ)
        elif (kind == "BARO" and instance == 1) or kind == "BAR2":
            self.baro.add(t, m.Press)
        elif kind == "ATT":
            self.att.add(t, m.Roll, m.Pitch, m.Yaw)
        elif kind == "MAG" and instance == 0:
            self.mag.add(t, m.MagX, m.MagY, m.MagZ)
        elif kind == "GPS" and instance == 0:
            self._gps(t, m)
        elif kind == "VISO":
            self.viso.append((t, m.dt, m.PosDX, m.PosDY, m.PosDZ, m.conf))
        elif kind == "RFND" and getattr(m, "Orient", RFND_DOWN) == RFND_DOWN:
            self.rfnd.add(t, m.Dist)
        elif kind == "XKF1" and getattr(m, "C", 0) == 0:
            self.ekf.add(t, m.PN, m.PE, m.PD, m.Roll, m.Pitch, m.Yaw)
        elif kind == "XKQ" and getattr(m, "C", 0) == 0:
            self.ekf_q.add(t, m.Q1, m.Q2, m.Q3, m.Q4)
        elif kind == "PARM":
            self.params[m.Name] = m.Value

    def _gps(self, t: float, m) -> None:
        if getattr(m, "GWk", 0) > 0 and self.gps_time_base is None:
            self.gps_time_base = gps_to_unix_s(m.GWk, m.GMS) - t
        if m.Status in GPS_QUALITY:                  # the same fix types as MAVLink's GPS_RAW_INT
            self.gps.append((t, m.Lat, m.Lng, m.Alt, GPS_QUALITY[m.Status], getattr(m, "NSats", 8),
                             getattr(m, "HDop", 1.0)))


def boot_time_s(m) -> float:
    """A record's time since boot (s): TimeUS, or TimeMS in logs before ArduPilot 3.3; NaN without either."""
    if hasattr(m, "TimeUS"):
        return m.TimeUS * 1e-6
    return m.TimeMS * 1e-3 if hasattr(m, "TimeMS") else float("nan")


def _time_base(c: _Collector, path: Path, last_t: float) -> tuple[float, str]:
    if c.gps_time_base is not None:
        return c.gps_time_base, "gps"
    return os.path.getmtime(path) - last_t, ("file time: the log's modification time taken as its last record's "
                                             "(no GPS time in the log)")


def _density(c: _Collector, default: float) -> tuple[float, str]:
    spec = c.params.get("BARO_SPEC_GRAV")
    if spec is not None and 0.99 <= spec <= 1.05:
        return 1000.0 * spec, "the log's BARO_SPEC_GRAV"
    return default, "as given (the log has no BARO_SPEC_GRAV)"


def _dvl_reports(c: _Collector, base: float, s: ImportedStreams) -> None:
    alt_t, alt = c.rfnd.arrays()
    for t, dt, dx, dy, dz, conf in c.viso:
        add_delta_report(s, base + t, dt, (dx, dy, dz), conf, latest(alt_t, alt[:, 0], t),
                         "VISO position delta / dt")


def _reference(c: _Collector, base: float) -> Trajectory | None:
    """The EKF3's pose (XKF1 position, XKQ attitude) at the XKF1 times."""
    if len(c.ekf) < 2 or len(c.ekf_q) < 2:
        return None
    from scipy.spatial.transform import Rotation, Slerp

    t, v = c.ekf.arrays()
    tq, q = c.ekf_q.arrays()
    inside = (t >= tq[0]) & (t <= tq[-1])
    rot = Slerp(tq, Rotation.from_quat(q[:, [1, 2, 3, 0]]))(t[inside])
    return Trajectory(base + t[inside], v[inside, :3], rot.as_quat())


def read_dataflash(path: str | Path, water_density_kg_m3: float) -> ImportedStreams:
    """The streams of a DataFlash log (see the module text)."""
    path = Path(path)
    c, last_t, damaged = _Collector(), 0.0, 0
    for m in _records(path):
        try:
            c.add(m)
        except AttributeError:          # its format (FMT) record was damaged: it lacks the fields of its type
            damaged += 1
            continue
        last_t = max(last_t, boot_time_s(m)) if m.get_type() != "PARM" else last_t
    if len(c.imu) and not np.all(np.isfinite(c.imu.t_s)):
        raise LogImportError(f"{path}: IMU records without TimeUS or TimeMS: a DataFlash version this importer "
                             "does not know")
    if not len(c.imu):
        raise LogImportError(f"{path}: no IMU records (IMU, instance 0): not an ArduPilot vehicle log, or logging "
                             "of the IMU was off (LOG_BITMASK)")
    base, source = _time_base(c, path, last_t)
    density, said = _density(c, water_density_kg_m3)
    s = ImportedStreams(path, "dataflash", source, density)
    for series, target in ((c.imu, s.imu), (c.att, s.attitude), (c.mag, s.mag)):
        for t, row in zip(series.t_s, series.rows):
            target.add(base + t, *row)
    surface = c.params.get("BARO2_GND_PRESS", SURFACE_PRESSURE_PA)
    for t, (p,) in zip(c.baro.t_s, c.baro.rows):
        s.depth.add(base + t, pressure_to_depth_m(p, density, surface, GRAVITY_M_S2))
    s.gps = [(base + t, gga_sentence(base + t, lat, lon, alt, quality, sats, hdop))
             for t, lat, lon, alt, quality, sats, hdop in c.gps]
    _dvl_reports(c, base, s)
    s.reference = _reference(c, base)
    s.notes.append(f"depth from BARO instance 1 (external sensor) at {density:.0f} kg/m^3, {said}; surface "
                   f"pressure {surface:.0f} Pa")
    if not len(c.baro):
        s.notes.append("no external pressure sensor (BARO instance 1): no depth stream")
    if damaged:
        s.skip("damaged_record", damaged)
        s.notes.append(f"{damaged} records without the fields of their type (a damaged FMT record) skipped")
    if c.viso:
        s.notes.append(f"DVL: {len(s.dvl)} velocity reports derived from VISO position deltas over their dt, in the "
                       "body frame (the DVL extension rotates them there)")
    return s
