"""The Blue Robotics Ping360's own rules, one place for the driver, the emulator and the simulator.

Time is counted in sample-period ticks of 25 ns; a scan line of `number_of_samples` samples taken every
`sample_period_ticks` ticks reaches range_m = ticks x 25 ns x samples x sound speed / 2 (two-way travel), and
sample k lies at (k + 0.5) x that range / samples. Angles are in gradians, 400 per turn, 0 along the sonar's
x axis and growing towards its y axis. The firmware limits below are those Blue Robotics' Ping Viewer
enforces (src/sensor/ping360.cpp and ping360.h in github.com/bluerobotics/ping-viewer).
"""
from __future__ import annotations

import math

import numpy as np
from stereo_rig.core.errors import VisnavError

TICK_S = 25e-9                                  # one sample-period tick
GRAD_PER_TURN = 400
SOUND_SPEED_M_S = 1500.0                        # Ping Viewer's default for sea water
MIN_SAMPLE_PERIOD_TICKS, MAX_SAMPLE_PERIOD_TICKS = 80, 40000
MAX_SAMPLES = 1200
MIN_TRANSMIT_US, MAX_TRANSMIT_US = 5, 500       # the firmware refuses shorter or longer pulses
MAX_TRANSMIT_SAMPLE_PERIODS = 64                # ... and pulses longer than 64 sample periods
GAIN_SETTINGS = (0, 1, 2)                       # low, normal, high
_TICK_TOLERANCE = 1e-6                          # ticks: 88.0 computed as 87.9999999 is still 88


class SonarSettingsError(VisnavError):
    """Ping360 settings the device cannot run; the message names the setting and its limits."""


def sample_period_ticks(range_m: float, number_of_samples: int, sound_speed_m_s: float = SOUND_SPEED_M_S) -> int:
    """The sample period (ticks) that spreads `number_of_samples` samples over `range_m` metres:
    2 range / (samples x sound speed x 25 ns), truncated as Ping Viewer's `Ping360::calculateSamplePeriod`
    does. SonarSettingsError outside 1..1200 samples or the firmware's 80..40000 ticks."""
    if not 1 <= number_of_samples <= MAX_SAMPLES:
        raise SonarSettingsError(f"number_of_samples {number_of_samples} is not in 1..{MAX_SAMPLES}")
    if not (range_m > 0 and sound_speed_m_s > 0):
        raise SonarSettingsError(f"range_m {range_m} and sound_speed_m_s {sound_speed_m_s} must be positive")
    ticks = int(2.0 * range_m / (number_of_samples * sound_speed_m_s * TICK_S) + _TICK_TOLERANCE)
    if not MIN_SAMPLE_PERIOD_TICKS <= ticks <= MAX_SAMPLE_PERIOD_TICKS:
        raise SonarSettingsError(
            f"range_m {range_m} with {number_of_samples} samples needs a sample period of {ticks} ticks, outside "
            f"{MIN_SAMPLE_PERIOD_TICKS}..{MAX_SAMPLE_PERIOD_TICKS}: change the range or the number of samples")
    return ticks


def range_m(sample_period_ticks: int, number_of_samples: int, sound_speed_m_s: float = SOUND_SPEED_M_S) -> float:
    """Range (m) reached by `number_of_samples` samples taken every `sample_period_ticks` ticks."""
    return sample_period_ticks * TICK_S * number_of_samples * sound_speed_m_s / 2.0


def sample_ranges_m(sample_period_ticks: int, number_of_samples: int,
                    sound_speed_m_s: float = SOUND_SPEED_M_S) -> np.ndarray:
    """Range (m) of the centre of each sample: (k + 0.5) x ticks x 25 ns x sound speed / 2."""
    return (np.arange(number_of_samples) + 0.5) * range_m(sample_period_ticks, 1, sound_speed_m_s)


def transmit_duration_us(sample_period_ticks: int, number_of_samples: int,
                         sound_speed_m_s: float = SOUND_SPEED_M_S) -> int:
    """The automatic transmit duration (us) of a scan line, the Ping360 firmware engineer's rule as Blue
    Robotics' Ping Viewer states it (`Ping360::adjustTransmitDuration`, src/sensor/ping360.h) and its
    ping360 Python scripts apply it:
    1. 8000 x one-way range (m) / sound speed (m/s), rounded (the range the sample period reaches);
    2. at least 2.5 sample periods (us), truncated;
    3. within the firmware's limits: 5 us up to the smaller of 500 us and 64 sample periods (truncated).
    (Ping Viewer's own code divides a period in seconds by 1000 in step 2, so step 2 never acts there; this
    follows the stated rule.) E.g. 20 m, 1200 samples, 1500 m/s: 888 ticks (22.2 us), 19.98 m, 107 us;
    1 m, 200 samples: 266 ticks (6.65 us), 0.9975 m, step 1 gives 5 us, step 2 raises it to 16 us."""
    period_us = sample_period_ticks * TICK_S * 1e6
    duration = math.floor(8000.0 * range_m(sample_period_ticks, number_of_samples, sound_speed_m_s)
                          / sound_speed_m_s + 0.5)
    duration = max(duration, int(2.5 * period_us))
    longest = min(MAX_TRANSMIT_US, int(MAX_TRANSMIT_SAMPLE_PERIODS * period_us))
    return max(MIN_TRANSMIT_US, min(longest, duration))


def check_gain(gain_setting: int) -> int:
    """`gain_setting` if the Ping360 has it (0 low, 1 normal, 2 high), else SonarSettingsError."""
    if gain_setting not in GAIN_SETTINGS:
        raise SonarSettingsError(f"gain_setting {gain_setting!r} is not a Ping360 gain (0, 1 or 2)")
    return gain_setting


def grad_to_rad(angle_grad):
    """Gradians (400 a turn) to radians; a number or a numpy array."""
    return angle_grad * (2.0 * math.pi / GRAD_PER_TURN)


def rad_to_grad(angle_rad):
    """Radians to the nearest whole gradian in 0..399 (the head's steps); scalars or arrays."""
    grad = np.rint(np.asarray(angle_rad) * (GRAD_PER_TURN / (2.0 * math.pi))).astype(np.int64) % GRAD_PER_TURN
    return grad if np.ndim(angle_rad) else int(grad)
