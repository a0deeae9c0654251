"""Moving bodies of a scenario (`[[moving]]` rows): a diver, a fish, seen by the cameras only.

Each body is an ellipsoid with semi-axes `radii_m` = [along, across, vertical] in its own frame, its long
axis turned to its course (the horizontal direction of its velocity; `heading_deg` when it hovers or with
`follow_course = false`), textured with the world's noise in its own frame (the texture moves with it).
Its centre in world NED at time t (s since the dive start), with t0 the window's start:

    centre(t) = start_ned_m + velocity_ned_m_s (t - t0)
              + circle_radius_m [cos a, sin a, 0],   a = circle_phase_deg + 360 (t - t0) / circle_period_s
              + oscillation_m * sin(2 pi (t - t0) / oscillation_period_s)

(a from north towards east; a negative period circles the other way). A body exists only within
`window_s` (all the dive when empty). The camera renderer draws them (occluding whatever lies behind);
the DVL, the sonar and the seabed truth ignore them. `truth/moving.csv` has one row per pair and body.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stereo_rig.core.config import ConfigError, field
from stereo_rig.core.files import write_text_atomic

MOVING_TRUTH = "truth/moving.csv"
COLUMNS = 20   # a body row: centre (3), R_world_body row-major (9), radii (3), albedo rgb (3), contrast, seed
TRUTH_HEADER = ("t_s,pair,body,north_m,east_m,down_m,radius_m,radius_along_m,radius_across_m,radius_down_m,"
                "heading_deg,left_view_share")


def _triple(check):
    return lambda v: len(v) == 3 and all(check(x) for x in v)


@dataclass(frozen=True)
class MovingBodyConfig:
    """One `[[moving]]` row (see the module docstring). Metres, seconds since the dive start, degrees from
    north towards east; colours are linear RGB albedo."""
    name: str = ""
    radii_m: tuple[float, ...] = field((0.9, 0.3, 0.2), _triple(lambda x: 0 < x <= 50),
                                       "[along, across, vertical] semi-axes, each in (0, 50] m")
    colour_rgb: tuple[float, ...] = field((0.25, 0.22, 0.20), _triple(lambda x: 0 <= x <= 1),
                                          "[r, g, b] linear albedo, each in [0, 1]")
    texture_contrast: float = field(0.8, lambda v: 0 <= v <= 2, "0 to 2")
    start_ned_m: tuple[float, ...] = field((), lambda v: len(v) == 3, "[north, east, down] metres")
    velocity_ned_m_s: tuple[float, ...] = field((0.0, 0.0, 0.0), _triple(lambda x: abs(x) <= 20),
                                                "[north, east, down] m/s, each |v| <= 20")
    circle_radius_m: float = field(0.0, lambda v: 0 <= v <= 100, "0 to 100 m")
    circle_period_s: float = field(20.0, lambda v: abs(v) >= 0.1, "seconds, |period| >= 0.1 (sign: direction)")
    circle_phase_deg: float = 0.0
    oscillation_m: tuple[float, ...] = field((0.0, 0.0, 0.0), _triple(lambda x: 0 <= x <= 100),
                                             "[north, east, down] amplitudes, each 0 to 100 m")
    oscillation_period_s: float = field(4.0, lambda v: v >= 0.1, "seconds, >= 0.1")
    heading_deg: float = 0.0
    follow_course: bool = True
    window_s: tuple[float, ...] = field((), lambda v: len(v) == 0 or (len(v) == 2 and 0 <= v[0] < v[1]),
                                        "[start_s, stop_s] since the dive start, or empty: the whole dive")

    def validate(self, where: str = "") -> None:
        pre = f"{where}." if where else ""
        if len(self.start_ned_m) != 3:
            raise ConfigError(f"{pre}start_ned_m: required, [north, east, down] metres")

    @property
    def t0_s(self) -> float:
        return self.window_s[0] if self.window_s else 0.0

    def present(self, t_s) -> np.ndarray:
        """True at the times (s since the dive start) within the window."""
        t = np.asarray(t_s, float)
        if not self.window_s:
            return np.ones(t.shape, bool)
        return (t >= self.window_s[0]) & (t <= self.window_s[1])

    def centre(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """(centre (N, 3) world NED m, velocity (N, 3) m/s) at the times t_s (N,)."""
        t = np.atleast_1d(np.asarray(t_s, float)) - self.t0_s
        p = np.asarray(self.start_ned_m) + t[:, None] * np.asarray(self.velocity_ned_m_s)
        v = np.broadcast_to(np.asarray(self.velocity_ned_m_s, float), p.shape).copy()
        if self.circle_radius_m > 0:
            rate = 2 * math.pi / self.circle_period_s
            a = math.radians(self.circle_phase_deg) + rate * t
            r = self.circle_radius_m
            p[:, 0] += r * np.cos(a)
            p[:, 1] += r * np.sin(a)
            v[:, 0] -= r * rate * np.sin(a)
            v[:, 1] += r * rate * np.cos(a)
        amp = np.asarray(self.oscillation_m)
        if amp.any():
            w = 2 * math.pi / self.oscillation_period_s
            p += amp * np.sin(w * t)[:, None]
            v += amp * w * np.cos(w * t)[:, None]
        return p, v

    def heading_rad(self, velocity: np.ndarray) -> np.ndarray:
        """Heading (N,) of the long axis: the course where the body moves horizontally, else heading_deg."""
        fixed = np.full(len(velocity), math.radians(self.heading_deg))
        if not self.follow_course:
            return fixed
        moving = np.hypot(velocity[:, 0], velocity[:, 1]) > 1e-6
        return np.where(moving, np.arctan2(velocity[:, 1], velocity[:, 0]), fixed)


def body_names(bodies) -> list[str]:
    """The bodies' names: their `name`, or body0, body1, ... by position."""
    return [b.name or f"body{k}" for k, b in enumerate(bodies)]


