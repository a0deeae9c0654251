"""JSON documents written by the commands: strict JSON (NaN and infinities as null), numpy scalars as numbers."""
from __future__ import annotations

import json
import math
from pathlib import Path


def json_safe(x):
    """`x` with NaN and infinite floats as None, so that the document is strict JSON."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if hasattr(x, "item") and not isinstance(x, (str, bytes)):  # numpy scalar
        x = x.item()
    return None if isinstance(x, float) and not math.isfinite(x) else x


def write_json(doc: dict, path: str | Path) -> None:
    """Write `doc` as strict JSON to `path`, creating its folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(json_safe(doc), indent=2) + "\n")
