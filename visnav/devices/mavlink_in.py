"""The autopilot's sensors over MAVLink (ArduSub on a BlueROV2), in the dive format's units and frames.

Message -> what it gives (body frame FRD, as ArduPilot's AHRS_ORIENTATION leaves it):
- HIGHRES_IMU: specific force m/s^2, rate rad/s, time_usec since boot.
- SCALED_IMU, SCALED_IMU2, SCALED_IMU3: specific force mG (1e-3 g, g = 9.80665 m/s^2), rate mrad/s, time_boot_ms.
- RAW_IMU: the MAVLink standard says "raw" sensor units, but ArduPilot sends the first IMU scaled exactly as
  SCALED_IMU (mG, mrad/s; GCS_MAVLINK::send_raw_imu), time_usec since boot; read so. At rest and level
  zacc is about -1000 mG (the ArduSub telemetry log of ../shared/data/ardusub/surface_small: -983):
  specific force, the dive format's convention (az ~ -9.81 m/s^2).
- SCALED_PRESSURE, SCALED_PRESSURE2, SCALED_PRESSURE3: press_abs hPa -> Pa -> depth by
  stereo_rig.dive.depth.pressure_to_depth_m (the water density stated; 1025 kg/m^3 sea water by default).
  On a BlueROV2 the external (Bar30) sensor is SCALED_PRESSURE2; SCALED_PRESSURE is the board's own.
- ATTITUDE: roll, pitch, yaw (rad, yaw from north towards east), time_boot_ms: the autopilot's heading.
- GPS_RAW_INT: lat, lon (1e-7 deg), eph (HDOP x 100, 65535 unknown), fix_type (3: 3D, 4: DGPS, 5: RTK float,
  6: RTK fixed; fewer: no fix).

Times are the autopilot's boot clock; `BootClock` maps them onto the host's Unix clock (what the DVL reports and
the stereo pairs carry). Each sample goes through the dive format's row checks (`stereo_rig.dive.imu.imu_check`,
`depth_row_check`: NaN, repeats, time going back, implausible magnitudes) with the message's sequence number as
its line; an IMU whose specific force is under 1 m/s^2 is an absent one sending zeros (ArduSub's SCALED_IMU2
on a board with one IMU), never a vehicle in free fall.
"""
from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from typing import Iterator

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported: MAVLink 2 messages

from stereo_rig.dive.csv_table import CsvStream
from stereo_rig.dive.depth import PRESSURE_COLUMNS, SEA_WATER_KG_M3, SURFACE_PRESSURE_PA, depth_row_check, \
    pressure_to_depth_m
from stereo_rig.dive.imu import COLUMNS, imu_check

G_M_S2 = 9.80665
IMU_TYPES = ("HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU")
PRESSURE_TYPES = ("SCALED_PRESSURE", "SCALED_PRESSURE2", "SCALED_PRESSURE3")
MIN_ACCEL_M_S2 = 1.0
GPS_QUALITY = {3: 1, 4: 2, 5: 5, 6: 4}       # GPS_RAW_INT fix_type -> GGA quality (stereo_rig.dive.gps)
log = logging.getLogger(__name__)


def boot_time_s(msg) -> float:
    """A message's time on the autopilot's boot clock (s): time_usec or time_boot_ms."""
    usec = getattr(msg, "time_usec", None)
    return usec * 1e-6 if usec is not None else msg.time_boot_ms * 1e-3


def imu_values(msg) -> list[float]:
    """(ax, ay, az) specific force m/s^2 and (gx, gy, gz) rad/s of an IMU message (see the module text)."""
    a, w = (1.0, 1.0) if msg.get_type() == "HIGHRES_IMU" else (G_M_S2 * 1e-3, 1e-3)
    return [msg.xacc * a, msg.yacc * a, msg.zacc * a, msg.xgyro * w, msg.ygyro * w, msg.zgyro * w]


def _mavlink_imu_check():
    check = imu_check()

    def checked(v, header):
        if math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) < MIN_ACCEL_M_S2:
            return "implausible_accel", f"|accel| under {MIN_ACCEL_M_S2} m/s^2 (an absent IMU sending zeros?)"
        return check(v, header)
    return checked


