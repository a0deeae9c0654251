"""`visnav stereo` (a pair to disparity and a metric cloud) and `visnav stereo-bench` (methods against ground truth)."""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numba
import numpy as np

from recon.cloud import Cloud, disparity_cloud, write_ply
from recon.dense import METHODS, check_disparity_range, compute_disparity, default_max_disparity, load_stereo_config
from recon.evaluate import evaluate_scene, read_scene
from recon.images import ImageError, StereoPair, read_pair
from stereo_rig.calibration import CalibrationError, StereoCalibration, load_calibration, write_calibration_yaml
from stereo_rig.core.jsonio import write_json

# Looked for beside the left image and up to two folders above it (KITTI sequence, dive folder, StereoPi set).
CALIBRATION_NAMES = ("calibration.yaml", "calib.txt", "calib_reference")
BEHIND_WARNING_SHARE = 0.01      # warn when more than this share of reprojected points lies behind the camera


@dataclass(frozen=True)
class StereoResult:
    """What `run_stereo` computed: disparity (float32 px, NaN unmatched) in the grid of `calib`'s rectified
    camera 1 (the left input's grid when there is no calibration), the cloud (None without a calibration)
    in the frame of the left input's camera, and the rectified calibration used (roles exchanged if need be)."""
    disparity: np.ndarray
    cloud: Cloud | None
    calib: StereoCalibration | None
    seconds: float


def note(message: str) -> None:
    """A remark for the user, on stderr."""
    print(f"visnav: {message}", file=sys.stderr)


def find_calibration(left_path: Path) -> Path | None:
    """A calibration file or folder beside the left image or up to two folders above it, None if there is none."""
    for folder in left_path.resolve().parents[:3]:
        for name in CALIBRATION_NAMES:
            if (folder / name).exists():
                return folder / name
    return None


def load_rig(path: Path, pair: StereoPair) -> StereoCalibration:
    """The calibration at `path`, checked against the pair's image size (and, for formats that do not
    record a size, by its principal point lying inside the images)."""
    calib = load_calibration(path, pair.size)
    calib.check_image_size(*pair.size, where=str(pair.left_path))
    (cx, cy), (w, h) = calib.K1[:2, 2], pair.size
    if not (0 <= cx < w and 0 <= cy < h):
        raise CalibrationError(f"{path}: principal point ({cx:.1f}, {cy:.1f}) px lies outside the {w}x{h} images "
                               f"of {pair.left_path}: the calibration is for another image size")
    return calib


def run_stereo(pair: StereoPair, calib: StereoCalibration | None, method: str, max_disparity: int,
               config, out: Path) -> StereoResult:
    """Disparity of `pair` by `method` (rectifying first when `calib` says so) and its cloud, written to `out`.

    Writes disparity.npy, cloud.ply (with a calibration) and rectification.yaml (when the pair was rectified here).
    """
    check_disparity_range(max_disparity, pair.size[0])
    out.mkdir(parents=True, exist_ok=True)
    swapped = calib is not None and calib.roles_exchanged()
    if swapped:
        note(f"the calibration puts camera 2 to the left of camera 1: matching with {pair.right_path} as the left "
             f"image (disparity.npy is in its grid); the cloud stays in the frame of {pair.left_path}'s camera")
        pair, calib = pair.swapped(), calib.exchanged()
    rect = calib.rectify() if calib is not None else None
    left, right, colour = pair.left, pair.right, pair.left_colour
    if rect is not None and not rect.rectified_input:
        m1x, m1y, m2x, m2y = rect.rectify_maps()
        left, colour = (cv2.remap(img, m1x, m1y, cv2.INTER_LINEAR) for img in (left, colour))
        right = cv2.remap(right, m2x, m2y, cv2.INTER_LINEAR)
        write_calibration_yaml(rect, out / "rectification.yaml")
    start = time.perf_counter()
    disparity = compute_disparity(left, right, method, max_disparity, config)
    seconds = time.perf_counter() - start
    np.save(out / "disparity.npy", disparity)
    cloud = None if rect is None else _write_cloud(disparity, rect, colour, swapped, out)
    return StereoResult(disparity, cloud, rect, seconds)


