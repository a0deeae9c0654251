"""Water Linked DVL A50: the TCP JSON stream and the serial sentences, parsed into reports.

Protocols (Water Linked DVL protocol documents, JSON `json_v1` .. `json_v3.2`, serial 2.x):
- TCP port 16171, one JSON object per line. Velocity reports (``"type": "velocity"``; the old
  `json_v1` has no ``type``) carry vx, vy, vz (m/s, DVL frame, or the vehicle frame when a mounting
  rotation offset is set), fom (m/s), covariance (3x3, (m/s)^2; firmware 2.1+), altitude (m, -1
  when unknown), transducers, velocity_valid, status, time (ms since the previous velocity report)
  and, from firmware 2.1, time_of_validity / time_of_transmission (Unix microseconds).
  Dead-reckoning reports (``"type": "position_local"``): ts (Unix s), x, y, z (m), std (m),
  roll, pitch, yaw (degrees).
- Serial 115200 8N1, sentences ``wrz`` (velocity), ``wru`` (one transducer), ``wrp`` (dead
  reckoning), deprecated ``wrx`` (velocity) and ``wrt`` (four beam distances), each ending in
  ``*xx``: CRC-8 (poly 0x07, init 0) of every byte before the ``*``, two lower-case hex digits.

Timing of a velocity report: time_of_validity when present (the ping's centre), else the
``host_time_s`` a recorder added (dive files), else reconstructed: the first report at
`start_time_s`, each next one `time` ms after the previous one.

What is never done: an invalid report (velocity_valid false, ``n``) is kept and flagged
``valid=False`` with NaN velocity -- the device sends zeros there, which must never be read as a
zero velocity. Bad items (truncated JSON, garbage bytes, bad checksums, duplicates, time going
backwards, NaN fields, implausible magnitudes) are dropped and counted in a `StreamStats` with their
line and byte offset; the reports around them are kept.
"""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from visnav.devices.stream_stats import LineBuffer, StreamStats, read_lines

PORT = 16171
BAUDRATE = 115200
MAX_SPEED_M_S = 5.0       # beyond any A50 velocity (its range is a few m/s): a unit mistake (mm/s, cm/s)
MAX_ALTITUDE_M = 60.0     # the A50 ranges 0.05-50 m: larger is a unit mistake (cm) or garbage


@dataclasses.dataclass(frozen=True)
class Beam:
    """One transducer: id 0-3, along-beam velocity (m/s), slant distance (m), rssi and nsd (dBm)."""

    id: int
    velocity_m_s: float
    distance_m: float
    rssi_dbm: float
    nsd_dbm: float
    valid: bool


@dataclasses.dataclass(frozen=True, eq=False)
class DvlReport:
    """A velocity report. velocity_m_s (3,) in the DVL frame (x forward, y right, z down), NaN when
    not valid; altitude_m NaN when unknown; covariance (3,3) in (m/s)^2 or None (json_v1, wrx).
    time_source says where t_s came from: "validity", "host" or "reconstructed"."""

    t_s: float
    velocity_m_s: np.ndarray
    valid: bool
    altitude_m: float
    fom_m_s: float
    covariance: np.ndarray | None
    beams: tuple[Beam, ...]
    status: int
    since_last_s: float
    time_source: str
    tracking_mode: str
    line: int
    byte_offset: int


@dataclasses.dataclass(frozen=True, eq=False)
class DeadReckoningReport:
    """The DVL's own dead reckoning: position_m (3,) in its start frame, std_m, roll/pitch/yaw in degrees."""

    t_s: float
    position_m: np.ndarray
    std_m: float
    rpy_deg: np.ndarray
    status: int
    line: int
    byte_offset: int


@dataclasses.dataclass(frozen=True)
class TransducerReport:
    """A serial ``wru``/``wrt`` transducer line, timed like the last velocity report before it."""

    t_s: float
    beam: Beam
    line: int
    byte_offset: int


