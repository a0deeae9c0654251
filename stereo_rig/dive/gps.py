"""NMEA 0183 GPS: GGA and RMC sentences, checksum checked; the dive's ``nav/gps.nmea`` (``t_s,$..GGA,...``),
read and written.

The checksum is the XOR of every byte between ``$`` and ``*``, two hex digits. GGA gives position, fix
quality (field 6: 0 no fix, 1 GPS, 2 DGPS/SBAS, 3 PPS, 4 RTK fixed, 5 RTK float, 6 estimated (dead
reckoning), 7 manual, 8 simulation), satellites, HDOP and altitude above mean sea level (m); RMC gives
position with status A (valid) or V (void), and no quality (read as 1). A fix is `valid` when GGA quality
> 0 or RMC status is A (what the navigation filter does with each quality is its own choice:
docs/navigation.md); a sentence without a fix is kept as an invalid fix (lat/lon NaN), like an invalid DVL
report. Positions are read with any number of decimals of minutes: survey (RTK) receivers write 7 (0.2 mm),
consumer ones 4 or 5.
"""
from __future__ import annotations

import dataclasses
import math
import time
from functools import reduce

from stereo_rig.core.files import atomic_path
from stereo_rig.dive.stream_stats import LineBuffer, StreamStats, increasing, read_lines
from stereo_rig.core.errors import VisnavError


@dataclasses.dataclass(frozen=True)
class GpsFix:
    """One GGA or RMC fix: degrees (north, east positive), altitude m (NaN for RMC), fix validity."""

    t_s: float
    kind: str
    lat_deg: float
    lon_deg: float
    alt_m: float
    quality: int
    satellites: int
    hdop: float
    valid: bool
    line: int
    byte_offset: int


ESTIMATED_FIX = 6       # GGA quality of a dead-reckoned position: not a fix


@dataclasses.dataclass
class GpsLog:
    fixes: list[GpsFix]
    stats: StreamStats

    @property
    def position_fixes(self) -> list[GpsFix]:
        """The fixes positions are taken from: the GGA ones when the log has any (they carry the quality),
        else all (RMC)."""
        return [f for f in self.fixes if f.kind == "GGA"] or self.fixes


def first_position_fix(fixes: list[GpsFix]) -> GpsFix | None:
    """The first valid fix that measures a position (not GGA quality 6, a dead-reckoned estimate); None if
    there is none."""
    return next((f for f in fixes if f.valid and f.quality != ESTIMATED_FIX), None)


class NmeaError(VisnavError):
    """A sentence that cannot be used (the reason is the first word of the message)."""


def nmea_checksum(body: str) -> int:
    """XOR of the characters between ``$`` and ``*``."""
    return reduce(lambda a, c: a ^ ord(c), body, 0)


def _angle(value: str, hemisphere: str, degree_digits: int) -> float:
    if not value:
        return math.nan
    deg = float(value[:degree_digits]) + float(value[degree_digits:]) / 60.0
    return -deg if hemisphere in ("S", "W") else deg


def checked_fields(sentence: str) -> list[str]:
    """The comma-separated fields of any NMEA sentence (talker and type first) once its ``*hh`` checksum is
    checked (NmeaError naming the problem otherwise)."""
    sentence = sentence.strip()
    if not sentence.startswith("$"):
        raise NmeaError("garbage: no '$' sentence start")
    body, star, checksum = sentence[1:].partition("*")
    if not star or len(checksum) != 2:
        raise NmeaError("missing_checksum")
    try:
        if int(checksum, 16) != nmea_checksum(body):
            raise NmeaError(f"bad_checksum: *{checksum}, computed {nmea_checksum(body):02X}")
    except ValueError:
        raise NmeaError(f"bad_checksum: *{checksum} is not hex") from None
    return body.split(",")


def parse_sentence(sentence: str) -> dict:
    """The fields of a GGA or RMC sentence (NmeaError naming the problem otherwise)."""
    fields = checked_fields(sentence)
    kind = fields[0][-3:]
    try:
        if kind == "GGA" and len(fields) >= 10:
            quality = int(fields[6] or 0)
            return {"kind": kind, "lat_deg": _angle(fields[2], fields[3], 2),
                    "lon_deg": _angle(fields[4], fields[5], 3),
                    "quality": quality, "satellites": int(fields[7] or 0), "hdop": float(fields[8] or "nan"),
                    "alt_m": float(fields[9] or "nan"), "valid": quality > 0}
        if kind == "RMC" and len(fields) >= 7:
            return {"kind": kind, "lat_deg": _angle(fields[3], fields[4], 2),
                    "lon_deg": _angle(fields[5], fields[6], 3),
                    "quality": 1 if fields[2] == "A" else 0, "satellites": 0, "hdop": math.nan, "alt_m": math.nan,
                    "valid": fields[2] == "A"}
    except ValueError as e:
        raise NmeaError(f"bad_field: {e}") from None
    raise NmeaError(f"ignored_sentence: {fields[0]}")


def _fix(sentence: str, t: float, last: GpsFix | None, line: int, offset: int) -> GpsFix:
    """The fix of one sentence received at t (NmeaError naming the problem: a time not after `last`'s, when
    given (a live stream decides record by record), a bad sentence); an invalid fix has NaN position."""
    if last is not None and not t > last.t_s:
        raise NmeaError(f"time_not_increasing: {t} after {last.t_s}")
    f = parse_sentence(sentence)
    if not f["valid"]:
        f["lat_deg"] = f["lon_deg"] = f["alt_m"] = math.nan
    return GpsFix(t, f["kind"], f["lat_deg"], f["lon_deg"], f["alt_m"], f["quality"], f["satellites"], f["hdop"],
                  f["valid"], line, offset)