def check_bodies(bodies, where: str) -> None:
    """Checks across rows: names unique."""
    names = body_names(bodies)
    for k, name in enumerate(names):
        if name in names[:k]:
            raise ConfigError(f"{where}: [[moving]][{k}].name: {name!r} is used twice")


def body_rows(bodies, t_s: float) -> np.ndarray:
    """(M, COLUMNS) float64 rows of the bodies present at t_s (s since the dive start), the array the camera
    renderer takes (`raycast.ellipsoid_hit`); (0, COLUMNS) when none."""
    rows = []
    for k, b in enumerate(bodies):
        if not b.present(t_s):
            continue
        c, v = b.centre(t_s)
        yaw = float(b.heading_rad(v)[0])
        cy, sy = math.cos(yaw), math.sin(yaw)
        R = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        rows.append([*c[0], *R.ravel(), *b.radii_m, *b.colour_rgb, b.texture_contrast, 101.0 * (k + 1)])
    return np.ascontiguousarray(np.array(rows, np.float64).reshape(-1, COLUMNS))


def body_ranges(rows: np.ndarray, origin, dirs) -> np.ndarray:
    """(M, N) range (m) along the unit rays origin + t dirs (N, 3), world NED, to each body of `rows`; inf
    where a ray misses it or starts inside it (numpy twin of `raycast.ellipsoid_hit`)."""
    d = np.reshape(np.asarray(dirs, float), (-1, 3))
    out = np.full((len(rows), len(d)), np.inf)
    for m, row in enumerate(rows):
        R, radii = row[3:12].reshape(3, 3), row[12:15]
        o = (R.T @ (np.asarray(origin, float) - row[:3])) / radii
        dl = (d @ R) / radii
        a, b, c = (dl * dl).sum(1), dl @ o, o @ o - 1.0
        disc = b * b - a * c
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / a
        out[m] = np.where((disc >= 0) & (c > 0) & (t >= 0), t, np.inf)
    return out


def view_shares(rows: np.ndarray, T_world_cam: np.ndarray, rays_cam: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
    """(M,) share of the view's pixels where each body is the surface seen: its ray hits the body at the depth
    the render found there. rays_cam (h*w, 3) unit camera rays (`camera_render.pixel_rays`), depth_m (h, w)
    the render's z-depth."""
    if len(rows) == 0:
        return np.zeros(0)
    dirs = rays_cam @ np.asarray(T_world_cam)[:3, :3].T
    z = body_ranges(rows, np.asarray(T_world_cam)[:3, 3], dirs) * rays_cam[:, 2]
    seen = np.isfinite(z) & (np.abs(z - np.ravel(depth_m)) <= 1e-4 * np.maximum(z, 1e-3))
    return seen.mean(axis=1)


def write_truth(folder: Path, lines: list[str]) -> Path:
    """truth/moving.csv under the dive `folder` from rows made by `truth_lines`."""
    path = Path(folder) / MOVING_TRUTH
    return write_text_atomic(path, TRUTH_HEADER + "\n" + "".join(lines))


def truth_lines(bodies, t_rel_s: float, t_unix_s: float, pair: int, shares: np.ndarray) -> list[str]:
    """The truth rows of one pair: each body present at t_rel_s with its left-view share (`view_shares`)."""
    out, names, k = [], body_names(bodies), 0
    for b, name in zip(bodies, names):
        if not b.present(t_rel_s):
            continue
        c, v = b.centre(t_rel_s)
        heading = math.degrees(float(b.heading_rad(v)[0]))
        out.append(f"{t_unix_s:.6f},{pair},{name},{c[0, 0]:.4f},{c[0, 1]:.4f},{c[0, 2]:.4f},{max(b.radii_m):.4f},"
                   f"{b.radii_m[0]:.4f},{b.radii_m[1]:.4f},{b.radii_m[2]:.4f},{heading:.3f},{shares[k]:.5f}\n")
        k += 1
    return out
