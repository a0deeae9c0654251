"""Spectral registration of two point clouds: no initial guess, robust to moving content in part of the view.

After the spectral registration with multilayer resampling (SRMR, Bülow & Birk) that
`../shared/papers/spectral-registration-dynamic-content.txt` evaluates on scans with a moving diver: both
clouds are voxelised on one grid; the magnitude of the 3D Fourier transform, which a translation does not
change, gives the rotation; 3D phase correlation of the re-rotated source gives the translation. Here:

- Grid: `size`^3 cells of `voxel_m` centred on the source's median point, the same for both clouds. Each
  point is splatted trilinearly with a weight: 1, or `occupancy` plus its standardised intensity, times an
  optional area weight (`view_weights`: a depth map's samples near the camera stand for less surface),
  times a radial taper about the centre (flat to 0.35 of the side, cosine to 0 at 0.5). The taper is
  symmetric about the rotation centre, so it does not bias the rotation, and it removes the grid's and
  the footprints' outer edges.
- Spectrum: log |F| less the log of the splat's transfer function (fixed to the grid's axes, it would pull
  every angle to zero); only the half with k_z >= 0 (|F| is even).
- Yaw (about the grid's z axis): |F| on spherical layers of radius 0.2 to 0.8 of Nyquist, one per frequency
  bin (the paper's N1, N2), each on rings of elevation 0 to 60 deg; a yaw is a cyclic shift along azimuth,
  measured by the correlation of all rings at once. |F| cannot tell yaw from yaw + 180 deg for a surface
  like a seabed, so both are tried and the stronger translation peak wins.
- Roll and pitch (small): the paper's rectangular resampling of each layer about the z pole, here at the
  directions Rx(a) Ry(b) z for a, b within +-`tilt_range_deg`. A roll shifts this pattern along a exactly, a
  pitch shifts it along b only approximately (the paper's section 5.7 describes the error, which grows with
  both). 2D correlation of the windowed patches. The paper's look-up-table correction is not done.
- Translation: the source rotated about the grid centre and re-voxelised (rather than the spectrum rotated,
  as the paper advises), 3D correlation with the target, parabolic sub-voxel peak.
- Every correlation divides the cross-power spectrum by |cross-power|^0.5, not by |cross-power| (phase
  correlation): on smooth spectra full whitening snapped the angles to zero, and for the translation it
  let the content with the cleaner phase win every frequency (a body 1 m from the camera has a third of
  the seabed's depth noise), which erased the seabed's peak instead of leaving a second one.
- Not in the paper: `polish` then maximises the translation peak over roll, pitch and yaw by parabolic line
  searches (steps 0.5 then 0.2 deg). The peak is a smooth, symmetric function of the rotation error, so
  this takes the resampling's error of 0.2 to 1 deg down to about 0.1 deg. `coarse_to_fine` (size >= 128)
  finds the rotation at half the size first: the coarser grid keeps to the static scene more often.

Measured (tests/test_spectral_registration.py, benchmarks/map_moving.py): a textured height field moved by
a few degrees (or 150 deg of yaw) and centimetres comes back within 0.4 deg and 6 mm at size 64 (1 s); on
simulated stereo clouds 2 m over the seabed, 0.1-0.2 deg and 3-5 mm (median) with a diver covering up to
30 % of the view, which captures it in 3 of 8 pairs at 30 %, 1 of 8 at 20 %.

Frames: both clouds in one metric frame (for `visnav map`, world NED: the seabed's normal is near z). The
transform returned takes source points to the target: x_target = R x_source + t.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.fft as sfft
from scipy import ndimage

from stereo_rig.core.errors import VisnavError

MIN_POINTS = 50
LAYERS = (0.2, 0.8)                     # spherical layers, radii as shares of Nyquist (size / 2 bins)
MAX_ELEVATION_DEG = 60.0                # rings of the yaw descriptor
TAPER = (0.35, 0.5)                     # radial taper of the point weights, shares of the grid side
WHITEN_ANGLE, WHITEN_SHIFT = 0.5, 0.5   # cross-power / |cross-power|^p (1: phase correlation, 0: plain)
POLISH_STEPS_DEG = (0.5, 0.2)
WORKERS = -1                            # FFT threads: all cores


class SpectralRegistrationError(VisnavError):
    """Inputs that cannot be registered (shape, too few points, no overlap, bad settings)."""


@dataclass(frozen=True)
class SpectralResult:
    """transform: 4x4, x_target = R x_source + t (m). rpy_deg: (roll, pitch, yaw) of R = Rz Ry Rx, degrees.
    peak: the translation phase correlation's peak (1: identical grids, near 0: no match); peak_ratio: the peak
    over the highest value more than 2 voxels from it (a second surface moving otherwise gives a second peak);
    yaw_peak, tilt_peak: the angular correlations' peaks (1: a perfect match); source_in_grid,
    target_in_grid: shares of the points within the taper."""
    transform: np.ndarray
    rpy_deg: tuple[float, float, float]
    peak: float
    peak_ratio: float
    yaw_peak: float
    tilt_peak: float
    source_in_grid: float
    target_in_grid: float
    voxel_m: float
    size: int


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _about(R: np.ndarray, centre: np.ndarray, t=np.zeros(3)) -> np.ndarray:
    """4x4 of x -> R (x - centre) + centre + t."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, centre + t - R @ centre
    return T


