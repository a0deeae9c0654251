"""A small 2D sonar world for tests and benchmarks: a walled tank as line segments, scan lines ray-cast
in the plane, a zig-zag path and the dead reckoning of it with a DVL scale factor, a DVL mounting
misalignment and a gyro bias. World frame: x north, y east (NED seen from above); yaw from x towards y.

The full simulator (visnav/sim) makes whole dives; this module exists so the sonar mapping can be tested
on its own, quickly and with exactly known geometry.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from stereo_rig.core.trajectory import Trajectory, interpolate_rows


def rectangle(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """The four sides of an axis-aligned rectangle as segments (4, 2, 2), metres."""
    c = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)
    return np.stack([c, np.roll(c, -1, axis=0)], axis=1)


def tank_segments(length_m: float = 4.0, width_m: float = 2.0) -> np.ndarray:
    """Walls of a length x width tank with its corner at the origin, a window recess in one wall and two
    small structures inside, as segments (K, 2, 2): enough asymmetry for a registration to be unique."""
    w = width_m
    outline = np.array([[0, 0], [length_m, 0], [length_m, w], [1.4, w], [1.4, w + 0.25], [0.8, w + 0.25],
                        [0.8, w], [0, w]], dtype=float)
    walls = np.stack([outline, np.roll(outline, -1, axis=0)], axis=1)
    box = rectangle(2.6, 0.35, 2.9, 0.6)
    pillar = rectangle(1.2, 1.3, 1.35, 1.45)
    return np.concatenate([walls, box, pillar])


def ray_hits(origin: np.ndarray, direction: np.ndarray, segments: np.ndarray) -> tuple[float, float]:
    """(range_m, |cos incidence|) of the first segment hit by a ray, (inf, 0) if none."""
    a, b = segments[:, 0], segments[:, 1]
    e = b - a
    den = direction[0] * e[:, 1] - direction[1] * e[:, 0]
    w = a - origin
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]) / den
        u = (w[:, 0] * direction[1] - w[:, 1] * direction[0]) / den
    ok = (np.abs(den) > 1e-12) & (t > 1e-6) & (u >= 0) & (u <= 1)
    if not ok.any():
        return math.inf, 0.0
    i = int(np.argmin(np.where(ok, t, np.inf)))
    normal = np.array([-e[i, 1], e[i, 0]]) / np.linalg.norm(e[i])
    return float(t[i]), abs(float(direction @ normal))


def scan_line(origin: np.ndarray, beam_yaw_rad: float, segments: np.ndarray, n_samples: int, range_m: float,
              rng: np.random.Generator, beam_width_rad: float = math.radians(2.0), noise: float = 0.05) -> np.ndarray:
    """Intensities (n_samples,) in [0, 1] of one beam: echoes of the walls within the beam width, spread over
    a few samples, weaker at grazing incidence, plus speckle noise. Sample k lies at (k + 0.5) range/n."""
    r = (np.arange(n_samples) + 0.5) * (range_m / n_samples)
    out = np.zeros(n_samples)
    sigma = max(0.02, 1.5 * range_m / n_samples)
    for off in np.linspace(-0.5, 0.5, 5) * beam_width_rad:
        d = np.array([math.cos(beam_yaw_rad + off), math.sin(beam_yaw_rad + off)])
        hit, cos_inc = ray_hits(origin, d, segments)
        if hit < range_m:
            out += (0.3 + 0.7 * cos_inc) * np.exp(-0.5 * ((r - hit) / sigma) ** 2) / 5
            out[r > hit + 3 * sigma] *= 0.3           # shadow behind the first echo: weak late returns
    out += noise * rng.rayleigh(1.0, n_samples)
    return np.clip(out, 0, 1)


def zigzag_path(length_m: float = 4.0, width_m: float = 2.0, margin_m: float = 0.6, legs: int = 6,
                speed_m_s: float = 0.1, rate_hz: float = 10.0, laps: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(t_s (N,), pose (N, 3): x, y, yaw) of a rectangular zig-zag across the tank with abrupt 90-degree turns
    (the vehicle turns on the spot at each corner, as on the paper's gantry), starting at t = 0."""
    ys = np.linspace(margin_m, width_m - margin_m, 2)
    xs = np.linspace(margin_m, length_m - margin_m, legs)
    corners = []
    for i, x in enumerate(xs):
        pair = [(x, ys[0]), (x, ys[1])] if i % 2 == 0 else [(x, ys[1]), (x, ys[0])]
        corners.extend(pair)
    pts = np.array(corners)
    for lap in range(1, laps):
        pts = np.concatenate([pts, pts[::-1][1:] if lap % 2 else pts[1:]])
    poses, dt = [], 1.0 / rate_hz
    yaw = math.atan2(*(pts[1] - pts[0])[::-1])
    for p, q in zip(pts[:-1], pts[1:]):
        target = math.atan2(q[1] - p[1], q[0] - p[0])
        turn = math.remainder(target - yaw, 2 * math.pi)
        for s in np.arange(0, 1, dt * math.radians(30) / max(abs(turn), 1e-9)) if abs(turn) > 1e-6 else []:
            poses.append((p[0], p[1], yaw + s * turn))
        yaw = target
        n = max(1, int(round(np.linalg.norm(q - p) / (speed_m_s * dt))))
        for s in np.arange(n) / n:
            poses.append((*(p + s * (q - p)), yaw))
    poses.append((*pts[-1], yaw))
    poses = np.array(poses)
    poses[:, 2] = np.unwrap(poses[:, 2])
    return np.arange(len(poses)) * dt, poses


