"""Trigger sources that start each stereo acquisition: a hardware trigger board on a serial line, or software.

Board line protocol (ASCII lines ending in "\\n", 115200 8N1; docs/rig.md):
    host  -> board   ARM <exposure_us>      board -> host   OK ARM <board_time_us>
    host  -> board   FIRE <seq>             board -> host   ACK <seq> <board_time_us>
    host  -> board   TIME                   board -> host   TIME <board_time_us>
The board pulses both camera trigger lines at once on FIRE and answers with its microsecond clock at the
pulse; anything else it sends (`ERR <text>`, noise) is counted and skipped. Board times are mapped to host
Unix time by the offset seen with the smallest round trip, so a slow reply never shifts the timestamps.
"""
from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass

from stereo_rig.core.errors import VisnavError


class TriggerError(VisnavError, OSError):
    """A trigger board that does not answer, or answers nonsense for too long."""


@dataclass(frozen=True)
class Trigger:
    """One acquisition start: sequence number and the pulse time in host Unix seconds."""

    seq: int
    t_s: float


class SoftwareTrigger:
    """No board: the acquisition starts when `fire` is called, timestamped by the host clock."""

    name = "software"

    def __init__(self):
        self._seq = 0
        self.garbage_lines = 0

    def arm(self, exposure_s: float) -> None:
        pass

    def fire(self) -> Trigger:
        self._seq += 1
        return Trigger(self._seq, time.time())

    def close(self) -> None:
        pass


class SerialTrigger:
    """A trigger board on a serial port (pyserial URL or device path), speaking the protocol above."""

    name = "serial"

    def __init__(self, port: str, timeout_s: float = 0.5, baudrate: int = 115200, max_garbage: int = 50):
        import serial  # pyserial; only needed with a board

        self.port = port
        self._line = serial.serial_for_url(port, baudrate=baudrate, timeout=timeout_s)
        self._seq = 0
        self._best_rtt_s = float("inf")
        self._offset_s = 0.0
        self.max_garbage = max_garbage
        self.garbage_lines = 0

    def _ask(self, request: str, expect: str) -> tuple[list[str], float, float]:
        """Send `request`, return the fields of the first reply starting with `expect`, and send/receive times."""
        self._line.reset_input_buffer()
        sent = time.time()
        self._line.write((request + "\n").encode())
        skipped = 0
        while skipped <= self.max_garbage:
            raw = self._line.readline()
            if not raw:
                raise TriggerError(f"trigger board on {self.port}: no answer to {request!r}")
            fields = raw.decode("ascii", "replace").split()
            if fields[: len(expect.split())] == expect.split():
                return fields, sent, time.time()
            skipped += 1
            self.garbage_lines += 1
        raise TriggerError(f"trigger board on {self.port}: {skipped} lines without an answer to {request!r}")

    def _board_time(self, field: str, sent: float, received: float) -> float:
        """Host Unix time of board time `field` (us), updating the clock offset on a faster round trip."""
        try:
            board_s = int(field) * 1e-6
        except ValueError:
            self.garbage_lines += 1
            raise TriggerError(f"trigger board on {self.port}: bad board time {field!r}") from None
        if received - sent < self._best_rtt_s:
            self._best_rtt_s = received - sent
            self._offset_s = (sent + received) / 2 - board_s
        return board_s + self._offset_s

    def arm(self, exposure_s: float) -> None:
        fields, sent, received = self._ask(f"ARM {round(exposure_s * 1e6)}", "OK ARM")
        self._board_time(fields[2] if len(fields) > 2 else "", sent, received)

    def fire(self) -> Trigger:
        self._seq += 1
        fields, sent, received = self._ask(f"FIRE {self._seq}", f"ACK {self._seq}")
        return Trigger(self._seq, self._board_time(fields[2] if len(fields) > 2 else "", sent, received))

    def close(self) -> None:
        self._line.close()


class TriggerBoardEmulator:
    """A trigger board on the master side of a pseudo-terminal, for tests and dry runs.

    `port` is the slave device to give SerialTrigger. `garbage` lines are sent before each reply;
    `silent` stops it answering (a board that hangs); `on_fire(seq)` is called at each pulse.
    """

    def __init__(self, garbage: int = 0, on_fire=None, clock_offset_s: float = 1000.0):
        self._master, slave = os.openpty()
        self.port = os.ttyname(slave)
        self._slave = slave
        self.garbage, self.silent, self.on_fire = garbage, False, on_fire
        self._offset_s = clock_offset_s
        self.pulses: list[float] = []  # host times of the pulses
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _board_us(self) -> int:
        return round((time.time() - self._offset_s) * 1e6)

    def _reply(self, fields: list[str]) -> str | None:
        if fields[:1] == ["ARM"]:
            return f"OK ARM {self._board_us()}"
        if fields[:1] == ["TIME"]:
            return f"TIME {self._board_us()}"
        if fields[:1] == ["FIRE"] and len(fields) == 2:
            self.pulses.append(time.time())
            stamp = self._board_us()
            if self.on_fire:
                self.on_fire(int(fields[1]))
            return f"ACK {fields[1]} {stamp}"
        return f"ERR unknown command {' '.join(fields)!r}"

    def _serve(self) -> None:
        buffer = b""
        while True:
            try:
                chunk = os.read(self._master, 256)
            except OSError:
                return
            buffer += chunk
            while b"\n" in buffer:
                line, buffer = buffer.split(b"\n", 1)
                reply = self._reply(line.decode("ascii", "replace").split())
                if self.silent or reply is None:
                    continue
                noise = b"".join(b"\x00#noise\xff\n" for _ in range(self.garbage))
                os.write(self._master, noise + reply.encode() + b"\n")

    def close(self) -> None:
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
