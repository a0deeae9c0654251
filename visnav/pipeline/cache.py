"""What a stage's results depend on, as checksums, and the stamp that marks a stage's folder complete.

A stage's key is the SHA-256 of its name, the package version, its settings and the checksums of every
input: the dive files it reads and the products of the earlier stages it uses. Its folder is complete when
OUT/STAGE/.stage.json, written last, holds that key and the checksums of every file the stage wrote; a
stage killed half way leaves no stamp (or an old one whose files no longer match) and runs again.
"""
from __future__ import annotations

import hashlib
import json
import shutil
from importlib import metadata
from pathlib import Path

from stereo_rig.core.jsonio import write_json

STAMP = ".stage.json"
MEDIA_SUFFIXES = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm", ".mp4", ".avi", ".mkv", ".mov"}
CHUNK = 1 << 20


def file_checksum(path: Path) -> str:
    """'sha256:HEX' of the file's bytes."""
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(CHUNK), b""):
            h.update(block)
    return "sha256:" + h.hexdigest()


def media_checksum(paths: list[Path]) -> str:
    """One checksum for a folder's images or videos, from their names, sizes and modification times (a long
    dive holds hundreds of thousands of images, or videos of gigabytes; frames.csv, hashed in full, lists them)."""
    h = hashlib.sha256()
    for p in paths:
        st = p.stat()
        h.update(f"{p.name}:{st.st_size}:{st.st_mtime_ns}\n".encode())
    return f"stat-sha256:{h.hexdigest()}:{len(paths)} files"


def tree_checksums(root: Path, names: tuple[str, ...]) -> dict[str, str]:
    """{relative path: checksum} of the files `names` (files or folders, absent ones left out) under `root`:
    a file's bytes, or for the images and videos of one folder one entry 'FOLDER/*' (`media_checksum`)."""
    sums, images = {}, {}
    for name in names:
        path = root / name
        files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path] if path.is_file() else []
        for f in files:
            rel = f.relative_to(root).as_posix()
            if any(part.startswith(".") for part in rel.split("/")):
                continue
            if f.suffix.lower() in MEDIA_SUFFIXES:
                images.setdefault(f.parent.relative_to(root).as_posix() + "/*", []).append(f)
            else:
                sums[rel] = file_checksum(f)
    return sums | {folder: media_checksum(paths) for folder, paths in images.items()}


def package_version() -> str:
    """The installed version of underwater-visnav."""
    try:
        return metadata.version("underwater-visnav")
    except metadata.PackageNotFoundError:
        return "unknown"


def stage_key(name: str, settings: dict, inputs: dict[str, str]) -> str:
    """The SHA-256 of everything a stage's result depends on."""
    doc = {"stage": name, "version": package_version(), "settings": settings, "inputs": inputs}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def output_checksums(folder: Path) -> dict[str, str]:
    """{path relative to the folder: checksum} of every file a stage wrote (its stamp excluded)."""
    return {p.relative_to(folder).as_posix(): file_checksum(p)
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != STAMP}


def read_stamp(folder: Path, key: str) -> dict | None:
    """The stamp of `folder` when it holds `key` and every file it lists is there, unchanged; else None."""
    try:
        stamp = json.loads((folder / STAMP).read_text())
    except (OSError, ValueError):
        return None
    if stamp.get("key") != key or output_checksums(folder) != stamp.get("files"):
        return None
    return stamp


def write_stamp(folder: Path, key: str, record: dict) -> dict:
    """Mark `folder` complete for `key`: the stage's record with the checksums of its files; returns the stamp."""
    stamp = {"key": key, **record, "files": output_checksums(folder)}
    write_json(stamp, folder / STAMP, indent=1)
    return stamp


def clear(folder: Path) -> None:
    """Empty a stage's folder before it runs again."""
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
