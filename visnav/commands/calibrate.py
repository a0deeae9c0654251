"""`visnav calibrate`: stereo calibration from checkerboard (or ChArUco) image pairs, with a report;
`visnav calib-convert`: another tool's calibration (Kalibr, ROS, OpenCV's two files) as our calibration.yaml."""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

from stereo_rig.calibrate import Board, calibrate_stereo, pair_files, parse_board
from stereo_rig.calibration import CalibrationError, load_calibration, write_calibration_yaml
from stereo_rig.core.config import positive
from stereo_rig.core.jsonio import write_json

log = logging.getLogger(__name__)


def calibrate_command(args: argparse.Namespace) -> int:
    """Calibrate, write the calibration file and the report, print the summary and warnings."""
    cols, rows = parse_board(args.board)
    board = Board(cols, rows, args.square, charuco=args.charuco_marker is not None,
                  marker=args.charuco_marker or 0.0, dictionary=args.dictionary)
    calib, report = calibrate_stereo(pair_files(args.left, args.right), board, args.medium)
    for warning in report.warnings:
        log.warning(warning)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_calibration_yaml(calib, args.out)
    summary = report.to_dict()
    print(f"model {report.model}: RMS reprojection {report.rms_px:.3f} px, epipolar RMS after rectification "
          f"{report.epipolar_rms_px:.3f} px, square spread {report.square_spread:.4f}, triangulated square "
          f"{report.square_size:.4g} (board {report.board_square:g}), baseline "
          f"{report.baseline:.4g}; views {summary['counts']}")
    if args.json:
        write_json(summary, args.json)
    return 0


def add_calibrate(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav calibrate`."""
    parser.epilog = ("example:\n  visnav calibrate --left 'pairs/left_*.png' --right 'pairs/right_*.png' --board 9x6 "
                     "--square 0.025 --out dive/calibration.yaml --json out/calib_report.json")
    parser.add_argument("--left", required=True, metavar="GLOB", help="left images (quote the pattern)")
    parser.add_argument("--right", required=True, metavar="GLOB", help="right images, paired in sorted order")
    parser.add_argument("--board", required=True, metavar="COLSxROWS",
                        help="checkerboard inner corners (ChArUco: squares), columns x rows, e.g. 9x6")
    parser.add_argument("--square", type=positive.arg_type(float), required=True,
                        help="square side in the unit the calibration should use (e.g. metres)")
    parser.add_argument("--charuco-marker", type=positive.arg_type(float), metavar="SIZE",
                        help="a ChArUco board with markers of this side (same unit as --square)")
    parser.add_argument("--dictionary", default="DICT_4X4_50", help="ChArUco's ArUco dictionary (default: %(default)s)")
    parser.add_argument("--medium", choices=("water", "air"), default="water",
                        help="where the images were taken; recorded so in-air calibrations are flagged "
                             "on dives (default: %(default)s)")
    parser.add_argument("--out", required=True, metavar="CALIB.yaml", help="the calibration file to write")
    parser.add_argument("--json", metavar="REPORT.json", help="write the report: per-view errors, rejected views")
    parser.set_defaults(run=calibrate_command)


def image_size_arg(text: str) -> tuple[int, int]:
    """argparse type of WIDTHxHEIGHT in px."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not WIDTHxHEIGHT in pixels, e.g. 1280x720") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: width and height must be positive")
    return w, h


def convert_command(args: argparse.Namespace) -> int:
    """Read the calibration in any format load_calibration knows and write it in the project layout."""
    if len(args.source) > 2:
        raise CalibrationError(f"{' '.join(args.source)}: give one calibration, or two ROS camera_info files")
    calib = load_calibration(args.source[0] if len(args.source) == 1 else args.source, args.image_size)
    if args.medium:
        calib.medium = args.medium
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_calibration_yaml(calib, args.out)
    w, h = calib.image_size
    print(f"{calib.source}: {w}x{h} px, fx {calib.K1[0, 0]:.1f} px, baseline {calib.baseline:.4g} "
          f"(T {calib.T.round(4).tolist()}), written to {args.out}")
    return 0


def add_convert(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav calib-convert`."""
    parser.epilog = ("example:\n"
                     "  visnav calib-convert camchain-stereo.yaml --medium water --out dive/calibration.yaml\n"
                     "  visnav calib-convert ros_calib/left.yaml ros_calib/right.yaml --out dive/calibration.yaml\n"
                     "  visnav calib-convert stereo_calib_out/ --image-size 1280x720 --out dive/calibration.yaml")
    parser.add_argument("source", nargs="+", metavar="SOURCE",
                        help="a calibration file or folder (Kalibr camchain, ROS camera_info left.yaml or right.yaml "
                             "or their folder, OpenCV's intrinsics.yml/extrinsics.yml or their folder, any format "
                             "--calib takes), or the left and right ROS camera_info files")
    parser.add_argument("--out", required=True, metavar="CALIB.yaml", help="the calibration file to write")
    parser.add_argument("--image-size", type=image_size_arg, metavar="WxH",
                        help="image size in px, for formats that do not record it (OpenCV's two files, StereoPi)")
    parser.add_argument("--medium", choices=("water", "air"),
                        help="record where the calibration was made (other tools' files do not say)")
    parser.set_defaults(run=convert_command)


PARSERS = {"calibrate": add_calibrate, "calib-convert": add_convert}
