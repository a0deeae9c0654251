"""IMU samples: the dive's ``nav/imu.csv`` (``t_s,ax,ay,az,gx,gy,gz``), its writer, and live CSV lines.

Units and frame: specific force in m/s^2 and angular rate in rad/s, in the IMU frame, which
``[sensors.imu]`` of dive.toml maps to body FRD (identity: the IMU frame is body FRD, x forward,
y right, z down; level and at rest az is about -9.81).

Unit mistakes are caught by magnitude, per sample: an angular rate above `max_rate_rad_s`
(default 10 rad/s, 573 deg/s, beyond any ROV or small AUV) is a rate in deg/s, and a specific
force above `max_accel_m_s2` (default 160 m/s^2, 16 g) is not m/s^2; such samples are dropped and
counted (``implausible_rate``, ``implausible_accel``) with their line and byte offset. A whole
file in deg/s whose rates all stay under 10 deg/s cannot be told from a slow rad/s file by
magnitude; `ImuSamples.stats` notes a file whose specific force is about 1 (g instead of m/s^2).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from stereo_rig.dive.csv_table import CsvStream, read_csv_stream, write_csv
from stereo_rig.dive.stream_stats import StreamStats

COLUMNS = ("t_s", "ax", "ay", "az", "gx", "gy", "gz")
MAX_RATE_RAD_S = 10.0
MAX_ACCEL_M_S2 = 160.0
STRAPDOWN_MIN_RATE_HZ = 20.0   # an IMU sampled slower misses the motion between samples: not integrated


@dataclasses.dataclass(eq=False)
class ImuSamples:
    """t_s (N,) Unix s, accel_m_s2 (N,3) specific force, gyro_rad_s (N,3), IMU frame; what was skipped."""

    t_s: np.ndarray
    accel_m_s2: np.ndarray
    gyro_rad_s: np.ndarray
    stats: StreamStats

    def __len__(self) -> int:
        return len(self.t_s)


def imu_check(max_rate_rad_s: float = MAX_RATE_RAD_S, max_accel_m_s2: float = MAX_ACCEL_M_S2):
    """The per-sample plausibility check of (ax, ay, az, gx, gy, gz)."""

    def check(v: list[float], header: tuple[str, ...] = COLUMNS):
        rate = math.sqrt(v[3] * v[3] + v[4] * v[4] + v[5] * v[5])
        if rate > max_rate_rad_s:
            return "implausible_rate", f"|gyro|={rate:.4g} > {max_rate_rad_s} rad/s (deg/s instead of rad/s?)"
        accel = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        if accel > max_accel_m_s2:
            return "implausible_accel", f"|accel|={accel:.4g} > {max_accel_m_s2} m/s^2 (wrong unit?)"
        return None

    return check


def imu_stream(source: str = "imu", max_rate_rad_s: float = MAX_RATE_RAD_S,
               max_accel_m_s2: float = MAX_ACCEL_M_S2, live: bool = False) -> CsvStream:
    """A parser of IMU CSV lines; `live`: no header line (UDP or serial streams of the same rows), no rows kept."""
    return CsvStream(source, (COLUMNS,), imu_check(max_rate_rad_s, max_accel_m_s2), COLUMNS if live else None,
                     keep=not live)


def samples_from_stream(stream: CsvStream) -> ImuSamples:
    """The ImuSamples kept by a parsed IMU stream, with a note when the accelerometer looks like g."""
    t, v = stream.arrays()
    samples = ImuSamples(t, v[:, 0:3], v[:, 3:6], stream.stats)
    if len(t):
        g = float(np.median(np.linalg.norm(samples.accel_m_s2, axis=1)))
        if 0.5 < g < 2.0:
            stream.stats.notes.append(f"median |accel| is {g:.3g}: specific force in g, not m/s^2?")
    return samples


def read_imu_csv(path, max_rate_rad_s: float = MAX_RATE_RAD_S, max_accel_m_s2: float = MAX_ACCEL_M_S2) -> ImuSamples:
    """A dive's ``nav/imu.csv``. DeviceDataError for a missing or wrong header, OSError if unreadable."""
    return samples_from_stream(read_csv_stream(path, (COLUMNS,), imu_check(max_rate_rad_s, max_accel_m_s2)))


def write_imu_csv(path, t_s: np.ndarray, accel_m_s2: np.ndarray, gyro_rad_s: np.ndarray, fmt: str = "%.7f") -> None:
    """``nav/imu.csv``: t_s (N,) Unix s, specific force (N,3) m/s^2 and rate (N,3) rad/s, IMU frame."""
    write_csv(path, ",".join(COLUMNS), t_s, np.hstack([accel_m_s2, gyro_rad_s]), fmt)
