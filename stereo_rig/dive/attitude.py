"""Attitude: the dive's ``nav/attitude.csv``, ``t_s,roll_deg,pitch_deg,yaw_deg``: reader and writer.

The attitude an autopilot estimated for the body frame FRD in the local NED world (ArduSub's ATT or
ATTITUDE), as Z-Y-X Euler angles in degrees: R_world_body = Rz(yaw) Ry(pitch) Rx(roll), yaw from north towards
east. It is an estimate, not a sensor: navigation may use it where the IMU is too slow for strapdown. Bad rows
are counted like every CSV stream.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from stereo_rig.dive.csv_table import read_csv_stream, write_csv
from stereo_rig.dive.stream_stats import StreamStats

COLUMNS = ("t_s", "roll_deg", "pitch_deg", "yaw_deg")


def attitude_row_check(v: list[float], header: tuple[str, ...] = COLUMNS):
    """Roll within +-180, pitch within +-90, yaw within -360..360 degrees (radians or garbage otherwise)."""
    roll, pitch, yaw = v
    if abs(roll) > 180.0 or abs(pitch) > 90.0 or abs(yaw) > 360.0:
        return "implausible_attitude", f"roll {roll:.4g}, pitch {pitch:.4g}, yaw {yaw:.4g} deg out of range"
    return None


@dataclasses.dataclass(eq=False)
class AttitudeSamples:
    """t_s (N,) Unix s and rpy_deg (N, 3): roll, pitch, yaw of the body in NED, degrees."""

    t_s: np.ndarray
    rpy_deg: np.ndarray
    stats: StreamStats

    def __len__(self) -> int:
        return len(self.t_s)


def read_attitude_csv(path) -> AttitudeSamples:
    """A dive's ``nav/attitude.csv``."""
    stream = read_csv_stream(path, (COLUMNS,), attitude_row_check)
    t, v = stream.arrays()
    return AttitudeSamples(t, v, stream.stats)


def write_attitude_csv(path, t_s: np.ndarray, rpy_deg: np.ndarray, fmt: str = "%.4f") -> None:
    """``nav/attitude.csv``: t_s (N,) Unix s, rpy_deg (N, 3) roll, pitch, yaw in degrees."""
    write_csv(path, ",".join(COLUMNS), t_s, rpy_deg, fmt)
