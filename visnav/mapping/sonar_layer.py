"""The sonar layer of a dive's map: the sonar stage's map (visnav.sonar.map_dive.write_sonar: map.npy,
map.json, trajectory.tum) and the rigid 2-D transform that puts it into the fused model's world frame (the
sonar graph's optimised track fitted onto the map's refined one, visnav.mapping.layers.register_sonar)."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from stereo_rig.core.trajectory import Trajectory, read_tum
from visnav.mapping.layers import Rigid2D, SonarGrid, register_sonar


@dataclass(frozen=True)
class SonarLayer:
    """The sonar map in its own frame, the transform into the map's (T_map_sonar) and the lines mapped."""
    grid: SonarGrid
    T_map_sonar: Rigid2D
    lines: int


def sonar_layer(folder: Path, refined: Trajectory) -> SonarLayer:
    """The sonar stage's map in `folder`, registered onto `refined`."""
    lines = json.loads((folder / "map.json").read_text()).get("scan_lines", 0)
    return SonarLayer(SonarGrid.read(folder), register_sonar(read_tum(folder / "trajectory.tum"), refined), lines)
