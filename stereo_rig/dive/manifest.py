"""The completion rule of dive folders that a program writes in one go (`visnav sim`, `visnav import`).

Such a writer marks the folder `.partial` (naming itself) before its first file, writes every stream, then the
manifest `manifest.json` (what was written, from what, with counts) and only then removes the mark. A folder
still marked is an interrupted write: `Dive` refuses it, and the writer may replace it. Recorder folders
(`visnav capture`) follow their own rule instead (frames.csv lists completed pairs) and carry no mark.
"""
from __future__ import annotations

import os
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from stereo_rig.core.errors import VisnavError
from stereo_rig.core.files import LOCK_NAME, write_text_atomic
from stereo_rig.core.jsonio import write_json

PARTIAL = ".partial"
MANIFEST = "manifest.json"


class IncompleteDiveError(VisnavError):
    """A dive folder whose writer was interrupted (it still holds the `.partial` mark)."""


def partial_writer(folder: str | os.PathLike) -> str | None:
    """Who was writing `folder` when it was left incomplete, or None when it is not marked."""
    mark = Path(folder) / PARTIAL
    return mark.read_text().strip() or "an unknown writer" if mark.exists() else None


def check_complete(folder: str | os.PathLike) -> None:
    """IncompleteDiveError when `folder` is marked as being written."""
    writer = partial_writer(folder)
    if writer is not None:
        raise IncompleteDiveError(f"{folder}: an incomplete dive ({writer} stopped before writing its manifest, "
                                  f"{PARTIAL} is still there): write it again")


def clear_interrupted(folder: str | os.PathLike) -> str | None:
    """Empty `folder` when it holds an interrupted write (its `.partial` mark), keeping a writer's lock, so that
    writing it again starts clean (appending writers, the pairs', would otherwise go on after the old files);
    who was writing it, or None when it is not marked."""
    writer = partial_writer(folder)
    if writer is not None:
        for path in Path(folder).iterdir():
            if path.name != LOCK_NAME:
                shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()
    return writer


@contextmanager
def writing_dive(folder: str | os.PathLike, writer: str) -> Iterator[Path]:
    """Mark `folder` as being written by `writer` for the block; the block writes the manifest last
    (`write_manifest`); the mark goes when the block ends without an error."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_text_atomic(folder / PARTIAL, f"{writer} (process {os.getpid()})\n")
    yield folder
    if not (folder / MANIFEST).exists():
        raise VisnavError(f"{folder}: {writer} wrote no {MANIFEST}: the dive stays marked incomplete")
    (folder / PARTIAL).unlink()


def write_manifest(folder: str | os.PathLike, writer: str, doc: dict) -> Path:
    """`folder/manifest.json`: {"writer": writer, **doc}, atomically."""
    return write_json({"writer": writer, **doc}, Path(folder) / MANIFEST)