@dataclasses.dataclass
class DvlLog:
    """Everything read from one DVL file or stream."""

    velocity: list[DvlReport]
    dead_reckoning: list[DeadReckoningReport]
    transducers: list[TransducerReport]
    stats: StreamStats

    @property
    def t_s(self) -> np.ndarray:
        return np.array([r.t_s for r in self.velocity], dtype=float)

    @property
    def velocity_m_s(self) -> np.ndarray:
        """(N,3) velocities, NaN rows where invalid."""
        return np.array([r.velocity_m_s for r in self.velocity], dtype=float).reshape(-1, 3)

    @property
    def valid(self) -> np.ndarray:
        return np.array([r.valid for r in self.velocity], dtype=bool)

    @property
    def altitude_m(self) -> np.ndarray:
        return np.array([r.altitude_m for r in self.velocity], dtype=float)

    @property
    def fom_m_s(self) -> np.ndarray:
        return np.array([r.fom_m_s for r in self.velocity], dtype=float)


class _Bad(Exception):
    """An item to skip: reason and detail."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(reason)
        self.reason, self.detail = reason, detail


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


def _number(value, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _Bad("bad_field", f"{key}={value!r} is not a number")
    return float(value)


@dataclasses.dataclass
class _Velocity:
    """A velocity report's fields, decoded from JSON or a sentence, before timing and checks."""

    velocity: tuple[float, float, float]
    valid: bool
    altitude: float
    fom: float
    covariance: np.ndarray | None
    beams: tuple[Beam, ...]
    status: int
    tov_us: float | None
    since_last_ms: float | None
    tracking_mode: str = "bottom"


class _Assembler:
    """Timing, duplicate, order and plausibility checks shared by the JSON and serial parsers."""

    def __init__(self, start_time_s: float, max_speed_m_s: float, max_altitude_m: float):
        self.start_time_s = start_time_s
        self.max_speed_m_s = max_speed_m_s
        self.max_altitude_m = max_altitude_m
        self._clock_s: float | None = None
        self._last_host_s: float | None = None
        self._last_key = {"velocity": None, "position": None}
        self._last_t = {"velocity": -math.inf, "position": -math.inf}

    def duplicate(self, kind: str, key) -> bool:
        """True when `key` repeats the previous item of `kind` (then the caller skips it)."""
        if key == self._last_key[kind]:
            return True
        self._last_key[kind] = key
        return False

    def _time(self, f: _Velocity, host_time_s: float | None) -> tuple[float, str]:
        since = f.since_last_ms
        if since is not None and not (math.isfinite(since) and since >= 0):
            since = None
        if f.tov_us is not None and math.isfinite(f.tov_us) and f.tov_us > 0:
            t, source = f.tov_us * 1e-6, "validity"
        elif host_time_s is not None:
            t, source = host_time_s, "host"
            late = self._last_host_s is not None and self._last_host_s <= host_time_s <= self._clock_s
            if late and since is not None:
                # received in one chunk with earlier reports (a burst: the reader was late), or before the
                # time such a burst was spaced to: spaced by the device's own `time` intervals instead.
                # A host time before the previous one is the host clock going back: left to be flagged.
                t = self._clock_s + since * 1e-3
            self._last_host_s = host_time_s
        elif self._clock_s is None:
            t, source = self.start_time_s, "reconstructed"
        elif since is None:
            raise _Bad("bad_time_field", f"time={f.since_last_ms!r}: cannot place the report in time")
        else:
            t, source = self._clock_s + since * 1e-3, "reconstructed"
        self._clock_s = t
        return t, source

    def velocity(self, f: _Velocity, host_time_s, line: int, offset: int) -> DvlReport:
        t, source = self._time(f, host_time_s)
        if not t > self._last_t["velocity"]:
            raise _Bad("time_not_increasing", f"t={t:.6f} s after {self._last_t['velocity']:.6f} s")
        v = np.array(f.velocity, dtype=float)
        altitude = f.altitude if math.isfinite(f.altitude) and f.altitude >= 0 else math.nan
        if f.valid:
            if not (np.all(np.isfinite(v)) and math.isfinite(f.fom) and math.isfinite(f.altitude)):
                raise _Bad("nan_field", f"velocity {v.tolist()}, fom {f.fom}, altitude {f.altitude}")
            if np.linalg.norm(v) > self.max_speed_m_s:
                raise _Bad("implausible_velocity", f"|v|={np.linalg.norm(v):.3g} m/s > {self.max_speed_m_s} "
                                                   "(mm/s or cm/s instead of m/s?)")
            if altitude > self.max_altitude_m:
                raise _Bad("implausible_altitude", f"altitude {altitude:.4g} m > {self.max_altitude_m} (cm?)")
        else:
            v[:] = math.nan
        self._last_t["velocity"] = t
        since_s = f.since_last_ms * 1e-3 if f.since_last_ms is not None else math.nan
        return DvlReport(t, v, bool(f.valid), altitude, f.fom, f.covariance, f.beams, f.status, since_s,
                         source, f.tracking_mode, line, offset)

    def position(self, t: float, xyz, std: float, rpy, status: int, line: int, offset: int) -> DeadReckoningReport:
        values = [t, *xyz, std, *rpy]
        if not all(math.isfinite(x) for x in values):
            raise _Bad("nan_field", f"dead reckoning {values}")
        if not t > self._last_t["position"]:
            raise _Bad("time_not_increasing", f"ts={t} after {self._last_t['position']}")
        self._last_t["position"] = t
        return DeadReckoningReport(t, np.array(xyz, float), std, np.array(rpy, float), status, line, offset)

    @property
    def last_velocity_t(self) -> float:
        return self._last_t["velocity"]


