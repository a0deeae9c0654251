"""A simulated dive's `truth/events.csv`: header ``t_s,event,detail``, one row per change, in time order
(t_s Unix seconds; events and details: docs/dive-format.md)."""
from __future__ import annotations

from pathlib import Path

from stereo_rig.core.files import atomic_path
from stereo_rig.core.errors import VisnavError

HEADER = "t_s,event,detail"


class EventsError(VisnavError):
    """An events file that cannot be read: the message names the file and line."""


def write_events(path, events: list[tuple[float, str, str]]) -> None:
    """truth/events.csv: t_s,event,detail, in time order."""
    with atomic_path(path) as temp, open(temp, "w", newline="\n") as f:
        f.write(HEADER + "\n")
        for t, event, detail in sorted(events):
            f.write(f"{t:.6f},{event},{detail}\n")


def read_events(path) -> list[tuple[float, str, str]]:
    """The (t_s, event, detail) rows of an events file, in file order."""
    path = Path(path)
    lines = path.read_text().splitlines()
    if not lines or lines[0].strip() != HEADER:
        raise EventsError(f"{path}:1: header must be '{HEADER}'")
    rows = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        t, sep, rest = line.partition(",")
        event, sep2, detail = rest.partition(",")
        try:
            if not (sep and sep2 and event):
                raise ValueError("expected t_s,event,detail")
            rows.append((float(t), event, detail))
        except ValueError as exc:
            raise EventsError(f"{path}:{number}: {exc}") from None
    return rows
