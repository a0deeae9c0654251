"""Offset between two videos from their content: simulated moving-rig videos at 30 fps with known offsets.

usage: python benchmarks/sync_video.py [--json FILE] [--frames N] [--offsets F ...]
The scenes: a synthetic texture and, when ../shared/data is present, the Middlebury motorcycle image
(a real photograph) as the seabed. For each offset (frames) the error of `estimate_offset` in ms is
compared, in the same run, with the baseline: the integer lag of the same cross-correlation without
sub-frame refinement. Target: every error <= 1 ms, confidence >= 0.9.
"""
from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from stereo_rig.core.jsonio import write_json
from stereo_rig.sync import estimate_offset, lag_correlation, motion_signals, read_video
from stereo_rig.sync_sim import MovingRig, textured_scene

ROOT = Path(__file__).resolve().parents[1]
PHOTO = ROOT.parent / "shared" / "data" / "stereo" / "middlebury" / "motorcycle" / "left.png"
OFFSETS = (0.0, 0.25, 0.5, 0.8, 1.0, 1.3, 1.7, 2.0)


def run(scenes: dict, offsets, frames: int, tmp: Path) -> list[dict]:
    """One row per scene and offset: true offset, estimate, errors of ours and of the baseline (ms)."""
    rig, rows = MovingRig(), []
    for name, scene in scenes.items():
        for k, off in enumerate(offsets):
            true_s = off / rig.fps
            lp, rp = tmp / f"{name}_{k}_l.avi", tmp / f"{name}_{k}_r.avi"
            rig.write_videos(scene, true_s, frames, lp, rp, seed=k)
            left, right = read_video(lp), read_video(rp)
            t0 = time.perf_counter()
            est = estimate_offset(left, right)
            seconds = time.perf_counter() - t0
            corr = lag_correlation(motion_signals(left.frames), motion_signals(right.frames), 60)
            base_s = (int(np.nanargmax(corr)) - 60) / rig.fps
            rows.append({"scene": name, "true_offset_frames": off, "offset_s": est.offset_s,
                         "error_ms": abs(est.offset_s - true_s) * 1000, "uncertainty_ms": est.uncertainty_s * 1000,
                         "confidence": est.confidence, "baseline_error_ms": abs(base_s - true_s) * 1000,
                         "seconds": seconds})
            print(f"{name:10s} offset {off:4.2f} frames: error {rows[-1]['error_ms']:.3f} ms "
                  f"(baseline {rows[-1]['baseline_error_ms']:.2f} ms), confidence {est.confidence:.2f}, "
                  f"{seconds:.1f} s")
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "sync_video.json"))
    parser.add_argument("--frames", type=int, default=240, help="frames per video (default: %(default)s)")
    parser.add_argument("--offsets", type=float, nargs="+", default=OFFSETS, help="offsets in frames")
    args = parser.parse_args(argv)
    scenes = {"texture": textured_scene()}
    if PHOTO.is_file():
        scenes["motorcycle"] = cv2.imread(str(PHOTO))
    with tempfile.TemporaryDirectory() as tmp:
        rows = run(scenes, args.offsets, args.frames, Path(tmp))
    worst, base = max(r["error_ms"] for r in rows), np.mean([r["baseline_error_ms"] for r in rows])
    mean = np.mean([r["error_ms"] for r in rows])
    summary = {"worst_error_ms": worst, "mean_error_ms": float(mean), "baseline_mean_error_ms": float(base),
               "baseline_over_ours": float(base / max(mean, 1e-9)),
               "min_confidence": min(r["confidence"] for r in rows), "target_ms": 1.0, "meets_target": worst <= 1.0}
    doc = {"benchmark": "sync_video", "fps": MovingRig().fps, "frames": args.frames, "machine": platform.machine(),
           "baseline": "integer-lag cross-correlation of the same signals, no sub-frame refinement",
           "summary": summary, "rows": rows}
    write_json(doc, args.json)
    print(f"worst error {worst:.3f} ms (target 1 ms), mean {mean:.3f} ms vs baseline {base:.2f} ms "
          f"({summary['baseline_over_ours']:.0f}x better), min confidence {summary['min_confidence']:.2f}")
    return 0 if summary["meets_target"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
