"""Ping360 scan lines of the simulated world: one beam per call, intensities 0-255 per sample.

Sonar frame: angle 0 along its x axis, growing towards its y axis (angles in gradians, 400 per
turn); z completes the right-handed frame (down when the sonar is upright). The beam is a fan
of rays, `beam_width_deg` (2) wide across and `beam_height_deg` (25) high in the vertical
plane, weighted by a Gaussian beam pattern (-3 dB at the half-widths). A ray that hits the
world returns reflectivity(material) * cos(incidence) (diffuse backscatter), spread over the
ranges between it and its neighbour in the fan when both see the same surface, so a wall
facing the beam returns in a few samples and a seabed at grazing incidence over many. The
time-varied gain of the device compensates the spreading loss: no 1/r^n fall-off. The profile
is multiplied by speckle (exponential intensity: fully developed speckle), smoothed by the
transmit pulse, laid on a noise floor (exponential power), log-compressed into 8 bits
(`DB_PER_COUNT`; gain_setting adds 6 dB a step) and topped by the transducer's ring-down in
the first samples.

Sample k lies at range (k + 0.5) * sample_period_ticks * 25 ns * sound_speed / 2, as the
Ping360 protocol and Ping Viewer define it.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import gaussian_filter1d

from stereo_rig.core.errors import VisnavError
from visnav.sim.world import MUD, ROCK, SAND, STRUCTURE, WALL

TICK_S = 25e-9                  # one sample-period tick
MIN_SAMPLE_PERIOD_TICKS = 80    # firmware limits (Ping Viewer, ping360.cpp)
MAX_SAMPLE_PERIOD_TICKS = 40000
MAX_SAMPLES = 1200
GAIN_DB = (0.0, 6.0, 12.0)     # gain_setting 0 low, 1 normal, 2 high
DB_PER_COUNT = 60.0 / 255.0     # output dynamic range: 60 dB over 0..255
REFLECTIVITY = np.zeros(5)  # acoustic reflectivity by world material
REFLECTIVITY[[SAND, ROCK, MUD, STRUCTURE, WALL]] = 0.35, 0.9, 0.12, 1.0, 1.0


class SonarSimError(VisnavError):
    """Ping360 settings the device cannot take; the message names the setting."""


def sample_period_ticks_for_range(range_m: float, n_samples: int, sound_speed_m_s: float) -> int:
    """Sample period (25 ns ticks) that spreads n_samples over range_m, truncated as Ping Viewer
    does: 2 * range / (n_samples * sound_speed * 25 ns). Raises SonarSimError outside the
    firmware's 80 to 40000 ticks (fewer samples reach a short range: Ping Viewer lowers n)."""
    if not (0 < n_samples <= MAX_SAMPLES):
        raise SonarSimError(f"n_samples {n_samples} is not in 1..{MAX_SAMPLES}")
    if range_m <= 0 or sound_speed_m_s <= 0:
        raise SonarSimError(f"range_m {range_m} and sound_speed_m_s {sound_speed_m_s} must be positive")
    ticks = int(2.0 * range_m / (n_samples * sound_speed_m_s * TICK_S))
    if not MIN_SAMPLE_PERIOD_TICKS <= ticks <= MAX_SAMPLE_PERIOD_TICKS:
        raise SonarSimError(f"range_m {range_m} with {n_samples} samples needs a sample period of {ticks} "
                            f"ticks, outside {MIN_SAMPLE_PERIOD_TICKS}..{MAX_SAMPLE_PERIOD_TICKS}")
    return ticks


def transmit_duration_us_for_range(range_m: float, sound_speed_m_s: float) -> int:
    """Ping Viewer's automatic transmit duration: 8000 * range / sound speed microseconds, in 5..500."""
    return int(min(500, max(5, round(8000.0 * range_m / sound_speed_m_s))))


def sample_ranges_m(n_samples: int, sample_period_ticks: int, sound_speed_m_s: float) -> np.ndarray:
    """Range (m) of the centre of each sample: (k + 0.5) * ticks * 25 ns * c / 2."""
    return (np.arange(n_samples) + 0.5) * sample_period_ticks * TICK_S * sound_speed_m_s / 2.0


def beam_rays(angle_grad: float, beam_width_deg: float = 2.0, beam_height_deg: float = 25.0,
              n_across: int = 3, n_up: int = 160) -> tuple[np.ndarray, np.ndarray]:
    """(unit directions (n, 3) in the sonar frame, beam-pattern weights (n,) summing to 1) of the
    fan of rays of one beam at angle_grad."""
    az0 = angle_grad * math.pi / 200.0
    half_w, half_h = math.radians(beam_width_deg) / 2, math.radians(beam_height_deg) / 2
    az = az0 + np.linspace(-half_w, half_w, n_across)[:, None] * np.ones((1, n_up))
    el = np.ones((n_across, 1)) * np.linspace(-half_h, half_h, n_up)[None, :]
    # Gaussian beam pattern, -3 dB (half power) at the half-widths.
    weight = np.exp(-math.log(2) * (((az - az0) / half_w) ** 2 + (el / half_h) ** 2))
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)], axis=-1)
    return dirs.reshape(-1, 3), (weight / weight.sum()).ravel()