def _beam_from_json(d) -> Beam:
    if not isinstance(d, dict):
        raise _Bad("bad_field", f"transducer {d!r} is not an object")
    try:
        return Beam(int(d["id"]), _number(d["velocity"], "velocity"), _number(d["distance"], "distance"),
                    _number(d.get("rssi", math.nan), "rssi"), _number(d.get("nsd", math.nan), "nsd"),
                    bool(d.get("beam_valid", d["distance"] >= 0)))
    except KeyError as e:
        raise _Bad("missing_field", f"transducer key {e}") from None


def _covariance(value) -> np.ndarray:
    c = np.asarray(value, dtype=float)
    if c.size == 9:
        return c.reshape(3, 3)
    raise _Bad("bad_field", f"covariance has {c.size} entries, not 9")


def _velocity_from_json(obj: dict) -> _Velocity:
    try:
        v = tuple(_number(obj[k], k) for k in ("vx", "vy", "vz"))
        valid = obj["velocity_valid"]
        if not isinstance(valid, bool):
            raise _Bad("bad_field", f"velocity_valid={valid!r} is not true/false")
        fom = _number(obj.get("fom", math.nan), "fom")
        altitude = _number(obj.get("altitude", -1.0), "altitude")
    except KeyError as e:
        raise _Bad("missing_field", f"key {e}") from None
    try:
        cov = _covariance(obj["covariance"]) if obj.get("covariance") is not None else None
    except (TypeError, ValueError):
        raise _Bad("bad_field", "covariance is not a 3x3 matrix") from None
    beams = tuple(_beam_from_json(d) for d in obj.get("transducers") or ())
    tov = obj.get("time_of_validity")
    since = obj.get("time")
    mode = obj.get("tracking_mode", "water" if obj.get("type") == "velocity_water" else "bottom")
    return _Velocity(v, valid, altitude, fom, cov, beams, int(_number(obj.get("status", 0), "status")),
                     _number(tov, "time_of_validity") if tov is not None else None,
                     _number(since, "time") if since is not None else None, str(mode))


