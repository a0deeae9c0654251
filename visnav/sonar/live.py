"""Live Ping360 acquisition over a serial port (pyserial) or UDP: step the head with transducer commands and
read the device_data replies, optionally into a Ping Viewer log and a CSV.

Device names: a serial port or pyserial URL ("/dev/ttyUSB0", "COM3", "socket://host:port") or
"udp:HOST:PORT" for a Ping360 behind an Ethernet bridge.
"""
from __future__ import annotations

import socket
import time
from dataclasses import dataclass
from typing import Iterator, Protocol, TextIO

from stereo_rig.core.errors import VisnavError
from visnav.sonar.protocol import (DEVICE_DATA, SOUND_SPEED_M_S, DeviceData, Frame, ParseIssue, ProtocolError,
                                   StreamParser, auto_transmit_duration_us, decode_device_data, encode_motor_off,
                                   encode_transducer, sample_period_ticks_for_range)
from visnav.sonar.scan_csv import csv_header, csv_row
from visnav.sonar.viewer_log import ViewerLogWriter

MIN_SAMPLE_PERIOD_TICKS, MAX_SAMPLE_PERIOD_TICKS = 80, 40000     # firmware limits
MAX_SAMPLES = 1200


class SonarSettingsError(VisnavError):
    """Scan settings the Ping360 cannot run."""


class Transport(Protocol):
    def write(self, data: bytes) -> None: ...
    def read(self, timeout_s: float) -> bytes: ...
    def close(self) -> None: ...


class SerialTransport:
    """A serial port or pyserial URL."""

    def __init__(self, port: str, baudrate: int = 115200):
        import serial
        try:
            self.port = serial.serial_for_url(port, baudrate=baudrate, timeout=0.1)
        except serial.SerialException as exc:
            raise OSError(f"{port}: cannot open the serial port: {exc}") from exc

    def write(self, data: bytes) -> None:
        self.port.write(data)

    def read(self, timeout_s: float) -> bytes:
        """What arrives within `timeout_s` (at least one byte, unless it times out)."""
        self.port.timeout = timeout_s
        first = self.port.read(1)
        return first + self.port.read(self.port.in_waiting) if first else b""

    def close(self) -> None:
        self.port.close()


