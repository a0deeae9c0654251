"""Run `visnav` with a fault injected at the K-th write into files under a folder (tests/test_faults_*.py).

    python tests/fault_runner.py --root OUT [--at-write K --fault INT|KILL|ENOSPC] [--count-writes FILE] -- ARGS

Every file opened for writing through Python's `open` (io.open, pathlib, numpy, zipfile, csv, json: all
of the project's Python-level writers) under ROOT is wrapped; at its K-th `write` call, counted over all such
files, half of the data is written and then: INT sends SIGINT to this process (Ctrl-C), KILL sends SIGKILL
(a power cut), ENOSPC raises OSError(ENOSPC) as a full disk does. `--count-writes FILE` writes the number of
write calls the run made (a reference run, to choose K). Writers in C (OpenCV, Open3D) are not counted: the
tests kill at random times too.
"""
from __future__ import annotations

import argparse
import atexit
import builtins
import errno
import io
import os
import signal
import sys
from pathlib import Path

WRITE_MODES = set("wax+")


class _Counter:
    def __init__(self, at: int | None, fault: str | None):
        self.writes, self.at, self.fault = 0, at, fault

    def hit(self) -> bool:
        self.writes += 1
        return self.writes == self.at


class _FaultyFile:
    """A file object whose writes are counted; the chosen one is cut in half and followed by the fault."""

    def __init__(self, file, counter: _Counter):
        self._file, self._counter = file, counter

    def write(self, data):
        if not self._counter.hit():
            return self._file.write(data)
        self._file.write(data[: len(data) // 2])
        self._file.flush()
        if self._counter.fault == "ENOSPC":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        os.kill(os.getpid(), signal.SIGINT if self._counter.fault == "INT" else signal.SIGKILL)
        return len(data) // 2

    def writelines(self, lines):
        for line in lines:
            self.write(line)

    def __enter__(self):
        self._file.__enter__()
        return self

    def __exit__(self, *exc):
        return self._file.__exit__(*exc)

    def __iter__(self):
        return iter(self._file)

    def __getattr__(self, name):
        return getattr(self._file, name)


def _install(root: Path, counter: _Counter) -> None:
    real_open = io.open

    def faulty_open(file, mode="r", *args, **kwargs):
        opened = real_open(file, mode, *args, **kwargs)
        if isinstance(file, (str, os.PathLike)) and WRITE_MODES & set(mode):
            path = Path(os.fsdecode(os.fspath(file))).resolve()
            if path.is_relative_to(root):
                return _FaultyFile(opened, counter)
        return opened

    builtins.open = io.open = faulty_open


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, required=True)
    parser.add_argument("--at-write", type=int)
    parser.add_argument("--fault", choices=("INT", "KILL", "ENOSPC"))
    parser.add_argument("--count-writes", type=Path)
    parser.add_argument("args", nargs=argparse.REMAINDER)
    opts = parser.parse_args()
    counter = _Counter(opts.at_write, opts.fault)
    _install(opts.root.resolve(), counter)
    if opts.count_writes:
        atexit.register(lambda: opts.count_writes.write_text(str(counter.writes)))
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))       # this checkout's packages
    from visnav.cli import main as visnav
    return visnav([a for a in opts.args if a != "--"])


if __name__ == "__main__":
    sys.exit(main())
