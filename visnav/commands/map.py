"""`visnav map DIVE_DIR --out DIR`: one fused, refined 3D model of a dive (mesh, cloud, trajectory, map.json).

The chain of `visnav process` up to the map: without --trajectory the odometry and nav stages make the dive's
trajectory, and with a sonar log the sonar stage its sonar layer, each into DIR/STAGE (cached there, so a
rerun does not repeat them); then the map stage writes into DIR."""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
from pathlib import Path

from recon.dense import METHODS
from recon.tsdf import VOXEL_M
from stereo_rig.core.config import count
from stereo_rig.core.files import FolderLock
from visnav.mapping.config import load_map_config
from visnav.mapping.run import REFINERS

DEVICES = ("cpu", "cuda")
log = logging.getLogger(__name__)


def map_command(args) -> int:
    """`visnav map`: see the sub-command's help."""
    from stereo_rig.dive.info import Dive
    from visnav.mapping.run import check_dive
    from visnav.pipeline.run import Bars, run_chain
    from visnav.pipeline.settings import MapSettings, ProcessSettings
    from visnav.pipeline.stages import DiveRun, StageConfigs, fused_map

    config = load_map_config(args.config)
    if args.voxel_m is not None:
        config = dataclasses.replace(config, fusion=dataclasses.replace(config.fusion, voxel_m=args.voxel_m))
    dive, out = Dive(args.dive), Path(args.out)
    check_dive(dive)
    given = {("nav", "trajectory.tum"): Path(args.trajectory)} if args.trajectory else {}
    run = DiveRun(dive, out, ProcessSettings(map=MapSettings(args.method, args.refine, args.device)),
                  dataclasses.replace(StageConfigs.defaults(), map=config), Bars(not args.quiet), args.workers,
                  args.scheduler, given=given)
    with FolderLock(out):                             # a second `visnav map` into this folder is refused
        run_chain(run, ("sonar",) if given else ("odometry", "nav", "sonar"))
        fused_map(run, out)
    doc = json.loads((out / "map.json").read_text())
    spans = ", ".join(f"{a - doc['frames'][0]['t_s']:.1f}-{b - doc['frames'][0]['t_s']:.1f} s"
                      for a, b in doc["low_visibility"]) or "none"
    log.info(f"{doc['pairs_fused']} of {doc['pairs']} pairs fused ({doc['pairs_skipped']} skipped), "
             f"{doc['vertices']} vertices, {doc['points']} points at {1000 * doc['voxel_m']:g} mm voxels; "
             f"low visibility {spans}; poses from {doc['trajectory_source']}; {doc['seconds']:.1f} s -> {args.out}")
    return 0


def add_map(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav map`."""
    parser.epilog = ("example:\n  visnav map out/demo/dive --out out/demo/map\n"
                     "  visnav map DIVE --trajectory DIVE/truth/trajectory.tum --voxel-m 0.02 --refine none --out out/map\n"
                     "  visnav map DIVE --out out/map --scheduler tcp://10.0.0.5:8786")
    parser.usage = ("visnav map DIVE_DIR --out DIR [--trajectory TRAJ.tum] [--voxel-m 0.01] "
                    "[--method propagation|sgbm] [--refine icp|colmap|none] [--device cpu|cuda] [--workers N] "
                    "[--scheduler ADDRESS]")
    parser.add_argument("dive", metavar="DIVE_DIR", help="a dive folder with stereo pairs and calibration.yaml")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output folder: mesh.ply, cloud.ply, cloud.laz (UTM), trajectory.tum (.geojson, .gpx with "
                             "the dive's origin), layers.tif, layers.png, map.json")
    parser.add_argument("--trajectory", metavar="TRAJ.tum", help="body poses in the dive's local NED (TUM), e.g. "
                        "from `visnav nav` (default: the dive's aided INS, else visual odometry alone, made here "
                        "into DIR/odometry and DIR/nav)")
    parser.add_argument("--voxel-m", type=VOXEL_M.arg_type(float), metavar="M", help="voxel size in metres (default: configs/map.toml, 0.01)")
    parser.add_argument("--method", choices=[m for m in METHODS if m != "quasidense"], default="propagation",
                        help="dense stereo method (default: %(default)s)")
    parser.add_argument("--refine", choices=REFINERS, default="icp",
                        help="pose refinement: registration against the model in a pose graph (icp), offline "
                             "bundle adjustment (colmap) or none (default: %(default)s)")
    parser.add_argument("--device", choices=DEVICES, default="cpu", help="where dense matching runs (default: %(default)s)")
    parser.add_argument("--workers", type=count.arg_type(int), default=2, metavar="N",
                        help="worker processes on this machine for the pairs and the tiles (default: %(default)s)")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="run the pairs and the tiles on the Dask cluster "
                        "whose scheduler is at ADDRESS (e.g. tcp://10.0.0.5:8786) instead of local processes")
    parser.add_argument("--config", metavar="FILE", help="map settings TOML (default: configs/map.toml)")
    parser.set_defaults(run=map_command)


PARSERS = {"map": add_map}
