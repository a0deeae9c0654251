"""Fixed exposure for both cameras, re-chosen every few pairs from what an automatic exposure would pick.

The cameras' own automatic functions are off, so the two images of a pair always share one exposure and
gain; between pairs the common setting follows the scene's brightness (the rig paper's scheme).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ExposureSetting:
    """Exposure time (s) and analogue gain (dB) applied to both cameras."""

    exposure_s: float
    gain_db: float = 0.0


def brightness(images) -> float:
    """Mean luminance of the images as a fraction of full scale (8- or 16-bit, grey or colour)."""
    values = []
    for image in images:
        full = 65535.0 if image.dtype == np.uint16 else 255.0
        values.append(float(np.mean(image[::4, ::4])) / full)
    return float(np.mean(values))


def auto_exposure(images, current: ExposureSetting, target: float = 0.45, min_exposure_s: float = 1e-4,
                  max_exposure_s: float = 0.02, max_gain_db: float = 24.0, damping: float = 0.5) -> ExposureSetting:
    """The setting an automatic exposure would move to from `current`, given the pair just taken.

    The exposure-gain product is scaled by target/brightness (damped in log space, so one odd frame does not
    swing it); exposure takes the change up to `max_exposure_s` (motion blur), gain covers the rest.
    """
    level = max(brightness(images), 1e-3)
    gain = 10 ** (current.gain_db / 20)
    total = current.exposure_s * gain * (target / level) ** damping
    exposure = min(max(total, min_exposure_s), max_exposure_s)
    gain_db = min(max(20 * math.log10(max(total / exposure, 1.0)), 0.0), max_gain_db)
    return ExposureSetting(exposure, gain_db)
