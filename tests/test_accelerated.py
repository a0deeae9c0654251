"""The accelerated dense stereo (recon/accelerated*.py) against the CPU path, on CPU torch (and CUDA where seen).

Tolerance, guaranteed on rectified uint8 pairs with window_radius <= harris.border_px: at least 99.9 % of
the pixels carry the same disparity (both NaN or the same float32); measured here: 100 %, every stage bit
for bit. Rectification: at most 1 grey level off cv2.remap, on at most 0.1 % of the pixels.
"""
import importlib.util
import subprocess
import sys
from dataclasses import replace

import cv2
import numpy as np
import pytest

from recon.correlation import WindowStats
from recon.harris import HarrisConfig, detect_harris
from recon.propagation import PropagationConfig, match_propagation
from recon.seed_matching import SeedMatchConfig, match_seeds
from stereo_rig.calibration import StereoCalibration

HAVE_GPU_EXTRA = all(importlib.util.find_spec(m) for m in ("torch", "kornia"))
needs_torch = pytest.mark.skipif(not HAVE_GPU_EXTRA, reason="torch and kornia (the gpu extra) are not installed")
if HAVE_GPU_EXTRA:
    import torch

    from recon.accelerated import (disparity_batch, grey_batch, match_propagation_accelerated, match_seeds_batch,
                                   pyramid_batch, rectify_batch, resolve_device, seed_scores, window_stats)

MIN_IDENTICAL = 0.999        # the guaranteed share of identical disparities
DEVICES = ["cpu"] + (["cuda"] if HAVE_GPU_EXTRA and torch.cuda.is_available() else [])   # CUDA where there is one


def identical_share(a: np.ndarray, b: np.ndarray) -> float:
    """Share of pixels where two disparity maps agree exactly (NaN counts as equal to NaN)."""
    return float(((a == b) | (np.isnan(a) & np.isnan(b))).mean())


