"""Timestamped numeric CSV streams (`t_s,...`): the shared reader and writer of the IMU, depth and magnetometer
files.

The first non-empty line is the header and must be one of the allowed column lists. Each row after
it is kept or skipped, never half-used: a row with the wrong number of fields (cut short), a field
that is not a number, a NaN or infinite value, a time out of order (time going backwards, or a
repeated row: ``duplicate``), or a failed plausibility check (unit mistakes) is counted in the
StreamStats with its line and byte offset. A live stream orders each row against the previous kept
one; a whole file is ordered once read (stream_stats.increasing), so one row with a wrong time
costs only itself.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from stereo_rig.core.files import atomic_path
from stereo_rig.dive.stream_stats import DeviceDataError, LineBuffer, StreamStats, increasing, read_lines

# check(values without t_s, header) -> None when plausible, else (reason, detail)
RowCheck = Callable[[list[float], tuple[str, ...]], "tuple[str, str] | None"]


class CsvStream:
    """Parses the rows of one timestamped CSV stream, from a file or live lines.

    `headers`: the allowed column lists, each starting with ``t_s``. With `header` given the stream
    has no header line (live sources) and rows follow that column list. `whole_file`: the rows are
    ordered in time by `settle` once all are in (then `parse_line` and `add_values` return nothing).
    """

    def __init__(self, source: str, headers: tuple[tuple[str, ...], ...], check: RowCheck | None = None,
                 header: tuple[str, ...] | None = None, whole_file: bool = False):
        self.stats = StreamStats(source)
        self.headers = headers
        self.header = header
        self.check = check
        self.t_s: list[float] = []
        self.rows: list[list[float]] = []
        self._last_row: list[float] | None = None
        self._buffer = LineBuffer()
        self.whole_file = whole_file
        self._pending: list[tuple[list[float], int, int]] = []   # whole files: (row, line, byte offset)

    def feed(self, chunk: bytes, host_time_s: float | None = None) -> list[tuple[float, list[float]]]:
        """Rows completed by a chunk of bytes: (t_s, values without t_s). The rows carry their own t_s,
        so `host_time_s` (the receive time, given by live sources) is not used."""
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
        if self.t_s and not values[0] > self.t_s[-1]:
            return "time_not_increasing", f"t_s={values[0]!r} after {self.t_s[-1]!r}"
        return None

    def _keep(self, values: list[float]) -> None:
        self._last_row = values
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
