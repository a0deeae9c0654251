"""`visnav sync`: how far apart the two cameras of a rig fire, and whether that is good enough.

  video   offset between two videos from their content (and synchronised pairs extracted from them)
  images  offset per pair from images of a fast-changing target (a flash, a moving light)
  check   the one-pixel acceptance rule for a measured offset, vehicle speed and scene distance
"""
from __future__ import annotations

import argparse
import glob
import json
import logging
from pathlib import Path

import cv2
import numpy as np

from stereo_rig.core.config import count, finite, non_negative, positive
from stereo_rig.core.jsonio import write_json
from stereo_rig.sync import (SyncError, estimate_offset, flash_offset, moving_target_offset, read_video,
                             stereo_residuals, sync_acceptance)

log = logging.getLogger(__name__)
CONTRACT_KEYS = ("offset_s", "offset_frames", "uncertainty_s", "confidence")
MIN_CONFIDENCE = 0.5     # below: the videos do not fix the offset (a static scene); `sync check` refuses it


def _write_json(path: str | None, data: dict) -> None:
    if path:
        write_json(data, path)


def video_command(args: argparse.Namespace) -> int:
    """Estimate the offset, optionally check it on the stereo geometry and extract pairs."""
    left = read_video(args.left, args.max_frames, args.fps)
    right = read_video(args.right, args.max_frames, args.fps)
    est = estimate_offset(left, right, args.max_lag_s)
    out = {k: est.to_dict()[k] for k in CONTRACT_KEYS} | est.to_dict()
    print(f"offset {est.offset_s * 1000:.2f} ms ({est.offset_frames:+.3f} frames at {est.fps:g} fps), "
          f"uncertainty {est.uncertainty_s * 1000:.2f} ms, confidence {est.confidence:.2f}")
    if est.confidence < MIN_CONFIDENCE:
        log.warning(f"{args.left}, {args.right}: confidence {est.confidence:.2f}: the videos do not fix the offset "
                    "(a static scene, or no motion both cameras see): do not trust it")
    if args.geometry:
        geo = stereo_residuals(left, right, est.offset_frames)
        out["geometry"] = geo.to_dict()
        print(f"stereo geometry: epipolar residual smallest at {geo.best_offset_frames:+.2f} frames "
              f"({'consistent' if geo.consistent else 'NOT consistent'} with the estimate)")
    if args.extract:
        from stereo_rig.sync_pairs import extract_pairs   # writes a dive's stereo folder
        n = extract_pairs(args.left, args.right, est.offset_s, args.extract, args.rate_hz, args.mode,
                          args.start_time_s, fps=est.fps)
        out["extracted_pairs"] = n
        print(f"{n} synchronised pairs written to {args.extract}")
    _write_json(args.json, out)
    return 0


def _images(pattern: str) -> list[str]:
    files = sorted(glob.glob(pattern))
    if not files:
        raise SyncError(f"{pattern}: no image matches")
    return files


def _read(path: str) -> np.ndarray:
    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise SyncError(f"{path}: not a readable image")
    return img


