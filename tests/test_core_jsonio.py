"""Strict JSON output: NaN and infinities become null, numpy scalars numbers, the file written atomically."""
import json
import math

import numpy as np
import pytest

from stereo_rig.core.jsonio import json_text, write_json


def _strict(text: str):
    def refuse(name):
        raise AssertionError(f"not strict JSON: {name}")
    return json.loads(text, parse_constant=refuse)


def test_nan_becomes_null_and_the_file_is_strict_json(tmp_path):
    doc = {"a": math.nan, "b": [1.0, -math.inf, np.float64("nan")], "c": {"d": np.int64(3), "e": np.float32(0.5)}}
    path = write_json(doc, tmp_path / "sub" / "doc.json")
    assert path == tmp_path / "sub" / "doc.json"
    assert _strict(path.read_text()) == {"a": None, "b": [1.0, None, None], "c": {"d": 3, "e": 0.5}}
    assert [p.name for p in path.parent.iterdir()] == ["doc.json"]     # no temporary file left


def test_a_value_json_cannot_hold_is_an_error_and_leaves_no_file(tmp_path):
    with pytest.raises(TypeError):
        write_json({"path": tmp_path}, tmp_path / "doc.json")
    assert list(tmp_path.iterdir()) == []


def test_text_keeps_the_callers_indent():
    assert json_text({"a": [1]}, indent=None) == '{"a": [1]}\n'
    assert json_text({"a": 1}, indent=1) == '{\n "a": 1\n}\n'