def _skip(stats: StreamStats, error: NmeaError, line: int, offset: int) -> None:
    reason, _, detail = str(error).partition(": ")
    stats.skip(reason, line, offset, detail)


def read_gps_nmea(path) -> GpsLog:
    """A dive's ``nav/gps.nmea``: lines ``t_s,<sentence>``; bad lines counted with their positions, the time
    order decided once the file is read (stream_stats.increasing)."""
    stats = StreamStats(str(path))
    fixes: list[GpsFix] = []
    for raw, line, offset in read_lines(path):
        text = raw.decode("ascii", "replace").strip()
        if not text:
            continue
        t_text, _, sentence = text.partition(",")
        try:
            try:
                t = float(t_text)
            except ValueError:
                raise NmeaError(f"bad_time_field: {t_text[:20]!r}") from None
            if not math.isfinite(t):
                raise NmeaError(f"bad_time_field: {t_text[:20]!r}")
            fixes.append(_fix(sentence, t, None, line, offset))
        except NmeaError as e:
            _skip(stats, e, line, offset)
            continue
    kept = []
    for fix, in_order in zip(fixes, increasing([f.t_s for f in fixes])):
        if in_order:
            kept.append(fix)
        else:
            stats.skip("time_not_increasing", fix.line, fix.byte_offset, f"{fix.t_s} out of time order with the "
                       "fixes around it")
    stats.kept += len(kept)
    stats.sort()
    return GpsLog(kept, stats)


class NmeaStream:
    """A receiver's live NMEA 0183 sentences (serial or UDP bytes, no ``t_s,`` prefix): `feed(chunk,
    host_time_s)` gives the fixes its complete lines hold, timed by their receive time: GGA, or RMC from a
    receiver that sends no GGA; other sentences and bad lines are counted in `stats`, as the file reader
    counts them."""

    def __init__(self, source: str = "gps"):
        self.stats = StreamStats(source)
        self._buffer = LineBuffer()
        self._last: GpsFix | None = None
        self._gga = False                 # GGA sentences seen: RMC (no quality, no HDOP) then ignored

    def feed(self, chunk: bytes, host_time_s: float | None = None) -> list[GpsFix]:
        return self._fixes(self._buffer.feed(chunk), time.time() if host_time_s is None else host_time_s)

    def finish(self) -> list[GpsFix]:
        """The fix of an unterminated last line, when the stream ends."""
        return self._fixes(self._buffer.flush(), time.time())

    def _fixes(self, lines, t: float) -> list[GpsFix]:
        out = []
        for raw, line, offset in lines:
            sentence = raw.decode("ascii", "replace").strip()
            if not sentence:
                continue
            try:
                fix = _fix(sentence, t if not out else out[-1].t_s + 1e-6, self._last, line, offset)
                if fix.kind == "RMC" and self._gga:
                    raise NmeaError("ignored_sentence: RMC beside GGA (the same epoch's fix)")
            except NmeaError as e:
                _skip(self.stats, e, line, offset)
                continue
            self._last, self._gga = fix, self._gga or fix.kind == "GGA"
            out.append(fix)
            self.stats.kept += 1
        return out


def format_angle(value_deg: float, degree_digits: int, hemispheres: str, minute_decimals: int) -> str:
    """``ddmm.mmmm,N`` (degree_digits 2, hemispheres "NS") or ``dddmm.mmmm,E`` (3, "EW") with
    `minute_decimals` decimals of minutes (7: 0.2 mm of latitude)."""
    a = abs(value_deg)
    degrees, minutes = int(a), round((a - int(a)) * 60.0, minute_decimals)
    if minutes >= 60.0:                 # rounded up to the next degree
        degrees, minutes = degrees + 1, 0.0
    width = 3 + minute_decimals
    return (f"{degrees:0{degree_digits}d}{minutes:0{width}.{minute_decimals}f},"
            f"{hemispheres[0] if value_deg >= 0 else hemispheres[1]}")


def gga_sentence(t_s: float, lat_deg: float, lon_deg: float, alt_m: float = 0.0, quality: int = 1,
                 satellites: int = 8, hdop: float = 1.0, minute_decimals: int = 7) -> str:
    """A GGA sentence for a fix (UTC time of day from `t_s`), with its checksum; for simulators and tests.
    `minute_decimals`: 7 as RTK receivers write it (cm positions need at least 5)."""
    hms = t_s % 86400.0
    hh, mm, ss = int(hms // 3600), int(hms % 3600 // 60), hms % 60
    body = (f"GPGGA,{hh:02d}{mm:02d}{ss:05.2f},{format_angle(lat_deg, 2, 'NS', minute_decimals)},"
            f"{format_angle(lon_deg, 3, 'EW', minute_decimals)},{quality},{satellites:02d},{hdop:.1f},"
            f"{alt_m:.1f},M,0.0,M,,")
    return f"${body}*{nmea_checksum(body):02X}"


def write_gps_nmea(path, lines) -> None:
    """``nav/gps.nmea``: one ``t_s,<sentence>`` line per (t_s Unix s, sentence with its checksum) of `lines`."""
    with atomic_path(path) as temp, open(temp, "w", newline="\n") as f:
        for t_s, sentence in lines:
            f.write(f"{t_s:.6f},{sentence}\n")
