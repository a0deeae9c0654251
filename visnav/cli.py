"""The `visnav` command line: sub-commands with --help and an example each.

Only the module of the command being run is imported, so a light command (on the vehicle) does not
pay for the heavy libraries of others. Known errors -- the project's VisnavError (stereo_rig/core/errors.py)
and OSError -- are one line on stderr and exit code 1. Every command takes -v (debug) and -q (warnings
only), before or after its name; summaries and progress are log records on stderr, results on stdout or
in files.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import platform
import sys
import warnings

from stereo_rig.core.errors import VisnavError
from stereo_rig.core.log import configure_logging

DISTRIBUTION = "underwater-visnav"
log = logging.getLogger(__name__)

# name: (module holding its parser in PARSERS, one-line summary)
COMMANDS = {
    "stereo": ("visnav.commands.stereo", "dense stereo of a pair: disparity map and metric, coloured point cloud"),
    "stereo-bench": ("visnav.commands.stereo", "stereo methods against Middlebury ground truth, as JSON"),
    "process": ("visnav.commands.process", "every stage a dive allows, in one chain: outputs, manifest, report"),
    "demo": ("visnav.commands.demo", "simulate a short dive and process it (visnav process)"),
    "sim": ("visnav.commands.sim", "simulate a dive with ground truth into a dive folder"),
    "odometry": ("visnav.commands.odometry", "stereo or planar visual odometry: poses and velocities"),
    "traj": ("visnav.commands.traj", "compare a trajectory with a reference: ATE, RPE, end-point drift"),
    "import": ("visnav.commands.importer", "ArduPilot and other logs into a dive folder (IMU, depth, DVL, GPS)"),
    "nav": ("visnav.commands.nav", "INS aided by GPS, DVL, vision and depth: the dive's trajectory"),
    "sonar": ("visnav.commands.sonar", "Ping360 logs: export to CSV, live acquisition, sonar mapping"),
    "map": ("visnav.commands.map", "one fused, refined 3D model of a dive: mesh, cloud, trajectory"),
    "capture": ("visnav.commands.capture", "synchronised stereo capture into a dive folder"),
    "sync": ("visnav.commands.sync", "measure the time offset between the two cameras of a rig"),
    "rig-design": ("visnav.commands.rig_design", "rig geometry from the ground sample distance wanted"),
    "calibrate": ("visnav.commands.calibrate", "stereo calibration from checkerboard image pairs"),
    "calib-convert": ("visnav.commands.calibrate", "another tool's stereo calibration (Kalibr, ROS, OpenCV) as "
                      "calibration.yaml"),
}


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors exit with code 1, like every other known error."""

    def error(self, message):
        self.print_usage(sys.stderr)
        self.exit(1, f"{self.prog}: error: {message}\n")


def version_text() -> str:
    """The installed version of the project and of Python, numpy and OpenCV."""
    from importlib.metadata import PackageNotFoundError, version

    import cv2
    import numpy
    try:
        own = version(DISTRIBUTION)
    except PackageNotFoundError:
        own = "not installed"
    return (f"visnav ({DISTRIBUTION}) {own}\npython {platform.python_version()}, numpy {numpy.__version__}, "
            f"opencv {cv2.__version__}")


class _Version(argparse.Action):
    """`--version`: print `version_text` and exit (numpy and OpenCV imported only then)."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        print(version_text())
        parser.exit()


def _add_verbosity(parser: argparse.ArgumentParser, default) -> None:
    """-v (count) and -q; a sub-command's defaults are SUPPRESS so that they keep the values given before it."""
    parser.add_argument("-v", "--verbose", action="count", default=0 if default is None else default,
                        help="more detail on stderr: debug records")
    parser.add_argument("-q", "--quiet", action="store_true", default=False if default is None else default,
                        help="only warnings and errors on stderr")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser, with the full sub-parser of `command` only (the others are listed, not loaded)."""
    parser = _Parser(prog="visnav", description="Underwater stereo vision and navigation.",
                     epilog="example:\n  visnav stereo left.png right.png --calib calibration.yaml --out out/pair\n"
                            "run `visnav COMMAND --help` for a command's options",
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action=_Version, help="the versions of visnav, Python, numpy and OpenCV")
    _add_verbosity(parser, None)
    common = argparse.ArgumentParser(add_help=False)
    _add_verbosity(common, argparse.SUPPRESS)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, summary) in COMMANDS.items():
        p = sub.add_parser(name, help=summary, description=summary[0].upper() + summary[1:] + ".", parents=[common],
                           formatter_class=argparse.RawDescriptionHelpFormatter, add_help=name == command)
        if name == command:
            importlib.import_module(module).PARSERS[name](p)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the `visnav` command line on `argv` (default sys.argv[1:]); returns the exit code (130 after Ctrl-C,
    whenever it comes: while the command's modules load too)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    try:
        return _run(argv, command)
    except KeyboardInterrupt:
        print(f"visnav {command}: interrupted" if command in COMMANDS else "visnav: interrupted", file=sys.stderr)
        return 130


def _run(argv: list[str], command: str | None) -> int:
    # numba falls back to its OpenMP/workqueue threads when the system's TBB is too old: not the user's concern
    warnings.filterwarnings("ignore", message="The TBB threading layer requires")
    args = build_parser(command if command in COMMANDS else None).parse_args(argv)
    configure_logging(-1 if args.quiet else args.verbose)
    log.debug("arguments: %s", {k: v for k, v in vars(args).items() if k not in ("run", "parser")})
    try:
        return args.run(args)
    except (VisnavError, OSError) as exc:
        print(f"visnav {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
