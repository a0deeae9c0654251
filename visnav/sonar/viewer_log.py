"""Ping Viewer sensor logs (`.bin`): a streaming reader that survives damage, and a writer of the same layout.

The layout is a big-endian Qt data stream. A QString is a u32 byte length (0xFFFFFFFF for a null string)
followed by UTF-16BE text; a QByteArray is a u32 length followed by the bytes. The header is the QString
"PingViewer sensor log file", a u32 version (1), five QStrings (Ping Viewer's git hash, git date, tag, OS name,
OS version) and the sensor as two i32 (protocol 1 = Ping, type 2 = Ping360). Each record is a QString time
since the log started, "hh:mm:ss.zzz", and a QByteArray holding one Ping protocol message.

Ping Viewer (Qt 5) formats that time with QTime::toString, which uses the system locale's digits: a log recorded
on a Persian Windows has "۰۰:۰۰:۰۲.۱۴۰" (U+06F0..U+06F9), an Arabic one U+0660..U+0669. Every Qt 5 locale's zero
digit is one UTF-16 unit, so the reader finds and reads records written with any Unicode decimal digits of the
BMP (Nd); the separators ':' and '.' are never localised.
"""
from __future__ import annotations

import platform
import re
import struct
import unicodedata
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import BinaryIO, Iterator

from stereo_rig.core.errors import VisnavError
from visnav.sonar.protocol import (VARIABLE_PAYLOAD, DeviceData, Frame, ParseIssue, ProtocolError, SkipLedger,
                                   count_kinds, decode_device_data, decode_frame)

MAGIC = "PingViewer sensor log file"
VERSION = 1
PROTOCOL_PING = 1
SENSOR_PING360 = 2
NULL_LENGTH = 0xFFFFFFFF
TIMESTAMP_BYTES = 4 + 2 * len("hh:mm:ss.zzz")          # QString length + 12 UTF-16 characters
DAY_S = 86400.0
MAX_MESSAGE_BYTES = 1 << 16                              # a record claiming more is a lying length
MAX_HEADER_STRING_BYTES = 4096                           # a header string claiming more: the same
_U32 = struct.Struct(">I")
_SENSOR = struct.Struct(">ii")
# The zero of every block of ten decimal digits in the BMP ("0", "٠", "۰", "०", ..., "０").
ZERO_DIGITS = tuple(chr(c) for c in range(0x10000) if unicodedata.decimal(chr(c), -1) == 0)


def _utf16_digit(low: int = 0, high: int = 9) -> bytes:
    """A bytes regex for one UTF-16BE code unit that is a decimal digit of value low..high, in any script."""
    units: dict[int, list[int]] = {}
    for zero in ZERO_DIGITS:
        for unit in range(ord(zero) + low, ord(zero) + high + 1):
            units.setdefault(unit >> 8, []).append(unit & 0xFF)
    return b"(?:" + b"|".join(b"\\x%02x[%s]" % (hi, b"".join(b"\\x%02x" % lo for lo in los))
                              for hi, los in units.items()) + b")"


# A record starts with the QString length 24 and a timestamp hh:mm:ss.zzz in UTF-16BE, in any script's digits.
_D, _D05, _COLON = _utf16_digit(), _utf16_digit(0, 5), rb"\x00:"
_RECORD_START = re.compile(rb"\x00\x00\x00\x18" + _D + _D + _COLON + _D05 + _D + _COLON + _D05 + _D + rb"\x00\."
                           + _D + _D + _D)
_TIMESTAMP = re.compile(r"(\d\d):(\d\d):(\d\d)\.(\d\d\d)")          # \d: any Unicode decimal digit (Nd)


class ViewerLogError(VisnavError):
    """A file that is not a readable Ping Viewer log (its header is missing or damaged)."""


@dataclass(frozen=True)
class ViewerLogHeader:
    version: int = VERSION
    hash: str = ""
    date: str = ""
    tag: str = ""
    os_name: str = ""
    os_version: str = ""
    sensor_protocol: int = PROTOCOL_PING
    sensor_type: int = SENSOR_PING360


