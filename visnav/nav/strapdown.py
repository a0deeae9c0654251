"""Strapdown inertial mechanisation in a local NED frame, for low-cost (MEMS-grade) IMUs.

Inputs are the IMU's specific force f_b (m/s^2, body FRD; level at rest f_b ~ (0, 0, -9.81)) and angular
rate w_b (rad/s, body FRD). The state is position p_n (m, NED about the origin), velocity v_n (m/s, NED) and
attitude R_nb (body to NED, 3x3).

What is kept and what is neglected (a vehicle moving at a few m/s within a few km of its origin):
- Gravity: WGS-84 normal gravity (Somigliana) at the origin's latitude, or a fixed value. Its change with
  depth (about 2e-6 m/s^2 per metre below the surface) and with horizontal position is neglected: over a
  dive it stays far below a MEMS accelerometer's bias, which the filter estimates anyway.
- Earth rate (15 deg/h): subtracted from the gyro rates when a latitude is known, because it is of the order
  of a good MEMS gyro's bias instability; its Coriolis acceleration 2 w_ie x v_n (~1e-4 m/s^2 at 1 m/s) is kept.
- Transport rate (v / R_earth ~ 2e-7 rad/s), centripetal acceleration of the Earth's rotation (absorbed in
  normal gravity), coning and sculling corrections (rates of a few deg/s at 50-400 Hz): neglected.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stereo_rig.core.rotations import skew

EARTH_RATE_RAD_S = 7.292115e-5


def normal_gravity_m_s2(latitude_deg: float) -> float:
    """WGS-84 normal gravity at the ellipsoid surface (Somigliana), m/s^2."""
    s2 = math.sin(math.radians(latitude_deg)) ** 2
    return 9.7803253359 * (1 + 0.00193185265241 * s2) / math.sqrt(1 - 0.00669437999013 * s2)


def earth_rate_ned(latitude_deg: float) -> np.ndarray:
    """Earth's rotation rate in the local NED frame, rad/s."""
    lat = math.radians(latitude_deg)
    return EARTH_RATE_RAD_S * np.array([math.cos(lat), 0.0, -math.sin(lat)])


_I3 = np.eye(3)


def cross(a, b) -> np.ndarray:
    """a x b for 3-vectors (much faster than np.cross on single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def exp_so3(phi) -> np.ndarray:
    """The rotation matrix of rotation vector `phi` (rad), by Rodrigues' formula."""
    angle = math.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    K = skew(phi)
    if angle < 1e-8:
        return _I3 + K
    return _I3 + (math.sin(angle) / angle) * K + ((1 - math.cos(angle)) / angle ** 2) * (K @ K)


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """The rotation matrix nearest to R (removes accumulated rounding)."""
    u, _, vt = np.linalg.svd(R)
    return u @ vt


@dataclass
class NavState:
    """Nominal navigation state: position p_n (m, NED), velocity v_n (m/s, NED), attitude R_nb (body to NED)."""
    p_n: np.ndarray
    v_n: np.ndarray
    R_nb: np.ndarray

    def copy(self) -> "NavState":
        return NavState(self.p_n.copy(), self.v_n.copy(), self.R_nb.copy())


class Strapdown:
    """Integrates IMU samples into a NavState.

    `latitude_deg` None: no Earth rate, gravity `gravity_m_s2` (default standard gravity). With a latitude,
    gravity defaults to normal gravity there and the Earth rate is compensated (unless `earth_rate` is off).
    """

    def __init__(self, latitude_deg: float | None = None, gravity_m_s2: float | None = None,
                 earth_rate: bool = True):
        if gravity_m_s2 is None:
            gravity_m_s2 = 9.80665 if latitude_deg is None else normal_gravity_m_s2(latitude_deg)
        self.g_n = np.array([0.0, 0.0, gravity_m_s2])
        use_rate = earth_rate and latitude_deg is not None
        self.w_ie_n = earth_rate_ned(latitude_deg) if use_rate else np.zeros(3)
        self._rotating = use_rate
        self._earth_cache: tuple[float, np.ndarray] = (math.nan, _I3)
        self._steps = 0

    def _earth_step(self, dt_s: float) -> np.ndarray:
        """Rotation of the NED frame against inertial space over dt_s (cached for a constant step)."""
        if self._earth_cache[0] != dt_s:
            self._earth_cache = (dt_s, exp_so3(-self.w_ie_n * dt_s))
        return self._earth_cache[1]

    def acceleration_n(self, state: NavState, f_b: np.ndarray) -> np.ndarray:
        """Kinematic acceleration in NED (m/s^2) for specific force f_b (bias-corrected, body)."""
        return state.R_nb @ f_b + self.g_n - 2.0 * cross(self.w_ie_n, state.v_n)

    def step(self, state: NavState, f_b: np.ndarray, w_b: np.ndarray, dt_s: float) -> np.ndarray:
        """Advance `state` in place by dt_s with bias-corrected f_b, w_b (held over the step); the specific
        force is rotated with the mean of the attitudes at the start and end of the step (second order in
        the rotation over the step). Returns that specific force in NED."""
        R0 = state.R_nb
        R1 = R0 @ exp_so3(w_b * dt_s)
        if self._rotating:
            R1 = self._earth_step(dt_s) @ R1
        f_n = 0.5 * (R0 + R1) @ f_b
        a_n = f_n + self.g_n
        if self._rotating:
            a_n -= 2.0 * cross(self.w_ie_n, state.v_n)
        state.p_n += (state.v_n + (0.5 * dt_s) * a_n) * dt_s
        state.v_n += a_n * dt_s
        self._steps += 1
        state.R_nb = orthonormalize(R1) if self._steps % 1000 == 0 else R1
        return f_n


def level_attitude(f_b_mean: np.ndarray, yaw_rad: float = 0.0) -> np.ndarray:
    """R_nb from the mean specific force at rest (roll and pitch; body FRD, f ~ -g) and a given yaw."""
    fx, fy, fz = f_b_mean
    roll = math.atan2(-fy, -fz)
    pitch = math.atan2(fx, math.hypot(fy, fz))
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def yaw_of(R_nb: np.ndarray) -> float:
    """Heading (rad, from north towards east) of R_nb = Rz(yaw) Ry(pitch) Rx(roll)."""
    return math.atan2(R_nb[1, 0], R_nb[0, 0])
