"""Settings of `visnav process` (configs/process.toml): what the pipeline chooses for its stages."""
from __future__ import annotations

from dataclasses import dataclass, field as dc_field
from pathlib import Path
from typing import Literal

from stereo_rig.core.config import count, field, load_section, non_negative, positive, read_toml
from stereo_rig.core.config_files import configs_dir

DEFAULT_CONFIG = configs_dir() / "process.toml"


@dataclass(frozen=True)
class SyncSettings:
    """The one-pixel rule of the synchronisation check (stereo_rig.sync.sync_acceptance); for a dive recorded as
    two videos, the largest offset searched and the rate at which pairs are extracted."""
    speed_m_s: float = field(1.0, non_negative)
    distance_m: float = field(2.0, positive)
    rotation_deg_s: float = field(5.0, non_negative)
    max_shift_px: float = field(1.0, positive)
    max_lag_s: float = field(2.0, positive)
    extract_rate_hz: float = field(2.0, positive)


@dataclass(frozen=True)
class StereoSettings:
    """The stereo stage: how many example pairs, by which method."""
    example_pairs: int = field(3, count)
    method: Literal["propagation", "sgbm", "quasidense"] = "propagation"


@dataclass(frozen=True)
class MapSettings:
    """The map stage's choices (the `visnav map` contract's options)."""
    method: Literal["propagation", "sgbm"] = "propagation"
    refine: Literal["icp", "colmap", "none"] = "icp"
    device: Literal["cpu", "cuda"] = "cpu"


@dataclass(frozen=True)
class ProcessSettings:
    """Every section of configs/process.toml."""
    sync: SyncSettings = dc_field(default_factory=SyncSettings)
    stereo: StereoSettings = dc_field(default_factory=StereoSettings)
    map: MapSettings = dc_field(default_factory=MapSettings)


def load_process_settings(path: str | Path | None = None) -> ProcessSettings:
    """Settings from `path` (default configs/process.toml)."""
    path = Path(path or DEFAULT_CONFIG)
    return load_section(ProcessSettings, read_toml(path), str(path))
