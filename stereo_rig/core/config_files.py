"""Where the default configuration files are: `configs/` at the repository root in a source checkout (where
commands and checks read and edit them), else the copy an installed wheel ships in this package
(`stereo_rig/core/configs/`, copied there by the build step of setup.py)."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

_CHECKOUT = Path(__file__).resolve().parents[2]


def configs_dir() -> Path:
    """The folder holding capture.toml, map.toml, nav.toml, ..., and scenarios/*.toml."""
    if (_CHECKOUT / "pyproject.toml").is_file() and (_CHECKOUT / "configs").is_dir():
        return _CHECKOUT / "configs"
    return Path(str(resources.files("stereo_rig.core").joinpath("configs")))
