"""Counting what a device reader skipped, and where, plus the line splitter the readers share.

Every navigation reader (stereo_rig.dive, visnav.devices) keeps the good data around a bad item and
records the bad item here: its reason, its 1-based line number and the byte offset of the line's first
byte in the stream (file or socket), so a report can point at it (``imu.csv:1207 (byte 58411): nan_field``).
"""
from __future__ import annotations

import bisect
import collections
import dataclasses
import math
import re

from stereo_rig.core.errors import VisnavError

_LINE_END = re.compile(rb"\r\n|\r|\n")


class DeviceDataError(VisnavError):
    """A device file or stream that cannot be read at all (missing header, wrong columns, no data)."""


@dataclasses.dataclass(frozen=True)
class Skip:
    """One skipped (or flagged) item: why, where (line 1-based, byte offset 0-based) and a short detail."""

    reason: str
    line: int
    byte_offset: int
    detail: str = ""

    def __str__(self) -> str:
        tail = f": {self.detail}" if self.detail else ""
        return f"line {self.line} (byte {self.byte_offset}): {self.reason}{tail}"


class StreamStats:
    """Counts of items kept and skipped by reason, with the positions of the first `max_listed` skips.

    Counts are always exact; the list of positions is capped so a long live run stays small.
    """

    def __init__(self, source: str = "", max_listed: int = 1000):
        self.source = source
        self.max_listed = max_listed
        self.kept = 0
        self.counts: collections.Counter[str] = collections.Counter()
        self.skips: list[Skip] = []
        self.notes: list[str] = []  # observations about the whole stream (a suspected unit, say)

    def skip(self, reason: str, line: int, byte_offset: int, detail: str = "") -> None:
        """Record one skipped item."""
        self.counts[reason] += 1
        if len(self.skips) < self.max_listed:
            self.skips.append(Skip(reason, line, byte_offset, detail))

    def sort(self) -> None:
        """List the skips in line order (after skips decided once a whole file was read)."""
        self.skips.sort(key=lambda s: s.line)

    @property
    def skipped(self) -> int:
        """How many items were skipped in all."""
        return sum(self.counts.values())

    def first(self, reason: str) -> Skip | None:
        """The first listed skip with `reason`, or None."""
        return next((s for s in self.skips if s.reason == reason), None)

    def summary(self) -> dict:
        """A JSON-ready summary: source, kept, skipped counts by reason, and the listed positions."""
        return {"source": self.source, "kept": self.kept, "skipped": dict(sorted(self.counts.items())),
                "notes": list(self.notes), "positions": [dataclasses.asdict(s) for s in self.skips]}

    def __str__(self) -> str:
        counts = ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items())) or "nothing skipped"
        return f"{self.source}: kept {self.kept}; {counts}"


def increasing(times, strict: bool = True) -> list[bool]:
    """Which items of a whole file to keep so that their times strictly increase (`strict`; else never decrease),
    keeping as many as possible: the longest such subsequence, O(n log n); of several, the one spanning the least
    time, then the one taking the earliest items; NaN never kept.

    The time order of a file is decided with hindsight: one item with a wrong time (a bit flipped in a digit of
    a timestamp, years ahead or behind) costs that item only, where a check against the previous kept item
    would drop every item after a time that jumped ahead; the least span drops a wrong time at either end too,
    and a time going back loses the items after the step, as a check item by item would. A live stream decides
    each item as it comes."""
    n = len(times)
    after = bisect.bisect_right if strict else bisect.bisect_left     # first item later than (or as late as) t
    longest = [0] * n                   # longest[i]: the longest run starting at item i
    end = [math.inf] * n                # end[i]: the earliest last time of such a run
    tails: list[float] = []             # runs read backwards: tails[k], the largest -first time of k + 1 items
    levels: list[tuple[list[float], list[float]]] = []   # per run length: (first times, their end), see below
    for i in range(n - 1, -1, -1):
        t = times[i]
        if not math.isfinite(t):
            continue
        k = (bisect.bisect_left if strict else bisect.bisect_right)(tails, -t)
        tails[k:k + 1] = [-t]
        longest[i] = k + 1
        if k == 0:
            end[i] = t
        else:                           # the run of k items that may follow t and ends earliest
            firsts, ends = levels[k - 1]
            end[i] = ends[after(firsts, t)]
        if k == len(levels):
            levels.append(([], []))
        firsts, ends = levels[k]        # items of one level come with non-decreasing times: a stack whose ends
        while ends and ends[-1] >= end[i]:   # increase with the times answers "earliest end after t"
            firsts.pop()
            ends.pop()
        firsts.append(t)
        ends.append(end[i])
    keep = [False] * n
    if not tails:
        return keep
    need = len(tails)
    best = min(end[i] - times[i] for i in range(n) if longest[i] == need)
    last, goal = -math.inf, None
    for i, t in enumerate(times):
        if need and longest[i] == need and (t > last if strict else t >= last) and \
                (end[i] == goal if goal is not None else end[i] - t == best):
            keep[i], need, last, goal = True, need - 1, t, end[i]
    return keep


class LineBuffer:
    """Splits a byte stream arriving in arbitrary chunks into lines, tracking line numbers and offsets.

    `feed(chunk)` returns the complete lines as ``(line_bytes, line_no, byte_offset)``, without the
    line ending (LF, CR+LF or a lone CR all end a line, as in the Water Linked serial protocol).
    `flush()` returns the last unterminated line, if any (a file whose last line has no newline).
    """

    def __init__(self):
        self._pending = b""
        self._pending_offset = 0
        self._line_no = 0
        self._last_was_cr = False

    def feed(self, chunk: bytes) -> list[tuple[bytes, int, int]]:
        """The lines completed by `chunk`."""
        data = self._pending + chunk
        offset = self._pending_offset
        start = 0
        if self._last_was_cr and data[:1] == b"\n":  # the LF of a CR+LF split across chunks
            start = 1
            offset += 1
        self._last_was_cr = False
        out = []
        for m in _LINE_END.finditer(data, start):
            if m.group() == b"\r" and m.end() == len(data):
                self._last_was_cr = True  # maybe the CR of a CR+LF whose LF is in the next chunk
            self._line_no += 1
            out.append((data[start:m.start()], self._line_no, offset))
            offset += m.end() - start
            start = m.end()
        self._pending = data[start:]
        self._pending_offset = offset
        return out

    def flush(self) -> list[tuple[bytes, int, int]]:
        """The unterminated last line (as a list of zero or one line)."""
        if not self._pending:
            return []
        self._line_no += 1
        line = (self._pending, self._line_no, self._pending_offset)
        self._pending_offset += len(self._pending)
        self._pending = b""
        return [line]


def read_lines(path) -> list[tuple[bytes, int, int]]:
    """All lines of the file at `path` as ``(line_bytes, line_no, byte_offset)``; OSError if unreadable."""
    with open(path, "rb") as f:
        data = f.read()
    buf = LineBuffer()
    return buf.feed(data) + buf.flush()
