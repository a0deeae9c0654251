"""OpenCV FileStorage files (YAML, JSON, XML), read without OpenCV: their top-level keys as Python values.

OpenCV 5's own FileStorage parser is not memory-safe on damaged files: fuzzing a calibration.yaml or .json
corrupted its heap ("free(): invalid next size") and aborted the process, which no `except` can catch. So outside
files are parsed here with Python's parsers (PyYAML's pure-Python SafeLoader, json, xml.etree); writing stays
with cv2.FileStorage.

Values: numbers, strings, lists (sequences) and dicts (maps); a matrix (``opencv-matrix``: rows, cols, dt, data,
or ``opencv-nd-matrix``: sizes, dt, data) becomes a float64 array of its shape (channels last).
"""
from __future__ import annotations

import json
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np
import yaml

from stereo_rig.core.errors import VisnavError, decoding

MAX_ELEMENTS = 1 << 20          # a matrix claiming more is not a calibration


class FileStorageError(VisnavError):
    """A file that is not a readable OpenCV FileStorage file; the message names it."""


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader (pure Python) knowing OpenCV's matrix tags."""


def _tagged(loader, node):
    return {**loader.construct_mapping(node, deep=True), "type_id": node.tag.rsplit(":", 1)[-1]}


for _tag in ("opencv-matrix", "opencv-nd-matrix"):
    _Loader.add_constructor(f"tag:yaml.org,2002:{_tag}", _tagged)


def read_filestorage(path: str | Path) -> dict:
    """The top-level keys of the FileStorage file at `path` (.yaml/.yml, .json or .xml) with their values;
    FileStorageError naming the file and key when it is not one, OSError when it cannot be read."""
    path = Path(path)
    data = path.read_bytes()
    with decoding(FileStorageError, path, "OpenCV FileStorage file"):
        if path.suffix.lower() == ".xml":
            doc = _xml(ElementTree.fromstring(data))
        elif path.suffix.lower() == ".json":
            doc = json.loads(data)
        else:
            text = data.decode("utf-8")
            if text.startswith("%YAML"):             # OpenCV's "%YAML:1.0" is not a directive PyYAML knows
                text = text.split("\n", 1)[1] if "\n" in text else ""
            doc = yaml.load(text, Loader=_Loader)    # noqa: S506 - a SafeLoader with two matrix tags
    if not isinstance(doc, dict):
        raise FileStorageError(f"{path}: not an OpenCV FileStorage file (its top level is not a map of keys)")
    return {str(k): _value(v, path, str(k)) for k, v in doc.items()}


def _value(v, path: Path, key: str):
    """A parsed node as a Python value, matrices as arrays."""
    if isinstance(v, dict) and v.get("type_id") in ("opencv-matrix", "opencv-nd-matrix"):
        return _matrix(v, path, key)
    if isinstance(v, dict):
        return {str(k): _value(x, path, f"{key}.{k}") for k, x in v.items()}
    if isinstance(v, list):
        return [_value(x, path, f"{key}[{i}]") for i, x in enumerate(v)]
    return v


def _matrix(node: dict, path: Path, key: str) -> np.ndarray:
    """The array of a matrix node: its data, a flat list of numbers, in the shape it claims."""
    if node["type_id"] == "opencv-matrix":
        shape = [node.get("rows"), node.get("cols")]
    else:
        shape = node.get("sizes")
        shape = list(shape) if isinstance(shape, list) else [shape]
    channels = str(node.get("dt", "d")).rstrip("ucwsifdhr") or "1"
    shape += [int(channels)] if channels.isdigit() and int(channels) > 1 else []
    data = node.get("data")
    data = data if isinstance(data, list) else [data]
    if not all(isinstance(n, int) and not isinstance(n, bool) and 0 <= n <= MAX_ELEMENTS for n in shape) \
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in data) \
            or int(np.prod(shape)) != len(data):
        raise FileStorageError(f"{path}: key {key} is not a matrix: shape {shape}, {len(data)} numbers of data")
    return np.array(data, np.float64).reshape(shape)


def _xml(element) -> dict:
    """The keys of an <opencv_storage> element."""
    if element.tag != "opencv_storage":
        raise FileStorageError(f"root element <{element.tag}> is not <opencv_storage>")
    return {child.tag: _xml_node(child) for child in element}


def _xml_node(element):
    """An XML node: a matrix (type_id attribute), a map or a sequence (children named _), or its text's
    numbers or string."""
    type_id = element.get("type_id")
    children = list(element)
    if children and all(c.tag == "_" for c in children):
        return [_xml_node(c) for c in children]
    if children:
        node = {c.tag: _xml_node(c) for c in children}
        return {**node, "type_id": type_id} if type_id else node
    words = (element.text or "").split()
    values = [_xml_word(w) for w in words]
    if len(values) == 1:
        return values[0]
    return values if all(not isinstance(v, str) for v in values) else (element.text or "").strip().strip('"')


def _xml_word(word: str):
    for kind in (int, float):
        try:
            return kind(word)
        except ValueError:
            pass
    return word.strip('"')