@dataclass(frozen=True)
class LogRecord:
    """One message of a log: `time_s` since the log started, the record's byte `offset` in the file, and the
    checksum-verified frame (its `offset` is that of the message in the file)."""
    time_s: float
    offset: int
    frame: Frame


def parse_timestamp(text: str) -> float:
    """Seconds in "hh:mm:ss.zzz", its digits in any script (ValueError if it has another shape)."""
    match = _TIMESTAMP.fullmatch(text)
    if match is None:
        raise ValueError(f"{text!r} is not a time hh:mm:ss.zzz")
    hours, minutes, seconds, ms = match.groups()                # int() and float() read any script's digits
    return int(hours) * 3600 + int(minutes) * 60 + float(f"{seconds}.{ms}")


def format_timestamp(time_s: float, zero_digit: str = "0") -> str:
    """"hh:mm:ss.zzz" of `time_s` >= 0 seconds, to the millisecond (hours wrap at 24, as a Qt QTime), in the
    digits that start at `zero_digit` (one of ZERO_DIGITS: "0", Persian "\u06f0", Arabic-Indic "\u0660", ...)."""
    if time_s < 0:
        raise ViewerLogError(f"log time {time_s} s is before the log started")
    if zero_digit not in ZERO_DIGITS:
        raise ViewerLogError(f"zero digit {zero_digit!r} is not the zero of a block of decimal digits")
    ms = int(round(time_s * 1000))
    text = f"{ms // 3_600_000 % 24:02d}:{ms // 60_000 % 60:02d}:{ms // 1000 % 60:02d}.{ms % 1000:03d}"
    return text if zero_digit == "0" else text.translate({48 + k: ord(zero_digit) + k for k in range(10)})


def _qstring(text: str) -> bytes:
    data = text.encode("utf-16-be")
    return _U32.pack(len(data)) + data


def _read_qstring(stream: BinaryIO, path: Path, what: str) -> str:
    start = stream.tell()
    head = stream.read(4)
    if len(head) < 4:
        raise ViewerLogError(f"{path}: byte {start}: the header ends before its {what}")
    n = _U32.unpack(head)[0]
    if n == NULL_LENGTH:
        return ""
    data = stream.read(n) if n <= MAX_HEADER_STRING_BYTES else b""     # a lying length is not read
    if n > MAX_HEADER_STRING_BYTES or len(data) < n or n % 2:
        raise ViewerLogError(f"{path}: byte {start}: the header's {what} is not a string of {n} bytes")
    return data.decode("utf-16-be", errors="replace")


def read_header(stream: BinaryIO, path: Path) -> ViewerLogHeader:
    """The header at the start of `stream` (left positioned at the first record)."""
    magic = _read_qstring(stream, path, "identification")
    if _TIMESTAMP.fullmatch(magic):
        raise ViewerLogError(f"{path}: starts with a record ({magic}), not the header {MAGIC!r}: a log of a Ping "
                             "Viewer older than the log header (its times are the time of day) is not read")
    if magic != MAGIC:
        raise ViewerLogError(f"{path}: not a Ping Viewer log (it starts with {magic[:40]!r}, not {MAGIC!r})")
    raw = stream.read(4)
    version = _U32.unpack(raw)[0] if len(raw) == 4 else 0
    if not 1 <= version <= VERSION:
        raise ViewerLogError(f"{path}: byte {stream.tell() - 4}: log version {version}, this reader knows {VERSION}")
    texts = [_read_qstring(stream, path, what) for what in ("hash", "date", "tag", "OS name", "OS version")]
    raw = stream.read(_SENSOR.size)
    if len(raw) < _SENSOR.size:
        raise ViewerLogError(f"{path}: the header ends before its sensor information")
    return ViewerLogHeader(version, *texts, *_SENSOR.unpack(raw))