def _decode_json(line: bytes) -> dict:
    try:
        obj = json.loads(line)
    except UnicodeDecodeError:
        raise _Bad("garbage", "not UTF-8 text") from None
    except json.JSONDecodeError as e:
        text = line.strip()
        truncated = text.startswith(b"{") and not text.endswith(b"}")
        raise _Bad("truncated_json" if truncated else "bad_json", f"{e.msg} at column {e.colno}") from None
    if not isinstance(obj, dict):
        raise _Bad("bad_json", f"a JSON {type(obj).__name__}, not an object")
    return obj


class _LineParser:
    """What the JSON and serial parsers share: line assembly from chunks, the timing/duplicate checks, and the
    accounting of each line as kept or skipped (with its reason, line number and byte offset)."""

    source = "dvl"  # the stream's name in the skip reports

    def __init__(self, source: str | None = None, start_time_s: float = 0.0,
                 max_speed_m_s: float = MAX_SPEED_M_S, max_altitude_m: float = MAX_ALTITUDE_M):
        self.stats = StreamStats(source or self.source)
        self._asm = _Assembler(start_time_s, max_speed_m_s, max_altitude_m)
        self._buffer = LineBuffer()

    def feed(self, chunk: bytes, host_time_s: float | None = None) -> list:
        """Reports completed by a chunk of the byte stream (`host_time_s`: when it was received)."""
        return [r for line, no, off in self._buffer.feed(chunk)
                for r in self.parse_line(line, no, off, host_time_s)]

    def finish(self) -> list:
        """Reports in an unterminated last line (end of file or connection)."""
        return [r for line, no, off in self._buffer.flush() for r in self.parse_line(line, no, off)]

    def parse_line(self, line: bytes, line_no: int, byte_offset: int, host_time_s: float | None = None) -> list:
        """The reports in one line (usually zero or one); a bad line is counted, never raised."""
        if not line.strip():
            return []
        try:
            items = self._parse(line, line_no, byte_offset, host_time_s)
        except _Bad as bad:
            self.stats.skip(bad.reason, line_no, byte_offset, bad.detail)
            return []
        except (ValueError, TypeError, KeyError) as e:  # a field of an unexpected shape anywhere
            self.stats.skip("bad_field", line_no, byte_offset, f"{type(e).__name__}: {e}")
            return []
        self.stats.kept += 1
        return items


class JsonStreamParser(_LineParser):
    """Parses A50 TCP JSON lines (live chunks with `feed`, or whole lines with `parse_line`).

    Returns DvlReport and DeadReckoningReport items; skipped lines are counted in `self.stats`.
    """

    def _parse(self, line: bytes, line_no: int, byte_offset: int, host_time_s: float | None) -> list:
        obj = _decode_json(line)
        host = obj.pop("host_time_s", host_time_s)
        if host is not None:
            host = _number(host, "host_time_s")
        kind = obj.get("type")
        if kind in (None, "velocity", "velocity_water"):
            if kind is None and "vx" not in obj:
                raise _Bad("unknown_message", f"keys {sorted(obj)[:6]}")
            fields = _velocity_from_json(obj)
            if self._asm.duplicate("velocity", obj):
                raise _Bad("duplicate", "same report as the previous line")
            return [self._asm.velocity(fields, host, line_no, byte_offset)]
        if kind == "position_local":
            return [self._position(obj, line_no, byte_offset)]
        if kind == "response":
            raise _Bad("ignored_response", str(obj.get("response_to", "")))
        raise _Bad("unknown_message", f"type {kind!r}")

    def _position(self, obj: dict, line_no: int, offset: int) -> DeadReckoningReport:
        try:
            values = [_number(obj[k], k) for k in ("ts", "x", "y", "z", "std", "roll", "pitch", "yaw")]
        except KeyError as e:
            raise _Bad("missing_field", f"key {e}") from None
        if self._asm.duplicate("position", obj):
            raise _Bad("duplicate", "same dead-reckoning report as the previous one")
        return self._asm.position(values[0], values[1:4], values[4], values[5:8],
                                  int(_number(obj.get("status", 0), "status")), line_no, offset)


