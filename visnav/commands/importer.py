"""`visnav import KIND LOG --out DIVE`: a log users already have into a dive folder (docs/importers.md)."""
from __future__ import annotations

import argparse
import importlib
import logging

from stereo_rig.core.jsonio import json_text
from stereo_rig.dive.info import WATER_DENSITY_KG_M3

log = logging.getLogger(__name__)

# kind: (module, reader function, what it reads)
KINDS = {
    "dataflash": ("visnav.importers.dataflash", "read_dataflash", "ArduPilot DataFlash log (.BIN)"),
    "tlog": ("visnav.importers.tlog", "read_tlog", "MAVLink telemetry log (.tlog)"),
}


def import_command(args) -> int:
    from visnav.importers.dive_writer import write_dive

    module, function, _ = KINDS[args.kind]
    streams = getattr(importlib.import_module(module), function)(args.log, args.water_density)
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
                     "--out out/pier59\n  visnav nav out/pier59 --out out/pier59.tum")
    parser.add_argument("kind", choices=tuple(KINDS), metavar="KIND",
                        help="; ".join(f"{k}: {v[2]}" for k, v in KINDS.items()))
    parser.add_argument("log", metavar="LOG", help="the log file")
    parser.add_argument("--out", required=True, metavar="DIVE_DIR", help="the dive folder to write (new or empty)")
    parser.add_argument("--water-density", type=WATER_DENSITY_KG_M3.arg_type(float), default=1025.0,
                        metavar="KG_M3", help="water density for pressure to depth, when the log does not say "
                                              "(BARO_SPEC_GRAV); 1025 sea, 997 fresh (default: %(default)s)")
    parser.set_defaults(run=import_command)


PARSERS = {"import": add_import}
