"""What the report reads: the output folder of a processed dive, its stage list and the truth when known."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from stereo_rig.core.errors import VisnavError
from stereo_rig.core.trajectory import Trajectory

STATUSES = ("done", "cached", "skipped", "failed")


class ReportError(VisnavError):
    """Input the report cannot use: the message names the file or the stage entry and key."""


@dataclass
class Run:
    """OUT (the layout of `visnav process`), its stages by name and the true trajectory (or None)."""
    out: Path
    stages: dict[str, dict]
    truth: Trajectory | None

    def path(self, relative: str) -> Path:
        return self.out / relative

    def absent(self, stage: str, relative: str) -> str | None:
        """None when OUT/relative exists, else why it does not: the stage's status and reason when the stage
        was skipped or failed, else 'skipped: STAGE/FILE is absent'."""
        if self.path(relative).exists():
            return None
        entry = self.stages.get(stage, {})
        if entry.get("status") in ("skipped", "failed"):
            return f"{entry['status']}: {entry.get('reason') or 'no reason given'}"
        return f"skipped: {relative} is absent"


def check_stages(stages: list[dict]) -> dict[str, dict]:
    """The manifest's stage list ({"name", "status" (done|cached|skipped|failed), "seconds", "reason",
    "warnings"}; other keys ignored) checked, by name, in the list's order."""
    by_name = {}
    for k, stage in enumerate(stages):
        where = f"stages[{k}]"
        if not isinstance(stage, dict):
            raise ReportError(f"{where}: a stage is a dict with name and status, not {type(stage).__name__}")
        for key in ("name", "status"):
            if not isinstance(stage.get(key), str):
                raise ReportError(f"{where}: key {key!r} must be a string (got {stage.get(key)!r})")
        where = f"{where} ({stage['name']})"
        if stage["status"] not in STATUSES:
            raise ReportError(f"{where}: status {stage['status']!r} is not one of {', '.join(STATUSES)}")
        seconds = stage.get("seconds")
        if seconds is not None and (not isinstance(seconds, (int, float)) or not math.isfinite(seconds) or seconds < 0):
            raise ReportError(f"{where}: key 'seconds' must be a number >= 0 or null (got {seconds!r})")
        if not isinstance(stage.get("warnings", []), list):
            raise ReportError(f"{where}: key 'warnings' must be a list")
        if stage["name"] in by_name:
            raise ReportError(f"{where}: the stage is listed twice")
        by_name[stage["name"]] = stage
    return by_name


def read_json(path: Path) -> dict:
    """A JSON object from `path`; a file that is not one raises ReportError naming it and the line."""
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ReportError(f"{path}:{exc.lineno}: not JSON ({exc.msg})") from None
    if not isinstance(doc, dict):
        raise ReportError(f"{path}: expected a JSON object, found {type(doc).__name__}")
    return doc


def require(doc: dict, path: Path, *keys: str) -> None:
    """Raise ReportError naming the file and the first of `keys` that `doc` lacks."""
    for key in keys:
        if key not in doc:
            raise ReportError(f"{path}: key {key!r} is missing")
