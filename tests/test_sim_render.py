"""Camera and Ping360 rendering of the simulated world: geometry, image formation, sonar ranges."""

from dataclasses import replace

import cv2
import numpy as np
import pytest

from stereo_rig.calibration import StereoCalibration
from stereo_rig.core.config import ConfigError, load_section
from visnav.sim.camera_render import (BLUR_LEVELS_PX, WaterConfig, _attenuation_table, _blur_by_range, _sensor,
                                      _transmission, pixel_rays, render_pair, render_view)
from visnav.sim.sonar_sim import ping360_samples
from visnav.sonar.device import SonarSettingsError, sample_period_ticks, sample_ranges_m, transmit_duration_us
from visnav.sim.world import WorldConfig, make_world

SIZE = (320, 240)
K1 = np.array([[400.0, 0, 161], [0, 400, 118], [0, 0, 1]])
K2 = np.array([[402.0, 0, 158], [0, 401, 121], [0, 0, 1]])
D1 = np.array([-0.08, 0.02, 0.001, -0.001, 0.0])
HALF = np.diag([0.5, 0.5, 1.0])  # K of the same camera at half the resolution
NOISELESS = WaterConfig(read_noise=0.0, full_well_e=1e12)


@pytest.fixture(scope="module")
def seabed():
    return make_world(load_section(WorldConfig, {"size_m": [12.0, 12.0], "wreck": False, "depth_m": 5.0}), 1)


@pytest.fixture(scope="module")
def rig():
    R = cv2.Rodrigues(np.radians([0.3, -0.4, 0.2]))[0]
    return StereoCalibration(SIZE, K1, D1, K2, 0.9 * D1, R, np.array([-0.1, 0.002, 0.001]))


def down_looking(north, east, z):
    """T_world_cam of a camera looking straight down, image top towards north."""
    T = np.eye(4)
    T[:3, :3] = np.column_stack([[0, 1, 0], [-1, 0, 0], [0, 0, 1]])
    T[:3, 3] = [north, east, z]
    return T


def rms_contrast(image_bgr, gamma=2.2):
    """std / mean of the linear (gamma-decoded) grey image."""
    grey = (cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY) / 255.0) ** gamma
    return grey.std() / grey.mean()


def test_water_defaults_valid_and_bad_values_name_the_key():
    assert load_section(WaterConfig, {}, "[water]") == WaterConfig()
    for key, value in [("attenuation_rgb_per_m", [0.1, -0.2, 0.3]), ("gamma", 0.5),
                       ("lamp_positions_m", [[0.0, 1.0]]), ("lamp_axis", [0, 0, 0]), ("haze", 1.0)]:
        with pytest.raises(ConfigError, match=key):
            load_section(WaterConfig, {key: value}, "[water]")
    with pytest.raises(ValueError, match="turbidity"):
        WaterConfig().at_turbidity(1.5)


def test_pixel_rays_reproject_to_their_pixels():
    rays = pixel_rays(K1, D1, SIZE)
    assert pixel_rays(K1, D1, SIZE) is rays  # cached
    px, _ = cv2.projectPoints(rays[:, None, :], np.zeros(3), np.zeros(3), K1, D1)
    u, v = np.meshgrid(np.arange(SIZE[0]), np.arange(SIZE[1]))
    assert np.abs(px.reshape(-1, 2) - np.column_stack([u.ravel(), v.ravel()])).max() < 1e-3


def test_depth_of_a_flat_floor_is_its_distance():
    flat = make_world(load_section(WorldConfig, {"size_m": [10.0, 10.0], "wreck": False, "undulation_m": 0.0,
                                                 "ripple_height_m": 0.0, "rocks_per_100m2": 0.0, "depth_m": 4.0}))
    image, depth = render_view(flat, down_looking(0.0, 0.0, 2.5), K1, D1, SIZE, WaterConfig(), 0.0, 0.005,
                               np.random.default_rng(0))
    assert image.shape == (240, 320, 3) and image.dtype == np.uint8 and depth.dtype == np.float32
    np.testing.assert_allclose(depth, 1.5, rtol=1e-6)
    _, up = render_view(flat, down_looking(0.0, 0.0, 2.5) @ np.diag([1.0, -1.0, -1.0, 1.0]), K1, D1, SIZE,
                        WaterConfig(), 0.0, 0.005, np.random.default_rng(0))
    assert np.isinf(up).all()  # looking up at the surface: nothing hit


