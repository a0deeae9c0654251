"""`visnav import KIND LOG --out DIVE`: a log users already have into a dive folder (docs/importers.md)."""
from __future__ import annotations

import argparse
import datetime
import importlib
import logging

from stereo_rig.core.config import ConfigError, positive
from stereo_rig.core.jsonio import json_text
from stereo_rig.dive.info import WATER_DENSITY_KG_M3
from visnav.importers import PAIR_TOLERANCE_S

log = logging.getLogger(__name__)

# kind: (module, reader function, what it reads, the options it takes as keywords)
KINDS = {
    "dataflash": ("visnav.importers.dataflash", "read_dataflash", "ArduPilot DataFlash log (.BIN)", ()),
    "tlog": ("visnav.importers.tlog", "read_tlog", "MAVLink telemetry log (.tlog)", ()),
    "rosbag": ("visnav.importers.rosbag", "read_rosbag", "ROS 1 .bag or ROS 2 bag folder (.db3, .mcap)",
               ("left_topic", "right_topic", "topics", "pair_tolerance_s")),
    "nmea": ("visnav.importers.nmea", "read_nmea", "a GPS receiver's plain NMEA 0183 log", ("date",)),
}
OPTIONS = {"left_topic": None, "right_topic": None, "topics": None, "pair_tolerance_s": PAIR_TOLERANCE_S, "date": None}


def _options(args) -> dict:
    """The kind's options as keywords; ConfigError naming an option given to a kind that has none such."""
    _, _, _, takes = KINDS[args.kind]
    for name, default in OPTIONS.items():
        if name not in takes and getattr(args, name) != default:
            owner = next(k for k, v in KINDS.items() if name in v[3])
            flag = "--topic" if name == "topics" else "--" + name.replace("_", "-")
            raise ConfigError(f"{flag}: an option of `visnav import {owner}`, not of {args.kind}")
    return {name: getattr(args, name) for name in takes}


def _topic(text: str) -> tuple[str, str]:
    stream, equals, topic = text.partition("=")
    if not equals or not stream or not topic:
        raise argparse.ArgumentTypeError(f"{text!r} is not STREAM=TOPIC")
    return stream, topic


def _date(text: str) -> datetime.date:
    try:
        return datetime.date.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a date YYYY-MM-DD") from None


def import_command(args) -> int:
    from visnav.importers.dive_writer import LogImportError, write_dive

    module, function, _, _ = KINDS[args.kind]
    try:
        reader = getattr(importlib.import_module(module), function)
        streams = reader(args.log, args.water_density, **_options(args))
    except ModuleNotFoundError as exc:         # a light install (`vehicle`) without the importers' libraries
        raise LogImportError(f"visnav import {args.kind} needs {exc.name}: pip install "
                             "'underwater-visnav[logs]'") from None
    manifest = write_dive(args.out, streams)
    counts = ", ".join(f"{n} {name}" for name, n in manifest["samples"].items() if n)
    log.info(f"{args.out}: {counts} (times: {manifest['start_time_source']})")
    for note in manifest["notes"]:
        log.info(note)
    print(json_text(manifest), end="")
    return 0


def add_import(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav import`."""
    parser.epilog = ("example:\n  visnav import dataflash ../shared/data/ardusub/pier59_dvl_dive/00000029_filtered.BIN "
                     "--out out/pier59\n  visnav nav out/pier59 --out out/pier59.tum\n"
                     "  visnav import rosbag ../shared/data/dvl/a50_rosbag/dvl.bag --out out/a50\n"
                     "  visnav import nmea receiver.nmea --out out/boat   (docs/importers.md)")
    parser.add_argument("kind", choices=tuple(KINDS), metavar="KIND",
                        help="; ".join(f"{k}: {v[2]}" for k, v in KINDS.items()))
    parser.add_argument("log", metavar="LOG", help="the log file (a ROS 2 bag: its folder)")
    parser.add_argument("--out", required=True, metavar="DIVE_DIR", help="the dive folder to write (new or empty)")
    parser.add_argument("--water-density", type=WATER_DENSITY_KG_M3.arg_type(float), default=1025.0,
                        metavar="KG_M3", help="water density for pressure to depth, when the log does not say "
                                              "(BARO_SPEC_GRAV); 1025 sea, 997 fresh (default: %(default)s)")
    ros = parser.add_argument_group("rosbag")
    ros.add_argument("--left-topic", metavar="TOPIC", help="left camera's Image or CompressedImage topic (default: "
                                                           "the image topics whose names differ by left/right)")
    ros.add_argument("--right-topic", metavar="TOPIC", help="right camera's image topic (with --left-topic)")
    ros.add_argument("--topic", dest="topics", type=_topic, action="append", metavar="STREAM=TOPIC",
                     help="the topic of a stream (imu, depth, gps, mag, dvl) where the choice by message type is "
                          "not the one wanted, e.g. --topic depth=/bar30/pressure; repeatable")
    ros.add_argument("--pair-tolerance-s", type=positive.arg_type(float), default=OPTIONS["pair_tolerance_s"],
                     metavar="S", help="largest stamp offset of a left and right image in a pair (default: "
                                       "%(default)s)")
    nmea = parser.add_argument_group("nmea")
    nmea.add_argument("--date", type=_date, metavar="YYYY-MM-DD",
                      help="UTC date of the log's first sentence, for a log without RMC or ZDA sentences")
    parser.set_defaults(run=import_command)


PARSERS = {"import": add_import}
