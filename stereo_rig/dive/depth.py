"""Depth: the dive's ``nav/depth.csv``, either ``t_s,depth_m`` or ``t_s,pressure_pa``: reader and writer.

Pressure to depth (hydrostatic, constant density):
    depth_m = (pressure_pa - surface_pressure_pa) / (water_density_kg_m3 * gravity_m_s2)
with defaults 101325 Pa at the surface, 1025 kg/m^3 (sea water; 1000 for fresh water, pools) and
9.80665 m/s^2. Depth is positive down (the NED z of the sensor). Absolute pressure in Pa is
expected: a value under 50 kPa is a unit mistake (hPa/mbar, kPa, bar) and a depth beyond 11 km
one too (Pa in the depth column); such rows are counted (``implausible_pressure``,
``implausible_depth``) and dropped with their positions.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from stereo_rig.dive.csv_table import read_csv_stream, write_csv
from stereo_rig.dive.stream_stats import StreamStats

DEPTH_COLUMNS = ("t_s", "depth_m")
PRESSURE_COLUMNS = ("t_s", "pressure_pa")
SURFACE_PRESSURE_PA = 101325.0
SEA_WATER_KG_M3 = 1025.0
FRESH_WATER_KG_M3 = 1000.0
GRAVITY_M_S2 = 9.80665
MIN_PRESSURE_PA = 50e3
MIN_DEPTH_M, MAX_DEPTH_M = -10.0, 11000.0


@dataclasses.dataclass(eq=False)
class DepthSamples:
    """t_s (N,), depth_m (N,) positive down; pressure_pa (N,) when the file held pressure, else None."""

    t_s: np.ndarray
    depth_m: np.ndarray
    pressure_pa: np.ndarray | None
    stats: StreamStats

    def __len__(self) -> int:
        return len(self.t_s)


def pressure_to_depth_m(pressure_pa, water_density_kg_m3: float = SEA_WATER_KG_M3,
                        surface_pressure_pa: float = SURFACE_PRESSURE_PA, gravity_m_s2: float = GRAVITY_M_S2):
    """Depth (m, positive down) of an absolute pressure (Pa), hydrostatic with constant density."""
    return (np.asarray(pressure_pa, dtype=float) - surface_pressure_pa) / (water_density_kg_m3 * gravity_m_s2)


def depth_row_check(v: list[float], header: tuple[str, ...]):
    """Plausibility of one row's value: absolute pressure in Pa, or depth in m, as the header says."""
    if header == PRESSURE_COLUMNS:
        if v[0] < MIN_PRESSURE_PA:
            return "implausible_pressure", f"{v[0]:.6g} Pa < {MIN_PRESSURE_PA:.0f} (hPa, kPa or bar instead of Pa?)"
    elif not MIN_DEPTH_M <= v[0] <= MAX_DEPTH_M:
        return "implausible_depth", f"{v[0]:.6g} m outside [{MIN_DEPTH_M}, {MAX_DEPTH_M}] (pressure in Pa?)"
    return None


def read_depth_csv(path, water_density_kg_m3: float = SEA_WATER_KG_M3,
                   surface_pressure_pa: float = SURFACE_PRESSURE_PA,
                   gravity_m_s2: float = GRAVITY_M_S2) -> DepthSamples:
    """A dive's ``nav/depth.csv``; pressure converted to depth with the constants given."""
    stream = read_csv_stream(path, (DEPTH_COLUMNS, PRESSURE_COLUMNS), depth_row_check)
    t, v = stream.arrays()
    if stream.header == PRESSURE_COLUMNS:
        p = v[:, 0]
        return DepthSamples(t, pressure_to_depth_m(p, water_density_kg_m3, surface_pressure_pa, gravity_m_s2), p,
                            stream.stats)
    return DepthSamples(t, v[:, 0], None, stream.stats)


def write_depth_csv(path, t_s: np.ndarray, values: np.ndarray, column: str = "depth_m", fmt: str = "%.4f") -> None:
    """``nav/depth.csv``: t_s (N,) Unix s and `values` (N,), depth in m (`column` ``depth_m``) or absolute
    pressure in Pa (``pressure_pa``)."""
    if column not in (DEPTH_COLUMNS[1], PRESSURE_COLUMNS[1]):
        raise ValueError(f"depth column {column!r}: expected {DEPTH_COLUMNS[1]!r} or {PRESSURE_COLUMNS[1]!r}")
    write_csv(path, f"t_s,{column}", t_s, values, fmt)