class ViewerLogReader:
    """The records of a Ping Viewer log, read in chunks (a log may be larger than memory).

    A record whose message is damaged (bad checksum, lying length) or cut by the end of the file is skipped,
    bytes between records are skipped as garbage, and reading goes on at the next record timestamp; the
    skipped bytes are in `issues` (ParseIssue, file byte offsets). `issues` and `counts()` are complete once
    iteration has ended. Times go on past 24 h: a timestamp more than 12 h before the previous one starts a
    new day."""

    def __init__(self, path, chunk_bytes: int = 1 << 20):
        self.path = Path(path)
        self.chunk_bytes = chunk_bytes
        self.records_read = 0
        self._ledger = SkipLedger()
        self._last_time_s = 0.0
        self._days_s = 0.0             # the timestamps wrap after 24 h: the days passed, in seconds
        with open(self.path, "rb") as stream:
            self.header = read_header(stream, self.path)
            self._data_offset = stream.tell()

    @property
    def issues(self) -> list[ParseIssue]:
        return self._ledger.issues

    def counts(self) -> dict[str, int]:
        return self._ledger.counts()

    def __iter__(self) -> Iterator[LogRecord]:
        """The intact records, from the start (issues and counters restart too)."""
        self.records_read, self._ledger, self._last_time_s, self._days_s = 0, SkipLedger(), 0.0, 0.0
        with open(self.path, "rb") as stream:
            stream.seek(self._data_offset)
            yield from self._records(stream)

    def _records(self, stream: BinaryIO) -> Iterator[LogRecord]:
        buf, base, eof, i = b"", self._data_offset, False, 0   # base: file offset of buf[0]
        while True:
            match = _RECORD_START.search(buf, i)
            need = (match.start() + TIMESTAMP_BYTES + 4) if match else len(buf) + 1
            if match and need <= len(buf):
                n = _U32.unpack_from(buf, need - 4)[0]
                need += n if n <= MAX_MESSAGE_BYTES else 0
            if need > len(buf) and not eof:          # read on before deciding
                chunk = stream.read(max(self.chunk_bytes, need - len(buf)))
                eof = not chunk
                keep = i if match else max(i, len(buf) - TIMESTAMP_BYTES)
                self._ledger.skip(base + i, keep - i)
                buf, base, i = buf[keep:] + chunk, base + keep, 0
                continue
            if match is None:
                self._ledger.skip(base + i, len(buf) - i)
                return
            p = match.start()
            self._ledger.skip(base + i, p - i)
            record = self._record(buf, p, base)
            if record is None:
                i = p + 1
                continue
            self._ledger.accept()
            self.records_read += 1
            yield record
            i = p + TIMESTAMP_BYTES + 4 + len(record.frame.payload) + 10

    def _record(self, buf: bytes, p: int, base: int) -> LogRecord | None:
        """The record at buf[p:], or None after noting why it was rejected."""
        at = p + TIMESTAMP_BYTES
        if at + 4 > len(buf):
            self._ledger.reject(base + p, "truncated", "the file ends inside a record's message length")
            return None
        n = _U32.unpack_from(buf, at)[0]
        if n > MAX_MESSAGE_BYTES:
            self._ledger.reject(base + p, "bad length", f"record claims a {n}-byte message")
            return None
        if at + 4 + n > len(buf):
            self._ledger.reject(base + p, "truncated", f"{n}-byte message cut after {len(buf) - at - 4} bytes")
            return None
        try:
            frame = decode_frame(buf[at + 4:at + 4 + n], base + at + 4)
        except ProtocolError as exc:
            self._ledger.reject(base + p, exc.kind, exc.detail)
            return None
        clock_s = parse_timestamp(buf[p + 4:at].decode("utf-16-be"))
        if clock_s + self._days_s < self._last_time_s - DAY_S / 2:
            self._days_s += DAY_S
        self._last_time_s = clock_s + self._days_s
        return LogRecord(self._last_time_s, base + p, frame)


