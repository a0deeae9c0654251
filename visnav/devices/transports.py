"""Live byte links to devices, one layer for all of them: a serial port (pyserial), a TCP client and UDP.

`open_link(spec)` opens a link from a URL-like spec: "tcp://HOST:PORT", "udp://HOST:PORT" (the "//" may be left
out: "udp:HOST:PORT"), else a serial port or pyserial URL ("/dev/ttyUSB0", "COM3", a pty, "socket://h:p") at
`baudrate`. Every link has `read(timeout_s)` (what arrives within the time-out, b"" if nothing; LinkClosed
once the peer has closed or the port went away), `write(bytes)` and `close()`, and `chunks()` yields
``(host_time_s, bytes)`` as data arrives -- the receive time is `host_time_s()` right after the read -- until
the peer closes, `max_idle_s` passes with no data, or the link is closed. Feed the chunks to a parser
(`JsonStreamParser.feed`, `SerialSentenceParser.feed`, `imu_stream(live=True).feed`); `reports(link, parser)`
does that, and `LiveMux` runs several links at once (the DVL and the IMU of `visnav nav --live`). The
Ping360 driver (visnav.sonar.live) writes commands and reads replies on the same links.

Receive times are `host_time_s()`: Unix seconds of the host clock when the process started, carried on by the
monotonic clock, so that a step of the host clock during a run (NTP setting it, a user changing it) moves no
live timeline; slews (NTP's gentle corrections) are followed.
"""
from __future__ import annotations

import abc
import logging
import math
import re
import socket
import time
from typing import Callable, Iterable, Iterator

from stereo_rig.core.errors import VisnavError

BAUDRATE = 115200
MIN_LINK_S = 0.1              # a link that ended sooner than this is reopened after the retry wait, not at once
log = logging.getLogger(__name__)
_NETWORK_SPEC = re.compile(r"(tcp|udp):(?://)?([^/]+):(\d+)")


_CLOCK_ANCHOR_S = time.time() - time.monotonic()


def host_time_s() -> float:
    """Unix seconds now, from the monotonic clock anchored on the host clock at start (never steps)."""
    return _CLOCK_ANCHOR_S + time.monotonic()


class LinkError(VisnavError):
    """A link spec that names no link; the message shows the forms it can take."""


class LinkClosed(VisnavError, OSError):
    """The peer closed the link, or the port went away."""


class Link(abc.ABC):
    """What every link has."""

    max_idle_s: float = 5.0

    @abc.abstractmethod
    def read(self, timeout_s: float) -> bytes:
        """What arrives within `timeout_s` (b"" if nothing; LinkClosed once the link has ended)."""

    @abc.abstractmethod
    def write(self, data: bytes) -> None:
        """Send `data` to the device."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the port or socket."""

    def chunks(self) -> Iterator[tuple[float, bytes]]:
        """(receive time s, bytes) until the peer closes or `max_idle_s` passes without data."""
        while True:
            try:
                data = self.read(self.max_idle_s)
            except LinkClosed:
                return
            if not data:
                return
            yield host_time_s(), data


class SerialLink(Link):
    """A serial port or pyserial URL, 8N1 (the A50: 115200; IMUs and the Ping360 at their own rate)."""

    def __init__(self, port: str, baudrate: int = BAUDRATE, max_idle_s: float = 5.0):
        import serial
        try:
            self.port = serial.serial_for_url(port, baudrate=baudrate, bytesize=8, parity="N", stopbits=1,
                                              timeout=0.05)
        except serial.SerialException as exc:
            raise OSError(f"{port}: cannot open the serial port: {exc}") from exc
        self.max_idle_s = max_idle_s

    def read(self, timeout_s: float) -> bytes:
        """What arrives within `timeout_s`: the first byte, then all that is waiting."""
        try:
            self.port.timeout = timeout_s
            first = self.port.read(1)
            return first + self.port.read(self.port.in_waiting) if first else b""
        except (OSError, TypeError) as exc:        # pyserial's SerialException; the far end of a pty closed;
            raise LinkClosed(f"{self.port.name}: {exc}") from exc   # TypeError: closed by close() meanwhile

    def write(self, data: bytes) -> None:
        self.port.write(data)

    def close(self) -> None:
        self.port.close()


