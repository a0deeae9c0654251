"""`visnav capture`: synchronised stereo capture into a dive folder (stereo_rig/capture.py)."""
from __future__ import annotations

import argparse
from pathlib import Path

from stereo_rig.cameras import OpenCVCamera, VideoFileCamera
from stereo_rig.capture import CaptureConfig, StereoCapture
from stereo_rig.core.config import ConfigError, count, load_section, positive, read_toml
from stereo_rig.core.config_files import configs_dir
from stereo_rig.core.jsonio import write_json
from stereo_rig.trigger import SerialTrigger, SoftwareTrigger

DEFAULT_CONFIG = configs_dir() / "capture.toml"


def load_capture_config(path: str | None) -> CaptureConfig:
    """The [capture] section of `path` (default configs/capture.toml)."""
    path = Path(path or DEFAULT_CONFIG)
    doc = read_toml(path)
    unknown = sorted(set(doc) - {"capture"})
    if unknown:
        raise ConfigError(f"{path}: unknown section [{unknown[0]}] (known: capture)")
    return load_section(CaptureConfig, doc.get("capture"), f"{path}: [capture]")


def _device(text: str) -> int | str:
    return int(text) if text.isdigit() else text


def make_cameras(args):
    """The two cameras the arguments name: the simulator's, video files or V4L2 devices."""
    if args.sim:
        from stereo_rig.calibration import write_calibration_yaml
        from visnav.sim.rig_cameras import simulated_rig
        from visnav.sim.scenario import load_scenario

        left, right, calib = simulated_rig(load_scenario(args.sim))
        Path(args.out).mkdir(parents=True, exist_ok=True)
        write_calibration_yaml(calib, Path(args.out) / "calibration.yaml")
        return left, right
    if args.left_video or args.right_video:
        if not (args.left_video and args.right_video):
            raise ConfigError("--left-video and --right-video go together")
        return VideoFileCamera(args.left_video, "left"), VideoFileCamera(args.right_video, "right")
    return OpenCVCamera(_device(args.left), "left camera"), OpenCVCamera(_device(args.right), "right camera")


def capture_command(args) -> int:
    """`visnav capture`: see the sub-command's help."""
    config = load_capture_config(args.config)
    if args.rate:
        config = load_section(CaptureConfig, {**config.__dict__, "rate_hz": args.rate}, "--rate")
    left, right = make_cameras(args)
    trigger = SerialTrigger(args.trigger) if args.trigger else SoftwareTrigger()
    print(f"capturing into {args.out}/stereo ({trigger.name} trigger, {config.rate_hz:g} Hz); Ctrl-C stops")
    capture = StereoCapture(left, right, trigger, args.out, config)
    try:
        stats = capture.run(args.count, args.duration)
    except KeyboardInterrupt:                         # Ctrl-C (SIGINT): the way to end an open-ended capture
        stats = capture.stats
        print("stopped by Ctrl-C")
    report = stats.as_dict()
    print(f"{stats.pairs} pairs, {stats.unsynced} unsynchronised, {stats.size_mismatch} of mismatched sizes, "
          f"lost left {stats.lost['left']} "
          f"right {stats.lost['right']}; T_acq = {1e3 / stats.max_frame_rate_hz if stats.max_frame_rate_hz else 0:.1f} ms "
          f"-> at most {stats.max_frame_rate_hz:.1f} pairs/s")
    if args.json:
        write_json(report, args.json)
    return 0


def add_capture(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav capture`."""
    parser.epilog = ("example:\n  visnav capture --out dives/harbour-03 --left 0 --right 2 --trigger /dev/ttyUSB0 --rate 5\n"
                     "  visnav capture --out dives/test --left-video left.mp4 --right-video right.mp4 --count 100\n"
                     "  visnav capture --out dives/dry-run --sim configs/scenarios/demo.toml --count 10")
    parser.add_argument("--out", required=True, metavar="DIVE_DIR", help="dive folder; pairs go to DIVE_DIR/stereo")
    parser.add_argument("--left", default="0", help="left camera: V4L2 index or device path (default: %(default)s)")
    parser.add_argument("--right", default="1", help="right camera: V4L2 index or device path (default: %(default)s)")
    parser.add_argument("--left-video", metavar="FILE", help="read the left camera from a video file")
    parser.add_argument("--right-video", metavar="FILE", help="read the right camera from a video file")
    parser.add_argument("--sim", metavar="SCENARIO", help="the simulator's cameras for a scenario TOML "
                        "(writes its calibration.yaml too)")
    parser.add_argument("--trigger", metavar="PORT", help="trigger board serial port (default: software trigger)")
    parser.add_argument("--rate", type=positive.arg_type(float), metavar="HZ", help="pairs per second (overrides the config)")
    parser.add_argument("--count", type=count.arg_type(int), metavar="N", help="stop after N acquisitions")
    parser.add_argument("--duration", type=positive.arg_type(float), metavar="S", help="stop after S seconds")
    parser.add_argument("--config", metavar="FILE", help="capture settings TOML (default: configs/capture.toml)")
    parser.add_argument("--json", metavar="FILE", help="write the run's statistics as JSON")
    parser.set_defaults(run=capture_command)


PARSERS = {"capture": add_capture}
