"""Camera images of the simulated world with underwater image formation.

Per pixel (pinhole camera with OpenCV distortion, rays precomputed once per K, D and size):
  radiance_c = albedo_c * E_c * exp(-beta_c r) + B_c (1 - exp(-beta_c r))
with r the range along the ray, beta_c the attenuation per colour channel, E_c the irradiance
at the surface point (down-welling daylight attenuated over its depth, plus the vehicle's lamps:
cos^k beam pattern, inverse-square fall-off and attenuation over the lamp-to-point path,
Lambert incidence) and B_c the veiling light of the water (backscatter colour and strength,
lit by daylight at the camera's depth and by the lamps). Forward scattering blurs with a
Gaussian whose sigma grows with range. The sensor converts radiance x exposure to electrons
(shot noise), adds read noise, and encodes with a gamma to 8 bits. Turbidity in [0, 1]
raises attenuation, backscatter and blur (0: the clear-water values, 1: cameras nearly
useless). After Jaffe (1990) and Akkaynak & Treibitz (2018, the revised formation model), much
simplified: no shadows, single scattering only.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numba as nb
import numpy as np

from stereo_rig.config import field
from visnav.sim.threads import run_rows

BLUR_LEVELS_PX = (0.0, 0.7, 1.4, 2.8, 5.6)  # Gaussian sigmas blended per pixel by range


def _rgb(v):
    return len(v) == 3 and all(x >= 0 for x in v)


@dataclass(frozen=True)
class WaterConfig:
    """The `[water]` section of a scenario: water optics, lamps and sensor. Colours are linear
    RGB triples; lamp positions in the body frame (FRD, metres), or in the camera frame when a
    render is given no body pose."""
    attenuation_rgb_per_m: tuple[float, ...] = field((0.40, 0.10, 0.16), _rgb, "[r, g, b], non-negative 1/m")
    backscatter_rgb: tuple[float, ...] = field((0.10, 0.45, 0.50), _rgb, "[r, g, b], non-negative")
    backscatter_strength: float = field(0.12, lambda v: v >= 0, "non-negative")
    daylight: float = field(0.8, lambda v: v >= 0, "irradiance at the surface, non-negative")
    lamp_positions_m: tuple[tuple[float, ...], ...] = field(
        ((0.25, -0.25, 0.15), (0.25, 0.25, 0.15)), lambda rows: all(len(r) == 3 for r in rows),
        "rows [x, y, z] in the body frame")
    lamp_axis: tuple[float, ...] = field((0.0, 0.0, 1.0), lambda v: len(v) == 3 and any(v), "[x, y, z], not zero")
    lamp_power: float = field(2.5, lambda v: v >= 0, "irradiance at 1 m on the axis, non-negative")
    lamp_beam_exponent: float = field(2.0, lambda v: v >= 0, "cos^k fall-off off the axis, non-negative")
    blur_px_per_m: float = field(0.3, lambda v: v >= 0, "Gaussian sigma in px per metre of range")
    max_range_m: float = field(30.0, lambda v: v > 0, "positive")
    full_scale_exposure_s: float = field(0.015, lambda v: v > 0, "exposure at which radiance 1 saturates, positive")
    full_well_e: float = field(8000.0, lambda v: v > 0, "electrons at full scale (shot noise), positive")
    read_noise: float = field(0.003, lambda v: v >= 0, "read noise, fraction of full scale, non-negative")
    gamma: float = field(2.2, lambda v: 1 <= v <= 3, "1 to 3")
    # what turbidity 1 adds: attenuation (1/m per channel), backscatter and blur factors
    turbid_attenuation_rgb_per_m: tuple[float, ...] = field((1.0, 1.1, 1.1), _rgb, "[r, g, b], non-negative 1/m")
    turbid_backscatter_gain: float = field(6.0, lambda v: v >= 0, "non-negative")
    turbid_blur_gain: float = field(4.0, lambda v: v >= 0, "non-negative")

    def at_turbidity(self, turbidity: float) -> tuple[np.ndarray, np.ndarray, float]:
        """(beta_rgb 1/m, backscatter B_inf per unit illumination (rgb), blur px per m) at `turbidity`."""
        if not 0 <= turbidity <= 1:
            raise ValueError(f"turbidity {turbidity} is not in [0, 1]")
        beta = np.asarray(self.attenuation_rgb_per_m) + turbidity * np.asarray(self.turbid_attenuation_rgb_per_m)
        strength = self.backscatter_strength * (1 + turbidity * self.turbid_backscatter_gain)
        veil = strength * np.asarray(self.backscatter_rgb)
        return beta, veil, self.blur_px_per_m * (1 + turbidity * self.turbid_blur_gain)


@lru_cache(maxsize=8)
def _pixel_rays_cached(K_bytes: bytes, D_bytes: bytes, size_wh: tuple[int, int]) -> np.ndarray:
    K = np.frombuffer(K_bytes).reshape(3, 3)
    D = np.frombuffer(D_bytes)
    w, h = size_wh
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pix = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    xy = cv2.undistortPoints(pix, K, D, None, None, None, crit).reshape(-1, 2)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    rays.setflags(write=False)
    return rays


def pixel_rays(K, D, size_wh) -> np.ndarray:
    """Unit ray (h*w, 3) in the camera frame through each pixel centre (row-major), distortion
    removed; cached per (K, D, size)."""
    K = np.ascontiguousarray(K, np.float64)
    D = np.ascontiguousarray(np.ravel(D), np.float64)
    return _pixel_rays_cached(K.tobytes(), D.tobytes(), (int(size_wh[0]), int(size_wh[1])))


def render_view(world, T_world_cam, calib_K, calib_D, size_wh, water: WaterConfig, turbidity: float,
                exposure_s: float, rng: np.random.Generator, T_world_body=None) -> tuple[np.ndarray, np.ndarray]:
    """(image_bgr uint8 (h, w, 3), depth_m float32 (h, w)) of one camera at pose T_world_cam
    (camera frame x right, y down, z forward to world NED). depth_m is the z (optical-axis)
    depth, inf where nothing is hit within water.max_range_m. Lamps sit at
    water.lamp_positions_m in the body frame at T_world_body (the camera frame when None)."""
    w, h = int(size_wh[0]), int(size_wh[1])
    rays_cam = pixel_rays(calib_K, calib_D, (w, h))
    T_wc = np.asarray(T_world_cam, np.float64)
    origin = T_wc[:3, 3]
    R = T_wc[:3, :3]
    dirs = rays_cam[:, :1] * R[:, 0] + rays_cam[:, 1:2] * R[:, 1] + rays_cam[:, 2:] * R[:, 2]  # R @ ray, fast
    rng_m, normal = world.raycast(origin[None, :], dirs, water.max_range_m)
    hit = np.isfinite(rng_m)
    fx = float(np.mean(np.asarray(calib_K)[[0, 1], [0, 1]]))
    radiance = _radiance(world, origin, dirs, rng_m, normal, hit, fx, water, turbidity,
                         T_wc if T_world_body is None else np.asarray(T_world_body, np.float64))
    _, _, blur_per_m = water.at_turbidity(turbidity)
    sigma_px = np.where(hit, rng_m, water.max_range_m) * blur_per_m
    image = _blur_by_range(radiance.reshape(h, w, 3), sigma_px.reshape(h, w))
    image = _sensor(image, exposure_s, water, rng)
    depth = np.where(hit, rng_m * rays_cam[:, 2], np.inf).astype(np.float32).reshape(h, w)
    return image[:, :, ::-1].copy(), depth


def render_pair(world, T_world_left, calib, water: WaterConfig, turbidity: float, exposure_s: float,
                rng: np.random.Generator, T_world_body=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(left_bgr, right_bgr, depth_left_m) of a stereo rig `calib` (stereo_rig StereoCalibration,
    X_right = R X_left + T in metres) whose left camera is at T_world_left."""
    T_right_left = np.eye(4)
    T_right_left[:3, :3], T_right_left[:3, 3] = calib.R, np.ravel(calib.T)
    T_world_right = np.asarray(T_world_left, np.float64) @ np.linalg.inv(T_right_left)
    body = T_world_left if T_world_body is None else T_world_body
    size = tuple(calib.image_size)
    left, depth = render_view(world, T_world_left, calib.K1, calib.D1, size, water, turbidity, exposure_s, rng, body)
    right, _ = render_view(world, T_world_right, calib.K2, calib.D2, size, water, turbidity, exposure_s, rng, body)
    return left, right, depth


