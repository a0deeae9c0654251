"""Dense disparity of a rectified grey pair by one of three methods, with their settings.

Every method returns float32 disparity (H x W, left image grid, pixels) with NaN where unmatched,
x_right = x_left - d, and searches 0 <= d < max_disparity.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from recon.propagation import PropagationConfig, match_propagation
from stereo_rig.core.config import ConfigError, field, load_section, non_negative, positive, read_toml
from stereo_rig.core.config_files import configs_dir
from stereo_rig.core.errors import VisnavError

METHODS = ("propagation", "sgbm", "quasidense")
DEFAULT_CONFIG = configs_dir() / "stereo.toml"


class DisparityRangeError(VisnavError):
    """A disparity search range that does not fit the images."""


@dataclass(frozen=True)
class SgbmConfig:
    """OpenCV StereoSGBM settings (P1, P2 in grey levels; windows in pixels)."""
    block_size: int = field(5, check=lambda v: v > 0 and v % 2 == 1, why="must be odd and > 0")
    p1: int = field(200, non_negative)
    p2: int = field(800, non_negative)
    uniqueness_ratio: int = field(10, non_negative)
    speckle_window_size: int = field(100, non_negative)
    speckle_range: int = field(2, non_negative)
    disp12_max_diff: int = field(1)
    mode: Literal["sgbm", "hh", "3way", "hh4"] = "3way"

    def validate(self, where: str):
        if self.p2 <= self.p1:
            raise ConfigError(f"{where}.p2: {self.p2} must be larger than p1 ({self.p1})")


@dataclass(frozen=True)
class QuasiDenseConfig:
    """OpenCV contrib QuasiDenseStereo settings (windows in pixels, correlation as ZNCC in [-1, 1])."""
    corr_window: int = field(5, positive)
    correlation_threshold: float = field(0.5, check=lambda v: -1 <= v <= 1, why="must be in [-1, 1]")
    texture_threshold: float = field(200.0, non_negative)
    neighborhood_size: int = field(5, positive)
    disparity_gradient: int = field(1, non_negative)
    max_features: int = field(500, positive)


@dataclass(frozen=True)
class StereoConfig:
    """The settings of all three methods, one TOML section each."""
    sgbm: SgbmConfig = SgbmConfig()
    quasidense: QuasiDenseConfig = QuasiDenseConfig()
    propagation: PropagationConfig = PropagationConfig()


def load_stereo_config(path: str | Path | None = None) -> StereoConfig:
    """Stereo settings from the TOML file at `path` (default configs/stereo.toml)."""
    path = Path(path or DEFAULT_CONFIG)
    doc = read_toml(path)
    sections = {"sgbm": SgbmConfig, "quasidense": QuasiDenseConfig, "propagation": PropagationConfig}
    unknown = sorted(set(doc) - set(sections))
    if unknown:
        raise ConfigError(f"{path}: unknown section [{unknown[0]}] (known: {', '.join(sections)})")
    return StereoConfig(**{name: load_section(kind, doc.get(name), f"{path}: [{name}]")
                           for name, kind in sections.items()})


def default_max_disparity(width: int) -> int:
    """A search range for images `width` pixels wide: a third of the width, rounded up to a multiple of 16."""
    return min(16 * -(-width // 48), width - 1)


def check_disparity_range(max_disparity: int, width: int):
    """DisparityRangeError unless 0 < max_disparity < width (pixels)."""
    if not 0 < max_disparity < width:
        raise DisparityRangeError(f"maximum disparity {max_disparity} px does not fit images {width} px wide "
                                  f"(it must be > 0 and < {width})")


def compute_disparity(left: np.ndarray, right: np.ndarray, method: str, max_disparity: int,
                      config: StereoConfig = StereoConfig(), device: str = "cpu") -> np.ndarray:
    """Disparity (float32 px in (0, max_disparity), NaN unmatched, x_right = x_left - d) of a rectified grey uint8
    pair by `method`.

    With a `device` other than "cpu", propagation's window statistics and seed correlation run on torch there
    (recon/accelerated.py, the `gpu` extra); the disparities are the same."""
    check_disparity_range(max_disparity, left.shape[1])
    if method == "propagation" and device != "cpu":
        from recon.accelerated import match_propagation_accelerated
        disparity = match_propagation_accelerated(left, right, max_disparity, config.propagation, device)
    elif method == "propagation":
        disparity = match_propagation(left, right, max_disparity, config.propagation)
    elif method == "sgbm":
        disparity = _sgbm(left, right, max_disparity, config.sgbm)
    elif method == "quasidense":
        disparity = _quasidense(left, right, config.quasidense)
    else:
        raise ValueError(f"unknown stereo method {method!r} (known: {', '.join(METHODS)})")
    disparity = np.asarray(disparity, np.float32)
    # 0 is a point at infinity: what SGBM gives a textureless area, never a measurement of a scene in water
    disparity[~((disparity > 0) & (disparity < max_disparity))] = np.nan
    return disparity


def _sgbm(left, right, max_disparity: int, cfg: SgbmConfig) -> np.ndarray:
    modes = {"sgbm": cv2.STEREO_SGBM_MODE_SGBM, "hh": cv2.STEREO_SGBM_MODE_HH,
             "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY, "hh4": cv2.STEREO_SGBM_MODE_HH4}
    matcher = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=16 * -(-max_disparity // 16), blockSize=cfg.block_size, P1=cfg.p1, P2=cfg.p2,
        disp12MaxDiff=cfg.disp12_max_diff, uniquenessRatio=cfg.uniqueness_ratio,
        speckleWindowSize=cfg.speckle_window_size, speckleRange=cfg.speckle_range, mode=modes[cfg.mode])
    disparity = matcher.compute(left, right).astype(np.float32) / 16
    disparity[disparity < 0] = np.nan
    return disparity


def _quasidense(left, right, cfg: QuasiDenseConfig) -> np.ndarray:
    if cv2.goodFeaturesToTrack(left, cfg.max_features, 0.01, 5) is None:     # OpenCV's matcher asserts on none
        return np.full(left.shape, np.nan, np.float32)
    matcher = cv2.stereo.QuasiDenseStereo_create((left.shape[1], left.shape[0]))
    param = matcher.Param
    param.corrWinSizeX = param.corrWinSizeY = cfg.corr_window
    param.correlationThreshold = cfg.correlation_threshold
    param.textrureThreshold = cfg.texture_threshold          # sic: OpenCV's spelling
    param.neighborhoodSize = cfg.neighborhood_size
    param.disparityGradient = cfg.disparity_gradient
    param.gftMaxNumFeatures = cfg.max_features
    matcher.Param = param
    matcher.process(left, right)
    return matcher.getDisparity()       # NaN where unmatched
