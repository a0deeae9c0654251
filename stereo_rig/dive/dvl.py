"""The dive's ``nav/dvl.jsonl``: Water Linked DVL A50 JSON reports, parsed into reports, and their writer.

Protocol (Water Linked DVL protocol documents, JSON `json_v1` .. `json_v3.2`): one JSON object per line, as
the A50 sends it on TCP (the dive file adds ``host_time_s``, the receive time). Velocity reports
(``"type": "velocity"``; the old `json_v1` has no ``type``) carry vx, vy, vz (m/s, DVL frame, or the vehicle
frame when a mounting rotation offset is set), fom (m/s), covariance (3x3, (m/s)^2; firmware 2.1+), altitude
(m, -1 when unknown), transducers, velocity_valid, status, time (ms since the previous velocity report) and,
from firmware 2.1, time_of_validity / time_of_transmission (Unix microseconds). Dead-reckoning reports
(``"type": "position_local"``): ts (Unix s), x, y, z (m), std (m), roll, pitch, yaw (degrees).

Timing of a velocity report: time_of_validity when present (the ping's centre) and within
MAX_CLOCK_ERROR_S of the ``host_time_s`` a recorder added (an A50 whose clock was never set is years off:
then, and without time_of_validity, the host time; said once in the stream's notes), else reconstructed: the first report at
`start_time_s`, each next one `time` ms after the previous one.

What is never done: an invalid report (velocity_valid false) is kept and flagged ``valid=False`` with NaN
velocity -- the device sends zeros there, which must never be read as a zero velocity. Bad items
(truncated JSON, garbage bytes, duplicates, time going backwards, NaN fields, implausible magnitudes) are
dropped and counted in a `StreamStats` with their line and byte offset; the reports around them are kept. A file's
time order is decided once it is read (stream_stats.increasing): one report with a wrong time costs only itself.
The report types, the checks and `LineParser` are shared with the A50's serial sentence parser
(visnav/devices/dvl_a50.py).
"""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from stereo_rig.core.files import atomic_path
from stereo_rig.dive.stream_stats import LineBuffer, StreamStats, increasing, read_lines

MAX_SPEED_M_S = 5.0       # beyond any A50 velocity (its range is a few m/s): a unit mistake (mm/s, cm/s)
MAX_ALTITUDE_M = 60.0     # the A50 ranges 0.05-50 m: larger is a unit mistake (cm) or garbage
MAX_CLOCK_ERROR_S = 5.0   # a time_of_validity this far from the receive time: the DVL's clock was never set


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


