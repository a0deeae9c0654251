"""`visnav sonar export` (Ping Viewer log to CSV), `visnav sonar live` (acquire from a Ping360) and
`visnav sonar map` (synthetic scan formation mapping of a dive, in visnav.sonar.map_dive)."""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

from stereo_rig.core.config import Range, count, finite, positive
from stereo_rig.core.files import WriteError, atomic_path
from stereo_rig.dive.info import SOUND_SPEED_M_S as SOUND_SPEED_RANGE
from visnav.sonar.device import SOUND_SPEED_M_S
from visnav.sonar.protocol import ParseIssue, count_kinds
from visnav.sonar.scan_csv import CSV_COLUMNS, csv_header, csv_row

ISSUES_SHOWN = 20
log = logging.getLogger(__name__)


def skip_report(issues: list[ParseIssue], shown: int = ISSUES_SHOWN) -> list[str]:
    """Lines saying what was skipped, why and where (the first `shown` issues by byte offset)."""
    if not issues:
        return ["skipped 0"]
    why = ", ".join(f"{n} {kind}" for kind, n in sorted(count_kinds(issues).items()))
    lines = [f"skipped {len(issues)} ({sum(i.size for i in issues)} bytes): {why}"]
    lines += [f"  {issue}" for issue in issues[:shown]]
    if len(issues) > shown:
        lines.append(f"  ... and {len(issues) - shown} more")
    return lines


def run_export(args: argparse.Namespace) -> int:
    from visnav.sonar.viewer_log import ScanLineReader, ViewerLogError
    reader = ScanLineReader(args.log)
    to_stdout = str(args.csv) == "-"
    report = sys.stderr if to_stdout else sys.stdout
    latest = {}                                  # angle -> latest scan line there, for the fan image
    try:
        if to_stdout:
            _export_rows(reader, sys.stdout, args, latest)
        else:
            with atomic_path(args.csv) as temp, open(temp, "w", newline="") as out:     # complete or absent
                _export_rows(reader, out, args, latest)
    except ViewerLogError:
        _export_summary(reader, args, report)
        raise
    _export_summary(reader, args, report)
    if args.png:
        write_fan_png(args.png, list(latest.values()), args.sound_speed)
        print(f"fan image written to {args.png}", file=report)
    return 0


def _export_summary(reader, args: argparse.Namespace, report) -> None:
    other = sum(reader.other.values())
    print(f"read {reader.log.records_read} messages from {args.log}: {reader.lines_read} scan lines exported to "
          f"{args.csv}" + (f", {other} other messages ({', '.join(f'{n} {k}' for k, n in reader.other.items())})"
                           if other else ""), file=report)
    for text in skip_report(reader.issues):
        print(text, file=report)


def _export_rows(reader, out, args: argparse.Namespace, latest: dict) -> None:
    """The CSV rows of every scan line of `reader` to `out` (ViewerLogError when there is none); the latest
    line at each angle into `latest` for the fan image."""
    from visnav.sonar.viewer_log import ViewerLogError
    for line in reader:
        if reader.lines_read == 1:
            out.write(csv_header(line.data.number_of_samples) + "\n")
        out.write(csv_row(line.time_s + args.time_offset_s, line.data, args.sound_speed) + "\n")
        if args.png:
            latest[line.data.angle_grad] = line.data
    if reader.lines_read == 0:
        raise ViewerLogError(f"{args.log}: no Ping360 scan line could be read")


def write_fan_png(path: Path, lines, sound_speed_m_s: float) -> None:
    """The fan image of `lines` as a PNG, intensities stretched to their 99th percentile and colour-mapped
    (OpenCV imported here only)."""
    import cv2
    from visnav.sonar.fan import fan_image
    image, m_per_px = fan_image(lines, sound_speed_m_s=sound_speed_m_s)
    top = max(1.0, float(np.percentile(image[image > 0], 99))) if np.any(image) else 1.0
    coloured = cv2.applyColorMap(np.clip(image * (255 / top), 0, 255).astype(np.uint8), cv2.COLORMAP_INFERNO)
    cv2.putText(coloured, f"{m_per_px * 100:.2f} cm/px", (4, coloured.shape[0] - 6), cv2.FONT_HERSHEY_SIMPLEX,
                0.4, (255, 255, 255), 1, cv2.LINE_AA)
    with atomic_path(path) as temp:
        if not cv2.imwrite(str(temp), coloured):
            raise WriteError(f"{path}: could not write the PNG")


def add_export(parser: argparse.ArgumentParser) -> None:
    parser.description = ("Convert a Ping Viewer log (.bin) of Ping360 messages to CSV: one row per scan line, "
                          f"{','.join(CSV_COLUMNS)} then the samples (time: seconds since the log started, plus "
                          "--time-offset-s). Damaged records are skipped and reported with their byte offsets.")
    parser.add_argument("log", type=Path, help="Ping Viewer sensor log (.bin)")
    parser.add_argument("--csv", type=Path, required=True, help="CSV to write ('-' for standard output)")
    parser.add_argument("--sound-speed", type=SOUND_SPEED_RANGE.arg_type(float), default=SOUND_SPEED_M_S, help="m/s, for range_m (default 1500)")
    parser.add_argument("--time-offset-s", type=finite.arg_type(float), default=0.0,
                        help="added to the time column, e.g. the log's Unix start time (default 0)")
    parser.add_argument("--png", type=Path, help="also draw the fan image of the scan lines (latest per angle)")
    parser.epilog = "example:\n  visnav sonar export ping360.bin --csv ping360.csv --png fan.png"
    parser.set_defaults(run=run_export)


