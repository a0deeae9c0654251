"""Live Ping360 acquisition on a link of visnav.devices.transports (a serial port, a pyserial URL, or UDP for a
Ping360 behind an Ethernet bridge: `open_link("udp:HOST:PORT")`): step the head with transducer commands and
read the device_data replies, optionally into a Ping Viewer log and a CSV.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Iterator, TextIO

from visnav.devices.transports import Link
from visnav.sonar import device
from visnav.sonar.device import MAX_SAMPLES, SOUND_SPEED_M_S, SonarSettingsError
from visnav.sonar.protocol import (DEVICE_DATA, DeviceData, Frame, ParseIssue, ProtocolError, StreamParser,
                                   decode_device_data, encode_motor_off, encode_transducer)
from visnav.sonar.scan_csv import csv_header, csv_row
from visnav.sonar.viewer_log import ViewerLogWriter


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
        """The device's sample period for this range (SonarSettingsError if it has none)."""
        return device.sample_period_ticks(self.range_m, self.number_of_samples, self.sound_speed_m_s)

    @property
    def transmit_duration_us(self) -> int:
        """The automatic transmit duration of this sample period (11 us at the real log's 1.98 m, as it has)."""
        return device.transmit_duration_us(self.sample_period_ticks, self.number_of_samples, self.sound_speed_m_s)

    def check(self) -> None:
        """SonarSettingsError for settings the Ping360 cannot run."""
        device.sample_period_ticks(self.range_m, self.number_of_samples, self.sound_speed_m_s)
        device.check_gain(self.gain_setting)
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
    """A Ping360 on a link: `ping(angle)` moves the head, transmits and returns the scan line."""

    def __init__(self, link: Link, timeout_s: float = 1.0, retries: int = 2):
        self.link, self.timeout_s, self.retries = link, timeout_s, retries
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
            self.link.write(command)
            reply = self._wait_for(angle_grad)
            if reply is not None:
                return reply
            self.timeouts += 1
        raise TimeoutError(f"no device_data at {angle_grad} grad after {self.retries + 1} tries of "
                           f"{self.timeout_s} s")

    def _wait_for(self, angle_grad: int) -> tuple[Frame, DeviceData] | None:
        deadline = time.monotonic() + self.timeout_s
        while (left := deadline - time.monotonic()) > 0:
            for frame in self.parser.feed(self.link.read(left)):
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
        self.link.write(encode_motor_off())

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
