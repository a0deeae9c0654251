"""Logging of the three packages: one call sets the level, stderr lines `visnav: message` and an optional
log file.

Every module logs through `logging.getLogger(__name__)`; results go to stdout or to files, never here.
"""
from __future__ import annotations

import logging
import sys
from pathlib import Path

PACKAGES = ("stereo_rig", "recon", "visnav")
_installed: list[logging.Handler] = []


class _Stderr(logging.StreamHandler):
    """A handler writing to the sys.stderr of the moment (so that a replaced stderr, in tests, is used)."""

    def __init__(self):
        super().__init__(sys.stderr)

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value):
        pass


class _Brief(logging.Formatter):
    """`visnav: message`, with `warning:` or `error:` before the message at those levels."""

    def format(self, record: logging.LogRecord) -> str:
        level = f"{record.levelname.lower()}: " if record.levelno >= logging.WARNING else ""
        return f"visnav: {level}{record.getMessage()}"


def level_for(verbosity: int) -> int:
    """The logging level of a verbosity: < 0 (-q) WARNING, 0 INFO, > 0 (-v) DEBUG."""
    return logging.WARNING if verbosity < 0 else logging.INFO if verbosity == 0 else logging.DEBUG


def configure_logging(verbosity: int, log_file: Path | None = None) -> None:
    """Send the packages' log records at the level of `verbosity` (`level_for`) to stderr and, with
    `log_file`, also to that file, timestamped (at least INFO there). Calling it again replaces the
    handlers of the previous call."""
    for handler in _installed:
        for name in PACKAGES:
            logging.getLogger(name).removeHandler(handler)
        handler.close()
    _installed.clear()
    level = level_for(verbosity)
    stderr = _Stderr()
    stderr.setFormatter(_Brief())
    stderr.setLevel(level)
    _installed.append(stderr)
    if log_file is not None:
        Path(log_file).parent.mkdir(parents=True, exist_ok=True)
        file = logging.FileHandler(log_file, encoding="utf-8")
        file.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        file.setLevel(min(level, logging.INFO))
        _installed.append(file)
    for name in PACKAGES:
        logger = logging.getLogger(name)
        logger.setLevel(min(h.level for h in _installed))
        for handler in _installed:
            logger.addHandler(handler)