@dataclass(frozen=True)
class Fix:
    """A GPS_RAW_INT fix: host time s, degrees, GGA-style quality (0: none), HDOP (1 when unknown)."""
    t_s: float
    lat_deg: float
    lon_deg: float
    quality: int
    hdop: float

    @property
    def valid(self) -> bool:
        return self.quality > 0


class BootClock:
    """Maps the autopilot's boot clock onto the host's: offset = the least (receive time - boot time) seen, i.e.
    the transport's smallest latency is taken as zero; the offset may rise by `drift_ppm` of the elapsed time
    (the two crystals drift apart) and is reset when the boot clock jumps back (the autopilot rebooted)."""

    def __init__(self, drift_ppm: float = 100.0):
        self.drift = drift_ppm * 1e-6
        self.offset_s: float | None = None
        self._last_boot_s = -math.inf

    def host_time(self, boot_s: float, received_s: float) -> float:
        if boot_s < self._last_boot_s - 1.0:
            log.warning(f"autopilot: boot clock went back from {self._last_boot_s:.3f} to {boot_s:.3f} s "
                        "(rebooted?); clock offset measured again")
            self.offset_s, self._last_boot_s = None, -math.inf
        seen = received_s - boot_s
        if self.offset_s is None:
            self.offset_s = seen
        else:
            self.offset_s = min(self.offset_s + self.drift * max(boot_s - self._last_boot_s, 0.0), seen)
        self._last_boot_s = max(self._last_boot_s, boot_s)
        return boot_s + self.offset_s


class AutopilotReader:
    """Turns the autopilot's messages into live navigation items, each checked and counted:
    ("imu", (t_s, [ax, ay, az, gx, gy, gz])), ("depth", (t_s, depth_m)), ("attitude", (t_s, roll, pitch, yaw)),
    ("gps", Fix); times on the host clock. `imu`: one of IMU_TYPES, "auto" (the first type to arrive with a
    plausible sample; ArduSub sends RAW_IMU, its first IMU, first) or None (the IMU comes from elsewhere);
    `pressure`: one of PRESSURE_TYPES or None. `seen` counts the message types that arrived."""

    def __init__(self, imu: str = "auto", pressure: str | None = "SCALED_PRESSURE2",
                 water_density_kg_m3: float = SEA_WATER_KG_M3, surface_pressure_pa: float = SURFACE_PRESSURE_PA,
                 system: int = 1):
        self.use_imu = imu is not None
        self.imu_type = None if imu in (None, "auto") else imu
        self.seen: dict[str, int] = {}
        self.pressure_type, self.system = pressure, system
        self.density, self.surface_pa = water_density_kg_m3, surface_pressure_pa
        self.clock = BootClock()
        self._imu = {}
        self.depth = CsvStream("mavlink-depth", (PRESSURE_COLUMNS,), depth_row_check, PRESSURE_COLUMNS, keep=False)
        self.last_attitude_s = -math.inf
        self.gps_count = 0

    @property
    def stats(self) -> dict:
        """The skip summaries of the streams read, by name."""
        out = {"imu": self._imu_stream(self.imu_type).stats.summary()} if self.imu_type else {}
        if self.pressure_type:
            out["depth"] = self.depth.stats.summary()
        return out

    def _imu_stream(self, kind: str) -> CsvStream:
        if kind not in self._imu:
            self._imu[kind] = CsvStream(f"mavlink-{kind}", (COLUMNS,), _mavlink_imu_check(), COLUMNS, keep=False)
        return self._imu[kind]

    def read(self, msg, received_s: float) -> list[tuple[str, object]]:
        """The items in one message (none for the messages not used or not from the autopilot)."""
        kind = msg.get_type()
        if kind == "BAD_DATA" or msg.get_srcSystem() != self.system or msg.get_srcComponent() != 1:
            return []
        self.seen[kind] = self.seen.get(kind, 0) + 1
        if kind in IMU_TYPES and self.use_imu and self.imu_type in (None, kind):
            return self._read_imu(msg, kind, received_s)
        if kind == self.pressure_type:
            t = self.clock.host_time(boot_time_s(msg), received_s)
            rows = self.depth.add_values([t, msg.press_abs * 100.0], msg.get_seq())
            return [("depth", (t, float(pressure_to_depth_m(rows[0][1][0], self.density, self.surface_pa))))] \
                if rows else []
        if kind == "ATTITUDE":
            t = self.clock.host_time(boot_time_s(msg), received_s)
            if not t > self.last_attitude_s or not all(map(math.isfinite, (msg.roll, msg.pitch, msg.yaw))):
                return []
            self.last_attitude_s = t
            return [("attitude", (t, msg.roll, msg.pitch, msg.yaw))]
        if kind == "GPS_RAW_INT":
            t = self.clock.host_time(boot_time_s(msg), received_s)
            quality = GPS_QUALITY.get(msg.fix_type, 0)
            hdop = msg.eph / 100.0 if 0 < msg.eph < 65535 else 1.0
            self.gps_count += 1
            return [("gps", Fix(t, msg.lat * 1e-7, msg.lon * 1e-7, quality, hdop))]
        return []

    def _read_imu(self, msg, kind: str, received_s: float) -> list:
        t = self.clock.host_time(boot_time_s(msg), received_s)
        rows = self._imu_stream(kind).add_values([t, *imu_values(msg)], msg.get_seq())
        if rows and self.imu_type is None:
            self.imu_type = kind
            log.info(f"autopilot: IMU from {kind}")
        return [("imu", rows[0])] if rows else []


