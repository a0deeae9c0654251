"""The accelerated dense stereo (recon/accelerated.py) against the numba CPU path, in the same run.

On every Middlebury scene in ../shared/data/stereo/middlebury (when present) and on a synthetic textured pair:
wall time (median of --repeats, the two paths interleaved) of the whole match and of the stages that move to
the device (window statistics + seed correlation and selection), the share of identical disparities, and the
throughput of one batch of --batch pairs. Runs on CUDA when torch sees it, else on CPU torch (the report
says which); CPU torch uses --threads threads (default 1: the numba growth runs beside it on the other core).
usage: python benchmarks/stereo_accelerated.py [--repeats N] [--batch B] [--threads T] [--json FILE]
"""
from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SCENES = ROOT.parent / "shared" / "data" / "stereo" / "middlebury"

try:
    import torch

    from recon.accelerated import (disparity_batch, match_propagation_accelerated, match_seeds_batch,  # noqa: E402
                                   seed_scores, window_stats)
except ImportError as exc:
    print(f"skipped: {exc}")
    sys.exit(0)
from recon.correlation import WindowStats                               # noqa: E402
from recon.evaluate import read_ground_truth, read_scene, scene_max_disparity  # noqa: E402
from recon.harris import detect_harris                                  # noqa: E402
from recon.propagation import PropagationConfig, match_propagation      # noqa: E402
from recon.seed_matching import match_seeds                             # noqa: E402
from stereo_rig.core.jsonio import write_json                           # noqa: E402


def synthetic_pair(h: int = 480, w: int = 640) -> tuple[np.ndarray, np.ndarray, int]:
    """(left, right, max disparity px): a textured box (40 px) in front of a slanted wall (12-20 px)."""
    rng = np.random.default_rng(0)
    right = cv2.normalize(cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 1.2),
                          None, 0, 255, cv2.NORM_MINMAX)
    truth = np.tile(np.linspace(12, 20, w, dtype=np.float32), (h, 1))
    truth[h // 3:2 * h // 3, w // 3:2 * w // 3] = 40.0
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    left = cv2.remap(right, xs - truth, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return np.uint8(np.clip(left, 0, 255)), np.uint8(np.clip(right, 0, 255)), 64


def pairs() -> list[tuple[str, np.ndarray, np.ndarray, int]]:
    """(name, left, right, max disparity) of the Middlebury scenes found and the synthetic pair."""
    found = []
    for folder in sorted(p for p in SCENES.glob("*") if (p / "scene.json").is_file()):
        scene = read_scene(folder)
        left, right = (cv2.imread(str(scene.path(k)), cv2.IMREAD_GRAYSCALE) for k in ("left", "right"))
        found.append((scene.name, left, right, scene_max_disparity(read_ground_truth(scene))))
    return found + [("synthetic-640x480", *synthetic_pair())]


def timed(run, device: torch.device, repeats: int) -> tuple[float, object]:
    """(median wall seconds, last result) of `repeats` calls after one warm-up call."""
    result, times = run(), []
    for _ in range(repeats):
        t = time.perf_counter()
        result = run()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t)
    return statistics.median(times), result


def stage_runs(left, right, max_d: int, cfg: PropagationConfig, device: torch.device):
    """(CPU run, device run) of window statistics + seed correlation and selection (Harris points given):
    each returns the seed matches and the statistics on the CPU, which the growth needs."""
    r = cfg.window_radius
    pts_l = detect_harris(WindowStats.of(left, r).image, cfg.harris)
    pts_r = detect_harris(WindowStats.of(right, r).image, cfg.harris)

    def cpu():
        sl, sr = WindowStats.of(left, r), WindowStats.of(right, r)
        return match_seeds(sl, sr, pts_l, pts_r, 0, max_d, cfg.seeds), (sl, sr)

    def accelerated():
        sl, sr = window_stats(left[None], r, device), window_stats(right[None], r, device)
        scores = seed_scores(sl, sr, [pts_l], 0, max_d, cfg.seeds.band_px, cfg.seeds.criterion)
        seeds = match_seeds_batch(scores, [pts_l], [pts_r], left.shape, r, max_d, cfg.seeds)[0]
        return seeds, (sl.numpy(0), sr.numpy(0))
    return cpu, accelerated


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--batch", type=int, default=4, help="pairs in the batch of the throughput test")
    parser.add_argument("--threads", type=int, default=1, help="CPU torch threads (default: %(default)s)")
    parser.add_argument("--json", help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    torch.set_num_threads(args.threads)
    where = (torch.cuda.get_device_name(device) if device.type == "cuda" else
             f"CPU torch, {args.threads} thread(s): no GPU was available for this run")
    print(f"device: {where}; torch {torch.__version__}; {platform.processor() or platform.machine()}")
    cfg, rows = PropagationConfig(), []
    print(f"{'pair':18s} {'numba s':>8s} {'accel s':>8s} {'ratio':>6s} {'stages cpu s':>12s} "
          f"{'stages dev s':>12s} {'identical':>9s}")
    for name, left, right, max_d in pairs():
        cpu_s, ref = timed(lambda: match_propagation(left, right, max_d, cfg), device, args.repeats)
        acc_s, got = timed(lambda: match_propagation_accelerated(left, right, max_d, cfg, device), device, args.repeats)
        stage_cpu, stage_dev = stage_runs(left, right, max_d, cfg, device)
        st_cpu_s, (seeds_cpu, _) = timed(stage_cpu, device, args.repeats)
        st_dev_s, (seeds_dev, _) = timed(stage_dev, device, args.repeats)
        same = float(((ref == got) | (np.isnan(ref) & np.isnan(got))).mean())
        seeds_same = all(np.array_equal(a, b) for a, b in zip(seeds_cpu, seeds_dev))
        rows.append({"pair": name, "size": [left.shape[1], left.shape[0]], "max_disparity": max_d,
                     "numba_s": cpu_s, "accelerated_s": acc_s, "stages_cpu_s": st_cpu_s, "stages_device_s": st_dev_s,
                     "identical_share": same, "seeds_identical": seeds_same})
        print(f"{name:18s} {cpu_s:8.3f} {acc_s:8.3f} {acc_s / cpu_s:5.2f}x {st_cpu_s:12.4f} {st_dev_s:12.4f} "
              f"{same:9.4%}{'' if seeds_same else '  (seeds differ)'}")
    left, right, max_d = synthetic_pair()
    lefts, rights = np.stack([left] * args.batch), np.stack([right] * args.batch)
    batch_s, _ = timed(lambda: disparity_batch(lefts, rights, max_d, cfg, device), device, max(1, args.repeats // 2))
    loop_s, _ = timed(lambda: [match_propagation(left, right, max_d, cfg) for _ in range(args.batch)], device,
                      max(1, args.repeats // 2))
    print(f"batch of {args.batch} synthetic pairs: accelerated {batch_s:.3f} s, numba one by one {loop_s:.3f} s")
    if args.json:
        write_json({"device": where, "torch": torch.__version__, "threads": args.threads, "pairs": rows,
                    "batch": {"pairs": args.batch, "accelerated_s": batch_s, "numba_s": loop_s}}, args.json)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
