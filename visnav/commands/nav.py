"""`visnav nav`: the aided-inertial trajectory of a dive (GPS, DVL, vision, depth and heading aiding)."""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

from stereo_rig.core.config import count
from visnav.devices.mavlink_in import IMU_TYPES, PRESSURE_TYPES

MODES = ("auto", "dvl", "vision", "none")
log = logging.getLogger(__name__)


def vision_velocities(dive: Path, velocities: str | None):
    """The vision stream for `visnav nav`: the given VEL.csv, else the odometry of the dive's stereo pairs when
    it has them (the odometry stage, run here before the navigation), else None."""
    from visnav.nav.run import vision_file, vision_stream

    if velocities is not None:
        return vision_file(velocities)
    if not (dive / "stereo" / "frames.csv").is_file():
        return None
    from visnav.odometry.dive_odometry import dive_odometry

    log.info("vision velocities: stereo visual odometry of %s", dive / "stereo")
    return vision_stream(dive_odometry(dive, report=log.debug).result.rows)


def live_options(args):
    """The LiveOptions of the parsed `--live` arguments, checked."""
    from stereo_rig.core.config import ConfigError
    from visnav.nav.live import LiveOptions

    for flag, value, low, high in (("--water-density", args.water_density, 990.0, 1050.0),
                                   ("--surface-pressure", args.surface_pressure, 80e3, 110e3),
                                   ("--mavlink-rate", args.mavlink_rate, 0.0, 400.0)):
        if not low <= value <= high:
            raise ConfigError(f"{flag} {value:g} is outside [{low:g}, {high:g}]")
    pressure = None if args.mavlink_pressure == "none" else args.mavlink_pressure
    return LiveOptions(Path(args.out), args.aiding, args.dvl_tcp, args.dvl_serial, args.imu_udp, args.imu_serial,
                       args.imu_baud, args.mavlink, args.mavlink_imu, pressure, args.mavlink_rate,
                       not args.no_autopilot_heading, args.water_density, args.surface_pressure,
                       Path(args.pairs) if args.pairs else None, Path(args.mounts) if args.mounts else None,
                       args.idle_s, duration_s=args.duration, gps_udp=args.gps_udp, gps_serial=args.gps_serial,
                       gps_baud=args.gps_baud)


def nav_command(args) -> int:
    from visnav.nav.filter_config import load_filter_config

    config = load_filter_config(args.config)
    if args.live:
        from visnav.nav.live import run_live
        run_live(live_options(args), config)
        return 0
    if args.dive is None:
        args.parser.error("DIVE_DIR is needed (or --live)")
    from stereo_rig.core.track_files import geo_paths
    from visnav.nav.run import run_nav, side_paths

    vision = vision_velocities(Path(args.dive), args.velocities)
    result, nav_input = run_nav(args.dive, args.out, args.aiding, config, vision, args.report, args.smooth)
    cov, js = side_paths(Path(args.out))
    geo = "".join(f", {p.name}" for p in geo_paths(args.out)) if nav_input.origin else ""
    switches = " -> ".join(s for _, s in result.timeline)
    rejected = sum(result.rejected.values())
    log.info(f"{len(result.t_s)} poses over {result.t_s[-1] - result.t_s[0]:.1f} s "
             f"({result.realtime_factor:.0f}x real time{', smoothed' if result.smoothed else ''}), aiding {switches}, "
             f"{rejected} updates rejected; "
             f"wrote {args.out}{geo}, {cov.name}, {js.name}" + (f", report in {args.report}" if args.report else ""))
    return 0


