"""Device emulators writing the real protocol bytes over TCP, UDP or a pseudo-terminal, the device side of
visnav.devices.transports: a Water Linked A50 on a TCP socket (its JSON stream) or on a pty (its serial
sentences), an IMU streaming CSV lines over UDP or a pty, a Ping360 (visnav.sonar.emulator) answering
commands on a pty or UDP, and an ArduSub autopilot sending its MAVLink stream (pymavlink) and taking ours.

An emulator either plays a sequence of ``(delay_s, bytes)`` items in a background thread (each item is
written `delay_s` after the previous one) or serves: answers what it reads with a function's reply. The
item makers below replay a recorded log with its own timing (`replay_a50_log`) or turn generated reports
(`stereo_rig.dive.dvl.velocity_message` dicts) into JSON lines or serial sentences; divide the delays by `speed` (0: as
fast as possible). Tests add bad bytes by inserting their own items.
"""
from __future__ import annotations

import json
import math
import os
import select
import socket
import threading
import time
import tty
from typing import Callable, Iterable, Iterator

from stereo_rig.dive.dvl import velocity_message
from stereo_rig.dive.stream_stats import read_lines
from visnav.devices.dvl_a50 import wru_sentences, wrz_sentence

Items = Iterable[tuple[float, bytes]]


def _scaled(delay_s: float, speed: float) -> float:
    return 0.0 if speed <= 0 else max(delay_s, 0.0) / speed


def replay_a50_log(path, speed: float = 1.0) -> Iterator[tuple[float, bytes]]:
    """The lines of a recorded A50 TCP log, byte for byte, each after its `time` (ms since the previous
    report; a repeated line follows at once). Unparseable lines are sent too, without delay."""
    previous = None
    for line, _, _ in read_lines(path):
        delay = 0.0
        if line != previous:
            try:
                delay = float(json.loads(line).get("time", 0.0)) * 1e-3
            except (ValueError, AttributeError):
                delay = 0.0
        previous = line
        yield _scaled(delay, speed), line + b"\n"


def _tov_delays(messages: list[dict], speed: float) -> Iterator[tuple[float, dict]]:
    last = None
    for m in messages:
        tov = m.get("time_of_validity")
        delay = 0.0 if last is None or tov is None else (tov - last) * 1e-6
        last = tov if tov is not None else last
        yield _scaled(delay, speed), m


def a50_json_items(messages: list[dict], speed: float = 1.0) -> Iterator[tuple[float, bytes]]:
    """JSON lines of A50 report dicts, spaced by their time_of_validity."""
    for delay, m in _tov_delays(messages, speed):
        yield delay, json.dumps(m).encode() + b"\n"


def a50_serial_items(messages: list[dict], speed: float = 1.0) -> Iterator[tuple[float, bytes]]:
    """The ``wrz`` sentence and the ``wru`` sentences of each velocity report dict."""
    for delay, m in _tov_delays(messages, speed):
        yield delay, wrz_sentence(m) + b"".join(wru_sentences(m))


def imu_items(t_s, accel_m_s2, gyro_rad_s, speed: float = 1.0) -> Iterator[tuple[float, bytes]]:
    """IMU CSV rows ``t_s,ax,ay,az,gx,gy,gz`` (the nav/imu.csv row format), one item per sample."""
    last = None
    for t, a, g in zip(t_s, accel_m_s2, gyro_rad_s):
        delay = 0.0 if last is None else t - last
        last = t
        yield _scaled(delay, speed), (f"{t:.6f}," + ",".join(f"{x:.6g}" for x in (*a, *g)) + "\n").encode()


