"""The propagation stereo method and its stages, on synthetic pairs with known disparity and on Middlebury."""
import cv2
import numpy as np
import pytest

from recon.correlation import CRITERIA, WindowStats, window_cost
from recon.evaluate import read_ground_truth, read_scene, scene_max_disparity, score
from recon.flow_filter import FlowFilterConfig, flow_inliers
from recon.harris import HarrisConfig, adaptive_threshold, detect_harris
from recon.propagation import PropagationConfig, match_propagation
from recon.seed_matching import SeedMatchConfig, match_seeds
from stereo_rig.config import ConfigError


def texture(h, w, seed=0, blur=1.2):
    """A random grey texture (float32, 0-255) with structure at a few pixels' scale."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), blur)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX)


def shifted_pair(disparity: np.ndarray, seed=0):
    """(left, right) uint8 where left(x, y) = right(x - d(x, y), y): a scene of known disparity."""
    h, w = disparity.shape
    right = texture(h, w, seed)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    left = cv2.remap(right, xs - disparity.astype(np.float32), ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return np.uint8(np.clip(left, 0, 255)), np.uint8(np.clip(right, 0, 255))


def bad(D, truth, px):
    est = np.isfinite(D)
    return float((np.abs(D - truth)[est] > px).mean()), float(est.mean())


def test_recovers_a_two_layer_scene():
    truth = np.full((160, 240), 8.0, np.float32)
    truth[50:110, 90:170] = 20.0                      # a box in front of a wall
    left, right = shifted_pair(truth)
    D = match_propagation(left, right, 32)
    bad1, density = bad(D[:, 24:], truth[:, 24:], 1.0)
    assert density > 0.85
    assert bad1 < 0.03


def test_subpixel_disparity_of_a_fractional_shift():
    truth = np.full((120, 200), 11.3, np.float32)
    left, right = shifted_pair(truth, seed=3)
    D = match_propagation(left, right, 24)
    err = np.abs(D - truth)[np.isfinite(D)]
    assert err.size > 0.7 * D.size
    assert np.median(err) < 0.15


def test_no_depth_is_invented_far_from_texture():
    truth = np.full((120, 400), 10.0, np.float32)
    left, right = shifted_pair(truth, seed=5)
    left[:, 150:], right[:, 140:] = 90, 90          # open water: flat beyond x = 150
    cfg = PropagationConfig(radius_px=40.0)
    D = match_propagation(left, right, 24, cfg)
    assert np.isfinite(D[:, 40:140]).mean() > 0.8
    assert not np.isfinite(D[:, 150 + 40 + 2:]).any()


def test_zncc_ignores_gain_and_offset_and_ssd_does_not():
    a = texture(20, 20, seed=1)
    b = 0.5 * a + 40
    sa, sb = WindowStats.of(a, 2), WindowStats.of(b, 2)
    args = (sa.image, sa.mean, sa.norm, sb.image, sb.mean, sb.norm, 10, 10, 10, 10, 2)
    assert window_cost(CRITERIA["zncc"], *args) == pytest.approx(0.0, abs=1e-5)
    assert window_cost(CRITERIA["znssd"], *args) == pytest.approx(0.0, abs=1e-5)
    assert window_cost(CRITERIA["ssd"], *args) > 100.0
    other = WindowStats.of(texture(20, 20, seed=2), 2)
    args2 = (sa.image, sa.mean, sa.norm, other.image, other.mean, other.norm, 10, 10, 10, 10, 2)
    assert window_cost(CRITERIA["znssd"], *args2) == pytest.approx(2 * window_cost(CRITERIA["zncc"], *args2), rel=1e-5)


def test_harris_threshold_adapts_to_contrast_but_not_to_noise():
    cfg = HarrisConfig(min_points=300, max_points=600, tiles=1)
    img = texture(240, 320, seed=4, blur=2.0)
    bright = detect_harris(img, cfg)
    dim = detect_harris(0.1 * img + 20, cfg)            # dark, low-contrast copy
    assert 300 <= len(bright) <= 600 and 300 <= len(dim) <= 600
    flat = np.full((240, 320), 60, np.float32) + np.random.default_rng(0).normal(0, 0.3, (240, 320)).astype(np.float32)
    flat[100:140, 100:140] = img[100:140, 100:140]       # one textured patch in open water
    pts = detect_harris(flat, HarrisConfig(min_points=300, max_points=600, tiles=1, noise_floor=1e-6))
    assert len(pts) < 300
    assert np.all((pts >= 95) & (pts <= 145))


def test_adaptive_threshold_lands_in_the_interval():
    values = np.random.default_rng(1).lognormal(0, 3, 20000)
    t = adaptive_threshold(values, 1000, 1100, floor=0.0)
    assert 1000 <= np.count_nonzero(values > t) <= 1100


def test_flow_filter_removes_planted_outliers():
    rng = np.random.default_rng(2)
    xy = rng.uniform(0, 300, (400, 2))
    flow = (-(10 + 0.02 * xy[:, 0]))[:, None]               # a smooth disparity field
    wrong = rng.choice(400, 20, replace=False)
    flow[wrong] -= rng.uniform(6, 30, (20, 1))
    keep = flow_inliers(xy, flow, FlowFilterConfig(neighbours=8, tolerance_px=2.0, max_distance_px=80.0))
    assert not keep[wrong].any()
    assert keep[np.setdiff1d(np.arange(400), wrong)].mean() > 0.97


@pytest.mark.parametrize("criterion", ["ssd", "zncc", "znssd"])
def test_seed_matches_are_right(criterion):
    truth = np.full((160, 240), 14.0, np.float32)
    left, right = shifted_pair(truth, seed=7)
    sl, sr = WindowStats.of(left, 2), WindowStats.of(right, 2)
    cfg = HarrisConfig(min_points=200, max_points=400)
    x, y, d, s = match_seeds(sl, sr, detect_harris(sl.image, cfg), detect_harris(sr.image, cfg), 0, 32,
                             SeedMatchConfig(criterion=criterion))
    assert len(x) > 50
    assert np.mean(np.abs(d - 14) <= 1) > 0.95


def test_config_table_rejects_unknown_and_bad_keys():
    cfg = PropagationConfig.from_table({"min_ncc": 0.6, "harris": {"min_points": 100}})
    assert cfg.min_ncc == 0.6 and cfg.harris.min_points == 100
    with pytest.raises(ConfigError, match="min_nc"):
        PropagationConfig.from_table({"min_nc": 0.6})
    with pytest.raises(ConfigError, match=r"harris\.k"):
        PropagationConfig.from_table({"harris": {"k": 2.0}})
    with pytest.raises(ConfigError, match="criterion"):
        PropagationConfig.from_table({"seeds": {"criterion": "sad"}})


@pytest.mark.parametrize("scene", ["motorcycle", "tsukuba", "venus"])
def test_middlebury_accuracy_close_to_sgbm(shared_data, scene):
    """A regression guard; the targets (bad-2 <= SGBM's) are measured by benchmarks/stereo_middlebury.py."""
    folder = read_scene(shared_data / "stereo" / "middlebury" / scene)
    g = read_ground_truth(folder)
    L, R = (cv2.imread(str(folder.path(k)), 0) for k in ("left", "right"))
    result = score(match_propagation(L, R, scene_max_disparity(g)), g)
    assert result.density > 0.75
    assert result.bad2 < 0.06
