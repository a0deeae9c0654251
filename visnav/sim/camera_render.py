"""Camera images of the simulated world with underwater image formation.

Per pixel, in one numba kernel that casts the ray, textures and lights the hit (pinhole camera
with OpenCV distortion, rays precomputed once per K, D and size):
  radiance_c = albedo_c * E_c * exp(-beta_c r) + B_c (1 - exp(-beta_c r))
with r the range along the ray, beta_c the attenuation per colour channel, E_c the irradiance
at the surface point (down-welling daylight attenuated over its depth, plus the vehicle's lamps:
cos^k beam pattern, inverse-square fall-off and attenuation over the lamp-to-point path,
Lambert incidence) and B_c the veiling light of the water (backscatter colour and strength,
lit by daylight at the camera's depth and by the lamps); exp(-beta x) comes from a table
(2 cm steps, relative error about 1e-4). Forward scattering blurs with a Gaussian whose sigma
grows with range. The sensor converts radiance x exposure to electrons (shot noise), adds read
noise, and encodes with a gamma to 8 bits (a 16-bit table). Turbidity in [0, 1] raises
attenuation, backscatter and blur (0: the clear-water values, 1: cameras nearly useless).
After Jaffe (1990) and Akkaynak & Treibitz (2018, the revised formation model), much
simplified: no shadows, single scattering only. Moving bodies (`visnav.sim.moving`), given per
render as rows, are intersected in the same kernel and occlude what lies behind them.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numba as nb
import numpy as np

from stereo_rig.core.config import field, non_negative, positive
from visnav.sim.moving import COLUMNS as BODY_COLUMNS
from visnav.sim.noise import FAST
from visnav.sim.raycast import HIT_BODY, HIT_NONE, HIT_STRUCTURE, HIT_TERRAIN, cast_one, ellipsoid_hit
from visnav.sim.texture import STRUCTURE, WALL, albedo_at, body_albedo_at, terrain_material
from visnav.sim.threads import run_rows

BLUR_LEVELS_PX = (0.0, 0.7, 1.4, 2.8, 5.6)  # Gaussian sigmas blended per pixel by range
ATTENUATION_STEP_M = 0.02  # spacing of the exp(-beta x) table (relative error about 1e-4)


def _rgb(v):
    return len(v) == 3 and all(x >= 0 for x in v)


@dataclass(frozen=True)
class WaterConfig:
    """The `[water]` section of a scenario: water optics, lamps and sensor. Colours are linear
    RGB triples; lamp positions in the body frame (FRD, metres), or in the camera frame when a
    render is given no body pose."""
    attenuation_rgb_per_m: tuple[float, ...] = field((0.40, 0.10, 0.16), _rgb, "[r, g, b], non-negative 1/m")
    backscatter_rgb: tuple[float, ...] = field((0.10, 0.45, 0.50), _rgb, "[r, g, b], non-negative")
    backscatter_strength: float = field(0.12, non_negative)
    daylight: float = field(0.8, lambda v: v >= 0, "irradiance at the surface, non-negative")
    lamp_positions_m: tuple[tuple[float, ...], ...] = field(
        ((0.25, -0.25, 0.15), (0.25, 0.25, 0.15)), lambda rows: all(len(r) == 3 for r in rows),
        "rows [x, y, z] in the body frame")
    lamp_axis: tuple[float, ...] = field((0.0, 0.0, 1.0), lambda v: len(v) == 3 and any(v), "[x, y, z], not zero")
    lamp_power: float = field(2.5, lambda v: v >= 0, "irradiance at 1 m on the axis, non-negative")
    lamp_beam_exponent: float = field(2.0, lambda v: v >= 0, "cos^k fall-off off the axis, non-negative")
    blur_px_per_m: float = field(0.3, lambda v: v >= 0, "Gaussian sigma in px per metre of range")
    max_range_m: float = field(30.0, positive)
    full_scale_exposure_s: float = field(0.015, lambda v: v > 0, "exposure at which radiance 1 saturates, positive")
    full_well_e: float = field(8000.0, lambda v: v > 0, "electrons at full scale (shot noise), positive")
    read_noise: float = field(0.003, lambda v: v >= 0, "read noise, fraction of full scale, non-negative")
    gamma: float = field(2.2, lambda v: 1 <= v <= 3, "1 to 3")
    # what turbidity 1 adds: attenuation (1/m per channel), backscatter and blur factors
    turbid_attenuation_rgb_per_m: tuple[float, ...] = field((1.0, 1.1, 1.1), _rgb, "[r, g, b], non-negative 1/m")
    turbid_backscatter_gain: float = field(6.0, non_negative)
    turbid_blur_gain: float = field(4.0, non_negative)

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
                exposure_s: float, rng: np.random.Generator, T_world_body=None,
                bodies=None) -> tuple[np.ndarray, np.ndarray]:
    """(image_bgr uint8 (h, w, 3), depth_m float32 (h, w)) of one camera at pose T_world_cam
    (camera frame x right, y down, z forward to world NED). depth_m is the z (optical-axis)
    depth, inf where nothing is hit within water.max_range_m. Lamps sit at
    water.lamp_positions_m in the body frame at T_world_body (the camera frame when None).
    bodies: the moving bodies at this image's time (`moving.body_rows`), or None."""
    w, h = int(size_wh[0]), int(size_wh[1])
    rays_cam = pixel_rays(calib_K, calib_D, (w, h))
    T_wc = np.asarray(T_world_cam, np.float64)
    origin = np.ascontiguousarray(T_wc[:3, 3])
    fx = float(np.mean(np.asarray(calib_K)[[0, 1], [0, 1]]))
    beta, veil_inf, lamps, axis = _lighting(origin, water, turbidity,
                                            T_wc if T_world_body is None else np.asarray(T_world_body, np.float64))
    bodies = np.zeros((0, BODY_COLUMNS)) if bodies is None else np.ascontiguousarray(bodies, np.float64)
    if bodies.ndim != 2 or bodies.shape[1] != BODY_COLUMNS:
        raise ValueError(f"bodies must be (M, {BODY_COLUMNS}) rows (moving.body_rows), got {bodies.shape}")
    radiance_bgr = np.empty((h * w, 3), np.float32)
    sigma_px, depth = np.empty(h * w, np.float32), np.empty(h * w, np.float32)
    run_rows(_render_rows, h * w, origin, np.ascontiguousarray(T_wc[:3, :3]), rays_cam, float(water.max_range_m),
             *world.geometry, world.material, world.texture, fx, beta, *_attenuation_table(beta, water.max_range_m),
             veil_inf, float(water.daylight), lamps, axis, float(water.lamp_power), float(water.lamp_beam_exponent),
             float(water.at_turbidity(turbidity)[2]), bodies, radiance_bgr, sigma_px, depth)
    image = _blur_by_range(radiance_bgr.reshape(h, w, 3), sigma_px.reshape(h, w))
    return _sensor(image, exposure_s, water, rng), depth.reshape(h, w)