class Emulator:
    """The device side of a loopback link. `start(items)` plays items, `serve(respond)` answers what the host
    sends with `respond(bytes) -> bytes` (a Ping360's replies to its commands); both run on a thread. `wait()`
    joins a playing thread, `close()` stops serving and ends the link. Subclasses give the endpoint."""

    def __init__(self):
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.sent_bytes = 0

    def start(self, items: Items | Callable[[], Items]) -> "Emulator":
        """Play `items`; a function giving them is called once the link is open (a TCP host connected), so
        that their timing can start there."""
        return self._run(self._play, items if callable(items) else list(items))

    def serve(self, respond: Callable[[bytes], bytes]) -> "Emulator":
        return self._run(self._serve, respond)

    def _run(self, target, arg) -> "Emulator":
        self._thread = threading.Thread(target=target, args=(arg,), daemon=True, name=type(self).__name__)
        self._thread.start()
        return self

    def _play(self, items) -> None:
        try:
            self._open()
            if callable(items):
                items = list(items())
            for delay, data in items:
                if delay:
                    time.sleep(delay)
                self._send(data)
        except (OSError, TimeoutError) as e:
            self.error = e
        finally:
            self._finish()

    def _serve(self, respond: Callable[[bytes], bytes]) -> None:
        try:
            self._open()
            while not self._stop.is_set():
                data = self._read(0.05)
                reply = respond(data) if data else b""
                if reply:
                    self._send(reply)
        except (OSError, TimeoutError) as e:
            if not self._stop.is_set():
                self.error = e
        finally:
            self._finish()

    def _send(self, data: bytes) -> None:
        self._write(data)
        self.sent_bytes += len(data)

    def _open(self) -> None:
        pass

    def _finish(self) -> None:
        pass

    def wait(self, timeout_s: float = 10.0) -> None:
        if self._thread is not None:
            self._thread.join(timeout_s)

    def close(self) -> None:
        """Stop serving (a playing thread first finishes its items) and release the endpoint."""
        self._stop.set()
        self.wait()
        self._finish()

    def __enter__(self) -> "Emulator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class TcpEmulator(Emulator):
    """A TCP server like the A50's (port 16171 on the device; here `port` 0 picks a free one): accepts one
    client, then talks to it; the connection closes when the items are played or on `close()`."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, accept_timeout_s: float = 10.0):
        super().__init__()
        self.server = socket.create_server((host, port))
        self.server.settimeout(accept_timeout_s)
        self.client: socket.socket | None = None

    @property
    def address(self) -> tuple[str, int]:
        return self.server.getsockname()[:2]

    def _open(self) -> None:
        self.client, _ = self.server.accept()

    def _read(self, timeout_s: float) -> bytes:
        self.client.settimeout(timeout_s)
        try:
            data = self.client.recv(65536)
        except TimeoutError:
            return b""
        if not data:
            raise ConnectionResetError("the host closed the connection")
        return data

    def _write(self, data: bytes) -> None:
        self.client.sendall(data)

    def _finish(self) -> None:
        for s in (self.client, self.server):
            if s is not None:
                s.close()


class PtyEmulator(Emulator):
    """A pseudo-terminal pair (what a USB serial adapter looks like): the emulator works the master side, a
    host opens `port_name` (the slave, e.g. /dev/pts/5) with pyserial as if it were the device's serial port.
    Both ends stay open until `close()`, so the host never sees a hang-up before it."""

    def __init__(self):
        super().__init__()
        self.master_fd, self._slave_fd = os.openpty()
        tty.setraw(self._slave_fd)
        self.port_name = os.ttyname(self._slave_fd)

    def _read(self, timeout_s: float) -> bytes:
        ready, _, _ = select.select([self.master_fd], [], [], timeout_s)
        return os.read(self.master_fd, 4096) if ready else b""

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            view = view[os.write(self.master_fd, view):]

    def close(self) -> None:
        """Stop, then close both ends (a host then sees the port go away)."""
        super().close()
        for fd in (self.master_fd, self._slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass


class UdpEmulator(Emulator):
    """A UDP socket bound to `bind` (port 0: a free one): sends each item as one datagram to `target` (an IMU
    streaming over UDP), or answers each datagram to its sender (a Ping360 behind an Ethernet bridge)."""

    def __init__(self, target: tuple[str, int] | None = None, bind: tuple[str, int] = ("127.0.0.1", 0)):
        super().__init__()
        self.target = target
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def _read(self, timeout_s: float) -> bytes:
        self.sock.settimeout(timeout_s)
        try:
            data, self.target = self.sock.recvfrom(65536)
        except TimeoutError:
            return b""
        return data

    def _write(self, data: bytes) -> None:
        self.sock.sendto(data, self.target)

    def _finish(self) -> None:
        self.sock.close()


MavItems = Iterable[tuple[float, object]]     # (autopilot boot time s, pymavlink message object)


def _mavlink():
    import visnav.devices.mavlink_in  # noqa: F401  (MAVLink 2 before pymavlink is imported)
    from pymavlink.dialects.v20 import ardupilotmega
    return ardupilotmega


def autopilot_items(t_boot_s, accel_m_s2, gyro_rad_s, depth_m=None, attitude_rad=None, every: int = 5,
                    water_density_kg_m3: float = 1025.0) -> list[tuple[float, object]]:
    """ArduSub's messages of generated samples: SCALED_IMU (mG, mrad/s, rounded as ArduSub does) at every
    sample, and every `every` samples SCALED_PRESSURE2 (absolute hPa of `depth_m`, 101325 Pa at the surface) and
    ATTITUDE (`attitude_rad` rows roll, pitch, yaw)."""
    m = _mavlink()
    out = []
    for k, (t, a, w) in enumerate(zip(t_boot_s, accel_m_s2, gyro_rad_s)):
        ms = int(round(t * 1e3))
        mg, mrad = (int(round(x * 1e3 / 9.80665)) for x in a), (int(round(x * 1e3)) for x in w)
        out.append((t, m.MAVLink_scaled_imu_message(ms, *mg, *mrad, 0, 0, 0, 0)))
        if k % every == 0 and depth_m is not None:
            hpa = (101325.0 + depth_m[k] * water_density_kg_m3 * 9.80665) / 100.0
            out.append((t, m.MAVLink_scaled_pressure2_message(ms, hpa, 0.0, 1500, 0)))
        if k % every == 0 and attitude_rad is not None:
            out.append((t, m.MAVLink_attitude_message(ms, *attitude_rad[k], 0.0, 0.0, 0.0)))
    return out


def ardusub_log_items(path, start_s: float = 0.0, duration_s: float = 10.0):
    """A slice of an ArduSub DataFlash log (.BIN, through pymavlink) as what the autopilot and the DVL would
    have sent: (MAVLink items, A50 velocity report dicts). IMU instance 0 -> RAW_IMU (mG, mrad/s, as ArduPilot
    sends it), BARO instance 1 (the external sensor) -> SCALED_PRESSURE2, ATT -> ATTITUDE, GPS -> GPS_RAW_INT;
    the DVL's VISO position deltas become velocity reports (delta / dt, DVL frame; confidence back to a figure
    of merit by the BlueOS extension's mapping; altitude from the last RFND) whose time_of_validity is the
    log's boot time in µs: shift it onto the host clock before playing it. Times are from the log's start."""
    from pymavlink import mavutil

    m = _mavlink()
    log = mavutil.mavlink_connection(str(path))
    items, reports, t0, altitude = [], [], None, -1.0
    wanted = ["IMU", "BARO", "ATT", "GPS", "VISO", "RFND"]
    while (rec := log.recv_match(type=wanted)) is not None:
        t = rec.TimeUS * 1e-6
        t0 = t if t0 is None else t0
        if t - t0 < start_s:
            continue
        if t - t0 > start_s + duration_s:
            break
        kind, us, ms = rec.get_type(), int(rec.TimeUS), int(rec.TimeUS // 1000)
        if kind == "IMU" and rec.I == 0:
            mg = [int(round(x * 1e3 / 9.80665)) for x in (rec.AccX, rec.AccY, rec.AccZ)]
            items.append((t, m.MAVLink_raw_imu_message(us, *mg, *(int(round(x * 1e3)) for x in
                                                                  (rec.GyrX, rec.GyrY, rec.GyrZ)), 0, 0, 0, 0, 0)))
        elif kind == "BARO" and rec.I == 1:
            items.append((t, m.MAVLink_scaled_pressure2_message(ms, rec.Press / 100.0, 0.0, int(rec.Temp * 100), 0)))
        elif kind == "ATT":
            items.append((t, m.MAVLink_attitude_message(ms, *(math.radians(x) for x in (rec.Roll, rec.Pitch, rec.Yaw)),
                                                        0.0, 0.0, 0.0)))
        elif kind == "GPS":
            fix = int(rec.Status)
            items.append((t, m.MAVLink_gps_raw_int_message(us, fix, int(rec.Lat * 1e7), int(rec.Lng * 1e7), 0,
                                                           int(rec.HDop * 100) if rec.HDop > 0 else 65535, 65535,
                                                           0, 0, int(rec.NSats))))
        elif kind == "RFND":
            altitude = float(rec.Dist)
        elif kind == "VISO" and rec.dt > 0:
            v = [rec.PosDX / rec.dt, rec.PosDY / rec.dt, rec.PosDZ / rec.dt]
            fom = 0.4 * (1.0 - min(max(rec.conf, 0.0), 100.0) / 100.0)
            reports.append(velocity_message(t, v, rec.conf > 0, altitude, fom, since_last_s=float(rec.dt)))
    return items, reports


class AutopilotEmulator:
    """An ArduSub stand-in on loopback: a pymavlink ``udpout`` connection to `target` (the host's ``udpin``
    address, as BlueOS's MAVLink router is set up) from system 1, component 1. `start(items)` plays
    ``(boot_s, message)`` items at their boot times (divided by `speed`) with a heartbeat each boot second, the
    stream silent over `pause` (a (from_s, to_s) boot-time span: the autopilot's stream stops, then returns);
    everything the host sends back is kept in `received` as (receive time s, message), and `sent` lists what was
    sent when; `commands` holds the COMMAND_LONGs received."""

    def __init__(self, target: tuple[str, int], system: int = 1):
        _mavlink()
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpout:{target[0]}:{target[1]}", source_system=system,
                                               source_component=1)
        self.received: list[tuple[float, object]] = []
        self.sent: list[tuple[float, float, str]] = []     # (boot s, host time s when sent, message type)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def start(self, items: MavItems, speed: float = 1.0, pause: tuple[float, float] | None = None):
        for target, args in ((self._play, (list(items), speed, pause)), (self._listen, ())):
            thread = threading.Thread(target=target, args=args, daemon=True, name="autopilot-emulator")
            thread.start()
            self._threads.append(thread)
        return self

    def _play(self, items: list, speed: float, pause) -> None:
        m = _mavlink()
        if not items:
            return
        first, wall0, beat = items[0][0], time.monotonic(), items[0][0]
        for boot, msg in items:
            if self._stop.is_set():
                return
            delay = wall0 + _scaled(boot - first, speed) - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if pause is not None and pause[0] <= boot - first < pause[1]:
                continue
            if boot >= beat:
                self.conn.mav.send(m.MAVLink_heartbeat_message(m.MAV_TYPE_SUBMARINE, m.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                               0, 0, m.MAV_STATE_ACTIVE, 3))
                beat = boot + 1.0
            self.conn.mav.send(msg)
            self.sent.append((boot, time.time(), msg.get_type()))

    def _listen(self) -> None:
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.1)
            if msg is not None:
                self.received.append((time.time(), msg))

    def messages(self, kind: str) -> list[tuple[float, object]]:
        return [(t, msg) for t, msg in self.received if msg.get_type() == kind]

    def estimate_latency_s(self, imu: str | None = None):
        """(K, 2) array of (receipt time s, latency s) of each VISION_SPEED_ESTIMATE received: its receipt minus
        the sending of the IMU sample (of type `imu`, default the first IMU type sent) nearest its time stamp,
        which is that sample's time on the host clock: transport both ways plus the filter's step."""
        import numpy as np

        kinds = [kind for *_, kind in self.sent if "IMU" in kind]
        imu = imu or (kinds[0] if kinds else None)
        sent = np.array([wall for _, wall, kind in self.sent if kind == imu])
        speeds = self.messages("VISION_SPEED_ESTIMATE")
        if len(sent) < 2 or not speeds:
            return np.zeros((0, 2))
        stamp = np.array([m.usec * 1e-6 for _, m in speeds])
        k = np.clip(np.searchsorted(sent, stamp), 1, len(sent) - 1)
        k -= (stamp - sent[k - 1]) < (sent[k] - stamp)
        received = np.array([t for t, _ in speeds])
        return np.column_stack([received, received - sent[k]])

    @property
    def commands(self) -> list:
        return [msg for _, msg in self.messages("COMMAND_LONG")]

    def wait(self, timeout_s: float = 30.0) -> None:
        """Until the items are played."""
        self._threads[0].join(timeout_s)

    def close(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(2.0)
        self.conn.close()
