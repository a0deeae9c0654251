"""Fourier registration of two rendered sonar scans (Fourier-SOFT in 2D, as used for synthetic scan formation).

A scan is an N x N float image `img[ix, iy]` of cell size `cell_m`: axis 0 is the x axis and axis 1 the
y axis of the scan's reference frame (x forward, y right, yaw positive from x towards y), the origin at
the image centre, cell (ix, iy) centred at ((ix - (N-1)/2) cell_m, (iy - (N-1)/2) cell_m).

`register_scans(ref, mov)` finds T_ref_mov = (R(yaw), t): a point p of the moving scan's frame is
R p + t in the reference scan's frame, so that mov(p) ~ ref(R p + t). Rotation first, from the magnitude
spectra (invariant to translation) resampled on a polar grid and correlated along the angle; the magnitude
spectrum of a real image is point-symmetric, so this gives yaw modulo 180 degrees, and both candidates are
tried by phase correlation of the translation, the stronger peak winning. The covariance comes from the
shape of the correlation peaks: a weighted PCA (second moments) of the region around each peak above half
its height. References: Bülow & Birk's spectral registration (../shared/papers/spectral-registration-
dynamic-content.txt) and its 2D use in synthetic scan formation (../shared/papers/sonar-synthetic-scan-
formation-ping360.txt).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from stereo_rig.core.config import field
from stereo_rig.core.errors import VisnavError


class RegistrationError(VisnavError):
    """Scans that cannot be registered (not square, different shapes)."""


@dataclass(frozen=True)
class RegistrationConfig:
    """Settings of the spectral registration ([map.registration] in configs/sonar.toml)."""
    angle_bins: int = field(256, lambda v: 16 <= v <= 4096, "16 to 4096 bins over 180 degrees")
    # Band of the magnitude spectrum used for the rotation, as fractions of the Nyquist radius: the lowest
    # frequencies carry the disc outline of the scan, the highest mostly speckle.
    radius_min_frac: float = field(0.2, lambda v: 0 <= v < 1, "in [0, 1)")
    radius_max_frac: float = field(1.0, lambda v: 0 < v <= 1, "in (0, 1]")
    # Exponent of the cross-power normalisation of the translation: 1 is pure phase correlation,
    # 0 plain cross-correlation.
    whitening: float = field(0.8, lambda v: 0 <= v <= 1, "in [0, 1]")
    # Gaussian low-pass of the cross-power spectrum (sigma in px of the correlation surface): a smooth
    # peak whose shape says how well each direction is constrained.
    peak_smoothing_px: float = field(1.0, lambda v: 0 <= v <= 5, "0 to 5 px")
    peak_radius_px: int = field(6, lambda v: 1 <= v <= 32, "1 to 32 px")
    zero_pad: bool = True               # pad to 2N before phase correlation (no wrap-around of large shifts)
    # With a yaw prior, the rotation peak is looked for only this far from it (modulo 180 degrees): a
    # rectangular tank also matches itself turned by 90 degrees.
    prior_window_deg: float = field(20.0, lambda v: 0 < v <= 90, "in (0, 90]")
    min_cov_px: float = field(0.1, lambda v: v > 0, "positive (px, standard deviation floor)")
    min_cov_deg: float = field(0.1, lambda v: v > 0, "positive (degrees, standard deviation floor)")

    def validate(self, where: str = "") -> None:
        """Raise ConfigError if the spectral band is empty."""
        if self.radius_min_frac >= self.radius_max_frac:
            from stereo_rig.core.config import ConfigError
            raise ConfigError(f"{where}: radius_min_frac must be below radius_max_frac")


@dataclass(frozen=True)
class Registration:
    """T_ref_mov from a registration with its covariance over (x_m, y_m, yaw_rad) in the reference frame.

    `peak` is the translation correlation peak (relative to the surface's standard deviation: a z-score);
    `peak_other` the same for the rejected 180-degree candidate; `yaw_peak` the rotation correlation peak.
    """
    yaw_rad: float
    t_m: np.ndarray
    cov: np.ndarray
    peak: float
    peak_other: float
    yaw_peak: float

    @property
    def distinctness(self) -> float:
        """How much stronger the chosen 180-degree candidate's peak was than the other's (ratio >= 1)."""
        return self.peak / max(self.peak_other, 1e-9)


def radial_window(n: int) -> np.ndarray:
    """An n x n Hann taper in the radius: 1 at the centre, 0 on and beyond the inscribed circle."""
    c = (n - 1) / 2
    ix, iy = np.mgrid[0:n, 0:n]
    r = np.hypot(ix - c, iy - c) / (n / 2)
    return np.where(r < 1, 0.5 + 0.5 * np.cos(np.pi * r), 0.0)


def _prepare(img: np.ndarray) -> np.ndarray:
    """`img` as float64, zero mean inside the disc, tapered to zero at the edge of the disc."""
    img = np.asarray(img, dtype=np.float64)
    if img.ndim != 2 or img.shape[0] != img.shape[1]:
        raise RegistrationError(f"a scan must be a square image, got shape {img.shape}")
    w = radial_window(img.shape[0])
    inside = w > 0
    return np.where(inside, (img - img[inside].mean()) * w, 0.0)


def polar_magnitude(img: np.ndarray, cfg: RegistrationConfig) -> np.ndarray:
    """log(1+|F|) of a prepared image on a (radius, angle) grid, angle in [0, pi) from the x axis to y,
    each radius row normalised to zero mean and unit variance."""
    n = img.shape[0]
    mag = np.fft.fftshift(np.log1p(np.abs(np.fft.fft2(img))))
    c = n // 2                                   # fftshift puts zero frequency at index n // 2
    radii = np.arange(max(1.0, cfg.radius_min_frac * n / 2), cfg.radius_max_frac * n / 2)
    phi = np.arange(cfg.angle_bins) * (np.pi / cfg.angle_bins)
    coords = np.stack([c + radii[:, None] * np.cos(phi)[None], c + radii[:, None] * np.sin(phi)[None]])
    polar = ndimage.map_coordinates(mag, coords, order=1, mode="wrap")
    polar -= polar.mean(axis=1, keepdims=True)
    return polar / np.maximum(polar.std(axis=1, keepdims=True), 1e-12)


def _refine_1d(c_minus: float, c0: float, c_plus: float) -> float:
    """Sub-sample offset (-0.5 to 0.5) of a peak from a parabola through three samples."""
    den = c_minus - 2 * c0 + c_plus
    return 0.0 if den >= 0 else float(np.clip(0.5 * (c_minus - c_plus) / den, -0.5, 0.5))


def _peak_spread(values: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Second moment (PCA covariance) of `offsets` (K, d) weighted by how far `values` (K,) rise above half
    the peak's height over the region's median."""
    base = np.median(values)
    w = np.maximum(values - (base + 0.5 * (values.max() - base)), 0.0)
    if w.sum() <= 0:  # a flat region: no peak, so the whole region is the uncertainty
        w = np.ones_like(values, dtype=float)
    mean = (w[:, None] * offsets).sum(0) / w.sum()
    d = offsets - mean
    return (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0) / w.sum()


def rotation_candidates(ref: np.ndarray, mov: np.ndarray, cfg: RegistrationConfig,
                        yaw_prior_rad: float | None = None) -> tuple[float, float, float]:
    """(yaw_rad in [0, pi), its variance rad^2, peak z-score) of mov relative to ref, modulo pi, from the
    polar magnitude spectra of two prepared images; within prior_window_deg of a prior if given."""
    p_ref, p_mov = polar_magnitude(ref, cfg), polar_magnitude(mov, cfg)
    corr = np.fft.ifft(np.conj(np.fft.fft(p_mov, axis=1)) * np.fft.fft(p_ref, axis=1), axis=1).real.sum(0)
    nb = cfg.angle_bins
    if yaw_prior_rad is None:
        k = int(np.argmax(corr))
    else:
        off = np.remainder(np.arange(nb) * (np.pi / nb) - yaw_prior_rad + np.pi / 2, np.pi) - np.pi / 2
        k = int(np.argmax(np.where(np.abs(off) <= math.radians(cfg.prior_window_deg), corr, -np.inf)))
    sub = _refine_1d(corr[(k - 1) % nb], corr[k], corr[(k + 1) % nb])
    bin_rad = np.pi / nb
    r = max(2, nb // 32)
    idx = (k + np.arange(-r, r + 1)) % nb
    var = _peak_spread(corr[idx], np.arange(-r, r + 1, dtype=float)[:, None])[0, 0] * bin_rad ** 2
    z = (corr[k] - corr.mean()) / max(corr.std(), 1e-12)
    return ((k + sub) * bin_rad) % np.pi, max(var, math.radians(cfg.min_cov_deg) ** 2), float(z)


def rotate_image(img: np.ndarray, yaw_rad: float) -> np.ndarray:
    """J with J(q) = img(R(yaw)^T q): the image content rotated by +yaw about the image centre."""
    n = img.shape[0]
    c = np.full(2, (n - 1) / 2)
    cs, sn = math.cos(yaw_rad), math.sin(yaw_rad)
    rt = np.array([[cs, sn], [-sn, cs]])
    return ndimage.affine_transform(img, rt, offset=c - rt @ c, order=1, mode="constant", cval=0.0)


def phase_correlate(ref: np.ndarray, moved: np.ndarray, cfg: RegistrationConfig) -> tuple[np.ndarray, np.ndarray, float]:
    """(t_px (2,), covariance px^2 (2,2), peak z-score) with moved(q) ~ ref(q + t) for prepared images."""
    n = ref.shape[0]
    size = 2 * n if cfg.zero_pad else n
    f_ref, f_mov = np.fft.fft2(ref, (size, size)), np.fft.fft2(moved, (size, size))
    cross = f_mov * np.conj(f_ref)
    cross /= np.maximum(np.abs(cross), 1e-12) ** cfg.whitening
    if cfg.peak_smoothing_px > 0:
        k = np.fft.fftfreq(size)
        g = np.exp(-2 * (np.pi * cfg.peak_smoothing_px) ** 2 * (k[:, None] ** 2 + k[None] ** 2))
        cross *= g
    surf = np.fft.fftshift(np.fft.ifft2(cross).real)
    c = size // 2
    pk = np.array(np.unravel_index(int(np.argmax(surf)), surf.shape))
    sub = np.array([_refine_1d(*surf[pk[0] - 1:pk[0] + 2, pk[1]]) if 0 < pk[0] < size - 1 else 0.0,
                    _refine_1d(*surf[pk[0], pk[1] - 1:pk[1] + 2]) if 0 < pk[1] < size - 1 else 0.0])
    r = cfg.peak_radius_px
    lo, hi = np.maximum(pk - r, 0), np.minimum(pk + r + 1, size)
    region = surf[lo[0]:hi[0], lo[1]:hi[1]]
    gx, gy = np.mgrid[lo[0]:hi[0], lo[1]:hi[1]]
    inside = np.hypot(gx - pk[0], gy - pk[1]) <= r
    offsets = np.stack([gx[inside], gy[inside]], axis=1).astype(float)
    cov = _peak_spread(region[inside], offsets)
    z = (surf.max() - surf.mean()) / max(surf.std(), 1e-12)
    # The peak of IFFT(F_moved conj F_ref) sits at -t.
    return -(pk + sub - c), cov, float(z)


def register_scans(ref: np.ndarray, mov: np.ndarray, cell_m: float,
                   cfg: RegistrationConfig = RegistrationConfig(), yaw_prior_rad: float | None = None) -> Registration:
    """T_ref_mov between two N x N scans of cell size `cell_m` (layout in the module docstring).

    The 180-degree ambiguity goes to the candidate nearer `yaw_prior_rad` (the dead reckoning's relative
    yaw, far better than 90 degrees over a few turns) when given, else to the stronger translation peak.
    """
    if ref.shape != mov.shape:
        raise RegistrationError(f"scans of different shapes: {ref.shape} and {mov.shape}")
    a, b = _prepare(ref), _prepare(mov)
    yaw0, var_yaw, yaw_peak = rotation_candidates(a, b, cfg, yaw_prior_rad)
    tried = [(yaw, *phase_correlate(a, rotate_image(b, yaw), cfg)) for yaw in (yaw0, yaw0 - np.pi)]
    if yaw_prior_rad is None:
        tried.sort(key=lambda c: -c[3])
    else:
        tried.sort(key=lambda c: abs(math.remainder(c[0] - yaw_prior_rad, 2 * math.pi)))
    (yaw, t_px, cov_px, z), other = tried[0], tried[1][3]
    # J(q) = mov(R^T q) = ref(q + t_px)  =>  mov(p) = ref(R p + t_px): t_px is already T_ref_mov's translation.
    floor = np.eye(2) * cfg.min_cov_px ** 2
    cov = np.zeros((3, 3))
    cov[:2, :2] = (cov_px + floor) * cell_m ** 2
    cov[2, 2] = var_yaw
    return Registration(yaw_rad=float(math.remainder(yaw, 2 * math.pi)), t_m=t_px * cell_m, cov=cov,
                        peak=z, peak_other=float(other), yaw_peak=yaw_peak)
