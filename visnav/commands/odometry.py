"""`visnav odometry`: stereo or planar visual odometry of a KITTI folder or a dive, poses and velocities."""
from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

from visnav.odometry.sequences import SequenceError

log = logging.getLogger(__name__)


def _progress(n: int, every_s: float = 5.0):
    """A progress callback logging at most every `every_s` seconds."""
    start = last = time.perf_counter()

    def show(i: int) -> None:
        nonlocal last
        now = time.perf_counter()
        if now - last >= every_s:
            last = now
            log.info(f"frame {i + 1}/{n} ({(i + 1) / (now - start):.1f} frames/s)")
    return show


TUM_SOURCE = ("visnav odometry: rectified left camera pose (T_world_camera; camera x right, y down, z forward) in "
              "the first frame's camera frame (m), the poses of the KITTI --out")


def write_tum_poses(path, t_s, poses) -> None:
    """The KITTI poses (N,4,4) at the frame times `t_s` (s) as TUM; a frame whose time does not follow every
    earlier one (its pose held, docs/odometry.md) is left out, with a warning."""
    import numpy as np

    from stereo_rig.core.trajectory import Trajectory, write_tum

    t_s = np.asarray(t_s, dtype=float)
    keep = t_s > np.maximum.accumulate(np.concatenate([[-np.inf], t_s[:-1]]))
    if not keep.all():
        log.warning(f"{path}: {int((~keep).sum())} frames left out: their times do not follow the earlier ones")
    write_tum(path, Trajectory.from_poses(t_s[keep], np.asarray(poses)[keep]), source=TUM_SOURCE)


def odometry_command(args) -> int:
    from stereo_rig.dive.velocities import write_velocities
    from visnav.odometry.pipeline import run_odometry
    from stereo_rig.core.trajectory import write_kitti_poses
    sequence = Path(args.sequence)
    if args.mode == "planar":
        if args.format != "dive":
            raise SequenceError("--mode planar needs --format dive (a downward camera with DVL or depth altitude)")
        from visnav.odometry.planar import open_planar
        n, t_s, prepare, measure = open_planar(sequence, args.features)
    else:
        from visnav.odometry.stereo import open_stereo
        n, t_s, prepare, measure = open_stereo(sequence, args.format, args.features, args.fast,
                                                 window=args.window)
    offset = []                        # the stereo pair's disparity offset estimates (docs/odometry.md), latest last

    def measured(prev, curr):
        m = measure(prev, curr)
        if m.disparity_offset is not None:
            offset.append(m.disparity_offset)
        return m
    start = time.perf_counter()
    result = run_odometry(n, t_s, prepare, measured, report=log.info, progress=_progress(n))
    seconds = time.perf_counter() - start
    write_kitti_poses(args.out, result.poses)
    if args.tum:
        write_tum_poses(args.tum, t_s, result.poses)
    if args.velocities:
        write_velocities(args.velocities, result.rows)
    valid = sum(r.valid for r in result.rows)
    log.info(f"{n} frames in {seconds:.1f} s ({(n - 1) / seconds:.1f} pairs/s); {valid}/{len(result.rows)} motions "
             f"measured, {len(result.predicted)} poses predicted at constant velocity, {len(result.skipped)} frames "
             f"skipped; poses -> {args.out}" + (f", {args.tum}" if args.tum else "")
             + (f", velocities -> {args.velocities}" if args.velocities else ""))
    if offset:
        log.info(f"disparity offset of the stereo pair: {offset[-1].value_px:+.3f} +- {offset[-1].sigma_px:.3f} px, "
                 f"estimated from the motion in {len(offset)} pairs (docs/odometry.md)")
    elif args.mode == "stereo":
        log.info("disparity offset of the stereo pair not estimated: no pair's scene spanned enough depth "
                 "(docs/odometry.md)")
    return 0


def add_odometry(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav odometry`."""
    parser.epilog = ("example:\n  visnav odometry ../shared/data/vo/kitti_seq_a --format kitti --out out/poses.txt "
                     "--tum out/poses.tum --velocities out/vel.csv\n"
                     "  visnav odometry DIVE --format dive --mode planar --out out/poses.txt --velocities out/vel.csv")
    parser.add_argument("sequence", metavar="SEQUENCE", help="a KITTI odometry folder (image_0/, image_1/, calib.txt) "
                        "or a dive folder (stereo/, calibration.yaml)")
    parser.add_argument("--out", required=True, metavar="POSES.txt",
                        help="camera-to-world poses, KITTI format, one line per input frame (frame 0 identity)")
    parser.add_argument("--format", choices=("kitti", "dive"), default="kitti", help="input layout (default: %(default)s)")
    parser.add_argument("--mode", choices=("stereo", "planar"), default="stereo",
                        help="stereo: 6-DoF from both cameras; planar: left camera looking down, altitude from "
                             "the dive's DVL (vx, vy, yaw rate) (default: %(default)s)")
    parser.add_argument("--tum", metavar="POSES.tum",
                        help="also write the same poses with their frame times as TUM text (KITTI: times.txt, else "
                             "10 Hz from 0 s; dive: the pairs' Unix times), e.g. for evo against the truth")
    parser.add_argument("--velocities", metavar="VEL.csv", help="also write one velocity row per frame pair "
                        "(camera frame; columns in docs/odometry.md)")
    parser.add_argument("--features", choices=("sift", "harris"), default="sift",
                        help="sift (descriptor matching) or harris (adaptive Harris + Lucas-Kanade, cheaper) "
                             "(default: %(default)s)")
    parser.add_argument("--fast", action="store_true",
                        help="stereo with SIFT: detect on images shrunk to at most 613 px wide instead of 740 "
                             "(about three quarters of the CPU time on KITTI, fewer matches)")
    parser.add_argument("--window", action="store_true",
                        help="stereo with SIFT: refine each motion by a sliding-window bundle adjustment over the "
                             "last 8 frames (better through fast turns, about 11 %% more CPU on KITTI; "
                             "docs/odometry.md), e.g. visnav odometry SEQ --out poses.txt --window")
    parser.set_defaults(run=odometry_command)


PARSERS = {"odometry": add_odometry}
