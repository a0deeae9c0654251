"""The `visnav` command line: sub-commands with --help and an example each.

Only the module of the command being run is imported, so a light command (on the vehicle) does not
pay for the heavy libraries of others. Known errors -- the project's VisnavError (stereo_rig/core/errors.py)
and OSError -- are one line on stderr and exit code 1.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import warnings

from stereo_rig.core.errors import VisnavError

# name: (module holding its parser in PARSERS, one-line summary)
COMMANDS = {
    "stereo": ("visnav.commands.stereo", "dense stereo of a pair: disparity map and metric, coloured point cloud"),
    "stereo-bench": ("visnav.commands.stereo", "stereo methods against Middlebury ground truth, as JSON"),
    "demo": ("visnav.commands.demo", "simulate a short dive and run every pipeline stage on it"),
    "sim": ("visnav.commands.sim", "simulate a dive with ground truth into a dive folder"),
    "odometry": ("visnav.commands.odometry", "stereo or planar visual odometry: poses and velocities"),
    "traj": ("visnav.commands.traj", "compare a trajectory with a reference: ATE, RPE, end-point drift"),
    "nav": ("visnav.commands.nav", "INS aided by GPS, DVL, vision and depth: the dive's trajectory"),
    "sonar": ("visnav.commands.sonar", "Ping360 logs: export to CSV, live acquisition, sonar mapping"),
    "map": ("visnav.commands.map", "one fused, refined 3D model of a dive: mesh, cloud, trajectory"),
    "capture": ("visnav.commands.capture", "synchronised stereo capture into a dive folder"),
    "sync": ("visnav.commands.sync", "measure the time offset between the two cameras of a rig"),
    "rig-design": ("visnav.commands.rig_design", "rig geometry from the ground sample distance wanted"),
    "calibrate": ("visnav.commands.calibrate", "stereo calibration from checkerboard image pairs"),
}


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors exit with code 1, like every other known error."""

    def error(self, message):
        self.print_usage(sys.stderr)
        self.exit(1, f"{self.prog}: error: {message}\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser, with the full sub-parser of `command` only (the others are listed, not loaded)."""
    parser = _Parser(prog="visnav", description="Underwater stereo vision and navigation.",
                     epilog="example:\n  visnav stereo left.png right.png --calib calibration.yaml --out out/pair\n"
                            "run `visnav COMMAND --help` for a command's options",
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, summary) in COMMANDS.items():
        p = sub.add_parser(name, help=summary, description=summary[0].upper() + summary[1:] + ".",
                           formatter_class=argparse.RawDescriptionHelpFormatter, add_help=name == command)
        if name == command:
            importlib.import_module(module).PARSERS[name](p)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the `visnav` command line on `argv` (default sys.argv[1:]); returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    # numba falls back to its OpenMP/workqueue threads when the system's TBB is too old: not the user's concern
    warnings.filterwarnings("ignore", message="The TBB threading layer requires")
    command = next((a for a in argv if not a.startswith("-")), None)
    args = build_parser(command if command in COMMANDS else None).parse_args(argv)
    try:
        return args.run(args)
    except (VisnavError, OSError) as exc:
        print(f"visnav {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"visnav {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
