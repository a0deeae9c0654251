"""`visnav stereo` (a pair to disparity and a metric cloud) and `visnav stereo-bench` (methods against ground truth)."""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from recon.dense import METHODS, default_max_disparity, load_stereo_config
from recon.evaluate import bench, read_scene
from recon.images import ImageError, StereoPair, read_pair
from recon.stereo_pair import find_calibration, load_rig, run_stereo
from stereo_rig.core.config import count
from stereo_rig.core.files import FolderLock
from stereo_rig.core.jsonio import write_json

log = logging.getLogger(__name__)
MIN_DENSITY = 0.05          # fewer matched pixels than this: the pair is degenerate (said, not hidden)


def resolve_inputs(inputs: list[str], calib_arg: str | None) -> tuple[StereoPair, Path | None]:
    """The pair named by LEFT RIGHT or by one scene folder, and its calibration (given, in scene.json, or found)."""
    if len(inputs) == 1:
        scene = read_scene(inputs[0])
        pair = read_pair(scene.path("left"), scene.path("right"))
        found = scene.folder / "scene.json" if "calibration" in scene.info else None
    elif len(inputs) == 2:
        pair = read_pair(*inputs)
        found = find_calibration(pair.left_path)
        if found is not None and calib_arg is None:
            log.info(f"using the calibration found at {found}")
    else:
        raise ImageError(f"expected LEFT RIGHT images or one scene folder, got {len(inputs)} paths")
    return pair, Path(calib_arg) if calib_arg is not None else found


def stereo_command(args) -> int:
    """`visnav stereo`: see the sub-command's help."""
    pair, calib_path = resolve_inputs(args.inputs, args.calib)
    calib = load_rig(calib_path, pair) if calib_path is not None else None
    max_disparity = default_max_disparity(pair.size[0]) if args.max_disparity is None else args.max_disparity
    with FolderLock(Path(args.out)):                  # a second `visnav stereo` into this folder is refused
        result = run_stereo(pair, calib, args.method, max_disparity, load_stereo_config(args.config), Path(args.out))
    density = float(np.isfinite(result.disparity).mean())
    points = "no calibration, no cloud" if result.cloud is None else f"{len(result.cloud)} points in cloud"
    print(f"{args.method}: density {density:.3f}, {points}, {result.seconds:.2f} s "
          f"(max disparity {max_disparity} px) -> {args.out}")
    if density < MIN_DENSITY:
        log.warning(f"{args.inputs[0]}: {100 * density:.1f} % of the pixels matched: the pair has almost no usable "
                    "texture (uniform, dark, turbid or blurred), its disparities are not a measurement of the scene")
    return 0


def bench_command(args) -> int:
    """`visnav stereo-bench`: see the sub-command's help."""
    methods = list(dict.fromkeys(args.method or METHODS))
    doc = bench(args.scenes, methods, load_stereo_config(args.config), args.repeats)
    write_json(doc, args.json)
    print(f"wrote {args.json}")
    return 0


def add_stereo(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav stereo`."""
    parser.epilog = ("example:\n  visnav stereo ../shared/data/stereo/middlebury/motorcycle --out out/moto\n"
                     "  visnav stereo left_01.png right_01.png --calib calib_reference --method sgbm --out out/pi\n"
                     "  visnav stereo left.png right.png --calib camchain-stereo.yaml --out out/kalibr")
    parser.usage = "visnav stereo (LEFT RIGHT | SCENE_DIR) --out DIR [options]"
    parser.add_argument("inputs", nargs="+", metavar="PATH",
                        help="the left and right images, or one Middlebury scene folder holding scene.json")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output folder: disparity.npy, cloud.ply, rectification.yaml")
    parser.add_argument("--calib", metavar="FILE", help="calibration: OpenCV YAML/XML (also stereo_calib's "
                        "intrinsics.yml + extrinsics.yml: either file or their folder), Kalibr camchain.yaml, ROS "
                        "camera_info left.yaml or right.yaml (the other found by its name) or their folder, StereoPi "
                        "calib_reference folder, KITTI calib.txt, Middlebury scene.json (default: found beside the "
                        "images)")
    parser.add_argument("--method", choices=METHODS, default="propagation", help="matching method (default: %(default)s)")
    parser.add_argument("--max-disparity", type=int, metavar="N",
                        help="search disparities 0 <= d < N px (default: a third of the width, rounded up to 16)")
    parser.add_argument("--config", metavar="FILE", help="stereo settings TOML (default: configs/stereo.toml)")
    parser.set_defaults(run=stereo_command)


def add_bench(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav stereo-bench`."""
    parser.epilog = ("example:\n  visnav stereo-bench ../shared/data/stereo/middlebury/* --method propagation "
                     "--method sgbm --json out/bench.json")
    parser.add_argument("scenes", nargs="+", metavar="SCENE_DIR", help="Middlebury scene folders holding scene.json")
    parser.add_argument("--method", action="append", choices=METHODS,
                        help="a method to run; repeat for several (default: all three)")
    parser.add_argument("--json", required=True, metavar="FILE", help="where to write the results")
    parser.add_argument("--repeats", type=count.arg_type(int), default=3, metavar="N",
                        help="timed runs per method after one warm-up; the median counts (default: %(default)s)")
    parser.add_argument("--config", metavar="FILE", help="stereo settings TOML (default: configs/stereo.toml)")
    parser.set_defaults(run=bench_command)


PARSERS = {"stereo": add_stereo, "stereo-bench": add_bench}
