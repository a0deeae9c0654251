"""The propagation stereo method and its stages, on synthetic pairs with known disparity and on Middlebury."""
from dataclasses import replace

import cv2
import numpy as np
import pytest

from recon.correlation import CRITERIA, WindowStats, window_cost, zncc, zncc3
from recon.evaluate import read_ground_truth, read_scene, scene_max_disparity, score
from recon.flow_filter import FlowFilterConfig, flow_inliers
from recon.harris import HarrisConfig, adaptive_threshold, detect_harris
from recon.interpolate import interpolate_weak, peak_ratio
from recon.propagation import PropagationConfig, match_propagation
from recon.refine import fill_occlusions, fill_small_holes, step_band, support_lut, support_ncc
from recon.seed_matching import SeedMatchConfig, match_seeds
from stereo_rig.core.config import ConfigError, load_section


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


def test_high_contrast_foreground_does_not_fatten_into_its_background():
    """A textured box over a faint background: plain windows drag the box's disparity outwards."""
    h, w = 160, 240
    truth = np.full((h, w), 6.0, np.float32)
    truth[50:110, 90:170] = 18.0
    box = truth > 10
    faint, strong = 0.15 * texture(h, w, seed=1) + 100, texture(h, w, seed=2)
    right = strong.copy()
    right[:, :72], right[:, 152:], right[:50], right[110:] = faint[:, :72], faint[:, 152:], faint[:50], faint[110:]
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    warp = lambda img, d: cv2.remap(img, xs - d, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    left = np.where(box, warp(strong, 18), warp(faint, 6))
    left, right = np.uint8(np.clip(left, 0, 255)), np.uint8(np.clip(right, 0, 255))
    ring = cv2.dilate(np.uint8(box), np.ones((9, 9), np.uint8)).astype(bool) & ~box   # background next to the box

    def fattened(cfg):
        D = match_propagation(left, right, 32, cfg)
        return int((np.isfinite(D) & ring & (np.abs(D - truth) > 1)).sum()), D

    plain, _ = fattened(replace(PropagationConfig(), step_band_px=0, fill_max_area_px=0))
    refined, D = fattened(PropagationConfig())
    assert plain > 200                    # the effect is there without the refinement
    assert refined < 0.25 * plain
    bad1, density = bad(D[:, 24:], truth[:, 24:], 1.0)
    assert density > 0.9 and bad1 < 0.01


def test_support_weighted_ncc_is_zncc_with_uniform_weights():
    a, b = texture(30, 30, seed=3), texture(30, 30, seed=4)
    b[:, 5:] = 0.5 * a[:, :-5] + 40 + b[:, 5:] * 0.05      # b resembles a shifted by 5 px
    sa, sb = WindowStats.of(a, 3), WindowStats.of(b, 3)
    ones = np.ones(256, np.float32)
    wa = np.ones(49, np.float32)
    for xb in (10, 15, 20):
        plain = 1 - window_cost(CRITERIA["zncc"], sa.image, sa.mean, sa.norm, sb.image, sb.mean, sb.norm, 15, 15, 15, xb, 3)
        got = support_ncc(sa.image, sb.image, sb.image.astype(np.int32), wa, 15, 15, xb, 3, ones)
        assert got == pytest.approx(plain, abs=1e-4)
    lut = support_lut(5.0)
    assert lut[0] == 1.0 and lut[5] == pytest.approx(np.exp(-1.0)) and np.all(np.diff(lut) < 0)


def checkerboard_pair(seed=0, h=120, w=200, square=20, noise=1.0):
    """(left, right, true disparity) of a blurred checkerboard on a slanted plane, with independent sensor noise:
    its flat fields give ZNCC nothing to localise (the StereoPi boards under water)."""
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    truth = 12 + 0.03 * xs + 0.04 * ys
    right = cv2.GaussianBlur((((xs // square + ys // square) % 2) * 150 + 50).astype(np.float32), (0, 0), 1.5)
    left = cv2.remap(right, xs - truth, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    rng = np.random.default_rng(seed)
    noisy = lambda img: np.uint8(np.clip(img + rng.normal(0, noise, img.shape), 0, 255))
    return noisy(left), noisy(right), truth


def test_flat_fields_of_a_slanted_board_follow_its_plane():
    left, right, truth = checkerboard_pair()
    errors = {}
    for ratio in (0.0, PropagationConfig().min_peak_ratio):
        D = match_propagation(left, right, 48, replace(PropagationConfig(), min_peak_ratio=ratio))[:, 60:]
        assert np.isfinite(D).mean() > 0.8
        errors[ratio] = np.abs(D - truth[:, 60:])[np.isfinite(D)]
    before, after = errors.values()
    assert (before > 1).mean() > 0.05 and np.median(before) > 0.2      # noise-driven matches in the flat fields
    assert (after > 1).mean() < 0.005 and np.median(after) < 0.12


def test_peak_ratio_tells_a_localised_match_from_a_flat_or_off_peak_curve():
    assert peak_ratio(0.5, 0.95, 0.6) > 10           # sharp peak, small mismatch
    assert peak_ratio(0.990, 0.995, 0.991) < 2       # a ramp or flat window: all three alike
    assert peak_ratio(0.5, 0.8, 0.9) == 0.0          # the peak lies beyond d + 1


def test_weak_pixels_are_interpolated_within_their_surface_only():
    ys, xs = np.mgrid[0:60, 0:100].astype(np.float32)
    plane = 10 + 0.05 * xs + 0.03 * ys
    D = plane.copy()
    D[:, 60:] = 30.0                                  # a nearer surface: a step of about 15 px
    ratio = np.full(D.shape, np.inf, np.float32)
    rng = np.random.default_rng(1)
    for cols in (slice(35, 50), slice(56, 60)):       # enclosed by the plane; beside the step
        D[10:50, cols] += rng.uniform(-0.9, 0.9, D[10:50, cols].shape).astype(np.float32)
        ratio[10:50, cols] = 0.5                      # weak: off by up to 0.9 px
    ratio[20:30, 62:70] = np.nan                      # no curve (a filled hole): weak as well
    out = interpolate_weak(D.copy(), ratio, 10.0, step_px=2, sweeps=10)
    assert np.allclose(out[10:50, 35:50], plane[10:50, 35:50], atol=0.02)    # a plane is kept exactly
    assert np.abs(out[10:50, 56:60] - plane[10:50, 56:60]).max() < 0.3       # the step does not pull
    assert np.array_equal(out[ratio == np.inf], D[ratio == np.inf])           # well localised: unchanged
    assert np.allclose(out[20:30, 62:70], 30.0)
    assert np.array_equal(interpolate_weak(D.copy(), ratio, 0.0, 2, 10), D)  # 0: off


def test_small_enclosed_holes_are_filled_and_others_are_not():
    ys, xs = np.mgrid[0:80, 0:120].astype(np.float32)
    plane = 10 + 0.05 * xs + 0.02 * ys
    D = plane.copy()
    D[20:25, 30:34] = np.nan                    # small hole inside one surface: filled
    D[50:70, 40:80] = np.nan                    # 800 px: too large
    D[0:6, 100:106] = np.nan                    # touches the image border
    D[30:34, 90:94] = np.nan
    D[30:34, 94:100] += 8                       # a hole between two surfaces 8 px apart
    out = fill_small_holes(D.copy(), max_area_px=200, max_range_px=4.0)
    assert np.allclose(out[20:25, 30:34], plane[20:25, 30:34], atol=0.2)
    assert np.isnan(out[50:70, 40:80]).all() and np.isnan(out[0:6, 100:106]).all() and np.isnan(out[30:34, 90:94]).all()
    assert np.array_equal(np.isfinite(fill_small_holes(D.copy(), 0, 4.0)), np.isfinite(D))


def test_occlusion_fill_gives_runs_beside_a_nearer_surface_the_background():
    n = np.nan
    row = np.array([5, 5, n, n, n, 9, 9,            # jump 4, width 3 <= 4 + 1: background 5
                    n, n, 5,                         # the right end is farther: no occlusion
                    n, n, n, n, n, n, 9,             # jump 4, width 6 > 4 + 1: too wide
                    n, n], np.float32)               # reaches the image border
    out = fill_occlusions(np.stack([row, row]), 1)
    assert np.all(out[:, 2:5] == 5)
    assert np.isnan(out[:, 7:9]).all() and np.isnan(out[:, 10:16]).all() and np.isnan(out[:, 17:]).all()
    assert np.isnan(fill_occlusions(np.array([[n, n, 4, 4]], np.float32), 5)[0, :2]).all()


def test_occluded_band_beside_a_box_gets_the_background_disparity():
    """The right camera cannot see the 12 px of background left of a box 12 px nearer: those get 8 px."""
    h, w = 160, 240
    back, front = texture(h, w, seed=6), texture(h, w, seed=7)
    right = back.copy()
    right[50:110, 70:150] = front[50:110, 70:150]                     # the box, disparity 20
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    left = cv2.remap(back, xs - 8, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    left[50:110, 90:170] = front[50:110, 70:150]
    left, right = np.uint8(np.clip(left, 0, 255)), np.uint8(np.clip(right, 0, 255))
    band = np.s_[52:108, 78:90]                                       # seen by the left camera only

    off = match_propagation(left, right, 32, replace(PropagationConfig(), fill_occlusions=False))
    on = match_propagation(left, right, 32)
    assert np.isfinite(off[band]).mean() < 0.5
    assert (np.abs(on[band] - 8) <= 1).mean() > 0.9
    assert (np.abs(on[52:108, 92:168] - 20) <= 1).mean() > 0.95      # the box itself stays


def test_step_band_marks_steps_but_not_slanted_surfaces():
    xs = np.arange(60)[None, :].repeat(20, 0)
    slant = (xs // 3).astype(np.int32)                                 # climbs 1 px every 3 px
    lo, hi = step_band(slant, 4, 2)
    assert np.all(hi == lo)
    step = np.where(xs < 30, 5, 9).astype(np.int32)
    lo, hi = step_band(step, 4, 2)
    near = hi - lo >= 2
    assert near[:, 26:34].all() and not near[:, :25].any() and not near[:, 35:].any()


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


def test_three_disparities_in_one_pass_equal_three_single_scores():
    a, b = texture(20, 30, seed=5), texture(20, 30, seed=6)
    sa, sb = WindowStats.of(a, 2), WindowStats.of(b, 2)
    args = (sa.image, sa.mean, sa.norm, sb.image, sb.mean, sb.norm)
    out = np.empty(3)
    zncc3(*args, 10, 20, 12, 2, out)                       # disparities 7, 8, 9
    single = [zncc(*args, 10, 20, xb, 2) for xb in (13, 12, 11)]
    assert out == pytest.approx(single, abs=1e-9)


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


def test_a_few_seeds_that_no_neighbours_confirm_are_dropped():
    """Turbid water leaves a handful of seed matches, often wrong: unchecked, they grew into wrong surfaces."""
    cfg = FlowFilterConfig(neighbours=8, tolerance_px=2.0, max_distance_px=40.0)
    few = np.array([[50.0, 40.0], [70.0, 45.0], [200.0, 100.0]])
    assert not flow_inliers(few, np.array([[-20.0], [-21.0], [-5.0]]), cfg).any()
    assert flow_inliers(np.zeros((0, 2)), np.zeros((0, 1)), cfg).shape == (0,)
    cluster = np.array([[50.0 + 5 * i, 40.0 + 3 * (i % 2)] for i in range(6)])    # 6 seeds, 5 neighbours each
    assert flow_inliers(cluster, np.full((6, 1), -20.0), cfg).all()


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
    cfg = load_section(PropagationConfig, {"min_ncc": 0.6, "harris": {"min_points": 100}})
    assert cfg.min_ncc == 0.6 and cfg.harris.min_points == 100
    with pytest.raises(ConfigError, match="min_nc"):
        load_section(PropagationConfig, {"min_nc": 0.6})
    with pytest.raises(ConfigError, match=r"harris\.k"):
        load_section(PropagationConfig, {"harris": {"k": 2.0}})
    with pytest.raises(ConfigError, match="criterion"):
        load_section(PropagationConfig, {"seeds": {"criterion": "sad"}})
    with pytest.raises(ConfigError, match="flow: expected a table"):
        load_section(PropagationConfig, {"flow": 3})


@pytest.mark.parametrize("scene", ["motorcycle", "tsukuba", "venus"])
def test_middlebury_accuracy_close_to_sgbm(shared_data, scene):
    """A regression guard; the targets (bad-2 <= SGBM's) are measured by benchmarks/stereo_middlebury.py."""
    folder = read_scene(shared_data / "stereo" / "middlebury" / scene)
    g = read_ground_truth(folder)
    L, R = (cv2.imread(str(folder.path(k)), 0) for k in ("left", "right"))
    result = score(match_propagation(L, R, scene_max_disparity(g)), g)
    assert result.density > 0.85
    assert result.bad2 < 0.045
