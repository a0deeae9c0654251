"""The simulated Ping360's scanning: which angle it pings when, written as a Ping Viewer log.

The head steps `step_grad` gradians per ping, round and round (continuous 360) or back and forth over a
sector, one ping per step while the vehicle moves. A ping takes the two-way travel time over the range
plus `ping_overhead_s` (motor step, transmit, processing). Each scan line's intensities come from
`sonar_sim.ping360_samples` (ray-cast echoes with speckle) at the sonar's pose at the ping's time; it is
encoded as a `device_data` (2300) message and logged with its time since the log started, which is the dive
start plus `log_start_offset_s` (pings before the log started are not logged).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from stereo_rig.core.config import ConfigError, field
from stereo_rig.core.files import atomic_path
from visnav.sim.nav_sensors import Mounted, sensor_points
from visnav.sim.sonar_sim import ping360_samples
from visnav.sim.vehicle import VehiclePath
from visnav.sonar.device import GAIN_SETTINGS, GRAD_PER_TURN, MAX_SAMPLES, sample_period_ticks, transmit_duration_us
from visnav.sonar.protocol import encode_device_data
from visnav.sonar.viewer_log import ViewerLogWriter


@dataclass(frozen=True)
class SonarConfig(Mounted):
    """[sonar]: a Blue Robotics Ping360 (angles in gradians, 400 per turn)."""
    range_m: float = field(10.0, lambda v: 0.75 <= v <= 50, "0.75 to 50 m (the Ping360's range)")
    number_of_samples: int = field(MAX_SAMPLES, lambda v: 1 <= v <= MAX_SAMPLES, f"1 to {MAX_SAMPLES}")
    step_grad: int = field(1, lambda v: 1 <= v <= 50, "1 to 50 gradians")
    sector_grad: tuple[int, ...] = field((), lambda v: len(v) in (0, 2) and all(0 <= a < 400 for a in v),
                                         "[start, stop] gradians in 0-399, or empty for full turns")
    gain_setting: int = field(0, lambda v: v in GAIN_SETTINGS, "0, 1 or 2")
    transmit_frequency_khz: int = field(750, lambda v: 500 <= v <= 1000, "500 to 1000 kHz")
    ping_overhead_s: float = field(0.015, lambda v: v >= 0, "seconds, non-negative")
    log_start_offset_s: float = 0.0  # when the Ping Viewer log started, seconds after the dive start

    def validate(self, where: str = "") -> None:
        if len(self.sector_grad) == 2 and self.sector_grad[0] == self.sector_grad[1]:
            raise ConfigError(f"{where}.sector_grad: start and stop are equal")


def scan_angles(count: int, cfg: SonarConfig) -> np.ndarray:
    """Angles (grad) of `count` consecutive pings: full turns, or back and forth over the sector."""
    k = np.arange(count)
    if not cfg.sector_grad:
        return (k * cfg.step_grad) % GRAD_PER_TURN
    start, stop = cfg.sector_grad
    width = (stop - start) % GRAD_PER_TURN
    steps = max(1, width // cfg.step_grad)
    phase = k % (2 * steps)
    offset = np.where(phase <= steps, phase, 2 * steps - phase) * cfg.step_grad
    return (start + offset) % GRAD_PER_TURN


def ping_period_s(cfg: SonarConfig, sound_speed_m_s: float) -> float:
    return 2.0 * cfg.range_m / sound_speed_m_s + cfg.ping_overhead_s


def simulate_sonar(world, path: VehiclePath, cfg: SonarConfig, sound_speed_m_s: float,
                   rng: np.random.Generator, log_path: Path, log_date: str,
                   progress: Callable[[int, int], None] | None = None) -> int:
    """Write the scan of the whole path to the Ping Viewer log at `log_path`; returns the number of pings."""
    period = ping_period_s(cfg, sound_speed_m_s)
    t = np.arange(max(cfg.log_start_offset_s, 0.0), path.duration_s, period)
    angles = scan_angles(len(t), cfg)
    ticks = sample_period_ticks(cfg.range_m, cfg.number_of_samples, sound_speed_m_s)
    duration_us = transmit_duration_us(ticks, cfg.number_of_samples, sound_speed_m_s)
    state = path.state(t)
    position, R_ws = sensor_points(state, cfg.mount)
    with atomic_path(log_path) as temp, \
            ViewerLogWriter(temp, date=log_date, os_name="visnav sim", os_version="", flush_each=False) as log:
        for k in range(len(t)):
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R_ws[k], position[k]
            samples = ping360_samples(world, T, int(angles[k]), cfg.number_of_samples, ticks, sound_speed_m_s, rng,
                                      gain=cfg.gain_setting, transmit_duration_us=duration_us)
            log.write(t[k] - cfg.log_start_offset_s,
                      encode_device_data(int(angles[k]), samples, gain_setting=cfg.gain_setting,
                                         transmit_duration_us=duration_us, sample_period_ticks=ticks,
                                         transmit_frequency_khz=cfg.transmit_frequency_khz))
            if progress is not None:
                progress(k + 1, len(t))
    return len(t)


def log_date(start_time_s: float) -> str:
    """The log header's date for a dive starting at `start_time_s` (ISO 8601, UTC), deterministic."""
    return time.strftime("%Y-%m-%dT%H:%M:%S+00:00", time.gmtime(start_time_s))
