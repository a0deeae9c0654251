"""Fourier registration of rendered sonar scans: known rotations and translations recovered, peak-shaped
covariance, the 180-degree ambiguity, bad input."""
import math

import numpy as np
import pytest

from stereo_rig.core.config import ConfigError, load_section
from visnav.sonar.registration import RegistrationConfig, RegistrationError, register_scans
from visnav.sonar.synthetic import tank_segments, wall_image

N, CELL_M = 128, 0.05


def compose(a, b):
    """Pose a (x, y, yaw) composed with b."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]])


def scan_pair(segments, ref_pose, rel, rng, noise=0.1):
    """Scans seen from ref_pose and from ref_pose composed with rel, with speckle noise."""
    a = wall_image(segments, ref_pose, N, CELL_M) + noise * rng.rayleigh(1.0, (N, N))
    b = wall_image(segments, compose(ref_pose, rel), N, CELL_M) + noise * rng.rayleigh(1.0, (N, N))
    return a, b


@pytest.mark.parametrize("seed", range(4))
def test_recovers_known_motion_to_a_fraction_of_a_cell(seed):
    rng = np.random.default_rng(seed)
    ref = np.array([1.5 + rng.uniform(-0.3, 0.3), 1.0 + rng.uniform(-0.3, 0.3), rng.uniform(-3, 3)])
    rel = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-math.pi, math.pi)])
    a, b = scan_pair(tank_segments(), ref, rel, rng)
    r = register_scans(a, b, CELL_M)
    assert np.all(np.abs(r.t_m - rel[:2]) < 0.25 * CELL_M)
    assert abs(math.degrees(math.remainder(r.yaw_rad - rel[2], 2 * math.pi))) < 0.5      # 0.25 cell at 1.5 m
    assert r.distinctness > 2


def test_covariance_is_longer_along_a_corridor_than_across():
    corridor_yaw = 0.6                       # corridor direction in the reference scan's frame: -0.6 rad
    segments = np.array([[[-20, -0.6], [20, -0.6]], [[-20, 0.7], [20, 0.7]]], float)
    rng = np.random.default_rng(7)
    a, b = scan_pair(segments, np.array([0, 0, corridor_yaw]), np.array([0.1, 0.1, 0.1]), rng)
    r = register_scans(a, b, CELL_M, yaw_prior_rad=0.1)
    along = np.array([math.cos(-corridor_yaw), math.sin(-corridor_yaw)])
    across = np.array([-along[1], along[0]])
    assert along @ r.cov[:2, :2] @ along > 5 * (across @ r.cov[:2, :2] @ across)
    # Across the corridor the motion is still measured.
    truth_t = np.array([0.1, 0.1])
    assert abs((r.t_m - truth_t) @ across) < 0.5 * CELL_M


def test_yaw_prior_resolves_the_180_degree_ambiguity():
    # A symmetric corridor looks the same turned round: only the prior can tell.
    segments = np.array([[[-20, -0.6], [20, -0.6]], [[-20, 0.6], [20, 0.6]]], float)
    rng = np.random.default_rng(3)
    a, b = scan_pair(segments, np.zeros(3), np.array([0.0, 0.05, 0.2]), rng)
    for prior in (0.2, 0.2 + math.pi):
        r = register_scans(a, b, CELL_M, yaw_prior_rad=prior)
        assert abs(math.remainder(r.yaw_rad - prior, 2 * math.pi)) < math.radians(1)


def test_unrelated_scans_give_a_weak_peak():
    rng = np.random.default_rng(5)
    a, b = scan_pair(tank_segments(), np.array([1.5, 1.0, 0.3]), np.array([0.1, 0.0, 0.1]), rng)
    good = register_scans(a, b, CELL_M)
    noise = register_scans(a, rng.rayleigh(1.0, (N, N)), CELL_M)
    assert noise.peak < 0.5 * good.peak


def test_bad_input_is_a_clear_error():
    with pytest.raises(RegistrationError, match="square"):
        register_scans(np.zeros((8, 4)), np.zeros((8, 4)), CELL_M)
    with pytest.raises(RegistrationError, match="shapes"):
        register_scans(np.zeros((8, 8)), np.zeros((16, 16)), CELL_M)
    with pytest.raises(ConfigError, match="radius_min_frac"):
        load_section(RegistrationConfig, {"radius_min_frac": 0.9, "radius_max_frac": 0.5}, "[map.registration]")
    with pytest.raises(ConfigError, match="angle_bins"):
        load_section(RegistrationConfig, {"angle_bins": 2}, "[map.registration]")