_SENTENCE_FIELDS = {"wrz": 11, "wrx": 8, "wru": 5, "wrt": 4, "wrp": 9}
_IGNORED = ("wrc", "wra", "wrn", "wr?", "wr!", "wrv", "wrw", "wrs")


def _yes_no(value: str) -> bool:
    if value not in ("y", "n"):
        raise _Bad("bad_field", f"valid flag {value!r} is not y/n")
    return value == "y"


def _floats(values: list[str]) -> list[float]:
    try:
        return [float(v) for v in values]
    except ValueError as e:
        raise _Bad("bad_field", str(e)) from None


def split_sentence(line: bytes) -> tuple[str, list[str], int]:
    """(command, fields, garbage_bytes) of one serial line, the checksum verified.

    Bytes before the first ``wr`` are garbage (noise on the line) and counted by the caller.
    Raises _Bad for garbage only, a missing or wrong checksum.
    """
    start = line.find(b"wr")
    if start < 0:
        raise _Bad("garbage", f"{len(line)} bytes with no sentence start")
    body, star, checksum = line[start:].rstrip().rpartition(b"*")
    if not star:
        raise _Bad("missing_checksum", "no '*' checksum")
    try:
        expected = int(checksum, 16) if len(checksum) == 2 else None
    except ValueError:
        expected = None
    if expected is None or crc8(body) != expected:
        raise _Bad("bad_checksum", f"'*{checksum.decode('ascii', 'replace')}' but CRC-8 is {crc8(body):02x}")
    try:
        text = body.decode("ascii")
    except UnicodeDecodeError:
        raise _Bad("garbage", "non-ASCII bytes inside a sentence") from None
    command, *fields = text.split(",")
    return command, fields, start


class SerialSentenceParser(_LineParser):
    """Parses A50 serial sentences (wrz, wru, wrp, wrx, wrt) into reports, checking each CRC-8."""

    source = "dvl-serial"

    def _parse(self, line: bytes, line_no: int, byte_offset: int, host_time_s: float | None) -> list:
        command, fields, garbage = split_sentence(line)
        if garbage:
            self.stats.skip("garbage", line_no, byte_offset, f"{garbage} bytes before the sentence")
        return self._items(command, fields, host_time_s, line_no, byte_offset + garbage)

    def _items(self, command: str, fields: list[str], host_time_s, line_no: int, offset: int) -> list:
        if command in _IGNORED:
            raise _Bad("ignored_sentence", command)
        if command not in _SENTENCE_FIELDS:
            raise _Bad("unknown_sentence", command[:8])
        if len(fields) != _SENTENCE_FIELDS[command]:
            raise _Bad("bad_field", f"{command} has {len(fields)} fields, not {_SENTENCE_FIELDS[command]}")
        if command in ("wrz", "wrx"):
            f = _wrz(fields) if command == "wrz" else _wrx(fields)
            if self._asm.duplicate("velocity", (command, fields)):
                raise _Bad("duplicate", f"same {command} as the previous one")
            return [self._asm.velocity(f, host_time_s, line_no, offset)]
        if command == "wrp":
            v = _floats(fields)
            if self._asm.duplicate("position", fields):
                raise _Bad("duplicate", "same wrp as the previous one")
            return [self._asm.position(v[0], v[1:4], v[4], v[5:8], int(v[8]), line_no, offset)]
        last = self._asm.last_velocity_t
        t = last if math.isfinite(last) else (math.nan if host_time_s is None else host_time_s)
        if command == "wru":
            i, vel, dist, rssi, nsd = _floats(fields)
            return [TransducerReport(t, Beam(int(i), vel, dist, rssi, nsd, dist >= 0), line_no, offset)]
        return [TransducerReport(t, Beam(i, math.nan, d, math.nan, math.nan, d >= 0), line_no, offset)
                for i, d in enumerate(_floats(fields))]


