"""Magnetometer: the dive's ``nav/mag.csv``, ``t_s,mx,my,mz``, body FRD (after the [sensors.mag] mount),
any consistent unit (the heading uses the direction only): reader and writer. Bad rows are counted like every
CSV stream."""
from __future__ import annotations

import dataclasses

import numpy as np

from stereo_rig.dive.csv_table import read_csv_stream, write_csv
from stereo_rig.dive.stream_stats import StreamStats

COLUMNS = ("t_s", "mx", "my", "mz")


@dataclasses.dataclass(eq=False)
class MagSamples:
    """t_s (N,) Unix s, field (N,3) in the magnetometer frame, unit as recorded."""

    t_s: np.ndarray
    field: np.ndarray
    stats: StreamStats

    def __len__(self) -> int:
        return len(self.t_s)


def read_mag_csv(path) -> MagSamples:
    """A dive's ``nav/mag.csv``."""
    stream = read_csv_stream(path, (COLUMNS,))
    t, v = stream.arrays()
    return MagSamples(t, v, stream.stats)


def write_mag_csv(path, t_s: np.ndarray, field: np.ndarray, fmt: str = "%.4f") -> None:
    """``nav/mag.csv``: t_s (N,) Unix s and the field (N,3) in the magnetometer frame."""
    write_csv(path, ",".join(COLUMNS), t_s, field, fmt)