def run_live(args: argparse.Namespace) -> int:
    from visnav.devices.transports import open_link
    from visnav.sonar.device import SonarSettingsError
    from visnav.sonar.live import Ping360, ScanSettings, acquire, lines_per_turn
    from visnav.sonar.viewer_log import ViewerLogWriter
    if args.log is None and args.csv is None:
        raise SonarSettingsError("nothing to write: give --log and/or --csv")
    start, stop = args.sector
    settings = ScanSettings(range_m=args.range, number_of_samples=args.samples, start_grad=start, stop_grad=stop,
                            step_grad=args.step, gain_setting=args.gain, transmit_frequency_khz=args.frequency,
                            sound_speed_m_s=args.sound_speed)
    settings.check()
    lines = args.lines if args.lines is not None else (
        None if args.duration is not None else args.turns * lines_per_turn(settings))
    emulator = None
    device = args.device
    if device == "emulator":
        from visnav.devices.emulators import UdpEmulator
        from visnav.sonar.emulator import Ping360Emulator
        emulator = UdpEmulator().serve(Ping360Emulator().respond)
        host, port = emulator.address
        device = f"udp://{host}:{port}"
    link = open_link(device, args.baud)
    log = ViewerLogWriter(args.log) if args.log else None
    csv = open(args.csv, "w", newline="") if args.csv else None
    sonar = Ping360(link, timeout_s=args.timeout)
    try:
        stats = acquire(sonar, settings, lines=lines, duration_s=args.duration, log=log, csv=csv)
    finally:
        for thing in (log, csv, link, emulator):
            if thing is not None:
                thing.close()
    print(f"{stats.lines} scan lines from {args.device} in {stats.seconds:.1f} s "
          f"({stats.lines / max(stats.seconds, 1e-9):.1f} lines/s), range {settings.range_m} m, "
          f"sample period {settings.sample_period_ticks} ticks, transmit {settings.transmit_duration_us} us; "
          f"{sonar.timeouts} timeouts, {len(sonar.unexpected)} unexpected messages")
    for text in skip_report(sonar.issues):
        print(text)
    return 0


def add_live(parser: argparse.ArgumentParser) -> None:
    parser.description = ("Acquire scan lines from a Ping360: step the head with transducer commands and record "
                          "the device_data replies into a Ping Viewer log (--log, readable by Ping Viewer and "
                          "`visnav sonar export`) and/or a CSV (--csv, the export's columns; time since start).")
    parser.add_argument("device", help="serial port or pyserial URL (/dev/ttyUSB0, socket://host:port), "
                                       "udp://HOST:PORT (or udp:HOST:PORT), tcp://HOST:PORT, or 'emulator' "
                                       "(a built-in emulated Ping360)")
    parser.add_argument("--log", type=Path, help="Ping Viewer log (.bin) to write")
    parser.add_argument("--csv", type=Path, help="CSV to write")
    parser.add_argument("--baud", type=count.arg_type(int), default=115200, help="serial baud rate (default 115200)")
    parser.add_argument("--range", type=positive.arg_type(float), default=5.0, help="m (default 5)")
    parser.add_argument("--samples", type=count.arg_type(int), default=1200, help="samples per line (default 1200)")
    parser.add_argument("--sector", type=Range(0, 399).arg_type(int), nargs=2, default=(0, 399), metavar=("START", "STOP"),
                        help="grad, inclusive (default 0 399: full turns)")
    parser.add_argument("--step", type=count.arg_type(int), default=1, help="grad between lines (default 1)")
    parser.add_argument("--gain", type=int, default=0, choices=(0, 1, 2), help="gain setting (default 0, low)")
    parser.add_argument("--frequency", type=count.arg_type(int), default=750, help="transmit frequency kHz (default 750)")
    parser.add_argument("--sound-speed", type=SOUND_SPEED_RANGE.arg_type(float), default=SOUND_SPEED_M_S, help="m/s (default 1500)")
    parser.add_argument("--timeout", type=positive.arg_type(float), default=1.0, help="s to wait for each reply (default 1)")
    amount = parser.add_mutually_exclusive_group()
    amount.add_argument("--turns", type=count.arg_type(int), default=1, help="full turns or sector sweeps (default 1)")
    amount.add_argument("--lines", type=count.arg_type(int), help="number of scan lines")
    amount.add_argument("--duration", type=positive.arg_type(float), help="seconds to acquire")
    parser.epilog = ("example:\n  visnav sonar live /dev/ttyUSB0 --log scan.bin --csv scan.csv --range 10 --turns 2\n"
                     "  visnav sonar live udp:192.168.2.2:9092 --log scan.bin --duration 60\n"
                     "  visnav sonar live emulator --log test.bin --lines 100")
    parser.set_defaults(run=run_live)


