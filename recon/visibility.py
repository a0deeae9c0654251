"""Is an image usable for stereo? Brightness, sensor noise and the contrast of the scene's texture.

Turbid water, darkness and blur all leave an image whose texture is buried in the sensor noise; the
correlation matcher then finds nothing, or worse, a wall of noise. The measures, on a grey image in grey
levels (0..255):
- `noise`: the standard deviation of the sensor noise, from the image's response to a Laplacian-of-Laplacian
  mask that cancels smooth texture (Immerkaer 1996, "Fast noise variance estimation");
- `texture`: the standard deviation of the scene's band-pass content (a difference of Gaussians at the scale
  of a correlation window) once the noise's own share of that band is removed;
- `snr` = texture / noise's band-pass share, the figure the verdict rests on.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from stereo_rig.core.config import field, non_negative, positive

_NOISE_MASK = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
_DOG_SIGMAS = (1.0, 4.0)       # px: the band of a 5 x 5 to 9 x 9 correlation window


@dataclass(frozen=True)
class VisibilityConfig:
    """Thresholds of the usable-image verdict (grey levels 0..255 for brightness)."""
    min_snr: float = field(1.0, positive)
    min_brightness: float = field(8.0, lambda v: 0 <= v < 255, "grey levels in [0, 255)")
    max_brightness: float = field(247.0, lambda v: 0 < v <= 255, "grey levels in (0, 255]")
    # share of texture energy kept at the finest scale (DoG 0.5-1 px) against the band's: below it the
    # image is blurred (motion or focus), not merely of low contrast
    min_sharpness: float = field(0.05, non_negative)


@dataclass(frozen=True)
class Visibility:
    """The measures of one grey image and the verdict: `reason` is empty when the image is usable."""
    brightness: float
    noise: float
    texture: float
    snr: float
    sharpness: float
    reason: str

    @property
    def usable(self) -> bool:
        return not self.reason

    def as_dict(self) -> dict:
        return {"brightness": self.brightness, "noise": self.noise, "texture": self.texture, "snr": self.snr,
                "sharpness": self.sharpness, "usable": self.usable, "reason": self.reason}


def noise_sigma(grey: np.ndarray) -> float:
    """Standard deviation (grey levels) of white sensor noise in a grey image (Immerkaer's estimator)."""
    g = np.asarray(grey, np.float32)
    if min(g.shape) < 3:
        return 0.0
    response = np.abs(cv2.filter2D(g, -1, _NOISE_MASK, borderType=cv2.BORDER_REPLICATE))[1:-1, 1:-1]
    return float(np.sqrt(np.pi / 2) * response.mean() / 6.0)


def _dog(g: np.ndarray, s1: float, s2: float) -> np.ndarray:
    return cv2.GaussianBlur(g, (0, 0), s1) - cv2.GaussianBlur(g, (0, 0), s2)


def _dog_noise_gain(s1: float, s2: float) -> float:
    """Standard deviation of the DoG(s1, s2) of unit white noise (its kernel's L2 norm)."""
    impulse = np.zeros((65, 65), np.float32)
    impulse[32, 32] = 1.0
    return float(np.linalg.norm(_dog(impulse, s1, s2)))


_BAND_GAIN = _dog_noise_gain(*_DOG_SIGMAS)
_FINE_GAIN = _dog_noise_gain(0.5, 1.0)


def _signal_std(band: np.ndarray, noise_std: float) -> float:
    return float(np.sqrt(max(float(band.var()) - noise_std ** 2, 0.0)))


def measure_visibility(grey: np.ndarray, config: VisibilityConfig = VisibilityConfig()) -> Visibility:
    """The visibility measures and verdict of one grey uint8 image."""
    g = np.asarray(grey, np.float32)
    brightness, noise = float(g.mean()), noise_sigma(g)
    band_noise = max(noise * _BAND_GAIN, 1e-3)
    texture = _signal_std(_dog(g, *_DOG_SIGMAS), noise * _BAND_GAIN)
    fine = _signal_std(_dog(g, 0.5, 1.0), noise * _FINE_GAIN)
    snr = texture / band_noise
    sharpness = fine / max(texture, 1e-6)
    if brightness < config.min_brightness:
        reason = f"dark (mean grey {brightness:.0f} < {config.min_brightness:g})"
    elif brightness > config.max_brightness:
        reason = f"overexposed (mean grey {brightness:.0f} > {config.max_brightness:g})"
    elif snr < config.min_snr:
        reason = f"low contrast: texture {snr:.2f} x the noise (< {config.min_snr:g}; turbid water or no texture)"
    elif sharpness < config.min_sharpness:
        reason = f"blurred (fine detail {sharpness:.3f} of the texture, < {config.min_sharpness:g})"
    else:
        reason = ""
    return Visibility(brightness, noise, texture, snr, sharpness, reason)


def window_radius_for(grey: np.ndarray, target_sigma_px: float, r_min: int, r_max: int) -> int:
    """The smallest correlation window radius in [r_min, r_max] whose predicted disparity noise is at most
    `target_sigma_px` (r_max when none is): for white noise sigma_n on texture of horizontal gradient rms g,
    sub-pixel matching over a (2r+1)^2 window scatters by about sqrt(2) sigma_n / (g (2r+1)) px."""
    g = np.asarray(grey, np.float32)
    gradient = float(np.sqrt(np.mean((cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 8.0) ** 2)))
    spread = np.sqrt(2.0) * noise_sigma(g) / max(gradient, 1e-6)
    for r in range(r_min, r_max + 1):
        if spread / (2 * r + 1) <= target_sigma_px:
            return r
    return r_max