def texture(h, w, seed=0, blur=1.2):
    """A random grey texture (float32, 0-255) with structure at a few pixels' scale."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), blur)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX)


def layered_pair(seed=0, h=160, w=240):
    """(left, right) uint8 of a textured box (disparity 20 px) in front of a slanted wall (8-12 px)."""
    truth = np.tile(np.linspace(8, 12, w, dtype=np.float32), (h, 1))
    truth[50:110, 90:170] = 20.0
    right = texture(h, w, seed)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    left = cv2.remap(right, xs - truth, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return np.uint8(np.clip(left, 0, 255)), np.uint8(np.clip(right, 0, 255))


def distorted_rig(size=(240, 160)):
    """A raw rig with lens distortion and a slightly rotated right camera, rectified."""
    w, h = size
    K = np.array([[200.0, 0, w / 2], [0, 200.0, h / 2], [0, 0, 1]])
    D = np.array([-0.15, 0.04, 0.001, -0.001, 0.0])
    R = cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))[0]
    return StereoCalibration(size, K, D, K, 0.9 * D, R, np.array([-0.1, 0.002, 0.001])).rectify()


@needs_torch
@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("radius", [1, 2, 4, 7])
def test_window_stats_equal_the_cpu_ones(radius, device):
    images = np.stack([layered_pair(s)[0] for s in (0, 1)])
    stats = window_stats(images, radius, torch.device(device))
    for b, img in enumerate(images):
        ref, got = WindowStats.of(img, radius), stats.numpy(b)
        for name in ("image", "mean", "norm"):
            assert np.array_equal(getattr(ref, name), getattr(got, name)), name


@needs_torch
@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("criterion", ["ssd", "zncc", "znssd"])
@pytest.mark.parametrize("band, d_min", [(1, 0), (0, 3), (2, 0)])
def test_seed_matches_equal_the_cpu_ones(criterion, band, d_min, device):
    pairs = [layered_pair(s) for s in (2, 3)]
    cfg, harris, r = SeedMatchConfig(criterion=criterion, band_px=band), HarrisConfig(min_points=300, max_points=900), 2
    dev = torch.device(device)
    stats_l = window_stats(np.stack([p[0] for p in pairs]), r, dev)
    stats_r = window_stats(np.stack([p[1] for p in pairs]), r, dev)
    pts_l = [detect_harris(stats_l.numpy(b).image, harris) for b in range(2)]
    pts_r = [detect_harris(stats_r.numpy(b).image, harris) for b in range(2)]
    scores = seed_scores(stats_l, stats_r, pts_l, d_min, 32, band, criterion)
    got = match_seeds_batch(scores, pts_l, pts_r, pairs[0][0].shape, r, 32, cfg)
    for b, (left, right) in enumerate(pairs):
        ref = match_seeds(WindowStats.of(left, r), WindowStats.of(right, r), pts_l[b], pts_r[b], d_min, 32, cfg)
        assert len(ref[0]) > 50
        for u, v in zip(ref, got[b]):
            assert u.dtype == v.dtype and np.array_equal(u, v)


@needs_torch
@pytest.mark.parametrize("cfg", [PropagationConfig(), replace(PropagationConfig(), window_radius=4),
                                 replace(PropagationConfig(), left_right_check=False, unique=True),
                                 replace(PropagationConfig(), seeds=SeedMatchConfig(criterion="ssd"))],
                         ids=["default", "radius-4", "one-way-unique", "ssd-seeds"])
@pytest.mark.parametrize("device", DEVICES)
def test_disparity_matches_the_cpu_path_on_a_synthetic_pair(cfg, device):
    left, right = layered_pair(seed=4)
    ref = match_propagation(left, right, 32, cfg)
    got = match_propagation_accelerated(left, right, 32, cfg, device)
    assert got.dtype == np.float32 and got.shape == left.shape
    assert np.isfinite(ref).mean() > 0.8
    assert identical_share(ref, got) >= MIN_IDENTICAL


@needs_torch
@pytest.mark.parametrize("device", DEVICES)
def test_disparity_matches_the_cpu_path_on_tsukuba(shared_data, device):
    folder = shared_data / "stereo" / "middlebury" / "tsukuba"
    if not (folder / "left.png").is_file():
        pytest.skip(f"no Middlebury tsukuba scene at {folder}")
    left, right = (cv2.imread(str(folder / name), cv2.IMREAD_GRAYSCALE) for name in ("left.png", "right.png"))
    ref = match_propagation(left, right, 32)
    got = match_propagation_accelerated(left, right, 32, device=device)
    assert identical_share(ref, got) >= MIN_IDENTICAL


@needs_torch
def test_a_batch_gives_each_pair_its_own_disparity():
    flat = np.full((160, 240), 90, np.uint8)               # open water: no seeds, no disparity
    pairs = [layered_pair(5), (flat, flat), layered_pair(6), layered_pair(7)]
    batch = disparity_batch(np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs]), 32, workers=2)
    for (left, right), got in zip(pairs, batch):
        assert identical_share(match_propagation(left, right, 32), got) >= MIN_IDENTICAL


@needs_torch
def test_rectification_is_within_one_grey_level_of_opencv():
    rig = distorted_rig()
    maps = rig.rectify_maps()
    rng = np.random.default_rng(8)
    colour = [cv2.GaussianBlur(rng.integers(0, 256, (160, 240, 3), dtype=np.uint8), (0, 0), 1.0) for _ in range(4)]
    lefts, rights = np.stack(colour[:2]), np.stack(colour[2:])
    got_l, got_r = rectify_batch(lefts, rights, maps, torch.device("cpu"))
    for got, images, (mx, my) in ((got_l, lefts, maps[:2]), (got_r, rights, maps[2:])):
        for b, img in enumerate(images):
            ref = cv2.remap(img, mx, my, cv2.INTER_LINEAR)
            diff = np.abs(got[b].numpy().astype(int) - ref)
            assert diff.max() <= 1 and (diff > 0).mean() <= 1e-3
    grey_l, _ = rectify_batch(lefts[..., 0], rights[..., 0], maps, torch.device("cpu"))
    assert grey_l.shape == (2, 160, 240)


def unrectified(rect: np.ndarray, K, D, R, P) -> np.ndarray:
    """The raw image of a camera (K, D) that rectifies (R, P) to `rect`: rect sampled where each raw pixel lands."""
    h, w = rect.shape[:2]
    grid = np.stack(np.meshgrid(np.arange(w), np.arange(h)), -1).reshape(-1, 1, 2).astype(np.float64)
    to = cv2.undistortPoints(grid, K, D, R=R, P=P).reshape(h, w, 2).astype(np.float32)
    return cv2.remap(rect, to[..., 0], to[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


@needs_torch
def test_rectified_batch_disparity_is_close_to_the_cpu_path():
    """End to end from raw BGR pairs: the one-grey-level rectification differences move a few matches (and, by
    hundredths of a pixel, the weakly localised pixels interpolated from them)."""
    rig, rect = distorted_rig(), layered_pair(seed=9)
    raw_l = cv2.cvtColor(unrectified(rect[0], rig.K1, rig.D1, rig.R1, rig.P1), cv2.COLOR_GRAY2BGR)
    raw_r = cv2.cvtColor(unrectified(rect[1], rig.K2, rig.D2, rig.R2, rig.P2), cv2.COLOR_GRAY2BGR)
    maps = rig.rectify_maps()
    got = disparity_batch(raw_l[None], raw_r[None], 32, maps=maps)[0]
    grey = [cv2.cvtColor(cv2.remap(img, mx, my, cv2.INTER_LINEAR), cv2.COLOR_BGR2GRAY)
            for img, mx, my in ((raw_l, *maps[:2]), (raw_r, *maps[2:]))]
    ref = match_propagation(*grey, 32)
    assert np.isfinite(ref).mean() > 0.5
    both = np.isfinite(ref) & np.isfinite(got)
    assert np.mean(np.isnan(ref) == np.isnan(got)) >= 0.99
    assert np.mean(np.abs(ref[both] - got[both]) <= 0.01) >= 0.99
    assert np.mean(np.abs(ref[both] - got[both]) <= 1) >= 0.999


@needs_torch
def test_grey_conversion_is_opencvs():
    colour = np.random.default_rng(10).integers(0, 256, (3, 50, 70, 3), dtype=np.uint8)
    got = grey_batch(torch.from_numpy(colour)).numpy()
    assert all(np.array_equal(cv2.cvtColor(c, cv2.COLOR_BGR2GRAY), g) for c, g in zip(colour, got))


@needs_torch
@pytest.mark.parametrize("dtype, tolerance", [("uint8", 0), ("float32", 1e-3)])
def test_pyramid_levels_are_opencvs_pyrdown(dtype, tolerance):
    """uint8 levels bit for bit; float levels within 1e-3 grey levels (summation order)."""
    img = texture(101, 134, seed=11).astype(dtype)
    images = [img, np.ascontiguousarray(img[::-1])]
    levels = pyramid_batch(torch.from_numpy(np.stack(images)), 3)
    for b, image in enumerate(images):
        ref = [image]
        for _ in range(3):
            ref.append(cv2.pyrDown(ref[-1]))
        for level, expected in zip(levels, ref):
            assert level.dtype == getattr(torch, dtype) and level[b].shape == expected.shape
            assert np.abs(level[b].numpy().astype(np.float64) - expected).max() <= tolerance


@needs_torch
@pytest.mark.skipif(HAVE_GPU_EXTRA and torch.cuda.is_available(), reason="CUDA is available here")
def test_cuda_without_a_gpu_is_a_clear_error():
    with pytest.raises(ValueError, match="CUDA is not available"):
        resolve_device("cuda")


def test_import_without_the_gpu_extra_says_what_to_install():
    code = "import sys; sys.modules['torch'] = None\ntry:\n import recon.accelerated\nexcept ImportError as e: print(e)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "underwater-visnav[gpu]" in out
