"""The default configuration files: configs/*.toml equal the code's defaults, so the two cannot drift, and the
wheel ships them where an installed package finds them."""
import dataclasses
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from recon.dense import StereoConfig, load_stereo_config
from stereo_rig.capture import CaptureConfig
from stereo_rig.core.config_files import configs_dir
from visnav.commands.capture import load_capture_config
from visnav.mapping.config import MapConfig, load_map_config
from visnav.nav.filter_config import FilterConfig, load_filter_config
from visnav.pipeline.settings import ProcessSettings, load_process_settings
from visnav.sonar.map_dive import load_mapping_config
from visnav.sonar.mapping import MappingConfig

ROOT = Path(__file__).resolve().parents[1]
DEFAULTS = {                               # file: (its typed loader, the dataclass defaults it must equal)
    "capture.toml": (load_capture_config, CaptureConfig()),
    "map.toml": (load_map_config, MapConfig()),
    "nav.toml": (load_filter_config, FilterConfig()),
    "process.toml": (load_process_settings, ProcessSettings()),
    "sonar.toml": (load_mapping_config, MappingConfig()),
    "stereo.toml": (load_stereo_config, StereoConfig()),
}
VARIANTS = {"nav_sim.toml"}                # the simulator's settings: the defaults but for the keys it sets


def _differences(got, expected, where=""):
    """Dotted names of the fields where two configuration dataclasses differ."""
    out = []
    for f in dataclasses.fields(expected):
        a, b = getattr(got, f.name), getattr(expected, f.name)
        if dataclasses.is_dataclass(b):
            out += _differences(a, b, f"{where}{f.name}.")
        elif a != b:
            out.append(f"{where}{f.name}: file {a!r}, code {b!r}")
    return out


def test_every_config_file_is_checked():
    assert configs_dir() == ROOT / "configs"                             # a checkout: the root's folder
    assert {p.name for p in configs_dir().glob("*.toml")} == set(DEFAULTS) | VARIANTS


@pytest.mark.parametrize("name", sorted(DEFAULTS))
def test_config_file_equals_the_code_defaults(name):
    load, defaults = DEFAULTS[name]
    assert load(ROOT / "configs" / name) == defaults, _differences(load(ROOT / "configs" / name), defaults)
    assert load(None) == defaults                                         # the default file is that file


def test_the_simulator_nav_settings_change_only_the_keys_they_set():
    path = ROOT / "configs" / "nav_sim.toml"
    doc = tomllib.loads(path.read_text())
    assert set(doc) == {"filter"}
    assert load_filter_config(path) == dataclasses.replace(FilterConfig(), **doc["filter"])


def test_the_wheel_ships_the_configs_and_the_installed_package_finds_them(tmp_path):
    source = tmp_path / "source"
    skip = shutil.ignore_patterns("__pycache__", "*.egg-info", "build")
    for name in ("stereo_rig", "recon", "visnav", "configs"):
        shutil.copytree(ROOT / name, source / name, ignore=skip)
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy(ROOT / name, source / name)
    subprocess.run([sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(tmp_path / "dist")], cwd=source, check=True, capture_output=True)
    wheel = next((tmp_path / "dist").glob("*.whl"))
    expected = sorted(p.relative_to(ROOT / "configs").as_posix() for p in (ROOT / "configs").rglob("*.toml"))
    assert "scenarios/demo.toml" in expected and "nav.toml" in expected
    with zipfile.ZipFile(wheel) as z:
        shipped = sorted(n.removeprefix("stereo_rig/core/configs/") for n in z.namelist()
                         if n.startswith("stereo_rig/core/configs/"))
        assert shipped == expected
        for name in expected:
            assert z.read(f"stereo_rig/core/configs/{name}") == (ROOT / "configs" / name).read_bytes(), name
        z.extractall(tmp_path / "installed")
    # the installed package, away from any checkout, finds its defaults through importlib.resources
    probe = ("from stereo_rig.core.config_files import configs_dir; from visnav.nav.filter_config import "
             "DEFAULT_PATH, load_filter_config; print(configs_dir()); print(DEFAULT_PATH); load_filter_config()")
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "installed")}
    out = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, check=True, capture_output=True,
                         text=True).stdout.split()
    assert out == [str(tmp_path / "installed" / "stereo_rig" / "core" / "configs"),
                   str(tmp_path / "installed" / "stereo_rig" / "core" / "configs" / "nav.toml")]
