"""Water Linked DVL A50 links: the TCP JSON port and the serial sentences, parsed into reports.

The TCP stream (port 16171) carries the JSON lines of the dive's ``nav/dvl.jsonl``, parsed by
stereo_rig.dive.dvl.JsonStreamParser. Serial (115200 8N1, serial protocol 2.x): sentences ``wrz``
(velocity), ``wru`` (one transducer), ``wrp`` (dead reckoning), deprecated ``wrx`` (velocity) and ``wrt``
(four beam distances), each ending in ``*xx``: CRC-8 (poly 0x07, init 0) of every byte before the ``*``, two
lower-case hex digits. Velocity, timing and the checks are stereo_rig.dive.dvl's (an invalid ``n`` report
is kept, flagged, with NaN velocity; bad sentences are counted with their line and byte offset).
"""
from __future__ import annotations

import math

import numpy as np

from stereo_rig.dive.dvl import (MAX_ALTITUDE_M, MAX_SPEED_M_S, BadLine, Beam, DvlLog, LineParser, TransducerReport,
                                 VelocityFields, read_log)

PORT = 16171
BAUDRATE = 115200


def crc8(data: bytes) -> int:
    """CRC-8 of the Water Linked serial protocol (poly 0x07, init 0x00, no reflection, no xor-out)."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def format_sentence(body: str) -> bytes:
    """A serial sentence as the DVL sends it: `body` (``wrz,...``), ``*`` and its CRC-8, CR LF."""
    raw = body.encode("ascii")
    return raw + b"*%02x\r\n" % crc8(raw)


_SENTENCE_FIELDS = {"wrz": 11, "wrx": 8, "wru": 5, "wrt": 4, "wrp": 9}
_IGNORED = ("wrc", "wra", "wrn", "wr?", "wr!", "wrv", "wrw", "wrs")


def _yes_no(value: str) -> bool:
    if value not in ("y", "n"):
        raise BadLine("bad_field", f"valid flag {value!r} is not y/n")
    return value == "y"


def _floats(values: list[str]) -> list[float]:
    try:
        return [float(v) for v in values]
    except ValueError as e:
        raise BadLine("bad_field", str(e)) from None


def split_sentence(line: bytes) -> tuple[str, list[str], int]:
    """(command, fields, garbage_bytes) of one serial line, the checksum verified.

    Bytes before the first ``wr`` are garbage (noise on the line) and counted by the caller.
    Raises BadLine for garbage only, a missing or wrong checksum.
    """
    start = line.find(b"wr")
    if start < 0:
        raise BadLine("garbage", f"{len(line)} bytes with no sentence start")
    body, star, checksum = line[start:].rstrip().rpartition(b"*")
    if not star:
        raise BadLine("missing_checksum", "no '*' checksum")
    try:
        expected = int(checksum, 16) if len(checksum) == 2 else None
    except ValueError:
        expected = None
    if expected is None or crc8(body) != expected:
        raise BadLine("bad_checksum", f"'*{checksum.decode('ascii', 'replace')}' but CRC-8 is {crc8(body):02x}")
    try:
        text = body.decode("ascii")
    except UnicodeDecodeError:
        raise BadLine("garbage", "non-ASCII bytes inside a sentence") from None
    command, *fields = text.split(",")
    return command, fields, start


class SerialSentenceParser(LineParser):
    """Parses A50 serial sentences (wrz, wru, wrp, wrx, wrt) into reports, checking each CRC-8."""

    source = "dvl-serial"

    def _parse(self, line: bytes, line_no: int, byte_offset: int, host_time_s: float | None) -> list:
        command, fields, garbage = split_sentence(line)
        if garbage:
            self.stats.skip("garbage", line_no, byte_offset, f"{garbage} bytes before the sentence")
        return self._items(command, fields, host_time_s, line_no, byte_offset + garbage)

    def _items(self, command: str, fields: list[str], host_time_s, line_no: int, offset: int) -> list:
        if command in _IGNORED:
            raise BadLine("ignored_sentence", command)
        if command not in _SENTENCE_FIELDS:
            raise BadLine("unknown_sentence", command[:8])
        if len(fields) != _SENTENCE_FIELDS[command]:
            raise BadLine("bad_field", f"{command} has {len(fields)} fields, not {_SENTENCE_FIELDS[command]}")
        if command in ("wrz", "wrx"):
            f = _wrz(fields) if command == "wrz" else _wrx(fields)
            if self._asm.duplicate("velocity", (command, fields)):
                raise BadLine("duplicate", f"same {command} as the previous one")
            return [self._asm.velocity(f, host_time_s, line_no, offset)]
        if command == "wrp":
            v = _floats(fields)
            if self._asm.duplicate("position", fields):
                raise BadLine("duplicate", "same wrp as the previous one")
            return [self._asm.position(v[0], v[1:4], v[4], v[5:8], int(v[8]), line_no, offset)]
        last = self._asm.last_velocity_t
        t = last if math.isfinite(last) else (math.nan if host_time_s is None else host_time_s)
        if command == "wru":
            i, vel, dist, rssi, nsd = _floats(fields)
            return [TransducerReport(t, Beam(int(i), vel, dist, rssi, nsd, dist >= 0), line_no, offset)]
        return [TransducerReport(t, Beam(i, math.nan, d, math.nan, math.nan, d >= 0), line_no, offset)
                for i, d in enumerate(_floats(fields))]


def _wrz(fields: list[str]) -> VelocityFields:
    vx, vy, vz = _floats(fields[0:3])
    altitude, fom = _floats(fields[4:6])
    cov = _floats(fields[6].split(";"))
    if len(cov) != 9:
        raise BadLine("bad_field", f"covariance has {len(cov)} entries, not 9")
    tov, tot, since = _floats(fields[7:10])
    return VelocityFields((vx, vy, vz), _yes_no(fields[3]), altitude, fom, np.array(cov).reshape(3, 3), (),
                     int(_floats(fields[10:11])[0]), tov, since)


def _wrx(fields: list[str]) -> VelocityFields:
    since, vx, vy, vz, fom, altitude = _floats(fields[0:6])
    return VelocityFields((vx, vy, vz), _yes_no(fields[6]), altitude, fom, None, (), int(_floats(fields[7:8])[0]),
                     None, since)


def read_dvl_serial(path, start_time_s: float = 0.0, max_speed_m_s: float = MAX_SPEED_M_S,
                    max_altitude_m: float = MAX_ALTITUDE_M) -> DvlLog:
    """A file of A50 serial sentences, one per line (a capture of the serial port)."""
    return read_log(path, SerialSentenceParser(str(path), start_time_s, max_speed_m_s, max_altitude_m,
                                              whole_file=True))


def wrz_sentence(message: dict) -> bytes:
    """The serial ``wrz`` sentence carrying the same report as a `velocity_message` dict."""
    cov = ";".join(f"{x:.6g}" for x in np.asarray(message["covariance"], float).ravel())
    body = (f"wrz,{message['vx']:.3f},{message['vy']:.3f},{message['vz']:.3f},"
            f"{'y' if message['velocity_valid'] else 'n'},{message['altitude']:.2f},{message['fom']:.3f},{cov},"
            f"{message['time_of_validity']},{message['time_of_transmission']},{message['time']:.2f},"
            f"{message['status']}")
    return format_sentence(body)


def wru_sentences(message: dict) -> list[bytes]:
    """The ``wru`` transducer sentences of a `velocity_message` dict."""
    return [format_sentence(f"wru,{b['id']},{b['velocity']:.3f},{b['distance']:.2f},{b['rssi']:.0f},{b['nsd']:.0f}")
            for b in message["transducers"]]
