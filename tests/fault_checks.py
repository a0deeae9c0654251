"""Helpers of the fault tests: run `visnav` in a subprocess with a fault (tests/fault_runner.py), and read every
output file with the reader its kind has, so that a file cut short is found whatever its format."""
from __future__ import annotations

import csv
import hashlib
import json
import os
import re
import signal
import subprocess
import sys
import time
import tomllib
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from recon.cloud import check_ply

ROOT = Path(__file__).resolve().parents[1]
RUNNER = Path(__file__).with_name("fault_runner.py")
TEMP = re.compile(r"\.tmp-\d+")              # stereo_rig.core.files' temporary names
LOGS = {".log"}                              # appended as they go: a log, not an output


@dataclass
class Run:
    """How a faulted run ended: its exit code (negative: the signal), stderr, seconds, and whether it was still
    running when the timed signal was sent (None: no timed signal)."""
    code: int
    stderr: str
    seconds: float
    hit: bool | None = None


def visnav(args: list[str], *, root: Path | None = None, fault: str | None = None, at_write: int | None = None,
           count_writes: Path | None = None, signal_after_s: float | None = None, sig=signal.SIGKILL,
           timeout_s: float = 120.0) -> Run:
    """`visnav ARGS` in a subprocess: through the fault runner when a write fault or a write count is asked
    (files under `root`), else `python -m visnav.cli`; `signal_after_s`: send `sig` after that long."""
    if fault or count_writes:
        cmd = [sys.executable, str(RUNNER), "--root", str(root)]
        cmd += ["--fault", fault, "--at-write", str(at_write)] if fault else []
        cmd += ["--count-writes", str(count_writes)] if count_writes else []
        cmd += ["--", *args]
    else:
        cmd = [sys.executable, "-m", "visnav.cli", *args]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    started = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    hit = None
    if signal_after_s is not None:
        try:
            proc.wait(signal_after_s)
            hit = False
        except subprocess.TimeoutExpired:
            hit = True
            proc.send_signal(sig)
    _, err = proc.communicate(timeout=timeout_s)
    return Run(proc.returncode, err, time.monotonic() - started, hit)


def outputs(folder: Path) -> dict[str, Path]:
    """{relative path: path} of the files a command left in `folder`: hidden files (locks, marks, temporaries)
    and logs left out."""
    found = {}
    for path in sorted(folder.rglob("*")) if folder.is_dir() else []:
        rel = path.relative_to(folder)
        if path.is_file() and not any(p.startswith(".") for p in rel.parts) and path.suffix not in LOGS:
            found[rel.as_posix()] = path
    return found


def debris(folder: Path) -> list[str]:
    """Temporary files of atomic writes left in `folder`."""
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if TEMP.search(p.name))


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _csv(path: Path) -> None:
    text = path.read_text()
    assert text.endswith("\n"), f"{path}: last line cut"
    rows = list(csv.reader(text.splitlines()))
    widths = {len(r) for r in rows[1:]}
    assert len(widths) <= 1 and (not widths or widths == {len(rows[0])}), f"{path}: rows of {widths} fields"


def _tum(path: Path) -> None:
    from stereo_rig.core.trajectory import read_tum
    _lines_whole(path)
    assert len(read_tum(path)) > 0


def _lines_whole(path: Path) -> None:
    assert path.read_bytes().endswith(b"\n"), f"{path}: last line cut"


def _jsonl(path: Path) -> None:
    _lines_whole(path)
    for line in path.read_text().splitlines():
        json.loads(line)


def _image(path: Path) -> None:
    assert cv2.imread(str(path), cv2.IMREAD_UNCHANGED) is not None, f"{path}: unreadable image"


def _yaml(path: Path) -> None:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened() and not fs.getNode("K1").empty(), f"{path}: unreadable calibration"


def _viewer_log(path: Path) -> None:
    from visnav.sonar.viewer_log import read_viewer_log
    _, records, issues = read_viewer_log(path)
    assert records and not issues, f"{path}: {len(issues)} damaged records"


def _html(path: Path) -> None:
    assert path.read_text().rstrip().endswith("</html>"), f"{path}: cut"


def _geotiff(path: Path) -> None:
    import rasterio
    with rasterio.open(path) as raster:
        raster.read()


def _npz(path: Path) -> None:
    with np.load(path, allow_pickle=False) as f:
        for key in f.files:
            f[key]


READERS = {
    ".json": lambda p: json.loads(p.read_text()), ".geojson": lambda p: json.loads(p.read_text()),
    ".jsonl": _jsonl, ".csv": _csv, ".tum": _tum, ".nmea": _lines_whole, ".txt": _lines_whole,
    ".npy": lambda p: np.load(p, allow_pickle=False), ".npz": _npz, ".ply": check_ply,
    ".png": _image, ".jpg": _image, ".yaml": _yaml, ".bin": _viewer_log,
    ".toml": lambda p: tomllib.loads(p.read_text()), ".gpx": lambda p: ElementTree.parse(p),
    ".html": _html, ".tif": _geotiff,
}


def _frames(path: Path) -> None:
    """A recorder's frames.csv: its own rule (a last line cut mid-write is not a pair); every listed pair loads."""
    from stereo_rig.dive.pairs import PairReader
    reader = PairReader(path.parent)
    for i in range(len(reader)):
        reader.load(i)


NAMED = {"frames.csv": _frames}


def check_readable(path: Path) -> None:
    """Read `path` with the reader of its kind; AssertionError (or the reader's error) when it is cut short."""
    reader = NAMED.get(path.name) or READERS.get(path.suffix)
    assert reader is not None, f"{path}: no reader for {path.suffix} files in the fault tests"
    reader(path)
