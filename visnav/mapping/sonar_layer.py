"""The sonar layer of a dive's map: the Ping360 log mapped by synthetic scan formation (visnav.sonar) along the
dive's trajectory, and the rigid 2-D transform that puts that map into the fused model's world frame (the
sonar graph's optimised track fitted onto the map's refined one, visnav.mapping.layers.register_sonar)."""
from __future__ import annotations

from dataclasses import dataclass

from stereo_rig.dive.info import SONAR, Dive, Mount
from visnav.mapping.layers import Rigid2D, SonarGrid, register_sonar
from stereo_rig.core.trajectory import Trajectory


@dataclass(frozen=True)
class SonarLayer:
    """The sonar map in its own frame, the transform into the map's (T_map_sonar) and the lines mapped."""
    grid: SonarGrid
    T_map_sonar: Rigid2D
    lines: int


def sonar_layer(dive: Dive, trajectory: Trajectory, refined: Trajectory) -> SonarLayer | None:
    """The dive's sonar layer mapped along `trajectory` and registered onto `refined`; None without a log."""
    if not dive.has(SONAR):
        return None
    from visnav.sonar.map_dive import load_mapping_config, optimised_trajectory, read_lines, run_mapping

    cfg = load_mapping_config(None)
    result = run_mapping(read_lines(dive, trajectory, {}), trajectory, dive.info.sensors.get("sonar", Mount()), cfg)
    m = result.sonar_map(cfg.map_cell_m)
    grid = SonarGrid(m.mean, m.north0_m, m.east0_m, m.cell_m)
    return SonarLayer(grid, register_sonar(optimised_trajectory(result, trajectory), refined), result.lines)