def test_rendered_pair_has_the_disparity_of_the_true_depth(seabed, rig):
    left, right, depth = render_pair(seabed, down_looking(0.5, -0.3, 3.5), rig, WaterConfig(), 0.0, 0.006,
                                     np.random.default_rng(0))
    rect = rig.rectify()
    m1x, m1y, m2x, m2y = rect.rectify_maps()
    grey_l = cv2.remap(cv2.cvtColor(left, cv2.COLOR_BGR2GRAY), m1x, m1y, cv2.INTER_LINEAR)
    grey_r = cv2.remap(cv2.cvtColor(right, cv2.COLOR_BGR2GRAY), m2x, m2y, cv2.INTER_LINEAR)
    sgbm = cv2.StereoSGBM_create(0, 64, 5, P1=200, P2=800, uniquenessRatio=5, mode=cv2.STEREO_SGBM_MODE_HH)
    disparity = sgbm.compute(grey_l, grey_r).astype(np.float32) / 16.0
    # the disparity the true depth implies at each rectified left pixel
    z_raw = cv2.remap(depth, m1x, m1y, cv2.INTER_LINEAR, borderValue=np.inf)
    raw = np.stack([m1x, m1y], -1).reshape(-1, 1, 2).astype(np.float64)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    xy = cv2.undistortPoints(raw, rig.K1, rig.D1, None, None, None, crit).reshape(*z_raw.shape, 2)
    points = np.concatenate([xy, np.ones((*z_raw.shape, 1))], -1) * z_raw[..., None]
    z_rect = (points @ rect.R1.T)[..., 2]
    expected = rect.P1[0, 0] * (-rect.P2[0, 3] / rect.P2[0, 0]) / z_rect
    ok = (disparity > 0) & np.isfinite(expected)
    assert ok.mean() > 0.6
    error = disparity[ok] - expected[ok]
    assert np.median(np.abs(error)) < 0.3 and abs(np.median(error)) < 0.1


def test_sift_matches_between_frames_follow_the_true_motion(seabed):
    T1, T2 = down_looking(0.0, 0.0, 3.0), down_looking(0.25, 0.05, 3.05)
    first, depth = render_view(seabed, T1, K1, D1, SIZE, WaterConfig(), 0.1, 0.008, np.random.default_rng(0))
    second, _ = render_view(seabed, T2, K1, D1, SIZE, WaterConfig(), 0.1, 0.008, np.random.default_rng(1))
    sift = cv2.SIFT_create()
    k1, f1 = sift.detectAndCompute(cv2.cvtColor(first, cv2.COLOR_BGR2GRAY), None)
    k2, f2 = sift.detectAndCompute(cv2.cvtColor(second, cv2.COLOR_BGR2GRAY), None)
    good = [m for m, n in cv2.BFMatcher().knnMatch(f1, f2, k=2) if m.distance < 0.75 * n.distance]
    assert len(good) > 150
    p1 = np.array([k1[m.queryIdx].pt for m in good], np.float32)
    p2 = np.array([k2[m.trainIdx].pt for m in good])
    # where the true depth and motion put each first-frame keypoint in the second frame
    z = cv2.remap(depth, p1[:, :1], p1[:, 1:], cv2.INTER_LINEAR).ravel()
    xy = cv2.undistortPoints(p1.reshape(-1, 1, 2).astype(np.float64), K1, D1).reshape(-1, 2)
    X_world = (np.column_stack([xy, np.ones(len(xy))]) * z[:, None]) @ T1[:3, :3].T + T1[:3, 3]
    T_2w = np.linalg.inv(T2)
    predicted, _ = cv2.projectPoints(X_world @ T_2w[:3, :3].T + T_2w[:3, 3], np.zeros(3), np.zeros(3), K1, D1)
    error = np.linalg.norm(predicted.reshape(-1, 2) - p2, axis=1)
    assert np.median(error) < 0.5 and (error < 2).mean() > 0.9