def _radiance(world, origin, dirs, rng_m, normal, hit, fx, water, turbidity, T_world_body) -> np.ndarray:
    """Linear RGB radiance (N, 3) reaching the camera along each ray."""
    beta, veil, _ = water.at_turbidity(turbidity)
    lamps = np.asarray(water.lamp_positions_m, np.float64).reshape(-1, 3) @ T_world_body[:3, :3].T + T_world_body[:3, 3]
    axis = T_world_body[:3, :3] @ np.asarray(water.lamp_axis, np.float64)
    axis /= np.linalg.norm(axis)
    # B_inf: the water column lit by daylight at the camera's depth and by the lamps.
    veil_inf = veil * (water.daylight * np.exp(-beta * max(origin[2], 0.0)) + 0.25 * water.lamp_power * len(lamps))
    albedo = np.zeros((len(dirs), 3))
    if hit.any():
        r = rng_m[hit]
        albedo[hit] = world.reflectance(origin + dirs[hit] * r[:, None], footprint_m=r / fx)
    out = np.empty((len(dirs), 3), np.float32)
    run_rows(_shade_rows, len(dirs), origin, dirs, rng_m, normal, albedo, beta, veil_inf, water.daylight, lamps,
             axis, water.lamp_power, water.lamp_beam_exponent, out)
    return out