def images_command(args: argparse.Namespace) -> int:
    """Offset from a flash seen by two image sequences, or per pair from a moving target."""
    lefts, rights = _images(args.left), _images(args.right)
    if len(lefts) != len(rights):
        raise SyncError(f"{args.left}: {len(lefts)} images but {args.right}: {len(rights)}")
    if args.target == "flash":
        if args.fps is None or args.exposure_s is None:
            raise SyncError("--target flash needs --fps and --exposure-s")
        res = flash_offset([_read(f).mean() for f in lefts], [_read(f).mean() for f in rights],
                           args.fps, args.exposure_s)
        out = {"offset_s": res.offset_s, "uncertainty_s": res.uncertainty_s}
        print(f"offset {res.offset_s * 1000:.2f} +- {res.uncertainty_s * 1000:.2f} ms")
    else:
        if args.velocity_px_s is None:
            raise SyncError("--target moving needs --velocity-px-s VX VY")
        per_pair, failed = [], []
        for lf, rf in zip(lefts, rights):
            try:
                r = moving_target_offset(_read(lf), _read(rf), args.velocity_px_s, args.disparity_px)
                per_pair.append({"left": lf, "right": rf, "offset_s": r.offset_s, "uncertainty_s": r.uncertainty_s})
                print(f"{Path(lf).name}: offset {r.offset_s * 1000:.2f} +- {r.uncertainty_s * 1000:.2f} ms")
            except SyncError as exc:
                failed.append(f"{lf}: {exc}")
                log.warning(f"{lf}: {exc}")
        offsets = [p["offset_s"] for p in per_pair]
        out = {"pairs": per_pair, "failed": failed,
               "offset_s": float(np.median(offsets)) if offsets else None,
               "spread_s": float(np.std(offsets)) if offsets else None}
        print(f"{len(per_pair)} pairs measured, {len(failed)} without a target")
    _write_json(args.json, out)
    return 0


def check_command(args: argparse.Namespace) -> int:
    """The paper's one-pixel rule for a measured offset; exit code 0 whether or not the rig meets it."""
    offset, sigma = args.offset_s, args.uncertainty_s
    if args.measured:
        measured = json.loads(Path(args.measured).read_text())
        try:
            offset, sigma = float(measured["offset_s"]), float(measured.get("uncertainty_s", 0.0))
            confidence = float(measured.get("confidence", 1.0))
        except (KeyError, TypeError, ValueError) as exc:
            raise SyncError(f"{args.measured}: needs a number offset_s ({exc!r})") from None
        if not confidence >= MIN_CONFIDENCE:
            raise SyncError(f"{args.measured}: confidence {confidence:.2f} (< {MIN_CONFIDENCE}): the measured offset is "
                            "not a measurement (a static scene?): measure again with motion in view, or give "
                            "--offset-s")
    if offset is None:
        raise SyncError("give --offset-s or --measured OUT.json")
    focal_px = args.focal_px
    if focal_px is None:
        if None in (args.resolution_px, args.focal_mm, args.sensor_width_mm):
            raise SyncError("give --focal-px, or --resolution-px, --focal-mm and --sensor-width-mm")
        focal_px = args.resolution_px * args.focal_mm / args.sensor_width_mm
    res = sync_acceptance(abs(offset) + 2.0 * sigma, args.speed_m_s, args.distance_m, focal_px, args.rotation_deg_s)
    print(f"sync error {res.sync_error_s * 1000:.2f} ms (|offset| + 2 sigma): largest shift {res.shift_px:.2f} px, "
          f"{'meets' if res.meets else 'FAILS'} the {res.max_shift_px:g}-pixel rule; "
          f"speed limit {res.max_speed_m_s:.3f} m/s at {args.distance_m:g} m")
    _write_json(args.json, res.to_dict())
    return 0