def _write_cloud(disparity, rect: StereoCalibration, colour, swapped: bool, out: Path) -> Cloud:
    """The cloud in the left input's unrectified camera frame, written to out/cloud.ply when it has points.

    With swapped roles `rect`'s camera 1 is the right input's camera, whose points X map to the left
    input's camera as rect.R X + rect.T (X_2 = R X_1 + T of the exchanged rig).
    """
    R_out_rect, t_out = (rect.R @ rect.R1.T, rect.T) if swapped else (rect.R1.T, np.zeros(3))
    cloud = disparity_cloud(disparity, rect.Q, colour, R_out_rect, t_out)
    if cloud.behind > BEHIND_WARNING_SHARE * max(len(cloud) + cloud.behind, 1):
        note(f"dropped {cloud.behind} of {len(cloud) + cloud.behind} points that lay behind the camera")
    if len(cloud):
        write_ply(cloud, out / "cloud.ply")
    else:
        note("no point in front of the camera: cloud.ply not written")
    return cloud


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
            note(f"using the calibration found at {found}")
    else:
        raise ImageError(f"expected LEFT RIGHT images or one scene folder, got {len(inputs)} paths")
    return pair, Path(calib_arg) if calib_arg is not None else found


def stereo_command(args) -> int:
    """`visnav stereo`: see the sub-command's help."""
    pair, calib_path = resolve_inputs(args.inputs, args.calib)
    calib = load_rig(calib_path, pair) if calib_path is not None else None
    max_disparity = default_max_disparity(pair.size[0]) if args.max_disparity is None else args.max_disparity
    result = run_stereo(pair, calib, args.method, max_disparity, load_stereo_config(args.config), Path(args.out))
    density = float(np.isfinite(result.disparity).mean())
    points = "no calibration, no cloud" if result.cloud is None else f"{len(result.cloud)} points in cloud"
    print(f"{args.method}: density {density:.3f}, {points}, {result.seconds:.2f} s "
          f"(max disparity {max_disparity} px) -> {args.out}")
    return 0


def machine_info() -> dict:
    """The machine and library versions a benchmark ran with."""
    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__,
            "opencv": cv2.__version__, "numba": numba.__version__}


def bench(scene_dirs, methods, config, repeats: int = 3, show=print) -> dict:
    """The benchmark document: every method on every scene, scored against ground truth; `show` gets table lines."""
    show(f"{'scene':12s} {'method':12s} {'density':>8s} {'bad-1':>7s} {'bad-2':>7s} {'err px':>7s} {'ms':>8s}")
    scenes = []
    for folder in scene_dirs:
        scene = read_scene(folder)
        rows = evaluate_scene(scene, methods, config, repeats)
        for r in rows:
            show(f"{scene.name:12s} {r['method']:12s} {r['density']:8.3f} {r['bad1']:7.3f} {r['bad2']:7.3f} "
                 f"{r['mean_error_px']:7.2f} {r['seconds'] * 1000:8.1f}"
                 + (f"  depth error {r['depth_error_mm']:.1f} mm" if "depth_error_mm" in r else ""))
        scenes.append({"scene": scene.name, "results": rows})
    return {"scenes": scenes, "machine": machine_info()}


def bench_command(args) -> int:
    """`visnav stereo-bench`: see the sub-command's help."""
    methods = list(dict.fromkeys(args.method or METHODS))
    doc = bench(args.scenes, methods, load_stereo_config(args.config), args.repeats)
    write_json(doc, args.json)
    print(f"wrote {args.json}")
    return 0


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def _count(text: str) -> int:
    if _integer(text) < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a count >= 1")
    return int(text)


def add_stereo(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav stereo`."""
    parser.epilog = ("example:\n  visnav stereo ../shared/data/stereo/middlebury/motorcycle --out out/moto\n"
                     "  visnav stereo left_01.png right_01.png --calib calib_reference --method sgbm --out out/pi")
    parser.usage = "visnav stereo (LEFT RIGHT | SCENE_DIR) --out DIR [options]"
    parser.add_argument("inputs", nargs="+", metavar="PATH",
                        help="the left and right images, or one Middlebury scene folder holding scene.json")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output folder: disparity.npy, cloud.ply, rectification.yaml")
    parser.add_argument("--calib", metavar="FILE", help="calibration: OpenCV YAML/XML, StereoPi calib_reference "
                        "folder, KITTI calib.txt, Middlebury scene.json (default: found beside the images)")
    parser.add_argument("--method", choices=METHODS, default="propagation", help="matching method (default: %(default)s)")
    parser.add_argument("--max-disparity", type=_integer, metavar="N",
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
    parser.add_argument("--repeats", type=_count, default=3, metavar="N",
                        help="timed runs per method after one warm-up; the median counts (default: %(default)s)")
    parser.add_argument("--config", metavar="FILE", help="stereo settings TOML (default: configs/stereo.toml)")
    parser.set_defaults(run=bench_command)


PARSERS = {"stereo": add_stereo, "stereo-bench": add_bench}
