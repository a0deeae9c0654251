"""Timestamped numeric CSV streams (`t_s,...`): the shared reader and writer of the IMU, depth and magnetometer
files.

The first non-empty line is the header and must be one of the allowed column lists. Each row after
it is kept or skipped, never half-used: a row with the wrong number of fields (cut short), a field
that is not a number, a NaN or infinite value, a time out of order (time going backwards, or a
repeated row: ``duplicate``), or a failed plausibility check (unit mistakes) is counted in the
StreamStats with its line and byte offset. A live stream orders each row against the previous kept
one; a whole file is ordered once read (stream_stats.increasing), so one row with a wrong time
costs only itself.

Live streams (`feed` with receive times) keep no rows (`keep=False`: they are used as they come, so a run of
hours holds nothing), and the rows' own clock is watched (`SampleClock`): a step of it is logged, noted in the
stats and taken out, so that the stream goes on instead of every later row being `time_not_increasing`.
"""
from __future__ import annotations

import logging
import math
from typing import Callable

import numpy as np

from stereo_rig.core.files import atomic_path
from stereo_rig.dive.stream_stats import DeviceDataError, LineBuffer, StreamStats, increasing, read_lines

log = logging.getLogger(__name__)
MAX_CLOCK_STEP_S = 1.0        # a live row's time this far off the receive clock's advance: the sender's clock stepped
CLOCK_NOTES = 10              # steps noted (all are logged and counted)

# check(values without t_s, header) -> None when plausible, else (reason, detail)
RowCheck = Callable[[list[float], tuple[str, ...]], "tuple[str, str] | None"]


class SampleClock:
    """Keeps a live stream's own sample times on one timeline when the sender's clock steps: a row whose time goes
    back by more than `max_step_s`, or forward by more than `max_step_s` beyond what the receive clock advanced
    since the previous row, is a step; it is logged, counted (`steps`), noted in `stats`, and taken out: that row
    follows the previous one by the recent sample period, and the rows after it keep that offset. (A burst of
    rows that waited in a buffer advances slower than the receive clock; a real gap in the data advances both.)"""

    def __init__(self, stats: StreamStats, max_step_s: float = MAX_CLOCK_STEP_S):
        self.stats, self.max_step_s = stats, max_step_s
        self.offset_s, self.steps = 0.0, 0
        self._last: tuple[float, float] | None = None      # (mapped time, receive time) of the previous row
        self._period_s = 0.0

    def map(self, t_s: float, received_s: float, line_no: int) -> float:
        """The time of a row on the stream's timeline."""
        t = t_s + self.offset_s
        if self._last is not None:
            t0, r0 = self._last
            advance = t - t0
            if advance < -self.max_step_s or advance > max(received_s - r0, 0.0) + self.max_step_s:
                mapped = t0 + self._period_s
                self.offset_s += mapped - t
                self.steps += 1
                text = (f"{self.stats.source}:{line_no}: the sender's clock stepped {advance:+.3f} s (the receive clock "
                        f"{received_s - r0:+.3f} s): times shifted by {self.offset_s:+.3f} s from here on")
                log.warning(text)
                if self.steps <= CLOCK_NOTES:
                    self.stats.notes.append(text)
                t = mapped
            elif 0.0 < advance <= self.max_step_s:
                self._period_s = advance if not self._period_s else 0.9 * self._period_s + 0.1 * advance
        self._last = (t, received_s)
        return t