class UdpTransport:
    """A Ping360 at a UDP address (each datagram holds whole or partial frames)."""

    def __init__(self, host: str, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect((host, port))

    def write(self, data: bytes) -> None:
        self.sock.send(data)

    def read(self, timeout_s: float) -> bytes:
        """What one datagram brings within `timeout_s` (b"" on time-out, or after waiting it out when the
        address refuses: nothing listens there)."""
        self.sock.settimeout(timeout_s)
        try:
            return self.sock.recv(65536)
        except socket.timeout:
            return b""
        except ConnectionRefusedError:
            time.sleep(timeout_s)
            return b""

    def close(self) -> None:
        self.sock.close()


def open_transport(device: str, baudrate: int = 115200) -> Transport:
    """The transport a device name designates ("udp:HOST:PORT", else a serial port or pyserial URL)."""
    if device.startswith("udp:"):
        host, _, port = device[4:].rpartition(":")
        if not host or not port.isdigit():
            raise SonarSettingsError(f"{device}: a UDP device is udp:HOST:PORT")
        return UdpTransport(host, int(port))
    return SerialTransport(device, baudrate)


@dataclass(frozen=True)
class ScanSettings:
    """What to scan: angles start..stop (grad, inclusive) every step, out to `range_m` with `number_of_samples`
    samples. A full turn (start 0, stop 399) repeats round; a sector sweeps back and forth."""
    range_m: float = 5.0
    number_of_samples: int = MAX_SAMPLES
    start_grad: int = 0
    stop_grad: int = 399
    step_grad: int = 1
    gain_setting: int = 0
    transmit_frequency_khz: int = 750
    sound_speed_m_s: float = SOUND_SPEED_M_S

    @property
    def sample_period_ticks(self) -> int:
        return sample_period_ticks_for_range(self.range_m, self.number_of_samples, self.sound_speed_m_s)

    @property
    def transmit_duration_us(self) -> int:
        """Ping Viewer's automatic transmit duration for this range (11 us at the real log's 1.98 m, as it has)."""
        return auto_transmit_duration_us(self.range_m, self.sample_period_ticks, self.sound_speed_m_s)

    def check(self) -> None:
        if not 1 <= self.number_of_samples <= MAX_SAMPLES:
            raise SonarSettingsError(f"number_of_samples {self.number_of_samples}: 1..{MAX_SAMPLES}")
        if not MIN_SAMPLE_PERIOD_TICKS <= self.sample_period_ticks <= MAX_SAMPLE_PERIOD_TICKS:
            raise SonarSettingsError(
                f"range {self.range_m} m with {self.number_of_samples} samples needs a sample period of "
                f"{self.sample_period_ticks} ticks, outside {MIN_SAMPLE_PERIOD_TICKS}..{MAX_SAMPLE_PERIOD_TICKS}: "
                "change the range or the number of samples")
        if not (0 <= self.start_grad <= self.stop_grad < 400 and 1 <= self.step_grad < 400):
            raise SonarSettingsError(f"sector {self.start_grad}..{self.stop_grad} step {self.step_grad} grad: "
                                     "0 <= start <= stop < 400, 1 <= step")

    def angles(self) -> Iterator[int]:
        """The head's angles, forever: round and round for a full turn, back and forth for a sector."""
        forward = list(range(self.start_grad, self.stop_grad + 1, self.step_grad))
        full = self.start_grad == 0 and self.stop_grad + self.step_grad >= 400
        sweep = forward if full or len(forward) < 2 else forward + forward[-2:0:-1]
        while True:
            yield from sweep


class Ping360:
    """A Ping360 behind a transport: `ping(angle)` moves the head, transmits and returns the scan line."""

    def __init__(self, transport: Transport, timeout_s: float = 1.0, retries: int = 2):
        self.transport, self.timeout_s, self.retries = transport, timeout_s, retries
        self.parser = StreamParser()
        self.unexpected: list[Frame] = []
        self.rejected: list[ParseIssue] = []
        self.timeouts = 0

    def ping(self, angle_grad: int, settings: ScanSettings) -> tuple[Frame, DeviceData]:
        """The device_data frame (and its decoded scan line) answering a transducer command at `angle_grad`;
        retried `retries` times, then TimeoutError."""
        command = encode_transducer(angle_grad, gain_setting=settings.gain_setting,
                                    transmit_duration_us=settings.transmit_duration_us,
                                    sample_period_ticks=settings.sample_period_ticks,
                                    transmit_frequency_khz=settings.transmit_frequency_khz,
                                    number_of_samples=settings.number_of_samples)
        for _ in range(self.retries + 1):
            self.transport.write(command)
            reply = self._wait_for(angle_grad)
            if reply is not None:
                return reply
            self.timeouts += 1
        raise TimeoutError(f"no device_data at {angle_grad} grad after {self.retries + 1} tries of "
                           f"{self.timeout_s} s")

    def _wait_for(self, angle_grad: int) -> tuple[Frame, DeviceData] | None:
        deadline = time.monotonic() + self.timeout_s
        while (left := deadline - time.monotonic()) > 0:
            for frame in self.parser.feed(self.transport.read(left)):
                if frame.message_id != DEVICE_DATA:
                    self.unexpected.append(frame)
                    continue
                try:
                    line = decode_device_data(frame)
                except ProtocolError as exc:
                    self.rejected.append(ParseIssue(frame.offset, exc.kind, len(frame.payload) + 10, exc.detail))
                    continue
                if line.angle_grad == angle_grad:
                    return frame, line
                self.unexpected.append(frame)
        return None

    def motor_off(self) -> None:
        self.transport.write(encode_motor_off())

    @property
    def issues(self) -> list[ParseIssue]:
        """Damaged bytes and rejected scan lines met so far (offsets count the bytes received)."""
        return sorted(self.parser.issues + self.rejected, key=lambda issue: issue.offset)


@dataclass
class AcquisitionStats:
    lines: int = 0
    seconds: float = 0.0


def acquire(sonar: Ping360, settings: ScanSettings, *, lines: int | None = None, duration_s: float | None = None,
            log: ViewerLogWriter | None = None, csv: TextIO | None = None,
            clock=time.monotonic) -> AcquisitionStats:
    """Ping `lines` scan lines (or for `duration_s`), writing each reply to `log` (stamped with the time since
    the start) and `csv`; stops the motor at the end."""
    settings.check()
    if lines is None and duration_s is None:
        raise SonarSettingsError("give a number of lines or a duration")
    stats, start = AcquisitionStats(), clock()
    try:
        for angle in settings.angles():
            elapsed = clock() - start
            if (lines is not None and stats.lines >= lines) or (duration_s is not None and elapsed >= duration_s):
                break
            frame, line = sonar.ping(angle, settings)
            t_s = clock() - start
            if log is not None:
                log.write(t_s, frame.to_bytes())
            if csv is not None:
                if stats.lines == 0:
                    csv.write(csv_header(line.number_of_samples) + "\n")
                csv.write(csv_row(t_s, line, settings.sound_speed_m_s) + "\n")
            stats.lines += 1
    finally:
        sonar.motor_off()
        stats.seconds = clock() - start
    return stats


def lines_per_turn(settings: ScanSettings) -> int:
    """Scan lines in one full turn (or one sweep of a sector)."""
    return len(range(settings.start_grad, settings.stop_grad + 1, settings.step_grad))
