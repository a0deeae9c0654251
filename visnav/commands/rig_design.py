"""`visnav rig-design`: height, baseline, depth resolution and speed limits from the ground sample distance wanted."""
from __future__ import annotations

import argparse

from stereo_rig.core.config import count, fraction, non_negative, positive
from stereo_rig.core.jsonio import write_json
from stereo_rig.rig_design import WATER_REFRACTIVE_INDEX, Camera, design_rig


def rig_design_command(args: argparse.Namespace) -> int:
    """Print the design and write it as JSON when asked."""
    camera = Camera(args.resolution_px, args.focal_mm, args.sensor_width_mm)
    n = WATER_REFRACTIVE_INDEX if args.flat_port_water else 1.0
    design = design_rig(args.gsd_mm, camera, args.overlap, args.speed_m_s, args.exposure_s, args.fps, n).to_dict()
    for key, value in design.items():
        print(f"{key:34s} {value:.6g}")
    if args.json:
        write_json(design, args.json)
    return 0


def add_rig_design(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav rig-design`."""
    parser.epilog = ("example:\n  visnav rig-design --gsd-mm 1.5 --resolution-px 1280 --focal-mm 3.6 --sensor-width-mm 3.68 "
                     "--speed-m-s 0.5 --exposure-s 0.002 --fps 2 --json out/rig.json")
    parser.add_argument("--gsd-mm", type=positive.arg_type(float), required=True, help="ground sample distance wanted, mm per pixel")
    parser.add_argument("--resolution-px", type=count.arg_type(int), required=True, help="image width in pixels")
    parser.add_argument("--focal-mm", type=positive.arg_type(float), required=True, help="lens focal length, mm")
    parser.add_argument("--sensor-width-mm", type=positive.arg_type(float), required=True, help="sensor width, mm")
    parser.add_argument("--overlap", type=fraction.arg_type(float), default=0.6,
                        help="share of the footprint seen by both cameras (default: %(default)s)")
    parser.add_argument("--speed-m-s", type=non_negative.arg_type(float), help="vehicle speed over the target, m/s")
    parser.add_argument("--exposure-s", type=positive.arg_type(float), help="exposure time, s (blur limit)")
    parser.add_argument("--fps", type=positive.arg_type(float), help="pair rate, pairs per second (overlap between pairs)")
    parser.add_argument("--flat-port-water", action="store_true",
                        help=f"design for a flat port in sea water (focal length x {WATER_REFRACTIVE_INDEX})")
    parser.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    parser.set_defaults(run=rig_design_command)


PARSERS = {"rig-design": add_rig_design}
