"""Output files written atomically, and output folders written by one writer at a time.

Killed at any moment, a writer leaves the final file complete or absent, never cut short: it writes to a
temporary name in the same folder, renamed when complete. The temporary name keeps the final extension
(`.mesh.tmp-1234.ply` for `mesh.ply`), because some writers (Open3D, laspy, rasterio) choose the format by it.
A folder being written holds an exclusive lock (`FolderLock`), so a second writer is refused, not mixed in.
"""
from __future__ import annotations

import fcntl
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from stereo_rig.core.errors import VisnavError

LOCK_NAME = ".lock"


class FolderBusyError(VisnavError, OSError):
    """A folder that another writer holds; the message names the holder's process id."""


class FolderLock:
    """An exclusive lock on `folder` (created if need be) for one writer: `folder/.lock` holds its process id;
    a second writer, in this process or another, gets FolderBusyError naming it. Released by `release` (or
    the `with` block's end), and by the system when the process ends, however it ends."""

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._file = open(self.folder / LOCK_NAME, "a+")
        try:
            fcntl.flock(self._file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._file.seek(0)
            holder = self._file.read().strip() or "?"
            self._file.close()
            raise FolderBusyError(f"{self.folder}: being written by another writer (pid {holder}); "
                                  "wait for it to finish or write elsewhere") from None
        self._file.truncate(0)
        self._file.write(str(os.getpid()))
        self._file.flush()

    def release(self) -> None:
        """Unlock; the lock file stays, emptied."""
        if not self._file.closed:
            self._file.truncate(0)
            fcntl.flock(self._file, fcntl.LOCK_UN)
            self._file.close()

    def __enter__(self) -> "FolderLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside `path` to write to; renamed to `path` when the block ends without an error,
    removed when it raises."""
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    temp = final.with_name(f".{final.stem}.tmp-{os.getpid()}{final.suffix}")
    try:
        yield temp
        if not temp.exists():
            raise OSError(f"{final}: the writer produced no file")
        os.replace(temp, final)
    finally:
        if temp.exists():
            temp.unlink()


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write `text` to `path` atomically; returns the path."""
    with atomic_path(path) as temp:
        with open(temp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
    return Path(path)