def map_command(args: argparse.Namespace) -> int:
    """`visnav sonar map`: the navigation given with --trajectory, else the chain of `visnav process` up to it
    (the odometry and nav stages into OUT/odometry and OUT/nav, cached there) when the dive has an IMU, else
    none; then the sonar stage into OUT."""
    from dataclasses import replace

    from stereo_rig.core.files import FolderLock
    from stereo_rig.core.trajectory import read_tum
    from stereo_rig.dive.info import Dive
    from visnav.pipeline.run import Bars, run_chain
    from visnav.pipeline.settings import ProcessSettings
    from visnav.pipeline.stages import DiveRun, StageConfigs
    from visnav.sonar.map_dive import load_mapping_config, map_sonar, write_sonar

    dive, out = Dive(args.dive), Path(args.out)
    cfg = load_mapping_config(args.config)
    if args.method:
        cfg = replace(cfg, method=args.method)
    if args.size:
        cfg = replace(cfg, scan=replace(cfg.scan, size_px=args.size))
    traj = Path(args.trajectory) if args.trajectory else None
    with FolderLock(out):                             # a second `visnav sonar map` into this folder is refused
        if traj is None:
            run = DiveRun(dive, out, ProcessSettings(), replace(StageConfigs.defaults(), sonar=cfg),
                          Bars(not args.quiet))
            run_chain(run, ("odometry", "nav"))
            traj = run.product("nav", "trajectory.tum")
        result = map_sonar(dive, None if traj is None else read_tum(traj), cfg,
                           progress=lambda n: log.debug("%d scan lines mapped", n))
        info = write_sonar(out, result, cfg, title=f"Sonar map, dive {dive.info.name}")
    for note in result.notes:
        log.warning(note)
    skipped = sum(v for k, v in result.counts.items() if k != "issues")
    log.info(f"{result.result.lines} scan lines ({skipped} skipped), {info['registrations']} registrations, "
             f"{info['closures_accepted']} closures accepted; {info['seconds_per_scan_line'] * 1e3:.2f} ms per line, "
             f"{info['realtime_factor']:.0f}x real time; wrote {out}/trajectory.tum"
             f"{', trajectory.geojson, trajectory.gpx' if info['georeferenced'] else ''}, map.png, map.npy, map.tif "
             f"({info['projection']['crs'] if info['georeferenced'] else 'local: ' + info['local_reason']}), "
             "map_preview.png, map.json")
    return 0


def add_map(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav sonar map`."""
    parser.epilog = ("example:\n  visnav sonar map out/tank/dive --out out/tank/sonar\n"
                     "  visnav sonar map DIVE --trajectory nav.tum --method conventional --out out/scan_slam")
    parser.add_argument("dive", metavar="DIVE_DIR", help="a dive folder with sonar/ping360.bin and dive.toml")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output folder: trajectory.tum, map.npy, map.png, map.tif (GeoTIFF, UTM when the dive "
                             "has an origin), map_preview.png, map.json; trajectory.geojson and .gpx with an origin")
    parser.add_argument("--trajectory", metavar="TUM", help="navigation to map with (default: the dive's aided INS, made here into OUT/nav)")
    parser.add_argument("--config", metavar="FILE", help="settings TOML, section [map] (default: configs/sonar.toml)")
    parser.add_argument("--method", choices=("ssf", "conventional"),
                        help="ssf: scans re-rendered from the graph; conventional: scans formed once (default: config)")
    parser.add_argument("--size", type=int, choices=(128, 256), help="scan grid N (default: config)")
    parser.set_defaults(run=map_command)


SUBCOMMANDS = {
    "export": (add_export, "Ping Viewer log to CSV (and a fan image)"),
    "live": (add_live, "acquire from a Ping360 on a serial port or UDP into a log and/or CSV"),
    "map": (add_map, "sonar map and optimised trajectory of a dive by synthetic scan formation"),
}


def _lazy_parser_class(base: type) -> type:
    """An argument parser class whose options are added (by its `fill`) only when it parses, so only the
    sub-command being run loads its modules."""

    class LazyParser(base):
        fill = None

        def parse_known_args(self, args=None, namespace=None):
            if self.fill is not None:
                fill, self.fill = self.fill, None
                fill(self)
            return super().parse_known_args(args, namespace)

    return LazyParser


def add_sonar(parser: argparse.ArgumentParser) -> None:
    """`visnav sonar SUBCOMMAND`."""
    sub = parser.add_subparsers(dest="sonar_command", metavar="SUBCOMMAND", required=True,
                                parser_class=_lazy_parser_class(type(parser)))
    for name, (add, summary) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=summary, description=summary[0].upper() + summary[1:] + ".",
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        p.fill = add
    parser.epilog = ("example:\n  visnav sonar export ping360.bin --csv ping360.csv\n"
                     "  visnav sonar live /dev/ttyUSB0 --log scan.bin --turns 1\n"
                     "  visnav sonar map DIVE --out out/sonar")


PARSERS = {"sonar": add_sonar}