def add_nav(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav nav`."""
    parser.epilog = ("example:\n  visnav nav out/demo/dive --out out/demo/nav.tum --aiding auto --report out/demo/nav\n"
                     "  visnav nav out/demo/dive --out out/demo/nav.tum --smooth\n"
                     "  visnav nav ../shared/data/nav/sonia_pool_2016-03-05_square --out out/pool.tum\n"
                     "  visnav nav --live --mavlink udpin:127.0.0.1:14660 --dvl-tcp 192.168.2.95:16171 "
                     "--pairs /data/dive --out out/live.tum")
    parser.usage = "visnav nav DIVE_DIR --out TRAJ.tum [--aiding auto|dvl|vision|none] [--smooth] [--report DIR]"
    parser.add_argument("dive", nargs="?", metavar="DIVE_DIR",
                        help="a dive folder (dive.toml, nav/, stereo/) or a SONIA pool-run folder (DATA_*.mat)")
    parser.add_argument("--out", required=True, metavar="TRAJ.tum",
                        help="trajectory, TUM text, body in local NED; TRAJ.cov.csv and TRAJ.nav.json beside it, and "
                             "TRAJ.geojson and TRAJ.gpx (WGS-84) when the dive has an origin ([origin] or a GPS fix)")
    parser.add_argument("--aiding", choices=MODES, default="auto",
                        help="auto: the switching policy; dvl: every source but vision; vision: every source but "
                             "the DVL; none: IMU with depth and heading only (default: %(default)s)")
    parser.add_argument("--report", metavar="DIR", help="write statistics (report.json) and plots here")
    parser.add_argument("--smooth", action=argparse.BooleanOptionalAction, default=False,
                        help="offline: forward filter plus a backward Rauch-Tung-Striebel pass over the whole dive; "
                             "TRAJ.tum and TRAJ.cov.csv are then the smoother's, TRAJ.filter.tum the filter's "
                             "(default: off; `visnav process` smooths)")
    parser.add_argument("--velocities", metavar="VEL.csv",
                        help="vision velocities from `visnav odometry --velocities` (default: run the odometry on "
                             "the dive's stereo pairs when it has them)")
    parser.add_argument("--config", metavar="FILE", help="filter settings TOML (default: configs/nav.toml)")
    live = parser.add_argument_group("live mode (--live): devices in, MAVLink out (docs/ardusub.md)")
    live.add_argument("--live", action="store_true", help="navigate from live devices instead of a dive folder")
    live.add_argument("--mavlink", metavar="URL",
                      help="the autopilot, both ways (pymavlink URL; on BlueOS udpin:127.0.0.1:14660 with a UDP client "
                           "endpoint to 127.0.0.1:14660 in its MAVLink router; udpin:0.0.0.0:PORT listens on every "
                           "interface, for a router on another computer): its IMU, pressure, attitude and GPS in, the "
                           "aided velocity out")
    live.add_argument("--mavlink-imu", default="auto", choices=("auto", *IMU_TYPES),
                      help="the autopilot's IMU message (default: %(default)s, the first to arrive)")
    live.add_argument("--mavlink-pressure", default="SCALED_PRESSURE2", choices=(*PRESSURE_TYPES, "none"),
                      help="its pressure message for depth (default: %(default)s, a BlueROV2's external sensor)")
    live.add_argument("--mavlink-rate", type=float, default=50.0, metavar="HZ",
                      help="IMU message rate to ask the autopilot for (0: leave its SRx_ rates; default: %(default)s)")
    live.add_argument("--no-autopilot-heading", action="store_true",
                      help="do not align and aid the heading with the autopilot's ATTITUDE yaw")
    live.add_argument("--water-density", type=float, default=1025.0, metavar="KG_M3",
                      help="for depth from pressure (default: %(default)s, sea water; 1000 fresh water)")
    live.add_argument("--surface-pressure", type=float, default=101325.0, metavar="PA",
                      help="absolute pressure at the surface (default: %(default)s)")
    live.add_argument("--dvl-tcp", metavar="HOST:PORT", help="A50 JSON stream over TCP (port 16171)")
    live.add_argument("--dvl-serial", metavar="PORT", help="A50 serial sentences (115200 8N1)")
    live.add_argument("--imu-serial", metavar="PORT",
                      help="instead of the autopilot's: IMU CSV lines t_s,ax,ay,az,gx,gy,gz on a serial port")
    live.add_argument("--imu-udp", metavar="[HOST:]PORT",
                      help="instead of the autopilot's: IMU CSV lines as UDP datagrams, received at this address "
                           "(PORT alone: 127.0.0.1, this computer only; 0.0.0.0:PORT: every interface)")
    live.add_argument("--imu-baud", type=count.arg_type(int), default=115200, help="IMU serial baud rate (default: %(default)s)")
    live.add_argument("--gps-udp", metavar="[HOST:]PORT", help="a GPS receiver's NMEA sentences (GGA, RMC) as UDP "
                      "datagrams, received at this address (PORT alone: 127.0.0.1; e.g. 127.0.0.1:27000 from a topside "
                      "receiver or Water Linked UGPS; 0.0.0.0:PORT: every interface)")
    live.add_argument("--gps-serial", metavar="PORT", help="a GPS receiver's NMEA sentences on a serial port")
    live.add_argument("--gps-baud", type=count.arg_type(int), default=9600,
                      help="GPS serial baud rate (default: %(default)s)")
    live.add_argument("--pairs", metavar="DIVE_DIR", help="vision velocities of the stereo pairs a capture is writing "
                      "into DIVE_DIR/stereo (its calibration.yaml), as they complete")
    live.add_argument("--mounts", metavar="DIVE", help="a dive folder (or its dive.toml) whose [sensors] give the "
                      "mounts (default: every sensor at the body origin, axes aligned)")
    live.add_argument("--idle-s", type=float, default=5.0, help="stop when no device has sent anything for this long "
                      "(default: %(default)s)")
    live.add_argument("--duration", type=float, metavar="S", help="stop after this many seconds (default: when the "
                      "devices go quiet, or on Ctrl-C or SIGTERM; the trajectory is written in each case)")
    parser.set_defaults(run=nav_command, parser=parser)


PARSERS = {"nav": add_nav}