class TcpLink(Link):
    """A TCP client reading a device's stream (the A50 serves port 16171; on a BlueROV2 often 192.168.2.95)."""

    def __init__(self, host: str, port: int, connect_timeout_s: float = 5.0, max_idle_s: float = 5.0):
        self.sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        self.max_idle_s = max_idle_s

    def read(self, timeout_s: float) -> bytes:
        try:
            self.sock.settimeout(timeout_s)
            data = self.sock.recv(65536)
        except TimeoutError:
            return b""
        except OSError as exc:                     # closed here, or reset by the peer
            raise LinkClosed(f"tcp: {exc}") from exc
        if not data:
            raise LinkClosed("tcp: the peer closed the connection")
        return data

    def write(self, data: bytes) -> None:
        """Send a command (``{"command": "reset_dead_reckoning"}`` and the like)."""
        self.sock.sendall(data)

    def close(self) -> None:
        self.sock.close()


class UdpLink(Link):
    """UDP datagrams: to and from a device at (host, port) (a Ping360 behind an Ethernet bridge), or, with
    `listen`, those arriving at the local address (host, port) (an IMU streaming to us). With
    `line_per_datagram` each datagram is one text line: a missing newline is added."""

    def __init__(self, host: str, port: int, *, listen: bool = False, line_per_datagram: bool = False,
                 max_idle_s: float = 5.0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if listen:
            self.sock.bind((host, port))
        else:
            self.sock.connect((host, port))
        self.line_per_datagram, self.max_idle_s = line_per_datagram, max_idle_s

    @property
    def address(self) -> tuple[str, int]:
        """The local (host, port)."""
        return self.sock.getsockname()

    def read(self, timeout_s: float) -> bytes:
        """One datagram within `timeout_s` (b"" on time-out, or after waiting it out when the peer's address
        refuses: nothing listens there yet)."""
        try:
            self.sock.settimeout(timeout_s)
            data = self.sock.recv(65536)
        except TimeoutError:
            return b""
        except ConnectionRefusedError:
            time.sleep(timeout_s)
            return b""
        except OSError as exc:
            raise LinkClosed(f"udp: {exc}") from exc
        return data + b"\n" if self.line_per_datagram and not data.endswith(b"\n") else data

    def write(self, data: bytes) -> None:
        self.sock.send(data)

    def close(self) -> None:
        self.sock.close()


def open_link(spec: str, baudrate: int = BAUDRATE, max_idle_s: float = 5.0) -> Link:
    """The link `spec` names: "tcp://HOST:PORT", "udp://HOST:PORT" (or "udp:HOST:PORT"), else a serial port
    or pyserial URL opened at `baudrate`."""
    scheme = spec.partition(":")[0]
    if scheme in ("tcp", "udp"):
        match = _NETWORK_SPEC.fullmatch(spec)
        if match is None:
            raise LinkError(f"{spec}: a network link is {scheme}://HOST:PORT")
        kind, host, port = match.groups()
        return (TcpLink if kind == "tcp" else UdpLink)(host, int(port), max_idle_s=max_idle_s)
    return SerialLink(spec, baudrate, max_idle_s=max_idle_s)


def reports(link: Link, parser) -> Iterator:
    """Every item `parser` makes of `link`'s chunks, timed by their receive time, until the link ends."""
    for host_time_s, data in link.chunks():
        yield from parser.feed(data, host_time_s)
    yield from parser.finish()


class SourceWatch:
    """Says when a live source stops (nothing for `stale_s`) and when it returns, in the log, once each."""

    def __init__(self, name: str, stale_s: float = 1.0):
        self.name, self.stale_s = name, stale_s
        self.last_s: float | None = None
        self.stopped_at: float | None = None
        self.stops = 0

    def seen(self, now_s: float | None = None) -> None:
        now_s = time.monotonic() if now_s is None else now_s
        if self.stopped_at is not None:
            log.warning(f"{self.name}: resumed after {now_s - self.stopped_at:.1f} s")
            self.stopped_at = None
        self.last_s = now_s

    def check(self, now_s: float | None = None, why: str = "") -> None:
        """Call now and then: logs the stop once the source has been silent for stale_s (or `why` is given)."""
        now_s = time.monotonic() if now_s is None else now_s
        if self.stopped_at is None and self.last_s is not None and (why or now_s - self.last_s >= self.stale_s):
            self.stopped_at = self.last_s
            self.stops += 1
            log.warning(f"{self.name}: stopped ({why or f'nothing for {self.stale_s:g} s'}); waiting for it to return")


class LiveMux:
    """Several live sources read at once, one thread each, their items merged in arrival order.

    ``mux.add("dvl", TcpLink(...), JsonStreamParser())``, then ``for name, item in mux.items(): ...``
    ends when every source has ended (or `idle_s` passes with no item); `close()` closes the links.
    With `reopen` (a function giving a new link) a link that ends is reopened (at once, then every `retry_s`
    until it opens) and the parser goes on with it: a device that stops and returns is logged and resumed.
    `add_source` runs any iterator of (name, item) pairs (the autopilot's MAVLink reader, the stereo pairs);
    an error it raises is raised again by `items()`.
    `received_s` is the host time at which the last yielded item was received.
    """

    def __init__(self):
        import queue
        import threading

        self._queue: queue.Queue = queue.Queue()
        self._links: dict[str, Link] = {}
        self._running = 0
        self._stop = threading.Event()
        self.received_s = math.nan
        self.watches: dict[str, SourceWatch] = {}
        self._closers: list[Callable[[], None]] = []

    def add(self, name: str, link: Link | None, parser, reopen: Callable[[], Link] | None = None,
            retry_s: float = 1.0) -> None:
        """Read `link` (None: not open yet, `reopen` opens it when the device is there) through `parser`."""
        if link is not None:
            self._links[name] = link
        self._start(self._pump, name, link, parser, reopen, retry_s)

    def add_source(self, name: str, items: Iterable[tuple[str, object]], close: Callable[[], None] = lambda: None):
        """Run `items` (pairs of stream name and item) on its own thread; `close` ends it."""
        self._closers.append(close)
        self._start(self._pump_items, name, items)

    def _start(self, target, *args) -> None:
        import threading

        self._running += 1
        threading.Thread(target=target, args=args, daemon=True, name=f"live-{args[0]}").start()

    def _pump_items(self, name: str, items) -> None:
        try:
            for stream, item in items:
                self._queue.put((stream, item, host_time_s()))
        except Exception as exc:          # raised again by items(), in the caller's thread
            self._queue.put((name, exc, 0.0))
        finally:
            self._queue.put((name, None, 0.0))

    def _pump(self, name: str, link: Link | None, parser, reopen, retry_s: float) -> None:
        watch = self.watches[name] = SourceWatch(name, getattr(link, "max_idle_s", retry_s))
        try:
            if link is None and (link := self._reopen(name, reopen, retry_s)) is None:
                return
            while True:
                opened = time.monotonic()
                for item in reports(link, parser):
                    watch.seen()
                    self._queue.put((name, item, host_time_s()))
                link.close()
                if reopen is None or self._stop.is_set():
                    return
                watch.check(why=f"the link ended after {link.max_idle_s:g} s of silence or was closed")
                if time.monotonic() - opened < MIN_LINK_S:       # a peer that closes at once: not hammered
                    self._stop.wait(retry_s)
                link = self._reopen(name, reopen, retry_s)
                if link is None:
                    return
        finally:
            self._queue.put((name, None, 0.0))

    def _reopen(self, name: str, reopen, retry_s: float) -> Link | None:
        """The link opened again: at once (a UDP listener that timed out loses nothing), then every `retry_s`."""
        while not self._stop.is_set():
            try:
                link = reopen()
            except OSError as exc:
                log.debug(f"{name}: cannot reopen ({exc}); retrying in {retry_s:g} s")
                self._stop.wait(retry_s)
                continue
            self._links[name] = link
            return link
        return None

    def items(self, idle_s: float = 5.0) -> Iterator[tuple[str, object]]:
        import queue

        while self._running:
            try:
                name, item, received = self._queue.get(timeout=idle_s)
            except queue.Empty:
                return
            if item is None:
                self._running -= 1
            elif isinstance(item, Exception):
                raise item
            else:
                self.received_s = received
                yield name, item

    def close(self) -> None:
        self._stop.set()
        for link in list(self._links.values()):
            link.close()
        for close in self._closers:
            close()