def test_turbidity_and_attenuation_reduce_contrast_monotonically(seabed):
    pose = down_looking(1.0, 1.0, 3.0)

    def contrast(water, turbidity):
        image, _ = render_view(seabed, pose, HALF @ K1, D1, (160, 120), water, turbidity, 0.005,
                               np.random.default_rng(0))
        assert (image < 255).all()  # no saturation to flatten the contrast
        return rms_contrast(image)

    by_turbidity = [contrast(NOISELESS, t) for t in (0.0, 0.25, 0.5, 0.75, 1.0)]
    assert all(a > b for a, b in zip(by_turbidity, by_turbidity[1:]))
    assert by_turbidity[-1] < 0.25 * by_turbidity[0]  # cameras nearly useless
    by_attenuation = [contrast(replace(NOISELESS, attenuation_rgb_per_m=(k * 0.4, k * 0.1, k * 0.16)), 0.0)
                      for k in (0.5, 1.0, 2.0, 4.0)]
    assert all(a > b for a, b in zip(by_attenuation, by_attenuation[1:]))


def test_renders_are_deterministic_from_the_rng(seabed, rig):
    pose = down_looking(0.0, 0.0, 3.0)
    small = replace(rig, image_size=(160, 120), K1=HALF @ rig.K1, K2=HALF @ rig.K2)
    a, b, c = (render_pair(seabed, pose, small, WaterConfig(), 0.3, 0.01, np.random.default_rng(seed))
               for seed in (4, 4, 5))
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0]) and np.array_equal(a[2], c[2])


def test_ping360_wall_peak_is_at_the_wall_distance():
    tank = make_world(load_section(WorldConfig, {"kind": "tank", "size_m": [8.0, 4.0], "depth_m": 3.0}))
    pose = np.eye(4)
    pose[:3, 3] = [0.3, 0.2, 1.0]
    period = sample_period_ticks(6.0, 1200, 1480.0)
    ranges = sample_ranges_m(period, 1200, 1480.0)
    step = ranges[1] - ranges[0]
    pulse_m = 1480.0 * transmit_duration_us(period, 1200, 1480.0) * 1e-6 / 2
    rng = np.random.default_rng(0)
    far = ranges > 0.5  # past the ring-down
    # angle 0 along x (north), 100 grad towards y (east), 200 south, 300 west
    for angle, wall in [(0, 3.7), (100, 1.8), (200, 4.3), (300, 2.2), (25, 3.7 / np.cos(np.pi / 8))]:
        # a pulse shorter than a sample, no speckle: the peak is the wall's sample
        sharp = ping360_samples(tank, pose, angle, 1200, period, 1480.0, rng, transmit_duration_us=5, speckle=False)
        assert abs(ranges[far][np.argmax(sharp[far])] - wall) <= step, angle
        # the automatic pulse and speckle: lines jitter, their mean peaks within a pulse beyond
        # (the fan's oblique rays, reaching the wall further away, pull it outwards)
        lines = np.array([ping360_samples(tank, pose, angle, 1200, period, 1480.0, rng) for _ in range(16)])
        assert lines.dtype == np.uint8 and lines.shape == (16, 1200)
        assert -step <= ranges[far][np.argmax(lines.mean(axis=0)[far])] - wall <= pulse_m, angle
        assert lines[:, far].max() > 60 and np.median(lines[:, far]) < 20