class AutopilotLink:
    """One pymavlink connection to the autopilot, both ways: its sensor messages in (`items`, through an
    AutopilotReader) and our aiding out (`out`, a MavlinkOut on the same connection). On a BlueOS vehicle the
    URL is ``udpin:127.0.0.1:PORT`` with a UDP client endpoint to 127.0.0.1:PORT added to BlueOS's MAVLink router:
    the router sends us the autopilot's stream and takes our replies back to the port they came from.

    On the autopilot's first heartbeat (and again when its IMU returns after a stop) the message rates are
    asked for with MAV_CMD_SET_MESSAGE_INTERVAL: the IMU at `imu_rate_hz` (0: leave ArduSub's SRx_ rates alone),
    the pressure and ATTITUDE at 10 Hz. Each stream that stops for `stale_s` is logged, and so is its return."""

    OTHER_RATE_HZ = 10.0

    def __init__(self, url: str, reader: AutopilotReader, imu_rate_hz: float = 50.0, stale_s: float = 1.0):
        from visnav.devices.mavlink_out import MavlinkOut
        from visnav.devices.transports import SourceWatch

        self.out = MavlinkOut(url)
        self.conn, self.reader, self.imu_rate_hz = self.out.conn, reader, imu_rate_hz
        self.watches = {k: SourceWatch(f"autopilot {k}", stale_s) for k in ("imu", "depth", "attitude")}
        self.requests = 0
        self._asked = False
        self._stop = False

    def request_rates(self) -> None:
        """Ask the autopilot for the streams used (nothing when imu_rate_hz is 0)."""
        if self.imu_rate_hz <= 0:
            return
        from pymavlink import mavutil

        m = mavutil.mavlink
        imu = self.reader.imu_type or "RAW_IMU"
        wanted = [(imu, self.imu_rate_hz), ("ATTITUDE", self.OTHER_RATE_HZ)]
        if self.reader.pressure_type:
            wanted.append((self.reader.pressure_type, self.OTHER_RATE_HZ))
        for name, hz in wanted:
            self.conn.mav.command_long_send(self.reader.system, 1, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                            getattr(m, f"MAVLINK_MSG_ID_{name}"), 1e6 / hz, 0, 0, 0, 0, 0)
        self.requests += 1

    def items(self) -> Iterator[tuple[str, object]]:
        """(stream name, item) pairs as the messages arrive, until `close()`."""
        import time

        from visnav.devices.transports import host_time_s

        while not self._stop:
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.2)
            except (OSError, ValueError):          # the connection was closed under us
                return
            now = time.monotonic()
            if msg is not None:
                if msg.get_type() == "HEARTBEAT" and not self._asked and msg.get_srcComponent() == 1:
                    self._asked = True
                    self.request_rates()
                for name, item in self.reader.read(msg, host_time_s()):
                    watch = self.watches.get(name)
                    if watch is not None:
                        if name == "imu" and watch.stopped_at is not None:
                            self.request_rates()
                        watch.seen(now)
                    yield name, item
            for watch in self.watches.values():
                watch.check(now)

    def close(self) -> None:
        self._stop = True
