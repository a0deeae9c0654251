"""The navigation inputs as time-sorted arrays, one dataclass per stream (what `run.navigate` consumes).

Frames: IMU and magnetometer in the body frame FRD; DVL velocity in the DVL's frame; vision velocity in the
left camera's frame; GPS already in local north/east metres. Times `t_s` are Unix seconds.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ImuStream:
    t_s: np.ndarray          # (N,)
    f_b: np.ndarray          # (N, 3) specific force, m/s^2
    w_b: np.ndarray          # (N, 3) angular rate, rad/s


@dataclass
class VelocityStream:
    """DVL bottom-track or visual-odometry velocities of the sensor, in the sensor frame."""
    t_s: np.ndarray          # (M,)
    v_s: np.ndarray          # (M, 3) m/s
    cov: np.ndarray          # (M, 3, 3) (m/s)^2
    valid: np.ndarray        # (M,) bool: DVL velocity_valid (bottom lock); vision quality flag good
    altitude_m: np.ndarray | None = None   # (M,) DVL altitude (m), NaN unknown
    inliers: np.ndarray | None = None      # (M,) vision inlier count


@dataclass
class ScalarStream:
    t_s: np.ndarray
    value: np.ndarray        # depth (m, down) or heading (rad)


@dataclass
class GpsStream:
    t_s: np.ndarray
    ne_m: np.ndarray         # (K, 2) north, east about the local origin
    fix: np.ndarray          # (K,) bool
    sigma_m: np.ndarray      # (K,) the autonomous fix's correlated 1-sigma at the fix's HDOP (gps_sigma_m x HDOP)
    quality: np.ndarray | None = None   # (K,) GGA fix quality (stereo_rig.dive.gps); None: all 1 (autonomous)

    def quality_at(self, k: int) -> int:
        return 1 if self.quality is None else int(self.quality[k])


@dataclass
class MagStream:
    t_s: np.ndarray
    m_b: np.ndarray          # (L, 3) magnetic field in the body frame (any unit)


@dataclass
class AttitudeStream:
    """The autopilot's attitude of the body in NED (an imported log's nav/attitude.csv)."""
    t_s: np.ndarray
    rpy_rad: np.ndarray      # (N, 3) roll, pitch, yaw: R_nb = Rz(yaw) Ry(pitch) Rx(roll)


@dataclass
class Streams:
    """Every input of one run; all but the IMU optional. `skips` holds the readers' bad-input summaries."""
    imu: ImuStream
    dvl: VelocityStream | None = None
    vision: VelocityStream | None = None
    depth: ScalarStream | None = None
    gps: GpsStream | None = None
    mag: MagStream | None = None
    attitude: AttitudeStream | None = None
    skips: dict = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return float(self.imu.t_s[-1] - self.imu.t_s[0])