class BadLine(Exception):
    """A line to skip, raised inside a parser: reason and detail (counted in its StreamStats)."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(reason)
        self.reason, self.detail = reason, detail


def _number(value, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise BadLine("bad_field", f"{key}={value!r} is not a number")
    return float(value)


@dataclasses.dataclass
class VelocityFields:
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

    def __init__(self, start_time_s: float, max_speed_m_s: float, max_altitude_m: float, notes: list | None = None,
                 ordered: bool = True):
        self.start_time_s = start_time_s
        self.ordered = ordered          # False for a whole file: its order is settled once read
        self.notes = [] if notes is None else notes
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

    def _time(self, f: VelocityFields, host_time_s: float | None) -> tuple[float, str]:
        since = f.since_last_ms
        if since is not None and not (math.isfinite(since) and since >= 0):
            since = None
        tov_ok = f.tov_us is not None and math.isfinite(f.tov_us) and f.tov_us > 0
        if tov_ok and host_time_s is not None and abs(f.tov_us * 1e-6 - host_time_s) > MAX_CLOCK_ERROR_S:
            tov_ok = False
            if not any(n.startswith("time_of_validity") for n in self.notes):
                self.notes.append(f"time_of_validity {f.tov_us * 1e-6 - host_time_s:+.1f} s from the receive time "
                                  "(the DVL's clock was not set): reports timed by their receive times")
        if tov_ok:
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
            raise BadLine("bad_time_field", f"time={f.since_last_ms!r}: cannot place the report in time")
        else:
            t, source = self._clock_s + since * 1e-3, "reconstructed"
        self._clock_s = t
        return t, source

    def velocity(self, f: VelocityFields, host_time_s, line: int, offset: int) -> DvlReport:
        t, source = self._time(f, host_time_s)
        if self.ordered and not t > self._last_t["velocity"]:
            raise BadLine("time_not_increasing", f"t={t:.6f} s after {self._last_t['velocity']:.6f} s")
        v = np.array(f.velocity, dtype=float)
        altitude = f.altitude if math.isfinite(f.altitude) and f.altitude >= 0 else math.nan
        if f.valid:
            if not (np.all(np.isfinite(v)) and math.isfinite(f.fom) and math.isfinite(f.altitude)):
                raise BadLine("nan_field", f"velocity {v.tolist()}, fom {f.fom}, altitude {f.altitude}")
            if np.linalg.norm(v) > self.max_speed_m_s:
                raise BadLine("implausible_velocity", f"|v|={np.linalg.norm(v):.3g} m/s > {self.max_speed_m_s} "
                                                   "(mm/s or cm/s instead of m/s?)")
            if altitude > self.max_altitude_m:
                raise BadLine("implausible_altitude", f"altitude {altitude:.4g} m > {self.max_altitude_m} (cm?)")
        else:
            v[:] = math.nan
        self._last_t["velocity"] = t
        since_s = f.since_last_ms * 1e-3 if f.since_last_ms is not None else math.nan
        return DvlReport(t, v, bool(f.valid), altitude, f.fom, f.covariance, f.beams, f.status, since_s,
                         source, f.tracking_mode, line, offset)

    def position(self, t: float, xyz, std: float, rpy, status: int, line: int, offset: int) -> DeadReckoningReport:
        values = [t, *xyz, std, *rpy]
        if not all(math.isfinite(x) for x in values):
            raise BadLine("nan_field", f"dead reckoning {values}")
        if self.ordered and not t > self._last_t["position"]:
            raise BadLine("time_not_increasing", f"ts={t} after {self._last_t['position']}")
        self._last_t["position"] = t
        return DeadReckoningReport(t, np.array(xyz, float), std, np.array(rpy, float), status, line, offset)

    @property
    def last_velocity_t(self) -> float:
        return self._last_t["velocity"]


def _beam_from_json(d) -> Beam:
    if not isinstance(d, dict):
        raise BadLine("bad_field", f"transducer {d!r} is not an object")
    try:
        return Beam(int(d["id"]), _number(d["velocity"], "velocity"), _number(d["distance"], "distance"),
                    _number(d.get("rssi", math.nan), "rssi"), _number(d.get("nsd", math.nan), "nsd"),
                    bool(d.get("beam_valid", d["distance"] >= 0)))
    except KeyError as e:
        raise BadLine("missing_field", f"transducer key {e}") from None


def _covariance(value) -> np.ndarray:
    c = np.asarray(value, dtype=float)
    if c.size == 9:
        return c.reshape(3, 3)
    raise BadLine("bad_field", f"covariance has {c.size} entries, not 9")


def _velocity_from_json(obj: dict) -> VelocityFields:
    try:
        v = tuple(_number(obj[k], k) for k in ("vx", "vy", "vz"))
        valid = obj["velocity_valid"]
        if not isinstance(valid, bool):
            raise BadLine("bad_field", f"velocity_valid={valid!r} is not true/false")
        fom = _number(obj.get("fom", math.nan), "fom")
        altitude = _number(obj.get("altitude", -1.0), "altitude")
    except KeyError as e:
        raise BadLine("missing_field", f"key {e}") from None
    try:
        cov = _covariance(obj["covariance"]) if obj.get("covariance") is not None else None
    except (TypeError, ValueError):
        raise BadLine("bad_field", "covariance is not a 3x3 matrix") from None
    beams = tuple(_beam_from_json(d) for d in obj.get("transducers") or ())
    tov = obj.get("time_of_validity")
    since = obj.get("time")
    mode = obj.get("tracking_mode", "water" if obj.get("type") == "velocity_water" else "bottom")
    return VelocityFields(v, valid, altitude, fom, cov, beams, int(_number(obj.get("status", 0), "status")),
                     _number(tov, "time_of_validity") if tov is not None else None,
                     _number(since, "time") if since is not None else None, str(mode))


def _decode_json(line: bytes) -> dict:
    try:
        obj = json.loads(line)
    except UnicodeDecodeError:
        raise BadLine("garbage", "not UTF-8 text") from None
    except json.JSONDecodeError as e:
        text = line.strip()
        truncated = text.startswith(b"{") and not text.endswith(b"}")
        raise BadLine("truncated_json" if truncated else "bad_json", f"{e.msg} at column {e.colno}") from None
    if not isinstance(obj, dict):
        raise BadLine("bad_json", f"a JSON {type(obj).__name__}, not an object")
    return obj


class LineParser:
    """What the JSON and serial parsers share: line assembly from chunks, the timing/duplicate checks, and the
    accounting of each line as kept or skipped (with its reason, line number and byte offset)."""

    source = "dvl"  # the stream's name in the skip reports

    def __init__(self, source: str | None = None, start_time_s: float = 0.0,
                 max_speed_m_s: float = MAX_SPEED_M_S, max_altitude_m: float = MAX_ALTITUDE_M,
                 whole_file: bool = False):
        self.stats = StreamStats(source or self.source)
        self._asm = _Assembler(start_time_s, max_speed_m_s, max_altitude_m, self.stats.notes, not whole_file)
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
        except BadLine as bad:
            self.stats.skip(bad.reason, line_no, byte_offset, bad.detail)
            return []
        except (ValueError, TypeError, KeyError) as e:  # a field of an unexpected shape anywhere
            self.stats.skip("bad_field", line_no, byte_offset, f"{type(e).__name__}: {e}")
            return []
        self.stats.kept += 1
        return items

    def settle(self, items: list) -> list:
        """A whole file read (`whole_file`): the velocity and the dead-reckoning reports each kept on their longest
        run of increasing times, the others counted as ``time_not_increasing``."""
        dropped = set()
        for kind in (DvlReport, DeadReckoningReport):
            reports = [r for r in items if isinstance(r, kind)]
            for r, in_order in zip(reports, increasing([r.t_s for r in reports])):
                if not in_order:
                    dropped.add(id(r))
                    self.stats.kept -= 1
                    self.stats.skip("time_not_increasing", r.line, r.byte_offset,
                                    f"t={r.t_s:.6f} s out of time order with the reports around it")
        self.stats.sort()
        return [r for r in items if id(r) not in dropped]


class JsonStreamParser(LineParser):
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
                raise BadLine("unknown_message", f"keys {sorted(obj)[:6]}")
            fields = _velocity_from_json(obj)
            if self._asm.duplicate("velocity", obj):
                raise BadLine("duplicate", "same report as the previous line")
            return [self._asm.velocity(fields, host, line_no, byte_offset)]
        if kind == "position_local":
            return [self._position(obj, line_no, byte_offset)]
        if kind == "response":
            raise BadLine("ignored_response", str(obj.get("response_to", "")))
        raise BadLine("unknown_message", f"type {kind!r}")

    def _position(self, obj: dict, line_no: int, offset: int) -> DeadReckoningReport:
        try:
            values = [_number(obj[k], k) for k in ("ts", "x", "y", "z", "std", "roll", "pitch", "yaw")]
        except KeyError as e:
            raise BadLine("missing_field", f"key {e}") from None
        if self._asm.duplicate("position", obj):
            raise BadLine("duplicate", "same dead-reckoning report as the previous one")
        return self._asm.position(values[0], values[1:4], values[4], values[5:8],
                                  int(_number(obj.get("status", 0), "status")), line_no, offset)


def read_log(path, parser: LineParser) -> DvlLog:
    """Every line of the file at `path` through `parser` (JSON or serial, made with `whole_file`), sorted into a
    DvlLog."""
    items = parser.settle([r for line, no, off in read_lines(path) for r in parser.parse_line(line, no, off)])
    return DvlLog([r for r in items if isinstance(r, DvlReport)],
                  [r for r in items if isinstance(r, DeadReckoningReport)],
                  [r for r in items if isinstance(r, TransducerReport)], parser.stats)


def read_dvl_jsonl(path, start_time_s: float = 0.0, max_speed_m_s: float = MAX_SPEED_M_S,
                   max_altitude_m: float = MAX_ALTITUDE_M) -> DvlLog:
    """A dive's ``nav/dvl.jsonl`` (objects with ``host_time_s``) or a raw A50 TCP log (json_v1 lines
    with only ``time``: timing reconstructed from `start_time_s`). OSError if unreadable."""
    return read_log(path, JsonStreamParser(str(path), start_time_s, max_speed_m_s, max_altitude_m, whole_file=True))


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


def write_dvl_jsonl(path, messages: list[dict]) -> None:
    """``nav/dvl.jsonl``: one compact JSON object a line (`velocity_message` dicts plus ``host_time_s``)."""
    with atomic_path(path) as temp, open(temp, "w", newline="\n") as f:
        for m in messages:
            f.write(json.dumps(m, separators=(",", ":")) + "\n")
