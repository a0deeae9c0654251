"""A GPS receiver's plain NMEA 0183 log (one sentence a line, no ``t_s,`` prefix) into a dive's `nav/gps.nmea`.

Times are the sentences' own UTC: RMC (time of day and date ddmmyy) and ZDA (time of day, day, month, year)
give a full time; GGA gives the time of day only and takes the day that puts it nearest (within 12 h) to the
sentence before it: the last known date carried forward, so a GGA after midnight moves to the next day, and
GGAs before the first date take that date's day (or the day before). A log without any RMC or ZDA needs the
date of its first sentence (`date`). Every checksum is checked; a line that is not a sentence, fails its
checksum, has a bad field or no time, or whose time goes back, is skipped and counted with its line number.
Other sentence types (GSV, GSA, VTG, ...) are counted as ignored. One sentence per epoch is written, as
received: the GGA (position, fix quality, altitude), else the RMC; ZDA only gives times.
"""
from __future__ import annotations

import calendar
import math
from dataclasses import dataclass
from datetime import date as Date
from pathlib import Path

from stereo_rig.dive.gps import NmeaError, checked_fields, parse_sentence
from stereo_rig.dive.stream_stats import increasing
from visnav.importers.dive_writer import ImportedStreams, LogImportError

DAY_S = 86400.0
LISTED_BAD_LINES = 10          # bad lines named in the manifest's notes; the rest only counted
SOURCE = "UTC of the NMEA sentences (RMC/ZDA date and time; GGA time of day with the last known date)"


@dataclass(frozen=True)
class _Sentence:
    """One checked sentence: its line, type (GGA, RMC, ZDA), text, UTC time of day (s) and, when the sentence
    gives a date, the Unix time of that date's midnight (s)."""
    line: int
    kind: str
    text: str
    time_of_day_s: float
    day_s: float | None


def _time_of_day_s(field: str) -> float:
    """``hhmmss.ss`` as seconds since midnight."""
    if not field:
        raise NmeaError("no_time: empty time field (no fix yet?)")
    try:
        hh, mm, ss = int(field[0:2]), int(field[2:4]), float(field[4:])
    except ValueError:
        raise NmeaError(f"bad_time_field: {field!r}") from None
    if hh > 23 or mm > 59 or not 0 <= ss < 61:
        raise NmeaError(f"bad_time_field: {field!r}")
    return hh * 3600.0 + mm * 60.0 + ss


def _day_s(year: str, month: str, day: str) -> float:
    """Unix time (s) of UTC midnight of a date; RMC's two-digit years are 1980-2079."""
    try:
        y, m, d = int(year), int(month), int(day)
        if len(year) == 2:
            y += 2000 if y < 80 else 1900
        return float(calendar.timegm(Date(y, m, d).timetuple()))
    except ValueError:
        raise NmeaError(f"bad_date_field: {day}/{month}/{year}") from None


def _parse(text: str, line: int) -> _Sentence | str:
    """A GGA, RMC or ZDA sentence, or the type of another valid sentence (ignored); NmeaError when bad."""
    fields = checked_fields(text)
    kind = fields[0][-3:]
    if kind in ("GGA", "RMC"):
        parse_sentence(text)                        # its fields are readable
        day = None
        if kind == "RMC":
            if len(fields) < 10 or len(fields[9]) != 6:
                raise NmeaError(f"bad_date_field: {fields[9] if len(fields) > 9 else ''!r}")
            day = _day_s(fields[9][4:6], fields[9][2:4], fields[9][0:2])
        return _Sentence(line, kind, text, _time_of_day_s(fields[1]), day)
    if kind == "ZDA":
        if len(fields) < 5:
            raise NmeaError(f"bad_field: ZDA has {len(fields)} fields, expected 7")
        return _Sentence(line, kind, text, _time_of_day_s(fields[1]), _day_s(fields[4], fields[3], fields[2]))
    return fields[0][-3:] or fields[0]


def _nearest_day(time_of_day_s: float, reference_s: float) -> float:
    """The Unix time (s) of `time_of_day_s` on the day that puts it nearest to `reference_s`."""
    day = math.floor((reference_s - time_of_day_s) / DAY_S + 0.5) * DAY_S
    return day + time_of_day_s