@dataclass(frozen=True)
class DeadReckoningErrors:
    """Errors of a DVL + gyro dead reckoning: DVL scale factor, DVL yaw misalignment, gyro yaw-rate bias."""
    scale: float = 1.04
    misalignment_deg: float = 2.0
    gyro_bias_deg_s: float = 0.03
    velocity_noise_m_s: float = 0.005
    gyro_noise_deg_s: float = 0.05


def dead_reckoning(t_s: np.ndarray, pose: np.ndarray, err: DeadReckoningErrors, rng: np.random.Generator) -> np.ndarray:
    """Poses (N, 3) integrated from the true body velocity and yaw rate corrupted by `err`, from the true start."""
    dt = np.diff(t_s)
    d_world = np.diff(pose[:, :2], axis=0)
    c, s = np.cos(pose[:-1, 2]), np.sin(pose[:-1, 2])
    v_body = np.stack([c * d_world[:, 0] + s * d_world[:, 1], -s * d_world[:, 0] + c * d_world[:, 1]], 1) / dt[:, None]
    v_body += rng.normal(0, err.velocity_noise_m_s, v_body.shape)
    m = math.radians(err.misalignment_deg)
    v_body = err.scale * v_body @ np.array([[math.cos(m), math.sin(m)], [-math.sin(m), math.cos(m)]])
    rate = np.diff(pose[:, 2]) / dt + math.radians(err.gyro_bias_deg_s) + rng.normal(0, math.radians(err.gyro_noise_deg_s), len(dt))
    out = np.empty_like(pose)
    out[0] = pose[0]
    for i in range(len(dt)):
        yaw = out[i, 2]
        cy, sy = math.cos(yaw), math.sin(yaw)
        out[i + 1, 0] = out[i, 0] + (cy * v_body[i, 0] - sy * v_body[i, 1]) * dt[i]
        out[i + 1, 1] = out[i, 1] + (sy * v_body[i, 0] + cy * v_body[i, 1]) * dt[i]
        out[i + 1, 2] = yaw + rate[i] * dt[i]
    return out