@nb.njit(cache=True, nogil=True)
def _shade_rows(lo, hi, origin, dirs, rng_m, normal, albedo, beta, veil_inf, daylight, lamps, axis, power,
                exponent, out):
    """Rows lo..hi: albedo * irradiance * transmission + B_inf * (1 - transmission) into out (N, 3)."""
    for i in range(lo, hi):  # scalars only: no array allocation per pixel
        r = rng_m[i]
        if not np.isfinite(r):
            for c in range(3):
                out[i, c] = veil_inf[c]
            continue
        pn, pe, pz = origin[0] + r * dirs[i, 0], origin[1] + r * dirs[i, 1], origin[2] + r * dirs[i, 2]
        nn, ne, nz = normal[i, 0], normal[i, 1], normal[i, 2]
        sun = daylight * max(-nz, 0.0)
        lamp_r = lamp_g = lamp_b = 0.0
        for k in range(lamps.shape[0]):
            vn, ve, vz = pn - lamps[k, 0], pe - lamps[k, 1], pz - lamps[k, 2]
            dl = np.sqrt(vn * vn + ve * ve + vz * vz)
            cos_in = -(nn * vn + ne * ve + nz * vz) / dl
            cos_ax = (axis[0] * vn + axis[1] * ve + axis[2] * vz) / dl
            if cos_in > 0 and cos_ax > 0:
                e = power * cos_ax ** exponent * cos_in / max(dl, 0.05) ** 2
                lamp_r += e * np.exp(-beta[0] * dl)
                lamp_g += e * np.exp(-beta[1] * dl)
                lamp_b += e * np.exp(-beta[2] * dl)
        depth = max(pz, 0.0)
        for c, lamp in ((0, lamp_r), (1, lamp_g), (2, lamp_b)):
            t = np.exp(-beta[c] * r)
            irr = sun * np.exp(-beta[c] * depth) + lamp
            out[i, c] = albedo[i, c] * irr * t + veil_inf[c] * (1.0 - t)


def _blur_by_range(image: np.ndarray, sigma_px: np.ndarray) -> np.ndarray:
    """Per-pixel Gaussian blur of sigma_px: images blurred at BLUR_LEVELS_PX, blended with
    piecewise-linear (hat) weights in sigma."""
    levels = BLUR_LEVELS_PX
    s = np.clip(sigma_px, 0, levels[-1]).astype(np.float32)
    out = np.zeros_like(image)
    for i, level in enumerate(levels):
        lo, hi = levels[max(i - 1, 0)], levels[min(i + 1, len(levels) - 1)]
        below = (s - lo) / (level - lo) if level > lo else (s <= level).astype(np.float32)
        above = (hi - s) / (hi - level) if hi > level else (s >= level).astype(np.float32)
        weight = np.clip(np.where(s <= level, below, above), 0, 1)
        if weight.any():
            blurred = image if level == 0 else cv2.GaussianBlur(image, (0, 0), level)
            out += blurred * weight[:, :, None]
    return out


def _sensor(radiance: np.ndarray, exposure_s: float, water: WaterConfig, rng) -> np.ndarray:
    """8-bit image from linear radiance: exposure, shot and read noise, gamma."""
    signal = np.clip(radiance * (exposure_s / water.full_scale_exposure_s), 0, None)
    noise = np.sqrt(signal / water.full_well_e + water.read_noise ** 2)
    signal = signal + noise * rng.standard_normal(signal.shape, dtype=np.float32)
    encoded = np.clip(signal, 0, 1) ** (1.0 / water.gamma)
    return np.rint(encoded * 255).astype(np.uint8)