class CsvStream:
    """Parses the rows of one timestamped CSV stream, from a file or live lines.

    `headers`: the allowed column lists, each starting with ``t_s``. With `header` given the stream
    has no header line (live sources) and rows follow that column list. `whole_file`: the rows are
    ordered in time by `settle` once all are in (then `parse_line` and `add_values` return nothing). `keep`:
    the kept rows are stored (`t_s`, `rows`, `arrays()`); a live stream passes False.
    """

    def __init__(self, source: str, headers: tuple[tuple[str, ...], ...], check: RowCheck | None = None,
                 header: tuple[str, ...] | None = None, whole_file: bool = False, keep: bool = True):
        self.stats = StreamStats(source)
        self.headers = headers
        self.header = header
        self.check = check
        self.t_s: list[float] = []
        self.rows: list[list[float]] = []
        self.keep = keep
        self.clock = SampleClock(self.stats)
        self._last_row: list[float] | None = None
        self._last_t = -math.inf
        self._received_s: float | None = None
        self._buffer = LineBuffer()
        self.whole_file = whole_file
        self._pending: list[tuple[list[float], int, int]] = []   # whole files: (row, line, byte offset)

    def feed(self, chunk: bytes, host_time_s: float | None = None) -> list[tuple[float, list[float]]]:
        """Rows completed by a chunk of bytes: (t_s, values without t_s). The rows carry their own t_s;
        `host_time_s` (the receive time, given by live sources) is what their clock is watched against."""
        self._received_s = host_time_s
        return [r for line, no, off in self._buffer.feed(chunk) for r in self.parse_line(line, no, off)]

    def finish(self) -> list[tuple[float, list[float]]]:
        """Rows in an unterminated last line."""
        return [r for line, no, off in self._buffer.flush() for r in self.parse_line(line, no, off)]

    def _read_header(self, text: str, line_no: int) -> None:
        names = tuple(n.strip() for n in text.split(","))
        if names not in self.headers:
            allowed = " or ".join(",".join(h) for h in self.headers)
            raise DeviceDataError(f"{self.stats.source}:{line_no}: header {text!r} is not {allowed}")
        self.header = names

    def parse_line(self, line: bytes, line_no: int, byte_offset: int) -> list[tuple[float, list[float]]]:
        """The row in one line, as a list of zero or one (t_s, values)."""
        try:
            text = line.decode("utf-8").strip()
        except UnicodeDecodeError:
            self.stats.skip("garbage", line_no, byte_offset, "not UTF-8 text")
            return []
        if not text:
            return []
        if self.header is None:
            self._read_header(text, line_no)
            return []
        parts = text.split(",")
        if len(parts) != len(self.header):
            self.stats.skip("bad_row", line_no, byte_offset,
                            f"{len(parts)} fields, expected {len(self.header)} ({','.join(self.header)})")
            return []
        try:
            values = [float(p) for p in parts]
        except ValueError as e:
            self.stats.skip("bad_number", line_no, byte_offset, str(e))
            return []
        if self._received_s is not None and math.isfinite(values[0]):
            values[0] = self.clock.map(values[0], self._received_s, line_no)
        return self.add_values(values, line_no, byte_offset)

    def add_values(self, values: list[float], line_no: int, byte_offset: int = -1) -> list[tuple[float, list[float]]]:
        """One row given as numbers (a MATLAB matrix column, say), checked like a text row."""
        values = [float(v) for v in values]
        problem = self._problem(values)
        if problem is None and self.whole_file:
            self._pending.append((values, line_no, byte_offset))
            return []
        if problem is None:
            problem = self._order(values)
        if problem is not None:
            self.stats.skip(problem[0], line_no, byte_offset, problem[1])
            return []
        self._keep(values)
        return [(values[0], values[1:])]

    def _problem(self, values: list[float]):
        """(reason, detail) of a row that is bad in itself, else None."""
        if not math.isfinite(math.fsum(values)):  # cheap test first: NaN or inf somewhere
            bad = [n for n, v in zip(self.header, values) if not math.isfinite(v)]
            if bad:
                return "nan_field", f"{','.join(bad)} not finite"
        return None if self.check is None else self.check(values[1:], self.header)

    def _order(self, values: list[float]):
        """(reason, detail) of a live row out of order with the previous kept row, else None."""
        if self._last_row is not None and values == self._last_row:
            return "duplicate", "same row as the previous one"
        if not values[0] > self._last_t:
            return "time_not_increasing", f"t_s={values[0]!r} after {self._last_t!r}"
        return None

    def _keep(self, values: list[float]) -> None:
        self._last_row, self._last_t = values, values[0]
        if self.keep:
            self.t_s.append(values[0])
            self.rows.append(values[1:])
        self.stats.kept += 1

    def settle(self) -> None:
        """A whole file read: the longest run of rows with increasing times kept, the others counted
        (``duplicate`` when equal to the row before, else ``time_not_increasing``)."""
        previous = None
        for (values, line, offset), kept in zip(self._pending, increasing([v[0] for v, _, _ in self._pending])):
            if kept:
                self._keep(values)
            elif values == previous:
                self.stats.skip("duplicate", line, offset, "same row as the previous one")
            else:
                self.stats.skip("time_not_increasing", line, offset,
                                f"t_s={values[0]!r} out of time order with the rows around it")
            previous = values
        self._pending = []
        self.stats.sort()

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(t_s (N,), values (N, k)) of the kept rows."""
        k = len(self.header) - 1 if self.header else 0
        return np.array(self.t_s, dtype=float), np.array(self.rows, dtype=float).reshape(-1, k)


def read_csv_stream(path, headers: tuple[tuple[str, ...], ...], check: RowCheck | None = None) -> CsvStream:
    """A whole CSV file parsed; DeviceDataError when it has no header or a wrong one."""
    stream = CsvStream(str(path), headers, check, whole_file=True)
    for line, no, off in read_lines(path):
        stream.parse_line(line, no, off)
    if stream.header is None:
        raise DeviceDataError(f"{path}: empty file (no header line)")
    stream.settle()
    return stream


def write_csv(path, header: str, t_s: np.ndarray, values: np.ndarray, fmt: str = "%.7f") -> None:
    """A CSV with `header`: t_s with microseconds, then the columns of `values` (N,K) in `fmt`."""
    data = np.column_stack([t_s, np.reshape(values, (len(t_s), -1))])
    with atomic_path(path) as temp:
        np.savetxt(temp, data, delimiter=",", header=header, comments="",
                   fmt=["%.6f"] + [fmt] * (data.shape[1] - 1))
