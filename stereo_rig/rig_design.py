"""Stereo rig geometry from the ground sample distance wanted (Avanthey et al., OCOSS 2013, eqs. 3-4).

A nadir-looking rig at height H over a flat target: one pixel covers G = H * L / (R * F) mm
(R px across a sensor L mm wide behind a lens of focal F mm), so a pixel covers G at
H = R * F * G / L (`max_height_mm`). The paper prints its eq. 3 as R * F / (L * G), which is not a length:
that reading is a misprint (docs/rig.md). The footprint is R * G mm wide,
and a baseline B keeps (1 - B / footprint) of it in both images. Depth from disparity d px is
Z = f_px * B / d, so one pixel of disparity at Z is worth Z**2 / (f_px * B) = Z * G / B mm.
Behind a flat port in water the effective focal length is about n_water * F (paraxial), which
`Camera.in_medium` applies; the paper's formulas are the in-air case (n = 1).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace

from stereo_rig.core.config import fraction, positive
from stereo_rig.core.errors import VisnavError

WATER_REFRACTIVE_INDEX = 1.34    # sea water, visible light: flat-port magnification of the focal length


class RigDesignError(VisnavError):
    """A rig design input that is out of range; the message names the parameter."""


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: `resolution_px` across the sensor width, `focal_mm`, `sensor_width_mm`."""
    resolution_px: float
    focal_mm: float
    sensor_width_mm: float

    def __post_init__(self):
        _positive(**asdict(self))

    @property
    def focal_px(self) -> float:
        """Focal length in pixels, R * F / L."""
        return self.resolution_px * self.focal_mm / self.sensor_width_mm

    def gsd_mm(self, distance_mm: float) -> float:
        """Ground sample distance (mm per pixel) at `distance_mm` from the camera."""
        return distance_mm / self.focal_px

    def in_medium(self, refractive_index: float) -> "Camera":
        """The same camera behind a flat port in a medium of `refractive_index` (focal scaled by n)."""
        if not refractive_index >= 1.0:
            raise RigDesignError(f"refractive index must be >= 1, got {refractive_index}")
        return replace(self, focal_mm=self.focal_mm * refractive_index)


def max_height_mm(gsd_mm: float, camera: Camera) -> float:
    """Distance to the target at which one pixel covers `gsd_mm` (pinhole model: R F G / L); further away a
    pixel covers more."""
    _positive(gsd_mm=gsd_mm)
    return camera.focal_px * gsd_mm


def max_baseline_mm(gsd_mm: float, resolution_px: float, overlap: float = 0.6) -> float:
    """Longest baseline keeping `overlap` of the footprint in both images (eq. 4: R G (1 - overlap))."""
    _positive(gsd_mm=gsd_mm, resolution_px=resolution_px)
    _fraction(overlap=overlap)
    return resolution_px * gsd_mm * (1.0 - overlap)


def depth_resolution_mm(distance_mm: float, baseline_mm: float, focal_px: float, disparity_step_px: float = 1.0) -> float:
    """Depth change for one `disparity_step_px` of disparity at `distance_mm`: Z**2 * step / (f_px * B)."""
    _positive(distance_mm=distance_mm, baseline_mm=baseline_mm, focal_px=focal_px)
    return distance_mm ** 2 * disparity_step_px / (focal_px * baseline_mm)


def blur_px(speed_m_s: float, exposure_s: float, gsd_mm: float) -> float:
    """Motion blur in pixels of a target passing at `speed_m_s` during `exposure_s`."""
    return speed_m_s * 1000.0 * exposure_s / gsd_mm


def max_speed_for_blur_m_s(gsd_mm: float, exposure_s: float, max_blur_px: float = 1.0) -> float:
    """Highest speed keeping the blur of one exposure under `max_blur_px`."""
    _positive(exposure_s=exposure_s)
    return max_blur_px * gsd_mm / (1000.0 * exposure_s)


def overlap_between_frames(speed_m_s: float, fps: float, footprint_mm: float) -> float:
    """Share of the footprint (along the sensor width) seen by two consecutive pairs; negative = gap."""
    _positive(fps=fps, footprint_mm=footprint_mm)
    return 1.0 - speed_m_s * 1000.0 / (fps * footprint_mm)


def max_speed_for_overlap_m_s(overlap: float, fps: float, footprint_mm: float) -> float:
    """Highest speed keeping `overlap` between consecutive pairs at `fps`."""
    _fraction(overlap=overlap)
    return (1.0 - overlap) * fps * footprint_mm / 1000.0


@dataclass(frozen=True)
class RigDesign:
    """The design figures (mm, px, m/s); timing figures are None when speed/exposure/fps were not given."""
    gsd_mm: float
    focal_px: float
    max_height_mm: float
    footprint_mm: float
    max_baseline_mm: float
    depth_resolution_mm: float
    overlap: float
    refractive_index: float
    max_speed_for_blur_m_s: float | None = None
    max_speed_for_overlap_m_s: float | None = None
    blur_px: float | None = None
    overlap_between_frames: float | None = None

    def to_dict(self) -> dict:
        """The figures as a JSON-ready dict, without the absent ones."""
        return {k: v for k, v in asdict(self).items() if v is not None}


def design_rig(gsd_mm: float, camera: Camera, overlap: float = 0.6, speed_m_s: float | None = None,
               exposure_s: float | None = None, fps: float | None = None,
               refractive_index: float = 1.0) -> RigDesign:
    """Height, baseline and depth resolution for `gsd_mm`, and the timing limits when given.

    `refractive_index` > 1 designs for a flat port in that medium (1.34 for sea water)."""
    cam = camera.in_medium(refractive_index)
    height = max_height_mm(gsd_mm, cam)
    baseline = max_baseline_mm(gsd_mm, cam.resolution_px, overlap)
    footprint = cam.resolution_px * gsd_mm
    figures = dict(gsd_mm=gsd_mm, focal_px=cam.focal_px, max_height_mm=height, footprint_mm=footprint,
                   max_baseline_mm=baseline, depth_resolution_mm=depth_resolution_mm(height, baseline, cam.focal_px),
                   overlap=overlap, refractive_index=refractive_index)
    if exposure_s is not None:
        figures["max_speed_for_blur_m_s"] = max_speed_for_blur_m_s(gsd_mm, exposure_s)
    if fps is not None:
        figures["max_speed_for_overlap_m_s"] = max_speed_for_overlap_m_s(overlap, fps, footprint)
    if speed_m_s is not None:
        _positive(speed_m_s=speed_m_s)
        if exposure_s is not None:
            figures["blur_px"] = blur_px(speed_m_s, exposure_s, gsd_mm)
        if fps is not None:
            figures["overlap_between_frames"] = overlap_between_frames(speed_m_s, fps, footprint)
    return RigDesign(**figures)


def _positive(**values: float) -> None:
    for name, value in values.items():
        positive.check(value, name, RigDesignError)


def _fraction(**values: float) -> None:
    for name, value in values.items():
        fraction.check(value, name, RigDesignError)
