"""`visnav calibrate`: stereo calibration from checkerboard (or ChArUco) image pairs, with a report."""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

from stereo_rig.calibrate import Board, calibrate_stereo, pair_files, parse_board
from stereo_rig.calibration import write_calibration_yaml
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
    parser.add_argument("--square", type=float, required=True,
                        help="square side in the unit the calibration should use (e.g. metres)")
    parser.add_argument("--charuco-marker", type=float, metavar="SIZE",
                        help="a ChArUco board with markers of this side (same unit as --square)")
    parser.add_argument("--dictionary", default="DICT_4X4_50", help="ChArUco's ArUco dictionary (default: %(default)s)")
    parser.add_argument("--medium", choices=("water", "air"), default="water",
                        help="where the images were taken; recorded so in-air calibrations are flagged "
                             "on dives (default: %(default)s)")
    parser.add_argument("--out", required=True, metavar="CALIB.yaml", help="the calibration file to write")
    parser.add_argument("--json", metavar="REPORT.json", help="write the report: per-view errors, rejected views")
    parser.set_defaults(run=calibrate_command)


PARSERS = {"calibrate": add_calibrate}
