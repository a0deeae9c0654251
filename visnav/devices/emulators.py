"""Device emulators writing the real protocol bytes over TCP, UDP or a pseudo-terminal, the device side of
visnav.devices.transports: a Water Linked A50 on a TCP socket (its JSON stream) or on a pty (its serial
sentences), an IMU streaming CSV lines over UDP or a pty, and a Ping360 (visnav.sonar.emulator) answering
commands on a pty or UDP.

An emulator either plays a sequence of ``(delay_s, bytes)`` items in a background thread (each item is
written `delay_s` after the previous one) or serves: answers what it reads with a function's reply. The
item makers below replay a recorded log with its own timing (`replay_a50_log`) or turn generated reports
(`stereo_rig.dive.dvl.velocity_message` dicts) into JSON lines or serial sentences; divide the delays by `speed` (0: as
fast as possible). Tests add bad bytes by inserting their own items.
"""
from __future__ import annotations

import json
import os
import select
import socket
import threading
import time
import tty
from typing import Callable, Iterable, Iterator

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

    def start(self, items: Items) -> "Emulator":
        return self._run(self._play, list(items))

    def serve(self, respond: Callable[[bytes], bytes]) -> "Emulator":
        return self._run(self._serve, respond)

    def _run(self, target, arg) -> "Emulator":
        self._thread = threading.Thread(target=target, args=(arg,), daemon=True, name=type(self).__name__)
        self._thread.start()
        return self

    def _play(self, items: list[tuple[float, bytes]]) -> None:
        try:
            self._open()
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
