"""JSON documents written by the commands: strict JSON (NaN and infinities as null), numpy scalars as
numbers, files written atomically."""
from __future__ import annotations

import json
import math
from pathlib import Path

from stereo_rig.core.files import write_text_atomic


def json_safe(x):
    """`x` with NaN and infinite floats as None, so that the document is strict JSON."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if hasattr(x, "item") and not isinstance(x, (str, bytes)):  # numpy scalar
        x = x.item()
    return None if isinstance(x, float) and not math.isfinite(x) else x


def json_text(doc, indent: int | None = 2) -> str:
    """`doc` as strict JSON text ending in a newline; a value JSON cannot hold is an error, never NaN."""
    return json.dumps(json_safe(doc), indent=indent, allow_nan=False) + "\n"


def write_json(doc, path: str | Path, indent: int | None = 2) -> Path:
    """Write `doc` as strict JSON to `path` atomically, creating its folder; returns the path."""
    return write_text_atomic(path, json_text(doc, indent))
