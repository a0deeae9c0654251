"""The simulated vehicle's trajectory: a smooth path with consistent velocity, acceleration and body rates.

A dive is built as phases on a fine time grid: a hold at the surface (GPS), a vertical descent, a survey
(lawn-mower lines or a zig-zag) at a set altitude that follows the seabed, an optional return to the start,
an ascent and a hold at the surface. Along each run the speed has a trapezoidal profile (acceleration
limited); corners are rounded by a Gaussian low-pass of the horizontal path (`corner_smoothing_s`, small for
abrupt turns) and the depth target by `depth_smoothing_s`. Quintic splines through the samples then give
position, velocity and acceleration analytically at any time, and Euler angles (roll, pitch, yaw; yaw along
the course or fixed, small roll/pitch oscillations) give the attitude and the body rates exactly:
R_world_body = Rz(yaw) Ry(pitch) Rx(roll), world NED, body FRD, times in seconds since the dive start.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Literal

import numpy as np
from scipy.interpolate import make_interp_spline
from scipy.ndimage import gaussian_filter1d

from stereo_rig.core.config import field, non_negative, positive
from stereo_rig.core.rotations import euler_matrix

GRID_S = 0.05  # sample spacing of the path before the splines, s


@dataclass(frozen=True)
class TrajectoryConfig:
    """[trajectory]: the dive plan. Positions north, east in metres of the local NED world."""
    pattern: Literal["lawnmower", "zigzag"] = "lawnmower"
    start_ne_m: tuple[float, ...] = field((0.0, 0.0), lambda v: len(v) == 2, "[north, east]")
    survey_start_ne_m: tuple[float, ...] = field((0.0, 0.0), lambda v: len(v) == 2, "[north, east]")
    line_heading_deg: float = 0.0          # direction of the survey lines, degrees from north
    line_length_m: float = field(20.0, positive, "metres, positive")
    line_spacing_m: float = field(2.0, positive, "metres, positive (zig-zag: width of the band)")
    n_lines: int = field(3, lambda v: v >= 1, "at least 1")
    speed_m_s: float = field(0.5, lambda v: 0 < v <= 3, "in (0, 3] m/s")
    accel_m_s2: float = field(0.2, positive, "m/s^2, positive")
    altitude_m: float = field(1.5, positive, "metres above the seabed, positive")
    surface_s: float = field(10.0, non_negative, "seconds, non-negative")
    surface_depth_m: float = field(0.1, non_negative, "metres, non-negative")
    descent_speed_m_s: float = field(0.3, positive, "m/s, positive")
    return_home: bool = True
    stop_at_turns: bool = False            # come to rest at every waypoint (abrupt direction changes)
    corner_smoothing_s: float = field(2.0, positive, "seconds, positive")
    depth_smoothing_s: float = field(3.0, positive, "seconds, positive")
    yaw_mode: Literal["course", "fixed"] = "course"
    yaw_deg: float = 0.0                   # the heading when yaw_mode = "fixed"
    yaw_smoothing_s: float = field(1.5, positive, "seconds, positive")
    wobble_deg: float = field(1.0, non_negative, "degrees, non-negative")
    wobble_period_s: float = field(8.0, positive, "seconds, positive")


@dataclass(frozen=True)
class VehicleState:
    """States at times t_s (N,): position (N,3) m, velocity (N,3) m/s and acceleration (N,3) m/s^2 in the
    world (NED), R_world_body (N,3,3), body rates omega (N,3) rad/s and their derivative (N,3) rad/s^2 (FRD)."""
    t_s: np.ndarray
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    accel_m_s2: np.ndarray
    R_world_body: np.ndarray
    omega_rad_s: np.ndarray
    omega_dot_rad_s2: np.ndarray

    def velocity_body(self) -> np.ndarray:
        """Velocity in the body frame (N,3) m/s."""
        return np.einsum("nji,nj->ni", self.R_world_body, self.velocity_m_s)

    def T_world_body(self) -> np.ndarray:
        """(N,4,4) poses of the body in the world."""
        T = np.tile(np.eye(4), (len(self.t_s), 1, 1))
        T[:, :3, :3], T[:, :3, 3] = self.R_world_body, self.position_m
        return T


def euler_rates_to_body(rpy_rad: np.ndarray, rpy_dot: np.ndarray) -> np.ndarray:
    """Body rates (N,3) rad/s of R = Rz(yaw) Ry(pitch) Rx(roll) from the Euler angles and their derivatives."""
    r, p = rpy_rad[:, 0], rpy_rad[:, 1]
    dr, dp, dy = rpy_dot.T
    return np.stack([dr - dy * np.sin(p),
                     dp * np.cos(r) + dy * np.cos(p) * np.sin(r),
                     dy * np.cos(p) * np.cos(r) - dp * np.sin(r)], -1)


class VehiclePath:
    """A smooth trajectory through samples (t_s, position_m, roll-pitch-yaw rad), queried at any time."""

    def __init__(self, t_s: np.ndarray, position_m: np.ndarray, rpy_rad: np.ndarray):
        self.t0_s, self.t1_s = float(t_s[0]), float(t_s[-1])
        self._pos = make_interp_spline(t_s, position_m, k=5)
        self._rpy = make_interp_spline(t_s, np.unwrap(rpy_rad, axis=0), k=5)

    @property
    def duration_s(self) -> float:
        return self.t1_s - self.t0_s

    def _omega(self, t: np.ndarray) -> np.ndarray:
        return euler_rates_to_body(self._rpy(t), self._rpy(t, 1))

    def state(self, t_s) -> VehicleState:
        """The vehicle's states at times `t_s` (s since the dive start, clipped to the path's span)."""
        t = np.clip(np.atleast_1d(np.asarray(t_s, float)), self.t0_s, self.t1_s)
        h = 1e-4
        omega_dot = (self._omega(t + h) - self._omega(t - h)) / (2 * h)
        return VehicleState(t, self._pos(t), self._pos(t, 1), self._pos(t, 2), euler_matrix(self._rpy(t)),
                            self._omega(t), omega_dot)


# --------------------------------------------------------------------------------------------- the dive plan

def trapezoid(length: float, v_max: float, a_max: float, dt: float = GRID_S) -> np.ndarray:
    """Distance travelled (m) at each grid step of a rest-to-rest run of `length` m, speed and
    acceleration limited; the last value is `length`."""
    if length <= 0:
        return np.zeros(1)
    v = min(v_max, np.sqrt(length * a_max))
    t_acc, t_total = v / a_max, v / a_max + length / v
    t = np.append(np.arange(0.0, t_total, dt), t_total)
    s = np.where(t < t_acc, 0.5 * a_max * t ** 2,
                 np.where(t < t_total - t_acc, 0.5 * a_max * t_acc ** 2 + v * (t - t_acc),
                          length - 0.5 * a_max * (t_total - t) ** 2))
    return np.minimum(s, length)


def survey_waypoints(cfg: TrajectoryConfig) -> np.ndarray:
    """(K,2) north-east waypoints of the survey pattern, starting at survey_start_ne_m."""
    h = np.radians(cfg.line_heading_deg)
    along, across = np.array([np.cos(h), np.sin(h)]), np.array([-np.sin(h), np.cos(h)])
    if cfg.pattern == "lawnmower":
        points = []
        for i in range(cfg.n_lines):
            ends = (0.0, cfg.line_length_m) if i % 2 == 0 else (cfg.line_length_m, 0.0)
            points += [a * along + i * cfg.line_spacing_m * across for a in ends]
    else:  # zigzag: n_lines legs across a band of width line_spacing_m, advancing along the heading
        points = [i * cfg.line_length_m / cfg.n_lines * along + (i % 2) * cfg.line_spacing_m * across
                  for i in range(cfg.n_lines + 1)]
    return np.asarray(cfg.survey_start_ne_m) + np.array(points)


def _run(waypoints: np.ndarray, cfg: TrajectoryConfig) -> np.ndarray:
    """(N,2) positions on the grid along a polyline: one trapezoid over the whole polyline, or one per leg."""
    legs = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    keep = np.concatenate([[True], legs > 1e-9])
    waypoints, legs = waypoints[keep], legs[legs > 1e-9]
    cum = np.concatenate([[0.0], np.cumsum(legs)])
    if cfg.stop_at_turns:
        s = np.concatenate([c + trapezoid(l, cfg.speed_m_s, cfg.accel_m_s2)[1:] for c, l in zip(cum, legs)])
        s = np.concatenate([[0.0], s])
    else:
        s = trapezoid(cum[-1], cfg.speed_m_s, cfg.accel_m_s2)
    return np.stack([np.interp(s, cum, waypoints[:, k]) for k in range(2)], axis=1)


def _vertical(z0: float, z1: float, speed: float, accel: float) -> np.ndarray:
    """Depths on the grid of a rest-to-rest vertical run from z0 to z1."""
    return z0 + np.sign(z1 - z0) * trapezoid(abs(z1 - z0), speed, accel)


def _course_yaw(ne: np.ndarray, start_yaw: float, min_speed: float = 0.05) -> np.ndarray:
    """Yaw (rad, unwrapped) along the horizontal course, held where the vehicle moves slower than min_speed."""
    v = np.gradient(ne, GRID_S, axis=0)
    course = np.arctan2(v[:, 1], v[:, 0])
    moving = np.linalg.norm(v, axis=1) > min_speed
    yaw = np.empty(len(ne))
    last = start_yaw
    for i in range(len(ne)):  # hold the heading while hovering; unwrap towards the previous value
        if moving[i]:
            last = last + (course[i] - last + np.pi) % (2 * np.pi) - np.pi
        yaw[i] = last
    return yaw


def plan_path(cfg: TrajectoryConfig, seabed_depth_m: Callable, rng: np.random.Generator) -> VehiclePath:
    """The dive of `cfg` over a seabed (depth z_down in m at arrays north, east), as a VehiclePath from t = 0."""
    start = np.asarray(cfg.start_ne_m, float)
    survey = _run(np.vstack([start, survey_waypoints(cfg)] + ([start] if cfg.return_home else [])), cfg)
    z_follow = seabed_depth_m(survey[:, 0], survey[:, 1]) - cfg.altitude_m
    z_follow = gaussian_filter1d(z_follow, cfg.depth_smoothing_s / GRID_S, mode="nearest")
    z_follow = np.maximum(z_follow, cfg.surface_depth_m)
    hold = np.full(max(1, round(cfg.surface_s / GRID_S)), cfg.surface_depth_m)
    down = _vertical(cfg.surface_depth_m, z_follow[0], cfg.descent_speed_m_s, cfg.accel_m_s2)
    up = _vertical(z_follow[-1], cfg.surface_depth_m, cfg.descent_speed_m_s, cfg.accel_m_s2)
    end = survey[-1]
    ne = np.vstack([np.tile(start, (len(hold) + len(down), 1)), survey, np.tile(end, (len(up) + len(hold), 1))])
    z = np.concatenate([hold, down, z_follow, up, hold])
    ne = gaussian_filter1d(ne, cfg.corner_smoothing_s / GRID_S, axis=0, mode="nearest")
    z = gaussian_filter1d(z, 0.5 / GRID_S, mode="nearest")
    t = np.arange(len(z)) * GRID_S
    if cfg.yaw_mode == "course":
        yaw0 = np.radians(cfg.line_heading_deg)
        yaw = gaussian_filter1d(_course_yaw(ne, yaw0), cfg.yaw_smoothing_s / GRID_S, mode="nearest")
    else:
        yaw = np.full(len(t), np.radians(cfg.yaw_deg))
    wobble = np.zeros((len(t), 2))
    amp = np.radians(cfg.wobble_deg)
    for k in range(2):  # two incommensurate sines per axis, random phases: smooth roll and pitch
        for scale in (1.0, 1.618):
            phase = rng.uniform(0, 2 * np.pi)
            wobble[:, k] += 0.5 * amp * np.sin(2 * np.pi * t / (cfg.wobble_period_s * scale) + phase)
    return VehiclePath(t, np.column_stack([ne, z]), np.column_stack([wobble, yaw]))
