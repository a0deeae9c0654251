"""Nothing read from a file or the network is unpickled or evaluated, and the live tools listen on loopback
unless told otherwise."""
from __future__ import annotations

import ast
import json
import re
import socket
from pathlib import Path

import numpy as np
import pytest

from stereo_rig.core.arrays import ArrayFileError, load_array, load_arrays
from stereo_rig.calibration import CalibrationError, load_calibration
from visnav.mapping.layers import SonarGrid
from visnav.nav.live import LiveOptions, _host_port, _links

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("stereo_rig", "recon", "visnav", "benchmarks", "scripts", "blueos")
# calls that run what a file holds: (module or object name, attribute), or a builtin's name
UNSAFE = {("pickle", "load"), ("pickle", "loads"), ("yaml", "load"), ("yaml", "unsafe_load"), ("torch", "load"),
          ("marshal", "loads"), ("dill", "load"), ("joblib", "load"), ("shelve", "open"), ("np", "load"),
          ("numpy", "load"), "eval", "exec"}
SAFE_NP_LOAD = ROOT / "stereo_rig" / "core" / "arrays.py"       # the one np.load, with allow_pickle=False


class _Marker:
    """Unpickling this writes a file: the proof that a loader ran a pickle."""

    def __init__(self, path: Path):
        self.path = path

    def __reduce__(self):
        return (Path.write_text, (self.path, "unpickled"))


def _pickled_array(path: Path, marker: Path) -> Path:
    np.save(path, np.array([_Marker(marker)], dtype=object), allow_pickle=True)
    return path


def test_no_unsafe_loader_is_called_in_the_code():
    found = []
    for package in PACKAGES:
        for source in sorted((ROOT / package).rglob("*.py")):
            tree = ast.parse(source.read_text(), str(source))
            safe_loaders = {c.name for c in ast.walk(tree) if isinstance(c, ast.ClassDef)
                            and any(_name(b).endswith("SafeLoader") for b in c.bases)}
            for node in ast.walk(tree):
                if not isinstance(node, ast.Call):
                    continue
                f = node.func
                name = f.id if isinstance(f, ast.Name) else \
                    (f.value.id, f.attr) if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) else None
                allowed = (source == SAFE_NP_LOAD and name == ("np", "load") and _keyword(node, "allow_pickle") is False)
                loader = _keyword(node, "Loader")
                allowed |= name == ("yaml", "load") and isinstance(loader, str) and \
                    (loader.endswith("SafeLoader") or loader in safe_loaders)
                if name in UNSAFE and not allowed:
                    found.append(f"{source.relative_to(ROOT)}:{node.lineno}: {name}")
    assert not found, found


def _name(node) -> str:
    """`a.b.C` or `C` of a Name or Attribute node, else ''."""
    return node.id if isinstance(node, ast.Name) else f"{_name(node.value)}.{node.attr}" \
        if isinstance(node, ast.Attribute) else ""


def _keyword(call: ast.Call, arg: str):
    """A call's keyword argument `arg`: its constant, or the name it gives; None when absent."""
    for k in call.keywords:
        if k.arg == arg:
            return k.value.value if isinstance(k.value, ast.Constant) else _name(k.value)
    return None


def test_a_pickled_npy_is_refused_naming_the_file_and_never_unpickled(tmp_path):
    marker = tmp_path / "ran"
    path = _pickled_array(tmp_path / "map.npy", marker)
    with pytest.raises(ArrayFileError, match=re.escape(str(path))):
        load_array(path)
    np.savez(tmp_path / "seabed.npz", z_down_m=np.array([_Marker(marker)], dtype=object))
    with pytest.raises(ArrayFileError, match="seabed.npz"):
        load_arrays(tmp_path / "seabed.npz")
    assert not marker.exists()


def test_readers_of_outside_arrays_refuse_pickles(tmp_path):
    """A sonar map folder and a StereoPi calibration folder whose .npy hold a pickle."""
    marker = tmp_path / "ran"
    maps = tmp_path / "sonar"
    maps.mkdir()
    _pickled_array(maps / "map.npy", marker)
    (maps / "map.json").write_text(json.dumps({"origin_north_m": 0, "origin_east_m": 0, "metres_per_pixel": 0.1}))
    with pytest.raises(ArrayFileError, match="map.npy"):
        SonarGrid.read(maps)
    calib = tmp_path / "calib_reference"
    calib.mkdir()
    for name in ("cam_mats_left", "dist_coefs_left", "cam_mats_right", "dist_coefs_right", "rot_mat", "trans_vec"):
        _pickled_array(calib / f"{name}.npy", marker)
    with pytest.raises(CalibrationError, match="calib_reference"):
        load_calibration(calib, (640, 480))
    assert not marker.exists()


def test_a_listening_address_given_as_a_port_is_loopback():
    assert _host_port("14660", "--imu-udp", listen=True) == ("127.0.0.1", 14660)
    assert _host_port("0.0.0.0:14660", "--imu-udp", listen=True) == ("0.0.0.0", 14660)
    with pytest.raises(ValueError, match="--dvl-tcp: expected HOST:PORT"):
        _host_port("16171", "--dvl-tcp")                     # a client: the device's address is needed


def test_the_imu_udp_link_binds_loopback(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    (name, opener, _), = _links(LiveOptions(tmp_path / "t.tum", imu_udp=str(port)))
    link = opener()
    try:
        assert name == "imu" and link.address == ("127.0.0.1", port)
    finally:
        link.close()


def test_shipped_defaults_and_examples_listen_on_loopback():
    """The BlueOS extension's arguments, the docs' and the help's examples: udpin on 127.0.0.1 (0.0.0.0 only where
    the docs say how to listen on every interface)."""
    dockerfile = (ROOT / "blueos" / "Dockerfile").read_text()
    args = re.search(r'ENV VISNAV_LIVE_ARGS="([^"]*)"', dockerfile).group(1)
    assert "--mavlink udpin:127.0.0.1:" in args
    from visnav.cli import build_parser
    help_text = build_parser("nav")._subparsers._group_actions[0].choices["nav"].format_help()
    for text in (dockerfile, (ROOT / "blueos" / "README.md").read_text(), help_text, (ROOT / "README.md").read_text()):
        assert "udpin:0.0.0.0" not in text.replace("udpin:0.0.0.0:PORT", "")