def _wrz(fields: list[str]) -> _Velocity:
    vx, vy, vz = _floats(fields[0:3])
    altitude, fom = _floats(fields[4:6])
    cov = _floats(fields[6].split(";"))
    if len(cov) != 9:
        raise _Bad("bad_field", f"covariance has {len(cov)} entries, not 9")
    tov, tot, since = _floats(fields[7:10])
    return _Velocity((vx, vy, vz), _yes_no(fields[3]), altitude, fom, np.array(cov).reshape(3, 3), (),
                     int(_floats(fields[10:11])[0]), tov, since)


def _wrx(fields: list[str]) -> _Velocity:
    since, vx, vy, vz, fom, altitude = _floats(fields[0:6])
    return _Velocity((vx, vy, vz), _yes_no(fields[6]), altitude, fom, None, (), int(_floats(fields[7:8])[0]),
                     None, since)


def _read(path, parser) -> DvlLog:
    items = [r for line, no, off in read_lines(path) for r in parser.parse_line(line, no, off)]
    return DvlLog([r for r in items if isinstance(r, DvlReport)],
                  [r for r in items if isinstance(r, DeadReckoningReport)],
                  [r for r in items if isinstance(r, TransducerReport)], parser.stats)


def read_dvl_jsonl(path, start_time_s: float = 0.0, max_speed_m_s: float = MAX_SPEED_M_S,
                   max_altitude_m: float = MAX_ALTITUDE_M) -> DvlLog:
    """A dive's ``nav/dvl.jsonl`` (objects with ``host_time_s``) or a raw A50 TCP log (json_v1 lines
    with only ``time``: timing reconstructed from `start_time_s`). OSError if unreadable."""
    return _read(path, JsonStreamParser(str(path), start_time_s, max_speed_m_s, max_altitude_m))


def read_dvl_serial(path, start_time_s: float = 0.0, max_speed_m_s: float = MAX_SPEED_M_S,
                    max_altitude_m: float = MAX_ALTITUDE_M) -> DvlLog:
    """A file of A50 serial sentences, one per line (a capture of the serial port)."""
    return _read(path, SerialSentenceParser(str(path), start_time_s, max_speed_m_s, max_altitude_m))


def velocity_message(t_s: float, velocity_m_s, valid: bool, altitude_m: float, fom_m_s: float,
                     covariance=None, beams: tuple[Beam, ...] = (), since_last_s: float = 0.0,
                     latency_s: float = 0.0, status: int = 0) -> dict:
    """A json_v3.1 velocity report as the A50 sends it (invalid: zero velocity, altitude -1 when NaN).

    For simulators and emulators; `t_s` is the time of validity, `latency_s` adds the transmission delay.
    """
    v = [0.0, 0.0, 0.0] if not valid else [float(x) for x in velocity_m_s]
    cov = np.zeros((3, 3)) if covariance is None else np.asarray(covariance, float)
    alt = -1.0 if not math.isfinite(altitude_m) else float(altitude_m)
    return {"time": since_last_s * 1e3, "vx": v[0], "vy": v[1], "vz": v[2], "fom": float(fom_m_s),
            "covariance": cov.tolist(), "altitude": alt,
            "transducers": [{"id": b.id, "velocity": b.velocity_m_s if b.valid else 0.0,
                             "distance": b.distance_m if b.valid else -1.0, "rssi": b.rssi_dbm,
                             "nsd": b.nsd_dbm, "beam_valid": b.valid} for b in beams],
            "velocity_valid": bool(valid), "status": int(status), "format": "json_v3.1", "type": "velocity",
            "time_of_validity": int(round(t_s * 1e6)), "time_of_transmission": int(round((t_s + latency_s) * 1e6))}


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