def _check_points(points, name: str) -> np.ndarray:
    p = np.asarray(points, np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise SpectralRegistrationError(f"{name}: expected an (N, 3) array of points, got shape {p.shape}")
    if not np.isfinite(p).all():
        raise SpectralRegistrationError(f"{name}: holds NaN or infinite coordinates")
    if len(p) < MIN_POINTS:
        raise SpectralRegistrationError(f"{name}: {len(p)} points, at least {MIN_POINTS} needed")
    return p


def _grid_weights(values, weights, n: int, name: str, occupancy: float) -> np.ndarray:
    """Per point: (occupancy + standardised value, or 1 without values) x area weight (mean 1)."""
    w = np.ones(n)
    if values is not None:
        v = np.asarray(values, np.float64).reshape(-1)
        if len(v) != n or not np.isfinite(v).all():
            raise SpectralRegistrationError(f"{name}_values: expected {n} finite values, one per point, got {len(v)}")
        w = occupancy + (v - v.mean()) / max(float(v.std()), 1e-12)
    if weights is not None:
        area = np.asarray(weights, np.float64).reshape(-1)
        if len(area) != n or not np.isfinite(area).all() or (area < 0).any() or not area.any():
            raise SpectralRegistrationError(f"{name}_weights: expected {n} finite non-negative weights, not all 0")
        w = w * area / float(area.mean())
    return w


def voxelise(points: np.ndarray, weights: np.ndarray, centre: np.ndarray, voxel_m: float, size: int
             ) -> tuple[np.ndarray, float]:
    """(grid (size^3) float32, share of points within the taper): each point's weight x the radial taper,
    splatted trilinearly; cell (i, j, k) is centred at centre + (index - size / 2) voxel_m."""
    u = (points - centre) / voxel_m + size / 2
    rho = np.linalg.norm(points - centre, axis=1) / (size * voxel_m)
    lo, hi = TAPER
    w = weights * (0.5 + 0.5 * np.cos(np.pi * np.clip((rho - lo) / (hi - lo), 0.0, 1.0)))
    base = np.floor(u).astype(np.int64)
    inside = np.all((base >= 0) & (base < size - 1), axis=1) & (rho < hi)
    base, f, w = base[inside], (u - base)[inside], w[inside]
    taps = np.stack([1 - f, f], -1)                                           # (n, 3 axes, 2 taps)
    m = np.arange(2)
    offsets = ((m[:, None, None] * size + m[None, :, None]) * size + m[None, None, :]).ravel()
    index = ((base[:, 0] * size + base[:, 1]) * size + base[:, 2])[:, None] + offsets
    weight = (w[:, None, None, None] * taps[:, 0, :, None, None] * taps[:, 1, None, :, None]
              * taps[:, 2, None, None, :]).reshape(len(w), 8)
    grid = np.bincount(index.ravel(), weight.ravel(), minlength=size ** 3)
    return grid.reshape(size, size, size).astype(np.float32), float(inside.mean())


def _splat_log_gain(size: int) -> np.ndarray:
    """log of the trilinear splat's transfer function (sinc^2 per axis) on the half spectrum."""
    s = 2 * np.log(np.maximum(np.abs(np.sinc(np.fft.fftshift(np.fft.fftfreq(size)))), 1e-3))
    sz = 2 * np.log(np.maximum(np.abs(np.sinc(np.arange(size // 2 + 1) / size)), 1e-3))
    return s[:, None, None] + s[None, :, None] + sz[None, None, :]


def _log_magnitude(spectrum: np.ndarray) -> np.ndarray:
    """log |F| less the splat's gain, axes 0 and 1 fftshifted, axis 2 the k_z >= 0 half (rfftn)."""
    m = np.abs(np.fft.fftshift(spectrum, axes=(0, 1)))
    return np.log(m + 1e-3 * max(float(m.mean()), 1e-300)) - _splat_log_gain(m.shape[0])


def _sample(mag: np.ndarray, dirs: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """The half spectrum `mag` at radius x direction (bins, dirs with z >= 0): shape radii + dirs.shape[:-1]."""
    c = mag.shape[0] / 2
    pts = radii.reshape(-1, *([1] * (dirs.ndim - 1)), 1) * dirs[None] + np.array([c, c, 0.0])
    coords = np.moveaxis(pts, -1, 0).reshape(3, -1)
    return ndimage.map_coordinates(mag, coords, order=1, mode="nearest").reshape(pts.shape[:-1])


def _layers(size: int) -> np.ndarray:
    half = size / 2
    return np.arange(math.ceil(LAYERS[0] * half), math.floor(LAYERS[1] * half) + 1, dtype=np.float64)


def _subcell(surface: np.ndarray, idx: tuple[int, ...]) -> np.ndarray:
    """Parabolic sub-cell position (wrapped to [-n/2, n/2)) of the maximum at idx."""
    pos = np.array(idx, np.float64)
    c = surface[idx]
    for ax, i in enumerate(idx):
        n = surface.shape[ax]
        a = surface[idx[:ax] + ((i - 1) % n,) + idx[ax + 1:]]
        b = surface[idx[:ax] + ((i + 1) % n,) + idx[ax + 1:]]
        den = a - 2 * c + b
        pos[ax] += float(np.clip(0.5 * (a - b) / den, -0.5, 0.5)) if den < 0 else 0.0
        pos[ax] = (pos[ax] + n / 2) % n - n / 2
    return pos


def _peak(surface: np.ndarray) -> tuple[np.ndarray, float]:
    """(sub-bin position of the maximum, wrapped to [-n/2, n/2), its value)."""
    idx = np.unravel_index(int(np.argmax(surface)), surface.shape)
    return _subcell(surface, idx), float(surface[idx])


def _correlate(fs: np.ndarray, ft: np.ndarray, ndim: int, whiten: float) -> tuple[np.ndarray, float]:
    """(peak position, peak share of a perfect match) of the correlation of descriptors whose FFTs over the
    last `ndim` axes are fs, ft; any leading axes (layers, rings) are averaged."""
    cross = ft * np.conj(fs)
    norm = cross / np.maximum(np.abs(cross), 1e-300) ** whiten
    lead = tuple(range(norm.ndim - ndim))
    mean = norm.mean(axis=lead) if lead else norm
    surface = np.fft.ifftn(mean).real
    pos, value = _peak(surface)
    return pos, value / max(float(np.abs(mean).mean()), 1e-300)


def _yaw(mag_s: np.ndarray, mag_t: np.ndarray) -> tuple[float, float]:
    """(yaw rad of Rz taking the source's spectrum to the target's, peak) from rings of the layers."""
    n_az = 4 * mag_s.shape[0]
    az = np.arange(n_az) * 2 * np.pi / n_az
    el = np.radians(np.linspace(0.0, MAX_ELEVATION_DEG, 7))[:, None]
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.broadcast_to(np.sin(el), (7, n_az))], -1)
    radii = _layers(mag_s.shape[0])
    ring_s, ring_t = _sample(mag_s, dirs, radii), _sample(mag_t, dirs, radii)
    pos, peak = _correlate(np.fft.fft(ring_s - ring_s.mean(-1, keepdims=True)),
                           np.fft.fft(ring_t - ring_t.mean(-1, keepdims=True)), 1, WHITEN_ANGLE)
    return float(pos[0]) * 2 * np.pi / n_az, peak


def _tilt(mag_s: np.ndarray, mag_t: np.ndarray, range_deg: float) -> tuple[float, float, float]:
    """(roll rad, pitch rad, peak) of Rx(roll) Ry(pitch) taking the source's spectrum to the target's, from the
    rectangular resampling of the layers about the z pole."""
    n = mag_s.shape[0]
    step = 2 * math.radians(range_deg) / n
    ang = (np.arange(n) - n / 2) * step
    a, b = np.meshgrid(ang, ang, indexing="ij")
    dirs = np.stack([np.sin(b), -np.sin(a) * np.cos(b), np.cos(a) * np.cos(b)], -1)      # Rx(a) Ry(b) z
    radii = _layers(n)
    window = np.outer(np.hanning(n), np.hanning(n))
    ps, pt = _sample(mag_s, dirs, radii), _sample(mag_t, dirs, radii)
    fs = np.fft.fft2((ps - ps.mean((-2, -1), keepdims=True)) * window)
    ft = np.fft.fft2((pt - pt.mean((-2, -1), keepdims=True)) * window)
    pos, peak = _correlate(fs, ft, 2, WHITEN_ANGLE)
    return float(pos[0]) * step, float(pos[1]) * step, peak


class _Pair:
    """The target's grid spectrum and the source's points on one grid; translations of the source moved by T."""

    def __init__(self, src, src_w, tgt, tgt_w, voxel_m: float, size: int):
        self.src, self.src_w, self.voxel_m, self.size = src, src_w, voxel_m, size
        self.centre = np.median(src, axis=0)
        grid, self.target_share = voxelise(tgt, tgt_w, self.centre, voxel_m, size)
        if not np.any(grid):
            raise SpectralRegistrationError("target_points: none lies on the source's grid (no overlap)")
        self.spectrum_t = sfft.rfftn(grid, workers=WORKERS)
        self.mag_t = _log_magnitude(self.spectrum_t)

    def spectrum(self, T: np.ndarray) -> np.ndarray:
        points = self.src @ T[:3, :3].T + T[:3, 3]
        return sfft.rfftn(voxelise(points, self.src_w, self.centre, self.voxel_m, self.size)[0], workers=WORKERS)

    def magnitude(self, T: np.ndarray) -> np.ndarray:
        return _log_magnitude(self.spectrum(T))

    def shift(self, T: np.ndarray, near: bool = False, ratio: bool = False) -> tuple[np.ndarray, float, float]:
        """(shift m taking the source moved by T to the target, peak, peak ratio or nan) by 3D phase correlation;
        `near`: the peak within 2 cells of zero shift rather than the highest."""
        cross = self.spectrum_t * np.conj(self.spectrum(T))
        magnitude = np.abs(cross)
        cross /= np.maximum(magnitude, 1e-6 * float(magnitude.max()) + 1e-30) ** WHITEN_SHIFT
        # scaled so that identical grids give 1 at zero shift
        surface = sfft.irfftn(cross, s=(self.size,) * 3, workers=WORKERS) / max(float(np.abs(cross).mean()), 1e-30)
        if near:
            box = np.ix_(*[np.arange(-2, 3) % self.size] * 3)
            local = np.unravel_index(int(np.argmax(surface[box])), (5, 5, 5))
            idx = tuple(int(i - 2) % self.size for i in local)
        else:
            idx = np.unravel_index(int(np.argmax(surface)), surface.shape)
        peak, other = float(surface[idx]), math.nan
        if ratio:
            rest = np.roll(surface, tuple(2 - i for i in idx), axis=(0, 1, 2))
            rest[:5, :5, :5] = -np.inf
            other = peak / max(float(rest.max()), 1e-30 * abs(peak) + 1e-300)
        return _subcell(surface, idx) * self.voxel_m, peak, other

    def rotated(self, R: np.ndarray, T: np.ndarray) -> np.ndarray:
        return _about(R, self.centre) @ T

    def shifted(self, T: np.ndarray, near: bool = False) -> np.ndarray:
        return _about(np.eye(3), self.centre, self.shift(T, near)[0]) @ T


def _line_search(f, max_steps: int = 8) -> float:
    """The argument (in steps) of the maximum of f(k) near 0: walk while f rises, then a parabola through the
    best integer step and its neighbours."""
    values = {k: f(k) for k in (-1, 0, 1)}
    best = max(values, key=values.get)
    while best != 0 and abs(best) < max_steps:
        nxt = best + (1 if best > 0 else -1)
        values[nxt] = f(nxt)
        if values[nxt] <= values[best]:
            break
        best = nxt
    a, c, b = values[best - 1], values[best], values[best + 1] if best + 1 in values else f(best + 1)
    den = a - 2 * c + b
    return best + (float(np.clip(0.5 * (a - b) / den, -0.5, 0.5)) if den < 0 else 0.0)


def _polish(pair: _Pair, T: np.ndarray) -> np.ndarray:
    """T (already shifted onto its peak) improved by line searches of that peak over roll, pitch and yaw about
    the grid centre, at each of POLISH_STEPS_DEG, re-centred on the peak after each step size."""
    for step_deg in POLISH_STEPS_DEG:
        d = math.radians(step_deg)
        for axis in (_rx, _ry, _rz):
            x = _line_search(lambda k: pair.shift(pair.rotated(axis(k * d), T), near=True)[1])
            T = pair.rotated(axis(x * d), T)
        T = pair.shifted(T, near=True)
    return T


def view_weights(points, camera_centre) -> np.ndarray:
    """Per-point weights for `spectral_register` when the points sample a depth map evenly in its pixels: the
    squared range from the camera (m^2), proportional to the surface each pixel covers, so that an object near
    the camera, sampled more densely, weighs by its area rather than by its point count."""
    return np.sum((np.asarray(points, np.float64) - np.asarray(camera_centre, np.float64)) ** 2, axis=1)


def spectral_register(source_points, target_points, voxel_m: float, size: int = 64, source_values=None,
                      target_values=None, source_weights=None, target_weights=None, occupancy: float = 0.5,
                      tilt: bool = True, tilt_range_deg: float = 30.0, yaw_ambiguity: bool = True,
                      polish: bool = True, coarse_to_fine: bool = True) -> SpectralResult:
    """Register `source_points` (N, 3) to `target_points` (M, 3), metres in one frame, on a `size`^3 grid of
    `voxel_m` cells centred on the source (its extent should fit in about 0.7 size voxel_m: the taper fades
    points beyond 0.35 of the side and drops them beyond 0.5).

    values: per-point intensities (any scale), standardised and added to `occupancy` as the voxel weight
    (without them a point weighs 1). weights: per-point area weights multiplying that (`view_weights` for
    depth-map samples). `tilt`: estimate roll and pitch (reliable within about a third of `tilt_range_deg`),
    else yaw only. `yaw_ambiguity`: also try yaw + 180 deg. `polish`: refine the rotation on the translation
    peak (module docstring). `coarse_to_fine` (size >= 128): the rotation is found on a grid of half the size
    and twice the voxel, then refined on this one around that solution (the coarse grid holds up better to
    moving content, the fine one is more precise)."""
    src, tgt = _check_points(source_points, "source_points"), _check_points(target_points, "target_points")
    if isinstance(voxel_m, bool) or not isinstance(voxel_m, (int, float)) or not math.isfinite(voxel_m) or voxel_m <= 0:
        raise SpectralRegistrationError(f"voxel_m: {voxel_m!r} must be a positive number of metres")
    if not isinstance(size, (int, np.integer)) or isinstance(size, bool) or size % 2 or not 16 <= size <= 256:
        raise SpectralRegistrationError(f"size: {size!r} must be an even integer from 16 to 256 (64 or 128 usual)")
    if not 5.0 <= tilt_range_deg <= 60.0:
        raise SpectralRegistrationError(f"tilt_range_deg: {tilt_range_deg!r} must be within [5, 60] degrees")
    ws, wt = (_grid_weights(v, w, len(p), name, occupancy) for v, w, p, name in
              ((source_values, source_weights, src, "source"), (target_values, target_weights, tgt, "target")))
    pair = _Pair(src, ws, tgt, wt, float(voxel_m), int(size))
    if coarse_to_fine and size >= 128:
        coarse = spectral_register(src, tgt, 2 * voxel_m, size // 2, source_values, target_values, source_weights,
                                   target_weights, occupancy, tilt, tilt_range_deg, yaw_ambiguity, polish, False)
        T = pair.shifted(coarse.transform, near=True)
        return _finish(pair, _polish(pair, T) if polish else T, coarse.yaw_peak, coarse.tilt_peak, ws)
    yaw, yaw_peak = _yaw(pair.magnitude(np.eye(4)), pair.mag_t)
    hypotheses = []
    for y in [yaw, yaw + np.pi] if yaw_ambiguity else [yaw]:
        T, tilt_peak = pair.rotated(_rz(y), np.eye(4)), 0.0
        if tilt:
            roll, pitch, tilt_peak = _tilt(pair.magnitude(T), pair.mag_t, tilt_range_deg)
            T = pair.rotated(_rx(roll) @ _ry(pitch), T)
        hypotheses.append((pair.shift(T)[1], tilt_peak, T))
    _, tilt_peak, T = max(hypotheses, key=lambda h: h[0])
    T = pair.shifted(T)
    return _finish(pair, _polish(pair, T) if polish else T, yaw_peak, tilt_peak, ws)


def _finish(pair: _Pair, T: np.ndarray, yaw_peak: float, tilt_peak: float, ws: np.ndarray) -> SpectralResult:
    """The result at T after a last shift onto the peak near it."""
    t, peak, ratio = pair.shift(T, near=True, ratio=True)
    T = _about(np.eye(3), pair.centre, t) @ T
    R = T[:3, :3]
    rpy = (math.degrees(math.atan2(R[2, 1], R[2, 2])), math.degrees(-math.asin(max(-1.0, min(1.0, R[2, 0])))),
           math.degrees(math.atan2(R[1, 0], R[0, 0])))
    share = voxelise(pair.src, ws, pair.centre, pair.voxel_m, pair.size)[1]
    return SpectralResult(T, rpy, peak, ratio, yaw_peak, tilt_peak, share, pair.target_share, pair.voxel_m,
                          pair.size)