def add_sync(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav sync` and its sub-commands."""
    parser.epilog = ("example:\n  visnav sync video left.mp4 right.mp4 --json out/sync.json\n"
                     "  visnav sync check --measured out/sync.json --speed-m-s 0.5 --distance-m 2 --focal-px 1250")
    sub = parser.add_subparsers(dest="sync_command", metavar="SUBCOMMAND", required=True)

    v = sub.add_parser("video", help="offset between two videos from their content",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    v.epilog = "example:\n  visnav sync video left.mp4 right.mp4 --json out/sync.json --extract dive/stereo --rate-hz 2"
    v.add_argument("left", help="the left camera's video (any format OpenCV reads)")
    v.add_argument("right", help="the right camera's video")
    v.add_argument("--json", metavar="FILE", help="write offset_s, offset_frames, uncertainty_s, confidence and more")
    v.add_argument("--fps", type=positive.arg_type(float), help="frame rate when the files do not give it")
    v.add_argument("--max-lag-s", type=positive.arg_type(float), default=2.0, help="largest offset searched, s (default: %(default)s)")
    v.add_argument("--max-frames", type=count.arg_type(int), default=3600,
                   help="read at most this many frames of each video (default: %(default)s, 2 min at 30 fps)")
    v.add_argument("--geometry", action="store_true",
                   help="check the offset on the stereo geometry (epipolar residuals against the offset tested)")
    v.add_argument("--extract", metavar="STEREO_DIR", help="write synchronised pairs into this dive stereo folder")
    v.add_argument("--rate-hz", type=positive.arg_type(float), default=2.0, help="pairs per second to extract (default: %(default)s)")
    v.add_argument("--mode", choices=("nearest", "interpolate"), default="interpolate",
                   help="right image: nearest frame, or interpolated to the left's time (default: %(default)s)")
    v.add_argument("--start-time-s", type=non_negative.arg_type(float), default=0.0, help="Unix time of the left video's first frame")
    v.set_defaults(run=video_command)

    i = sub.add_parser("images", help="offset from images of a fast-changing target",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    i.epilog = ("example:\n  visnav sync images --left 'flash/left_*.png' --right 'flash/right_*.png' --target flash "
                "--fps 30 --exposure-s 0.01\n  visnav sync images --left 'l_*.png' --right 'r_*.png' --target moving "
                "--velocity-px-s 800 0")
    i.add_argument("--left", required=True, metavar="GLOB", help="left images (quote the pattern)")
    i.add_argument("--right", required=True, metavar="GLOB", help="right images, same count and order")
    i.add_argument("--target", choices=("flash", "moving"), required=True,
                   help="flash: a light switched on during a sequence; moving: a bright target of known image speed")
    i.add_argument("--fps", type=positive.arg_type(float), help="frame rate of the sequences (flash)")
    i.add_argument("--exposure-s", type=positive.arg_type(float), help="exposure time (flash)")
    i.add_argument("--velocity-px-s", type=finite.arg_type(float), nargs=2, metavar=("VX", "VY"), help="target's image velocity (moving)")
    i.add_argument("--disparity-px", type=finite.arg_type(float), nargs=2, default=(0.0, 0.0), metavar=("DX", "DY"),
                   help="target's right-minus-left position when synchronised (moving; default 0 0)")
    i.add_argument("--json", metavar="FILE", help="write the result")
    i.set_defaults(run=images_command)

    c = sub.add_parser("check", help="does a measured offset meet the one-pixel rule?",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    c.epilog = "example:\n  visnav sync check --offset-s 0.004 --speed-m-s 0.5 --distance-m 2 --focal-px 1250"
    c.add_argument("--measured", metavar="SYNC.json", help="offset_s and uncertainty_s from `visnav sync video`")
    c.add_argument("--offset-s", type=finite.arg_type(float), help="measured offset, s")
    c.add_argument("--uncertainty-s", type=non_negative.arg_type(float), default=0.0, help="its 1-sigma, s (default: %(default)s)")
    c.add_argument("--speed-m-s", type=non_negative.arg_type(float), required=True, help="vehicle speed, m/s")
    c.add_argument("--distance-m", type=positive.arg_type(float), required=True, help="distance to the scene, m")
    c.add_argument("--rotation-deg-s", type=finite.arg_type(float), default=0.0, help="turn rate, deg/s (default: %(default)s)")
    c.add_argument("--focal-px", type=positive.arg_type(float), help="focal length in pixels (in water for an underwater rig)")
    c.add_argument("--resolution-px", type=count.arg_type(int), help="image width, px (with --focal-mm, --sensor-width-mm)")
    c.add_argument("--focal-mm", type=positive.arg_type(float))
    c.add_argument("--sensor-width-mm", type=positive.arg_type(float))
    c.add_argument("--json", metavar="FILE", help="write the result")
    c.set_defaults(run=check_command)


PARSERS = {"sync": add_sync}
