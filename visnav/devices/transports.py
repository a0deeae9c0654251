"""Live byte sources: a TCP client (the A50 serves JSON on port 16171), a serial port (pyserial) and UDP.

Each source's `chunks()` yields ``(host_time_s, bytes)`` as data arrives -- the receive time is
`time.time()` right after the read -- and stops when the peer closes, `max_idle_s` passes with no
data, or `close()` is called. Feed the chunks to a parser (`JsonStreamParser.feed`,
`SerialSentenceParser.feed`, `imu_stream(live=True).feed`); `reports(source, parser)` does that, and
`LiveMux` runs several sources at once (the DVL and the IMU of `visnav nav --live`).
"""
from __future__ import annotations

import socket
import time
from typing import Iterator


class TcpSource:
    """A TCP client reading a device's stream (the A50 serves port 16171; on a BlueROV2 it is often 192.168.2.95)."""

    def __init__(self, host: str, port: int = 16171, connect_timeout_s: float = 5.0, max_idle_s: float = 5.0):
        self.sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        self.sock.settimeout(max_idle_s)

    def send(self, data: bytes) -> None:
        """Send a command (``{"command": "reset_dead_reckoning"}`` and the like)."""
        self.sock.sendall(data)

    def chunks(self) -> Iterator[tuple[float, bytes]]:
        while True:
            try:
                data = self.sock.recv(65536)
            except (TimeoutError, OSError):
                return
            if not data:
                return
            yield time.time(), data

    def close(self) -> None:
        self.sock.close()


class SerialSource:
    """A serial port via pyserial (the A50: 115200 8N1; IMUs at their own rate). `port` may be a pty."""

    def __init__(self, port: str, baudrate: int = 115200, max_idle_s: float = 5.0):
        import serial

        self.port = serial.Serial(port, baudrate=baudrate, bytesize=8, parity="N", stopbits=1, timeout=0.05)
        self.max_idle_s = max_idle_s

    def send(self, data: bytes) -> None:
        self.port.write(data)

    def chunks(self) -> Iterator[tuple[float, bytes]]:
        last = time.monotonic()
        while self.port.is_open:
            try:
                data = self.port.read(max(1, self.port.in_waiting))
            except OSError:  # the other end of a pty closed
                return
            if data:
                last = time.monotonic()
                yield time.time(), data
            elif time.monotonic() - last > self.max_idle_s:
                return

    def close(self) -> None:
        self.port.close()


class UdpSource:
    """Datagrams on a local UDP port (an IMU streaming one CSV line per datagram, say)."""

    def __init__(self, host: str = "0.0.0.0", port: int = 0, max_idle_s: float = 5.0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(max_idle_s)

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def chunks(self) -> Iterator[tuple[float, bytes]]:
        while True:
            try:
                data, _ = self.sock.recvfrom(65536)
            except (TimeoutError, OSError):
                return
            yield time.time(), data if data.endswith(b"\n") else data + b"\n"

    def close(self) -> None:
        self.sock.close()


def reports(source, parser) -> Iterator:
    """Every item `parser` makes of `source`'s chunks, timed by their receive time, until the source ends."""
    for host_time_s, data in source.chunks():
        yield from parser.feed(data, host_time_s)
    yield from parser.finish()


class LiveMux:
    """Several live sources read at once, one thread each, their items merged in arrival order.

    ``mux.add("dvl", TcpSource(...), JsonStreamParser())``, then ``for name, item in mux.items(): ...``
    ends when every source has ended (or `idle_s` passes with no item); `close()` closes the sources.
    """

    def __init__(self):
        import queue

        self._queue: queue.Queue = queue.Queue()
        self._sources: dict[str, object] = {}
        self._running = 0

    def add(self, name: str, source, parser) -> None:
        import threading

        self._sources[name] = source
        self._running += 1
        threading.Thread(target=self._pump, args=(name, source, parser), daemon=True).start()

    def _pump(self, name: str, source, parser) -> None:
        try:
            for item in reports(source, parser):
                self._queue.put((name, item))
        finally:
            self._queue.put((name, None))

    def items(self, idle_s: float = 5.0) -> Iterator[tuple[str, object]]:
        import queue

        while self._running:
            try:
                name, item = self._queue.get(timeout=idle_s)
            except queue.Empty:
                return
            if item is None:
                self._running -= 1
            else:
                yield name, item

    def close(self) -> None:
        for source in self._sources.values():
            source.close()