def wall_image(segments: np.ndarray, pose: np.ndarray, n: int, cell_m: float, sigma_m: float = 0.04) -> np.ndarray:
    """An n x n scan-like image (layout of visnav.sonar.registration) of the walls seen from `pose`
    (x, y, yaw): a Gaussian ridge along each segment, cut to the inscribed disc; no occlusion."""
    c = (n - 1) / 2
    ix, iy = np.mgrid[0:n, 0:n]
    p = np.stack([(ix - c) * cell_m, (iy - c) * cell_m], -1)
    cy, sy = math.cos(pose[2]), math.sin(pose[2])
    w = p @ np.array([[cy, sy], [-sy, cy]]) + pose[:2]
    img = np.zeros((n, n))
    for a, b in segments:
        e = b - a
        u = np.clip(((w - a) @ e) / (e @ e), 0, 1)
        d = np.linalg.norm(w - (a + u[..., None] * e), axis=-1)
        img = np.maximum(img, np.exp(-0.5 * (d / sigma_m) ** 2))
    return np.where(np.hypot(ix - c, iy - c) <= n / 2, img, 0.0)


@dataclass(frozen=True)
class ScanLineSet:
    """Simulated scan lines: times, true and dead-reckoning vehicle poses (x, y, yaw) at them, beam yaw in
    the body frame (rad), echo strengths (L, n_samples) over [0, range_m]."""
    t_s: np.ndarray
    truth: np.ndarray
    dr: np.ndarray
    beam_yaw_rad: np.ndarray
    samples: np.ndarray
    range_m: float


def scan_lines(t_s: np.ndarray, truth: np.ndarray, dr: np.ndarray, segments: np.ndarray, rng: np.random.Generator,
               line_period_s: float = 0.025, step_grad: int = 1, n_samples: int = 200, range_m: float = 4.0,
               noise: float = 0.05) -> ScanLineSet:
    """A continuously rotating sonar at the body origin (one step of `step_grad` every line) along the path."""
    t = np.arange(t_s[0], t_s[-1], line_period_s)
    gt, d = interpolate_rows(t_s, truth, t), interpolate_rows(t_s, dr, t)   # x, y, unwrapped yaw
    beam = np.radians((np.arange(len(t)) * step_grad % 400) * 0.9)
    samples = np.stack([scan_line(gt[i, :2], gt[i, 2] + beam[i], segments, n_samples, range_m, rng, noise=noise)
                        for i in range(len(t))])
    return ScanLineSet(t, gt, d, beam, samples, range_m)


def planar_trajectory(t_s: np.ndarray, pose: np.ndarray, depth_m: float = 1.0) -> Trajectory:
    """The Trajectory of planar poses (x, y, yaw) at constant depth, level."""
    quat = Rotation.from_euler("z", pose[:, 2:3]).as_quat()
    return Trajectory(t_s, np.column_stack([pose[:, :2], np.full(len(t_s), depth_m)]), quat)


def write_sonar_dive(folder, lines: ScanLineSet, start_time_s: float = 1767225600.0,
                     sound_speed_m_s: float = 1500.0):
    """A dive folder holding dive.toml (sonar at the body origin, log starting with the dive) and the lines as
    a Ping Viewer log sonar/ping360.bin; line times are taken relative to the dive start. Returns its Path."""
    from pathlib import Path
    from stereo_rig.dive.info import DiveInfo, Mount, write_dive_info
    from visnav.sonar.device import rad_to_grad, sample_period_ticks, transmit_duration_us
    from visnav.sonar.protocol import encode_device_data
    from visnav.sonar.viewer_log import ViewerLogWriter
    folder = Path(folder)
    write_dive_info(folder, DiveInfo("synthetic-tank", start_time_s, sound_speed_m_s, sensors={"sonar": Mount()},
                                     sonar_log_start_time_s=start_time_s))
    (folder / "sonar").mkdir(parents=True, exist_ok=True)
    n = lines.samples.shape[1]
    ticks = sample_period_ticks(lines.range_m, n, sound_speed_m_s)
    duration_us = transmit_duration_us(ticks, n, sound_speed_m_s)
    with ViewerLogWriter(folder / "sonar" / "ping360.bin", flush_each=False) as log:
        for t, a, s in zip(lines.t_s, rad_to_grad(lines.beam_yaw_rad), lines.samples):
            log.write(t, encode_device_data(int(a), np.rint(s * 255).astype(np.uint8), sample_period_ticks=ticks,
                                            transmit_duration_us=duration_us))
    return folder
