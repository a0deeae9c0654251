"""`visnav demo`: the stereo pipeline on scikit-image's bundled Middlebury Motorcycle pair, scored against its ground truth."""
from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np

from recon.dense import METHODS, load_stereo_config
from recon.evaluate import MOTORCYCLE, depth_error_mm, read_ground_truth, read_scene, scene_max_disparity, score
from recon.images import read_pair
from stereo_rig.calibration import load_calibration
from visnav.commands.stereo import run_stereo


def write_motorcycle_scene(folder: Path) -> Path:
    """Write scikit-image's Motorcycle pair, its ground truth and calibration as a Middlebury scene folder."""
    from skimage.data import stereo_motorcycle

    left, right, gt = stereo_motorcycle()
    folder.mkdir(parents=True, exist_ok=True)
    for name, rgb in (("left.png", left), ("right.png", right)):
        cv2.imwrite(str(folder / name), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    np.savez_compressed(folder / "disp_left.npz", gt.astype(np.float32))
    scene = {"scene": "motorcycle", "left": "left.png", "right": "right.png", "disparity": "disp_left.npz",
             "disparity_scale": 1, "unknown_value": "nan", "calibration": dataclasses.asdict(MOTORCYCLE),
             "source": "Middlebury 2014 Motorcycle, quarter size, as bundled with scikit-image"}
    (folder / "scene.json").write_text(json.dumps(scene, indent=1))
    return folder


def demo_command(args) -> int:
    """`visnav demo`: see the sub-command's help."""
    out = Path(args.out)
    scene = read_scene(write_motorcycle_scene(out / "input"))
    pair, gt = read_pair(scene.path("left"), scene.path("right")), read_ground_truth(scene)
    calib = load_calibration(scene.folder / "scene.json")
    result = run_stereo(pair, calib, args.method, scene_max_disparity(gt), load_stereo_config(args.config), out)
    scores = score(result.disparity, gt)
    points_mm = result.cloud.points * (MOTORCYCLE.baseline_mm / result.calib.baseline)
    print(f"motorcycle, {args.method}: density {scores.density:.3f}, bad-2 {scores.bad2:.3f}, "
          f"median depth error {depth_error_mm(points_mm, gt, MOTORCYCLE):.1f} mm over {len(points_mm)} points, "
          f"{result.seconds:.2f} s -> {out}/disparity.npy, {out}/cloud.ply")
    return 0


def add_demo(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav demo`."""
    parser.epilog = "example:\n  visnav demo --out out/demo"
    parser.add_argument("--out", default="out/demo", metavar="DIR",
                        help="output folder: input/ (the scene), disparity.npy, cloud.ply (default: %(default)s)")
    parser.add_argument("--method", choices=METHODS, default="propagation", help="matching method (default: %(default)s)")
    parser.add_argument("--config", metavar="FILE", help="stereo settings TOML (default: configs/stereo.toml)")
    parser.set_defaults(run=demo_command)


PARSERS = {"demo": add_demo}