def test_ping360_sees_a_seabed_from_the_beam_edge_on_and_gain_adds_6_db():
    flat = make_world(load_section(WorldConfig, {"size_m": [40.0, 40.0], "wreck": False, "undulation_m": 0.0,
                                                 "ripple_height_m": 0.0, "rocks_per_100m2": 0.0,
                                                 "soft_fraction": 0.0, "depth_m": 6.0, "grid_spacing_m": 0.1}))
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 0.0, 4.5]  # 1.5 m above the floor, level
    period = sample_period_ticks(12.0, 1200, 1500.0)
    ranges = sample_ranges_m(period, 1200, 1500.0)
    lines = [ping360_samples(flat, pose, 50, 1200, period, 1500.0, np.random.default_rng(0), gain=g,
                             ringdown_m=0.0, speckle=False).astype(int) for g in (0, 1, 2)]
    echo = ranges[lines[0] > 6 + 10]
    first_contact = 1.5 / np.sin(np.radians(12.5))  # the fan's lower edge meets the floor
    assert abs(echo[0] - first_contact) < 0.02 * first_contact and echo[-1] > 11.5
    assert 30 < lines[0].max() < 150  # grazing sand: well below a wall's 210
    strong = lines[1] > 50  # well above the noise power
    assert strong.sum() > 300
    np.testing.assert_allclose(lines[2][strong] - lines[1][strong], 6.0 * 255 / 60, atol=1.5)


def test_ping360_refuses_a_gain_it_does_not_have():
    with pytest.raises(SonarSettingsError, match="gain"):
        ping360_samples(make_world(WorldConfig(size_m=(4.0, 4.0))), np.eye(4), 0, 1200, 100, 1500.0,
                        np.random.default_rng(0), gain=3)


def test_render_depth_matches_the_world_ray_cast(seabed):
    # the fused render kernel casts the same rays as World.raycast
    pose = down_looking(0.3, -0.2, 3.2)
    pose[:3, :3] = pose[:3, :3] @ cv2.Rodrigues(np.radians([25.0, 10.0, 0.0]))[0]  # oblique
    _, depth = render_view(seabed, pose, HALF @ K1, D1, (160, 120), WaterConfig(), 0.0, 0.005,
                           np.random.default_rng(0))
    assert np.isfinite(depth).mean() > 0.9
    rays = pixel_rays(HALF @ K1, D1, (160, 120))
    r, _ = seabed.raycast(pose[:3, 3], rays @ pose[:3, :3].T, WaterConfig().max_range_m)
    np.testing.assert_allclose(depth.ravel(), (r * rays[:, 2]).astype(np.float32), rtol=1e-6)


def test_range_blur_blends_only_the_levels_it_needs():
    rng = np.random.default_rng(3)
    image = rng.random((40, 50, 3)).astype(np.float32)
    for lo, hi in [(0.0, 0.0), (0.2, 1.0), (1.5, 2.5), (3.0, 9.0)]:
        sigma = rng.uniform(lo, hi, (40, 50)).astype(np.float32)
        s = np.clip(sigma, 0, BLUR_LEVELS_PX[-1])
        # every level, weighted by its hat function of sigma
        expected = sum((image if level == 0 else cv2.GaussianBlur(image, (0, 0), level))
                       * np.interp(s, BLUR_LEVELS_PX, np.eye(len(BLUR_LEVELS_PX))[i])[..., None]
                       for i, level in enumerate(BLUR_LEVELS_PX))
        np.testing.assert_allclose(_blur_by_range(image, sigma), expected, atol=1e-5)


def test_noiseless_sensor_is_the_gamma_curve_within_a_count():
    water = replace(NOISELESS, gamma=2.2)
    radiance = np.linspace(0.0, 1.2, 3000, dtype=np.float32).reshape(1000, 1, 3)
    code = _sensor(radiance, water.full_scale_exposure_s, water, np.random.default_rng(0)).astype(int)
    exact = np.rint(255 * np.clip(radiance, 0, 1) ** (1 / 2.2))
    assert np.abs(code - exact).max() <= 1 and (code == exact).mean() > 0.95
    assert code.max() == 255 and code.min() == 0


def test_attenuation_table_follows_the_exponential():
    beta, _, _ = WaterConfig().at_turbidity(1.0)
    table, per_step = _attenuation_table(beta, 30.0)
    for x in np.concatenate([np.linspace(0.0, 65.0, 4001), [1e3]]):  # beyond the table: exact
        np.testing.assert_allclose(_transmission(beta, table, per_step, x), np.exp(-beta * x), rtol=2e-4)
