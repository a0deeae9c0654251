"""The stereo part of a dive folder: `stereo/left/NNNNNN.png`, `stereo/right/NNNNNN.png`, `stereo/frames.csv`.

frames.csv has the header `index,t_left_s,t_right_s,exposure_s` (Unix seconds, exposure in seconds) and one
line per completed pair. A pair is written atomically: both images go to temporary names and are renamed, then
its line is appended and flushed, so a recorder killed at any moment leaves every listed pair readable, and a
new session continues the numbering after the last listed pair.
"""
from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stereo_rig.core.errors import VisnavError
from stereo_rig.core.files import FolderLock, write_text_atomic
from stereo_rig.dive.stream_stats import increasing

log = logging.getLogger(__name__)
FRAMES_HEADER = "index,t_left_s,t_right_s,exposure_s"


class PairsError(VisnavError):
    """A stereo folder that cannot be read: the message names the file and line."""


@dataclass(frozen=True)
class PairRecord:
    """One line of frames.csv: pair `index`, the two capture times (Unix s) and the exposure (s)."""

    index: int
    t_left_s: float
    t_right_s: float
    exposure_s: float


def image_name(index: int) -> str:
    """File name of pair `index` inside left/ and right/."""
    return f"{index:06d}.png"


def _parse_line(line: bytes, path: Path, number: int) -> PairRecord:
    """The record of one line of frames.csv; PairsError naming the file and line when it is not one."""
    try:
        fields = line.decode("ascii").strip().split(",")
    except UnicodeDecodeError:
        raise PairsError(f"{path}:{number}: not text (bytes that are not ASCII)") from None
    if len(fields) != 4:
        raise PairsError(f"{path}:{number}: expected 4 fields ({FRAMES_HEADER}), found {len(fields)}")
    try:
        record = PairRecord(int(fields[0]), float(fields[1]), float(fields[2]), float(fields[3]))
    except ValueError as exc:
        raise PairsError(f"{path}:{number}: {exc}") from None
    if record.index < 0 or not all(map(math.isfinite, (record.t_left_s, record.t_right_s, record.exposure_s))):
        raise PairsError(f"{path}:{number}: a negative index or a time that is not a finite number")
    return record


def read_frames(stereo_dir: str | os.PathLike) -> list[PairRecord]:
    """The pairs listed in `stereo_dir/frames.csv`, in file order. A last line cut mid-write is ignored; a damaged
    line (not four numbers) is skipped with a warning naming it, the pairs around it kept; so is a line whose index
    is out of order (a repeated pair, two writers: it would pair an image with itself), the order decided on the
    whole file (stream_stats.increasing: the longest run of increasing indices, the first of a repeated one)."""
    path = Path(stereo_dir) / "frames.csv"
    if not path.is_file():
        raise PairsError(f"{path}: no such file (a dive's stereo folder needs frames.csv)")
    data = path.read_bytes()
    lines = data.splitlines()
    if not lines or lines[0].strip() != FRAMES_HEADER.encode():
        raise PairsError(f"{path}:1: header must be '{FRAMES_HEADER}'")
    if not data.endswith((b"\n", b"\r")):
        lines = lines[:-1]  # the recorder was stopped while writing this line
    numbered = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        try:
            numbered.append((n, _parse_line(line, path, n)))
        except PairsError as exc:
            log.warning(f"{exc}: line skipped")
    records = []
    for (n, record), in_order in zip(numbered, increasing([r.index for _, r in numbered])):
        if in_order:
            records.append(record)
        else:
            log.warning(f"{path}:{n}: pair index {record.index} out of order with the lines around it (a duplicate, "
                        "or two writers): line skipped")
    return records


class PairReader:
    """Random access to the pairs of a stereo folder."""

    def __init__(self, stereo_dir: str | os.PathLike):
        self.folder = Path(stereo_dir)
        self.records = read_frames(self.folder)

    def __len__(self) -> int:
        return len(self.records)

    def load(self, i: int, flags: int = cv2.IMREAD_UNCHANGED) -> tuple[np.ndarray, np.ndarray]:
        """Images (left, right) of the i-th listed pair, as stored (or as `flags` asks)."""
        name = image_name(self.records[i].index)
        images = []
        for side in ("left", "right"):
            path = self.folder / side / name
            image = cv2.imread(str(path), flags)
            if image is None:
                raise PairsError(f"{path}: missing or unreadable image (pair {self.records[i].index})")
            images.append(image)
        return images[0], images[1]


class PairWriter:
    """Appends pairs to a stereo folder, continuing after the last complete pair already there; the folder is
    locked for this writer until `close` (or the `with` block's end): a second writer is refused."""

    def __init__(self, stereo_dir: str | os.PathLike):
        self.folder = Path(stereo_dir)
        self._lock = FolderLock(self.folder)
        for side in ("left", "right"):
            (self.folder / side).mkdir(parents=True, exist_ok=True)
        self._csv = self.folder / "frames.csv"
        if self._csv.is_file():
            records = read_frames(self.folder)
            self._repair_last_line()
        else:
            records = []
            write_text_atomic(self._csv, FRAMES_HEADER + "\n")
        self.next_index = records[-1].index + 1 if records else 0

    def _repair_last_line(self) -> None:
        """Drop a line cut mid-write by an earlier session, so appended lines start on their own line."""
        text = self._csv.read_text()
        if not text.endswith("\n"):
            write_text_atomic(self._csv, text[: text.rfind("\n") + 1])

    def write(self, left: np.ndarray, right: np.ndarray, t_left_s: float, t_right_s: float,
              exposure_s: float) -> int:
        """Write one pair atomically; returns its index. PairsError naming the file when a write fails (the disk
        full): the pair is then not listed, and frames.csv is left as it was."""
        index, name = self.next_index, image_name(self.next_index)
        for side, image in (("left", left), ("right", right)):
            final = self.folder / side / name
            temp = final.with_name(f".{name}.tmp.png")
            if not cv2.imwrite(str(temp), image):
                temp.unlink(missing_ok=True)
                raise PairsError(f"{final}: could not write the {side} image of pair {index} (disk full?)")
            os.replace(temp, final)
        self._append(f"{index},{t_left_s:.6f},{t_right_s:.6f},{exposure_s:.6g}\n")
        self.next_index += 1
        return index

    def _append(self, line: str) -> None:
        """Append `line` to frames.csv and sync it; a write that fails is cut off again."""
        with open(self._csv, "ab", buffering=0) as f:
            size, data = f.seek(0, os.SEEK_END), line.encode()
            try:
                while data:
                    data = data[f.write(data):]
                os.fsync(f.fileno())
            except OSError as exc:
                f.truncate(size)
                raise PairsError(f"{self._csv}: could not append the line of a pair ({exc.strerror or exc})") from exc

    def close(self) -> None:
        """Release the folder for other writers."""
        self._lock.release()

    def __enter__(self) -> "PairWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
