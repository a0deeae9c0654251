"""Output files written atomically, and output folders written by one writer at a time.

Killed at any moment, a writer leaves the final file complete or absent, never cut short: it writes to a
temporary name in the same folder, renamed when complete. The temporary name keeps the final extension
(`.mesh.tmp-1234.ply` for `mesh.ply`), because some writers (Open3D, laspy, rasterio) choose the format by it.
A write that fails (the disk full, a file-size limit) raises WriteError naming the final file, and leaves no
temporary file; the temporary file of a writer that was killed (SIGKILL, a power cut) is removed by the next
write of the same file, once its process is gone. A folder being written holds an exclusive lock
(`FolderLock`), so a second writer is refused, not mixed in.
"""
from __future__ import annotations

import fcntl
import glob
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from stereo_rig.core.errors import VisnavError

LOCK_NAME = ".lock"


class FolderBusyError(VisnavError, OSError):
    """A folder that another writer holds; the message names the holder's process id."""


class WriteError(VisnavError, OSError):
    """An output file that could not be written (no space left, a file-size limit, ...); the message names it."""


class FolderLock:
    """An exclusive lock on `folder` (created if need be) for one writer: `folder/.lock` holds its process id;
    a second writer, in this process or another, gets FolderBusyError naming it. Released by `release` (or
    the `with` block's end), and by the system when the process ends, however it ends."""

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._file = open(self.folder / LOCK_NAME, "a+b", buffering=0)      # unbuffered: nothing left to flush
        try:
            fcntl.flock(self._file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._file.seek(0)
            holder = self._file.read().decode(errors="replace").strip() or "?"
            self._file.close()
            raise FolderBusyError(f"{self.folder}: being written by another writer (pid {holder}); "
                                  "wait for it to finish or write elsewhere") from None
        try:
            self._file.truncate(0)
            self._file.write(str(os.getpid()).encode())
        except OSError as exc:
            self.release()
            raise WriteError(f"{self.folder / LOCK_NAME}: not written: {exc.strerror or exc}") from exc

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


def _temp_path(final: Path, pid: int) -> Path:
    return final.with_name(f"{_temp_prefix(final)}{pid}{final.suffix}")


def _temp_prefix(final: Path) -> str:
    return f".{final.stem}.tmp-"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:            # another user's process
        return True
    return True


def remove_stale_temps(final: Path) -> None:
    """Remove the temporary files of `final` left by writers that were killed (their process is gone)."""
    prefix, suffix = _temp_prefix(final), final.suffix
    for temp in final.parent.glob(glob.escape(prefix) + "*" + glob.escape(suffix)):
        pid = temp.name[len(prefix): len(temp.name) - len(suffix)]
        if pid.isdigit() and not _alive(int(pid)):
            temp.unlink(missing_ok=True)


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside `path` to write to; renamed to `path` when the block ends without an error,
    removed when it raises. An OSError of the block (no space left on the device) becomes WriteError naming
    `path`."""
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(final)
    temp = _temp_path(final, os.getpid())
    try:
        yield temp
        if not temp.exists():
            raise WriteError(f"{final}: the writer produced no file")
        os.replace(temp, final)
    except OSError as exc:
        if isinstance(exc, VisnavError):
            raise
        error = WriteError(f"{final}: not written: {exc.strerror or exc}")
        error.errno = exc.errno
        raise error from exc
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
