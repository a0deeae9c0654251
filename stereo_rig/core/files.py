"""Output files written atomically: to a temporary name in the same folder, renamed when complete.

Killed at any moment, a writer leaves the final file complete or absent, never cut short. The temporary
name keeps the final extension (`.mesh.tmp-1234.ply` for `mesh.ply`), because some writers (Open3D, laspy,
rasterio) choose the format by it.
"""
from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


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