def render_pair(world, T_world_left, calib, water: WaterConfig, turbidity: float, exposure_s: float,
                rng: np.random.Generator, T_world_body=None, bodies=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(left_bgr, right_bgr, depth_left_m) of a stereo rig `calib` (stereo_rig StereoCalibration,
    X_right = R X_left + T in metres) whose left camera is at T_world_left; both see `bodies`
    (`moving.body_rows`, or None) as they are at that time."""
    T_right_left = np.eye(4)
    T_right_left[:3, :3], T_right_left[:3, 3] = calib.R, np.ravel(calib.T)
    T_world_right = np.asarray(T_world_left, np.float64) @ np.linalg.inv(T_right_left)
    body = T_world_left if T_world_body is None else T_world_body
    size = tuple(calib.image_size)
    left, depth = render_view(world, T_world_left, calib.K1, calib.D1, size, water, turbidity, exposure_s, rng, body,
                              bodies)
    right, _ = render_view(world, T_world_right, calib.K2, calib.D2, size, water, turbidity, exposure_s, rng, body,
                           bodies)
    return left, right, depth


def _lighting(origin, water, turbidity, T_world_body):
    """(beta_rgb 1/m, B_inf rgb, lamp positions (L, 3) world NED, unit lamp axis in the world)."""
    beta, veil, _ = water.at_turbidity(turbidity)
    lamps = np.asarray(water.lamp_positions_m, np.float64).reshape(-1, 3) @ T_world_body[:3, :3].T + T_world_body[:3, 3]
    axis = T_world_body[:3, :3] @ np.asarray(water.lamp_axis, np.float64)
    # B_inf: the water column lit by daylight at the camera's depth and by the lamps.
    veil_inf = veil * (water.daylight * np.exp(-beta * max(origin[2], 0.0)) + 0.25 * water.lamp_power * len(lamps))
    return beta, veil_inf, np.ascontiguousarray(lamps), axis / np.linalg.norm(axis)


@nb.njit(cache=True, error_model="numpy", nogil=True)
def _render_rows(lo, hi, origin, R, rays, max_range, grid, n0, e0, spacing, outside_z, tiles, slopes, tile,
                 boxes, cylinders, walls, has_walls, z_top, material, tex, fx, beta, atten, per_step, veil_inf,
                 daylight, lamps, axis, power, exponent, blur_per_m, bodies, out_bgr, sigma_px, depth):
    """Pixels lo..hi: cast the ray (world, then the moving bodies), texture and light the hit, write
    linear BGR radiance, blur sigma (px) and z-depth (inf: no hit)."""
    o = (origin[0], origin[1], origin[2])
    for i in range(lo, hi):  # scalars only: no array allocation per pixel
        x, y, z = rays[i, 0], rays[i, 1], rays[i, 2]
        d = (R[0, 0] * x + R[0, 1] * y + R[0, 2] * z, R[1, 0] * x + R[1, 1] * y + R[1, 2] * z,
             R[2, 0] * x + R[2, 1] * y + R[2, 2] * z)
        r, nn, ne, nz, what = cast_one(o, d, max_range, grid, n0, e0, spacing, outside_z, tiles, slopes, tile,
                                       boxes, cylinders, walls, has_walls, z_top)
        hit_body = -1
        for k in range(bodies.shape[0]):
            tb, bn, be, bz = ellipsoid_hit(o, d, bodies, k)
            if tb < min(r, max_range):
                r, nn, ne, nz, what, hit_body = tb, bn, be, bz, HIT_BODY, k
        if what == HIT_NONE:
            for c in range(3):
                out_bgr[i, 2 - c] = veil_inf[c]
            sigma_px[i], depth[i] = max_range * blur_per_m, np.inf
            continue
        pn, pe, pz = o[0] + r * d[0], o[1] + r * d[1], o[2] + r * d[2]
        if what == HIT_BODY:
            albedo = _body_albedo(bodies, hit_body, pn, pe, pz, r / fx, tex)
        else:
            if what == HIT_TERRAIN:
                m = terrain_material(material, n0, e0, spacing, pn, pe)
            else:
                m = STRUCTURE if what == HIT_STRUCTURE else WALL
            albedo = albedo_at(pn, pe, pz, r / fx, m, what == HIT_TERRAIN, tex)
        irr = _irradiance(pn, pe, pz, nn, ne, nz, beta, atten, per_step, daylight, lamps, axis, power, exponent)
        t = _transmission(beta, atten, per_step, r)
        for c in range(3):
            out_bgr[i, 2 - c] = albedo[c] * irr[c] * t[c] + veil_inf[c] * (1.0 - t[c])
        sigma_px[i], depth[i] = r * blur_per_m, r * z


@nb.njit(cache=True, error_model="numpy")
def _body_albedo(bodies, k, pn, pe, pz, fp, tex):
    """Albedo (r, g, b) of body row k at the world point (pn, pe, pz): its texture in its own frame."""
    qn, qe, qz = pn - bodies[k, 0], pe - bodies[k, 1], pz - bodies[k, 2]
    seed = bodies[k, 19]
    x = bodies[k, 3] * qn + bodies[k, 6] * qe + bodies[k, 9] * qz + seed
    y = bodies[k, 4] * qn + bodies[k, 7] * qe + bodies[k, 10] * qz + seed
    z = bodies[k, 5] * qn + bodies[k, 8] * qe + bodies[k, 11] * qz
    return body_albedo_at(x, y, z, fp, bodies[k, 15], bodies[k, 16], bodies[k, 17], bodies[k, 18], tex)


def _attenuation_table(beta, max_range_m: float) -> tuple[np.ndarray, float]:
    """(exp(-beta x) (n, 3) at x = k * ATTENUATION_STEP_M up to twice max_range_m, 1 / step),
    the table `_transmission` interpolates."""
    x = np.arange(int(2 * max_range_m / ATTENUATION_STEP_M) + 8) * ATTENUATION_STEP_M
    return np.exp(-x[:, None] * np.asarray(beta, np.float64)), 1.0 / ATTENUATION_STEP_M


@nb.njit(cache=True, error_model="numpy")
def _transmission(beta, atten, per_step, x):
    """exp(-beta_c x) (r, g, b) for a path of x metres: linear in the table atten (rows at
    x = k / per_step), exact beyond it."""
    u = x * per_step
    k = int(u)
    if k >= atten.shape[0] - 1:
        return np.exp(-beta[0] * x), np.exp(-beta[1] * x), np.exp(-beta[2] * x)
    a = u - k
    return (atten[k, 0] + a * (atten[k + 1, 0] - atten[k, 0]), atten[k, 1] + a * (atten[k + 1, 1] - atten[k, 1]),
            atten[k, 2] + a * (atten[k + 1, 2] - atten[k, 2]))


@nb.njit(cache=True, error_model="numpy", fastmath=FAST)
def _irradiance(pn, pe, pz, nn, ne, nz, beta, atten, per_step, daylight, lamps, axis, power, exponent):
    """(r, g, b) irradiance at a surface point with normal (nn, ne, nz): daylight attenuated
    over the depth, plus the lamps (cos^k beam, inverse square, attenuated, Lambert)."""
    sun = daylight * max(-nz, 0.0)
    t = _transmission(beta, atten, per_step, max(pz, 0.0))
    out_r, out_g, out_b = sun * t[0], sun * t[1], sun * t[2]
    for k in range(lamps.shape[0]):
        vn, ve, vz = pn - lamps[k, 0], pe - lamps[k, 1], pz - lamps[k, 2]
        dl = np.sqrt(vn * vn + ve * ve + vz * vz)
        cos_in = -(nn * vn + ne * ve + nz * vz) / dl
        cos_ax = (axis[0] * vn + axis[1] * ve + axis[2] * vz) / dl
        if cos_in > 0 and cos_ax > 0:
            beam = cos_ax * cos_ax if exponent == 2.0 else cos_ax ** exponent
            e = power * beam * cos_in / max(dl, 0.05) ** 2
            t = _transmission(beta, atten, per_step, dl)
            out_r += e * t[0]
            out_g += e * t[1]
            out_b += e * t[2]
    return out_r, out_g, out_b


def _blur_by_range(image: np.ndarray, sigma_px: np.ndarray) -> np.ndarray:
    """Per-pixel Gaussian blur of sigma_px: images blurred at BLUR_LEVELS_PX, blended with
    piecewise-linear (hat) weights in sigma; only the levels some pixel needs are blurred."""
    levels = BLUR_LEVELS_PX
    h, w = sigma_px.shape
    s_min, s_max = float(sigma_px.min()), float(sigma_px.max())
    out = np.zeros_like(image)
    for i, level in enumerate(levels):
        lo, hi = levels[max(i - 1, 0)], levels[min(i + 1, len(levels) - 1)]
        if (s_max > lo and s_min < hi) or s_min <= level <= s_max or (i == len(levels) - 1 and s_max >= level):
            blurred = image if level == 0 else cv2.GaussianBlur(image, (0, 0), level)
            run_rows(_add_weighted, h * w, out.reshape(-1, 3), blurred.reshape(-1, 3), sigma_px.reshape(-1), lo, level,
                     hi, levels[-1])
    return out


@nb.njit(cache=True, error_model="numpy", nogil=True)
def _add_weighted(first, last, out, blurred, sigma_px, lo, level, hi, top):
    """Pixels first..last: out += blurred x the hat weight of `level` (neighbours lo, hi) at sigma_px."""
    for i in range(first, last):
        s = min(max(sigma_px[i], 0.0), top)
        if s <= level:
            w = (s - lo) / (level - lo) if level > lo else 1.0
        else:
            w = (hi - s) / (hi - level) if hi > level else 1.0
        w = min(max(w, 0.0), 1.0)
        if w > 0.0:
            for c in range(3):
                out[i, c] += w * blurred[i, c]


@lru_cache(maxsize=4)
def _gamma_lut(gamma: float) -> np.ndarray:
    """8-bit code of each of 65536 equal steps of linear signal in [0, 1]."""
    return np.rint(255 * np.linspace(0.0, 1.0, 65536) ** (1.0 / gamma)).astype(np.uint8)


def _sensor(radiance: np.ndarray, exposure_s: float, water: WaterConfig, rng) -> np.ndarray:
    """8-bit image from linear radiance: exposure, shot and read noise, gamma (a 16-bit table)."""
    noise = rng.standard_normal(radiance.shape, dtype=np.float32)
    out = np.empty(radiance.shape, np.uint8)
    run_rows(_sensor_rows, radiance.size, radiance.reshape(-1), noise.reshape(-1),
             exposure_s / water.full_scale_exposure_s, 1.0 / water.full_well_e, water.read_noise ** 2,
             _gamma_lut(float(water.gamma)), out.reshape(-1))
    return out


@nb.njit(cache=True, error_model="numpy", nogil=True)
def _sensor_rows(lo, hi, radiance, noise, gain, per_electron, read_var, lut, out):
    """Values lo..hi: out = lut[signal + sqrt(signal / full well + read noise^2) x noise], clipped to [0, 1]."""
    for i in range(lo, hi):
        s = max(radiance[i] * gain, 0.0)
        s = min(max(s + np.sqrt(s * per_electron + read_var) * noise[i], 0.0), 1.0)
        out[i] = lut[int(s * 65535.0 + 0.5)]