class _Log:
    """A log's sentences, bad lines and ignored types as read."""

    def __init__(self, path: Path):
        self.path, self.sentences, self.bad, self.ignored = path, [], [], {}

    def read(self) -> "_Log":
        with open(self.path, "rb") as f:
            for number, raw in enumerate(f, start=1):
                text = raw.decode("ascii", "replace").strip()
                if text:
                    self._line(text, number)
        return self

    def _line(self, text: str, number: int) -> None:
        try:
            parsed = _parse(text, number)
        except NmeaError as e:
            self.bad.append((number, *str(e).partition(": ")[::2]))
            return
        if isinstance(parsed, str):
            self.ignored[parsed] = self.ignored.get(parsed, 0) + 1
        else:
            self.sentences.append(parsed)


def _unix_times(log: _Log, first_day_s: float | None) -> list[tuple[float, _Sentence]]:
    """Every sentence with its Unix time; those out of time order with the rest are moved to `log.bad`
    (stream_stats.increasing: one sentence with a wrong time costs only itself)."""
    dated = next((x for x in log.sentences if x.day_s is not None), None)
    if dated is not None:
        reference = dated.day_s + dated.time_of_day_s
    elif first_day_s is not None:
        reference = first_day_s + log.sentences[0].time_of_day_s
    else:
        raise LogImportError(f"{log.path}: no RMC or ZDA sentence gives the date: pass --date YYYY-MM-DD "
                             "(the UTC date of the log's first sentence)")
    times = []
    for x in log.sentences:
        t = x.day_s + x.time_of_day_s if x.day_s is not None else _nearest_day(x.time_of_day_s, reference)
        reference = t
        times.append(t)
    out = []
    for t, x, in_order in zip(times, log.sentences, increasing(times, strict=False)):   # an epoch's GGA and RMC
        if in_order:                                                                     # share a time
            out.append((t, x))
        else:
            log.bad.append((x.line, "time_not_increasing", f"{x.kind} at {t:.3f} s out of time order with the "
                            "sentences around it"))
    return out


def _one_per_epoch(timed: list[tuple[float, _Sentence]]) -> list[tuple[float, str]]:
    """(t_s, sentence) per epoch (same time to the ms): the GGA, else the RMC, in time order."""
    best = {}
    for t, x in timed:
        key = round(t, 3)
        if x.kind != "ZDA" and (key not in best or (best[key][1].kind == "RMC" and x.kind == "GGA")):
            best[key] = (t, x)
    return [(t, x.text) for t, x in sorted(best.values(), key=lambda p: p[0])]


def _first_fix(lines: list[tuple[float, str]]) -> tuple[float, float] | None:
    for _, sentence in lines:
        f = parse_sentence(sentence)
        if f["valid"] and math.isfinite(f["lat_deg"]) and math.isfinite(f["lon_deg"]):
            return f["lat_deg"], f["lon_deg"]
    return None


def _report(log: _Log, s: ImportedStreams) -> None:
    """Bad lines into `s.skipped` (per reason) and the first of them, by line number, into the notes."""
    for k, (number, reason, detail) in enumerate(sorted(log.bad)):
        s.skip(reason)
        if k < LISTED_BAD_LINES:
            s.notes.append(f"{log.path}:{number}: skipped: {reason}" + (f" ({detail})" if detail else ""))
    if len(log.bad) > LISTED_BAD_LINES:
        s.notes.append(f"... {len(log.bad) - LISTED_BAD_LINES} more bad lines (counts in 'skipped')")
    if log.ignored:
        s.notes.append("ignored sentence types: " + ", ".join(f"{k} {n}" for k, n in sorted(log.ignored.items())))


def read_nmea(path: str | Path, water_density_kg_m3: float, date: Date | None = None) -> ImportedStreams:
    """The GPS stream of a plain NMEA log (see the module text). `date`: the UTC date of the first sentence, used
    only when no RMC or ZDA gives one."""
    path = Path(path)
    if not path.is_file():
        raise LogImportError(f"{path}: no such NMEA log")
    log = _Log(path).read()
    if not log.sentences:
        raise LogImportError(f"{path}: no GGA, RMC or ZDA sentence with a valid checksum and time "
                             f"({len(log.bad)} bad lines): not a GPS receiver's NMEA log")
    first_day = float(calendar.timegm(date.timetuple())) if date else None
    s = ImportedStreams(path, "nmea", SOURCE, water_density_kg_m3)
    s.gps = _one_per_epoch(_unix_times(log, first_day))
    s.origin_lat_lon = _first_fix(s.gps)
    _report(log, s)
    kinds = {x.kind for x in log.sentences}
    s.notes.append(f"{len(s.gps)} epochs from {', '.join(sorted(kinds))} sentences (GGA kept where an epoch has "
                   "both GGA and RMC)")
    return s