def ping360_samples(world, T_world_sonar, angle_grad: float, n_samples: int, sample_period_ticks: int,
                    sound_speed_m_s: float, rng: np.random.Generator, gain: int = 0,
                    transmit_duration_us: float | None = None, noise_floor: float = 6.0,
                    wall_level: float = 210.0, ringdown_m: float = 0.12, beam_width_deg: float = 2.0,
                    beam_height_deg: float = 25.0, speckle: bool = True) -> np.ndarray:
    """One Ping360 scan line, uint8 (n_samples,), of the beam at angle_grad from a sonar at pose
    T_world_sonar (4x4, sonar frame to world NED). gain: the device's gain_setting (0 low, 1
    normal, 2 high); transmit_duration_us: the pulse (None: Ping Viewer's automatic value for
    the range); noise_floor: output level of the noise power; wall_level: output at gain 0 of a
    wall of reflectivity 1 facing the beam (every 6 dB weaker echo is 25 counts lower);
    ringdown_m: extent of the transducer's ring-down in the near field (0: none); speckle:
    False for the mean echo on the mean noise floor, without random fluctuations."""
    if gain not in (0, 1, 2):
        raise SonarSimError(f"gain {gain!r} is not a Ping360 gain_setting (0, 1 or 2)")
    T = np.asarray(T_world_sonar, np.float64)
    dr = sample_period_ticks * TICK_S * sound_speed_m_s / 2.0
    n_across, n_up = 3, 160
    dirs, weight = beam_rays(angle_grad, beam_width_deg, beam_height_deg, n_across, n_up)
    dirs_w = dirs @ T[:3, :3].T
    rng_m, normal = world.raycast(T[:3, 3][None, :], dirs_w, n_samples * dr)
    energy = np.zeros(len(dirs))
    hit = np.isfinite(rng_m)
    if hit.any():
        material = world.material_at(T[:3, 3] + dirs_w[hit] * rng_m[hit, None])
        cos_inc = np.abs(np.einsum("ij,ij->i", normal[hit], dirs_w[hit]))
        energy[hit] = weight[hit] * REFLECTIVITY[material] * cos_inc
    profile = _spread_over_fan(rng_m.reshape(n_across, n_up), energy.reshape(n_across, n_up), dr, n_samples)
    if speckle:
        profile *= rng.exponential(1.0, n_samples)  # fully developed speckle
    duration_us = transmit_duration_us_for_range(n_samples * dr, sound_speed_m_s) if transmit_duration_us is None \
        else transmit_duration_us
    pulse_samples = sound_speed_m_s * duration_us * 1e-6 / 2.0 / dr
    # Smoothed over the pulse and scaled back by its length, a wall facing the beam stays ~1.
    level = gaussian_filter1d(profile, max(pulse_samples / 2.355, 0.5), mode="constant") * max(pulse_samples, 1.0)
    noise_power = 10.0 ** ((noise_floor - wall_level) * DB_PER_COUNT / 10.0)
    noise = noise_power * (rng.exponential(1.0, n_samples) if speckle else 1.0)
    out = wall_level + (10.0 * np.log10(level * 10.0 ** (GAIN_DB[gain] / 10.0) + noise)) / DB_PER_COUNT
    if ringdown_m > 0:  # the transducer still ringing after the transmit (about 170 in the real log)
        ranges = sample_ranges_m(n_samples, sample_period_ticks, sound_speed_m_s)
        out = np.maximum(out, 160.0 * np.exp(-3.0 * ranges / ringdown_m))
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _spread_over_fan(rng_m, energy, dr, n_samples):
    """Echo energy per sample from the fan's hits, rng_m and energy (n_across, n_up) ordered by
    elevation: the energy of each ray spreads evenly over the samples between its range and
    its upper neighbour's when both hit the same surface (ranges within 20 %), else it falls
    in its own sample."""
    k = np.where(np.isfinite(rng_m), rng_m / dr, -1.0)
    lo, hi = k.copy(), k.copy()
    nxt = np.concatenate([k[:, 1:], np.full((k.shape[0], 1), -1.0)], axis=1)
    joined = (k >= 0) & (nxt >= 0) & (np.abs(nxt - k) <= 0.2 * np.maximum(np.minimum(k, nxt), 1.0))
    lo[joined], hi[joined] = np.minimum(k, nxt)[joined], np.maximum(k, nxt)[joined]
    sel = (k >= 0) & (energy > 0)
    i0 = np.minimum(lo[sel].astype(np.int64), n_samples - 1)
    i1 = np.minimum(hi[sel].astype(np.int64), n_samples - 1)
    density = energy[sel] / (i1 - i0 + 1)
    ramp = np.zeros(n_samples + 1)
    np.add.at(ramp, i0, density)
    np.add.at(ramp, i1 + 1, -density)
    return np.cumsum(ramp[:-1])