class ViewerLogWriter:
    """Writes a Ping Viewer log: the header at once, then one record per `write`, each written with one call
    and flushed (unless `flush_each` is False), so a log cut by a crash loses at most its last record.
    `zero_digit` picks the digits of the record times, as Ping Viewer writes them in that locale ("\u06f0":
    Persian, "\u0660": Arabic-Indic)."""

    def __init__(self, path, *, sensor_type: int = SENSOR_PING360, sensor_protocol: int = PROTOCOL_PING,
                 hash: str = "visnav", date: str | None = None, tag: str = "",
                 os_name: str | None = None, os_version: str | None = None, flush_each: bool = True,
                 zero_digit: str = "0"):
        format_timestamp(0.0, zero_digit)                    # refuses a zero digit that starts no digits
        self.path = Path(path)
        self.flush_each = flush_each
        self.zero_digit = zero_digit
        self.records_written = 0
        self.header = ViewerLogHeader(VERSION, hash, date if date is not None else
                                      datetime.now(timezone.utc).isoformat(timespec="seconds"),
                                      tag, os_name if os_name is not None else platform.system(),
                                      os_version if os_version is not None else platform.release(),
                                      sensor_protocol, sensor_type)
        self._stream = open(self.path, "wb")
        h = self.header
        self._stream.write(_qstring(MAGIC) + _U32.pack(h.version)
                           + b"".join(_qstring(s) for s in (h.hash, h.date, h.tag, h.os_name, h.os_version))
                           + _SENSOR.pack(h.sensor_protocol, h.sensor_type))
        self._stream.flush()

    def write(self, time_since_start_s: float, message: bytes) -> None:
        """Append one message (a whole Ping frame) stamped `time_since_start_s` seconds after the log started."""
        stamp = format_timestamp(time_since_start_s, self.zero_digit)
        self._stream.write(_qstring(stamp) + _U32.pack(len(message)) + bytes(message))
        self.records_written += 1
        if self.flush_each:
            self._stream.flush()

    def close(self) -> None:
        self._stream.close()

    def __enter__(self) -> "ViewerLogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class ScanLine:
    """A checked Ping360 scan line of a log: `time_s` since the log started, its record's byte `offset`."""
    time_s: float
    offset: int
    data: DeviceData


class ScanLineReader:
    """The scan lines (device_data / auto_device_data) of a Ping Viewer log, streamed.

    Besides the damage the log reader skips, scan lines with an angle >= 400 grad, zero samples or a data
    length that disagrees are skipped into `issues`; other messages are counted by name in `other`."""

    def __init__(self, path, chunk_bytes: int = 1 << 20):
        self.log = ViewerLogReader(path, chunk_bytes)
        self.rejected: list[ParseIssue] = []
        self.other: dict[str, int] = {}
        self.lines_read = 0

    @property
    def header(self) -> ViewerLogHeader:
        return self.log.header

    @property
    def issues(self) -> list[ParseIssue]:
        """Everything skipped so far, in file order."""
        return sorted(self.log.issues + self.rejected, key=lambda issue: issue.offset)

    def counts(self) -> dict[str, int]:
        return count_kinds(self.issues)

    def __iter__(self) -> Iterator[ScanLine]:
        for record in self.log:
            frame = record.frame
            if frame.message_id not in VARIABLE_PAYLOAD:
                self.other[frame.name] = self.other.get(frame.name, 0) + 1
                continue
            try:
                data = decode_device_data(frame)
            except ProtocolError as exc:
                size = frame.offset - record.offset + len(frame.payload) + 10
                self.rejected.append(ParseIssue(record.offset, exc.kind, size, exc.detail))
                continue
            self.lines_read += 1
            yield ScanLine(record.time_s, record.offset, data)


def read_viewer_log(path) -> tuple[ViewerLogHeader, list[LogRecord], list[ParseIssue]]:
    """A whole log in memory: its header, the intact records and the issues met."""
    reader = ViewerLogReader(path)
    records = list(reader)
    return reader.header, records, reader.issues
