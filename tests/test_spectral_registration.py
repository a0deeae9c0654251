"""Spectral registration (recon/spectral_registration.py): known motions of a textured height field recovered
without an initial guess, with and without a moving blob in 30 % of the points; bad inputs refused."""
import math

import numpy as np
import pytest
from scipy import ndimage

from recon.spectral_registration import SpectralRegistrationError, SpectralResult, spectral_register

EXTENT_M = (2.4, 1.8)
VOXEL_M, SIZE = 0.04, 64


def smooth(rng, n, sigma):
    f = ndimage.gaussian_filter(rng.standard_normal((n, n)), sigma, mode="wrap")
    return f / f.std()


@pytest.fixture(scope="module")
def seabed():
    """(points (N, 3), grey levels (N,)): random samples of a 2.4 m x 1.8 m seabed 2 m down (NED), with relief
    (2 cm, features 2 to 30 cm) and a texture of octaves 1 to 32 cm."""
    rng = np.random.default_rng(7)
    n, step = 244, 0.01
    relief = sum(0.6 ** k * smooth(rng, n, 32 / 2 ** k) for k in range(5))
    texture = sum(0.85 ** k * smooth(rng, n, 32 / 2 ** k) for k in range(6))
    xy = (rng.random((30000, 2)) - 0.5) * EXTENT_M
    uv = ((xy + np.array(EXTENT_M) / 2) / step).T
    z = 2.0 + 0.02 * ndimage.map_coordinates(relief, uv, order=1)
    return np.column_stack([xy, z]), ndimage.map_coordinates(texture, uv, order=1)


def transform(rpy_deg, t_m):
    r, p, y = np.radians(rpy_deg)
    Rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    Ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    Rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rz @ Ry @ Rx, t_m
    return T


def errors(T_est, T_true):
    """(rotation deg, RMS displacement mm over the seabed) of T_est against T_true."""
    E = T_est @ np.linalg.inv(T_true)
    angle = math.degrees(math.acos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
    grid = np.stack(np.meshgrid(np.linspace(-1.2, 1.2, 5), np.linspace(-0.9, 0.9, 5), [2.0]), -1).reshape(-1, 3)
    moved = grid @ E[:3, :3].T + E[:3, 3]
    return angle, 1000 * float(np.sqrt(np.mean(np.sum((moved - grid) ** 2, axis=1))))


def views(points, grey, T_true):
    """(source, its grey, target, its grey): overlapping crops (75 %), the source moved by T_true^-1."""
    s, t = points[:, 0] > -0.9, points[:, 0] < 0.9
    source = (points[s] - T_true[:3, 3]) @ T_true[:3, :3]
    return source, grey[s], points[t], grey[t]


def blob(points, grey, centre_ne, share, rng):
    """The seabed with a textured ellipsoidal body 0.7 m above it, holding `share` of the points, that hides
    the seabed under it."""
    a, b, c = 0.45, 0.3, 0.25
    keep = ((points[:, 0] - centre_ne[0]) / a) ** 2 + ((points[:, 1] - centre_ne[1]) / b) ** 2 > 1
    n = int(share / (1 - share) * keep.sum())
    angle, radius = rng.uniform(0, 2 * np.pi, n), np.sqrt(rng.uniform(0, 1, n))
    x, y = radius * np.cos(angle), radius * np.sin(angle)
    body = np.column_stack([centre_ne[0] + a * x, centre_ne[1] + b * y, 1.3 - c * np.sqrt(1 - x * x - y * y)])
    body_grey = np.sin(40 * body[:, 0]) * np.cos(30 * body[:, 1]) + 0.3 * rng.standard_normal(n)
    return np.vstack([points[keep], body]), np.concatenate([grey[keep], body_grey])


@pytest.mark.parametrize("rpy_deg, t_m", [((1.5, -2.0, 3.0), (0.05, -0.04, 0.03)),
                                          ((0.5, 1.0, -150.0), (-0.1, 0.06, -0.02))])
def test_a_known_motion_of_a_textured_height_field_is_recovered_without_a_guess(seabed, rpy_deg, t_m):
    T_true = transform(rpy_deg, t_m)
    source, gs, target, gt = views(*seabed, T_true)
    result = spectral_register(source, target, VOXEL_M, SIZE, source_values=gs, target_values=gt)
    assert isinstance(result, SpectralResult) and result.transform.shape == (4, 4)
    deg, mm = errors(result.transform, T_true)
    assert deg < 0.5 and mm < 12.0
    assert result.rpy_deg == pytest.approx(rpy_deg, abs=0.5)
    assert result.peak > 0.5 and result.peak_ratio > 5 and result.source_in_grid > 0.9


def test_occupancy_alone_registers_the_relief(seabed):
    T_true = transform((1.0, 1.0, 5.0), (0.03, 0.05, -0.02))
    source, _, target, _ = views(*seabed, T_true)
    deg, mm = errors(spectral_register(source, target, VOXEL_M, SIZE).transform, T_true)
    assert deg < 0.5 and mm < 12.0


def test_a_moving_blob_in_30_percent_of_the_points_does_not_move_the_result(seabed):
    rng = np.random.default_rng(1)
    T_true = transform((1.0, -1.5, 2.0), (0.06, -0.04, 0.03))
    points, grey = seabed
    s, t = points[:, 0] > -0.9, points[:, 0] < 0.9
    target, gt = blob(points[t], grey[t], (0.0, 0.0), 0.3, rng)
    moved, gs = blob(points[s], grey[s], (0.3, 0.1), 0.3, rng)          # the blob swam 0.32 m
    source = (moved - T_true[:3, 3]) @ T_true[:3, :3]
    result = spectral_register(source, target, VOXEL_M, SIZE, source_values=gs, target_values=gt)
    deg, mm = errors(result.transform, T_true)
    assert deg < 0.5 and mm < 12.0                                      # following the blob would be 300 mm off
    assert result.peak_ratio > 2                                         # the blob's own peak is the weaker


@pytest.mark.parametrize("args, kwargs, match", [
    ((np.zeros((100, 2)), np.zeros((100, 3)), 0.04), {}, "source_points"),
    ((np.zeros((100, 3)), np.full((100, 3), np.nan), 0.04), {}, "target_points.*NaN"),
    ((np.zeros((10, 3)), np.zeros((100, 3)), 0.04), {}, "at least 50"),
    ((np.zeros((100, 3)), np.zeros((100, 3)), 0.0), {}, "voxel_m"),
    ((np.zeros((100, 3)), np.zeros((100, 3)), True), {}, "voxel_m"),
    ((np.zeros((100, 3)), np.zeros((100, 3)), 0.04), {"size": 63}, "size"),
    ((np.zeros((100, 3)), np.zeros((100, 3)), 0.04), {"size": 512}, "size"),
    ((np.zeros((100, 3)), np.zeros((100, 3)), 0.04), {"source_values": np.zeros(99)}, "source_values"),
    ((np.zeros((100, 3)), np.zeros((100, 3)), 0.04), {"target_weights": -np.ones(100)}, "target_weights"),
    ((np.zeros((100, 3)), np.zeros((100, 3)), 0.04), {"tilt_range_deg": 90.0}, "tilt_range_deg"),
    ((np.zeros((100, 3)), np.full((100, 3), 50.0), 0.04), {}, "no overlap"),
])
def test_bad_inputs_raise_errors_naming_the_argument(args, kwargs, match):
    with pytest.raises(SpectralRegistrationError, match=match):
        spectral_register(*args, **kwargs)
