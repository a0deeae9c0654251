"""Dense stereo by propagation with its batchable stages on torch (`visnav map --device cuda`).

The method of recon/propagation.py, for batches of pairs: rectification (optional), window statistics and
the correlation of every seed against its epipolar band run on the torch device for the whole batch; Harris
points, the flow filter, the best-first growth (sequential, numba), sub-pixel refinement and the cleaning
stay on the CPU, per pair. On uint8 pairs the device stages give the CPU path's numbers bit for bit, so the
disparities equal recon.propagation.match_propagation's (measured on CPU torch, tests/test_accelerated.py;
CUDA runs the same IEEE operations). Exceptions: rectification, within one grey level of cv2.remap
(recon/accelerated_images.py), and window_radius > harris.border_px, where the CPU kernels read past the
image for seeds near its border and this path clamps to it.
Needs the `gpu` extra (torch, kornia); importing this module without it raises ImportError saying so.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

try:
    import kornia  # noqa: F401  (the image stages use it)
    import torch
except ImportError as exc:                                    # pragma: no cover - depends on the install
    raise ImportError(f"the accelerated stereo path needs torch and kornia (pip install 'underwater-visnav[gpu]'): "
                      f"{exc}") from exc

from recon.accelerated_images import TorchStats, grey_batch, pyramid_batch, rectify_batch, window_stats
from recon.accelerated_seeds import SeedScores, match_seeds_batch, seed_scores
from recon.correlation import WindowStats
from recon.harris import detect_harris
from recon.propagation import PropagationConfig, disparity_from_seeds

__all__ = ["SeedScores", "TorchStats", "disparity_batch", "grey_batch", "match_propagation_accelerated",
           "match_seeds_batch", "pyramid_batch", "rectify_batch", "resolve_device", "seed_scores", "window_stats"]


def resolve_device(device: str | torch.device) -> torch.device:
    """`device` as a torch.device; ValueError when it names CUDA and this torch cannot use it."""
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {str(device)!r}: CUDA is not available to torch {torch.__version__} "
                         f"(built for CUDA {torch.version.cuda or 'none'}); use device 'cpu'")
    return dev


def disparity_batch(lefts, rights, max_disparity: int, cfg: PropagationConfig = PropagationConfig(),
                    device: str | torch.device = "cpu", min_disparity: int = 0, maps=None,
                    workers: int = 1) -> list[np.ndarray]:
    """Disparity (float32 H x W px on the left grid, NaN unmatched, x_right = x_left - d) of each pair.

    lefts, rights: B equally sized grey uint8 images (B x H x W array, tensor or sequence), or BGR ones
    (B x H x W x 3) when `maps` is given. maps: StereoCalibration.rectify_maps() to rectify them first
    (shared by the batch); without it the pairs must be rectified already. Searches
    min_disparity <= d <= max_disparity, as match_propagation. workers: pairs propagated at once (threads;
    each pair's two one-way growths take one core each).
    """
    dev = resolve_device(device)
    if maps is not None:
        lefts, rights = (grey_batch(t) for t in rectify_batch(lefts, rights, maps, dev))
    r = cfg.window_radius
    stats_l, stats_r = window_stats(lefts, r, dev), window_stats(rights, r, dev)
    cpu_l = [stats_l.numpy(b) for b in range(stats_l.image.shape[0])]
    cpu_r = [stats_r.numpy(b) for b in range(stats_r.image.shape[0])]
    pts_l = [detect_harris(s.image, cfg.harris) for s in cpu_l]
    pts_r = [detect_harris(s.image, cfg.harris) for s in cpu_r]
    scores = seed_scores(stats_l, stats_r, pts_l, min_disparity, max_disparity, cfg.seeds.band_px, cfg.seeds.criterion)
    seeds = match_seeds_batch(scores, pts_l, pts_r, stats_l.image.shape[1:], r, max_disparity, cfg.seeds)

    def one(b: int) -> np.ndarray:
        disparity = disparity_from_seeds(cpu_l[b], cpu_r[b], *seeds[b], min_disparity, max_disparity, cfg)
        return np.asarray(disparity, np.float32)

    if workers <= 1:
        return [one(b) for b in range(len(cpu_l))]
    with ThreadPoolExecutor(workers) as pool:
        return list(pool.map(one, range(len(cpu_l))))


def match_propagation_accelerated(left: np.ndarray, right: np.ndarray, max_disparity: int,
                                  cfg: PropagationConfig = PropagationConfig(), device: str | torch.device = "cpu",
                                  min_disparity: int = 0) -> np.ndarray:
    """match_propagation of one rectified grey uint8 pair with the device stages: float32 disparity (px,
    NaN unmatched, x_right = x_left - d) on the left grid."""
    return disparity_batch(left[None], right[None], max_disparity, cfg, device, min_disparity)[0]
