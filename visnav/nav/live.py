"""`visnav nav --live`: the filter on live devices, the aided velocity and position to ArduSub as MAVLink.

Inputs (one thread each, merged in arrival order; docs/ardusub.md):
- the autopilot over MAVLink (`--mavlink`, visnav.devices.mavlink_in): its IMU (HIGHRES_IMU, SCALED_IMU*,
  RAW_IMU), the external pressure sensor (SCALED_PRESSURE2 on a BlueROV2) as depth, its attitude (ATTITUDE: the
  heading aid, so that the velocity we send is in the autopilot's own north) and GPS_RAW_INT when surfaced;
- or an IMU as CSV rows `t_s,ax,ay,az,gx,gy,gz` (body FRD, after the [sensors.imu] mount of `--mounts`) over a
  serial port or UDP, with their own (host) times;
- the A50 DVL over TCP (its JSON stream) or a serial port (its sentences);
- vision velocities of the stereo pairs a capture is writing into a dive folder (`--pairs`,
  visnav.odometry.live).
Every clock is mapped onto the host's: the autopilot's boot clock by the least receive delay (mavlink_in
.BootClock), DVL reports by their time of validity (else the receive time), pairs by their capture times. The
first init_window_s of IMU levels the filter (and the last autopilot heading before it turns it); afterwards each
IMU sample is mechanised and every aiding item whose time has been reached is handled (the switch decides
whether DVL, vision or GPS is fused; depth and heading always are; an item older than the filter's time, a
vision velocity that took its odometry time, is applied at once, its latency neglected).
Outputs at output_rate_hz: VISION_SPEED_ESTIMATE (NED velocity and its covariance) and VISION_POSITION_DELTA
(body-frame displacement and attitude change since the previous message, confidence from the position sigma
growth), as the BlueOS DVL extension feeds ArduSub; a heartbeat each second; and the trajectory as TUM text
(`--out`) when the devices go quiet, `--duration` has passed, or on Ctrl-C or SIGTERM. A source that stops is logged, reopened (TCP,
serial, UDP) or waited for (MAVLink, pairs), and logged again when it returns. The latency from the receipt of
the IMU sample that an output step follows to the messages sent is measured for every step (nav.json).
"""
from __future__ import annotations

import dataclasses
import heapq
import logging
import math
import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from stereo_rig.dive.origin import LocalOrigin
from visnav.devices.transports import host_time_s
from visnav.nav.aiding import AIDS
from visnav.nav.filter_config import FilterConfig
from visnav.nav.navigate import Navigator, NavInputError, NavResult, start_navigator
from visnav.nav.streams import ImuStream, ScalarStream, Streams
from visnav.nav.updates import Lever

log = logging.getLogger(__name__)
AIDING = ("dvl", "depth", "attitude", "gps", "vision")
MAX_CLOCK_ERROR_S = 5.0     # an aiding item dated this far from its receipt: its source's clock stepped (or was never set)
RECORD_FLUSH_S = 1.0        # the record of a live run (TRAJ.partial-START.tum) reaches the disk this often


LOOPBACK = "127.0.0.1"       # where a listening link binds unless told otherwise


def _host_port(text: str, what: str, listen: bool = False) -> tuple[str, int]:
    """(host, port) of HOST:PORT; a listening address may be PORT alone: loopback (0.0.0.0:PORT for every
    interface)."""
    host, _, port = text.rpartition(":")
    if listen and not host:
        host = LOOPBACK
    if not host or not port.isdigit():
        raise NavInputError(f"{what}: expected HOST:PORT{' or PORT' if listen else ''}, got {text!r}")
    return host, int(port)


def _item_time(item) -> float:
    """The host time of an aiding item: a report's t_s, or the first element of a (t_s, ...) tuple."""
    return float(item[0]) if isinstance(item, tuple) else float(item.t_s)


def _turn_to_heading(nav: Navigator, yaw_rad: float) -> None:
    """Turn the filter's start about the vertical to `yaw_rad` (the autopilot's heading), velocity with it."""
    from visnav.nav.strapdown import yaw_of

    kf = nav.kf
    kf.flush()
    d = yaw_rad - yaw_of(kf.nav.R_nb)
    Rz = np.array([[math.cos(d), -math.sin(d), 0.0], [math.sin(d), math.cos(d), 0.0], [0.0, 0.0, 1.0]])
    kf.nav.R_nb, kf.nav.v_n = Rz @ kf.nav.R_nb, Rz @ kf.nav.v_n


def _kept_live(kind: str, accepted: bool) -> bool:
    """The update records a live run keeps: the fused GPS, DVL and vision updates, which the summary's switch
    delays use (every update is counted all the same)."""
    return accepted and kind in AIDS


class LiveNavigator:
    """Turns live items into filter steps and MAVLink messages: ("imu", (t_s, [ax, ay, az, gx, gy, gz])),
    ("dvl", DvlReport), ("depth", (t_s, depth_m)), ("attitude", (t_s, roll, pitch, yaw)), ("gps",
    mavlink_in.Fix) and ("vision", VelocityRow); `heading_sigma_rad` None: the attitude's heading is not used."""

    def __init__(self, mounts: dict[str, Lever], config: FilterConfig, mode: str = "auto", mavlink=None,
                 heading_sigma_rad: float | None = None, record=None):
        self.mounts, self.config, self.mode, self.mavlink = mounts, config, mode, mavlink
        self.record, self._flushed_s = record, -math.inf    # a TumRecorder of the poses as they come, or None
        self.heading_sigma = heading_sigma_rad
        self.R_bi = mounts["imu"].R_bs if "imu" in mounts else np.eye(3)
        self.nav: Navigator | None = None
        self.origin: LocalOrigin | None = None
        self._imu_buffer: list[tuple[float, np.ndarray, np.ndarray]] = []
        self._early: dict[str, list] = {name: [] for name in AIDING}
        self._pending: list = []          # heap of (t_s, seq, name, item)
        self._seq = 0
        self._next_out = -math.inf
        self._last_sent: tuple[float, np.ndarray, np.ndarray] | None = None
        self._last_heartbeat = -math.inf
        self.sent = 0
        self.latency_s: list[float] = []  # receipt of the IMU sample -> the step's messages sent
        self.notes: list[str] = []
        self.period = 1.0 / config.output_rate_hz if config.output_rate_hz > 0 else 0.0
        self.redated: dict[str, int] = {}      # items re-dated to their receipt, by source
        self._off_clock: set[str] = set()

    def add(self, name: str, item, received_s: float = math.nan) -> None:
        if name == "imu":
            t, values = item
            self._imu(float(t), self.R_bi @ np.asarray(values[0:3], float), self.R_bi @ np.asarray(values[3:6], float),
                      received_s)
        elif name in AIDING and (name != "dvl" or hasattr(item, "velocity_m_s")):  # not dead-reckoning, beams
            item = self._on_receipt_clock(name, item, received_s)
            if self.nav is None:
                self._early[name].append(item)
            else:
                self._push(name, item)

    def _on_receipt_clock(self, name: str, item, received_s: float):
        """`item`, re-dated to its receipt when its own time is more than MAX_CLOCK_ERROR_S from it (held for a
        time the filter would reach in an hour, or taken as an hour old): logged when it starts, and when the
        source's times agree again."""
        if not math.isfinite(received_s):
            return item
        error = _item_time(item) - received_s
        if abs(error) <= MAX_CLOCK_ERROR_S:
            if name in self._off_clock:
                self._off_clock.discard(name)
                log.warning(f"{name}: its times agree with their receipt again")
            return item
        if name not in self._off_clock:
            self._off_clock.add(name)
            self.notes.append(f"{name}: dated {error:+.1f} s from its receipt (its clock stepped?): taken at its "
                              "receipt time")
            log.warning(self.notes[-1])
        self.redated[name] = self.redated.get(name, 0) + 1
        return (received_s, *item[1:]) if isinstance(item, tuple) else dataclasses.replace(item, t_s=received_s)

    def _push(self, name: str, item) -> None:
        heapq.heappush(self._pending, (_item_time(item), self._seq, name, item))
        self._seq += 1

    def _imu(self, t: float, f_b: np.ndarray, w_b: np.ndarray, received_s: float) -> None:
        if self.nav is None:
            if not self._imu_buffer or t > self._imu_buffer[-1][0]:
                self._imu_buffer.append((t, f_b, w_b))
            if t - self._imu_buffer[0][0] >= self.config.init_window_s:
                self._start()
            return
        if self.nav.imu(t, f_b, w_b):
            while self._pending and self._pending[0][0] <= t:
                _, _, name, item = heapq.heappop(self._pending)
                self._handle(name, item)
            if t >= self._next_out:
                self._output()
                if self.mavlink is not None and math.isfinite(received_s):
                    self.latency_s.append(host_time_s() - received_s)
                self._next_out = max(self._next_out + self.period, t) if self.period else t

    def _start(self) -> None:
        t, f, w = (np.array(x) for x in zip(*self._imu_buffer))
        streams = Streams(ImuStream(t, f, w))
        early = self._early
        if early["dvl"]:
            from stereo_rig.dive.dvl import DvlLog
            from stereo_rig.dive.stream_stats import StreamStats
            from visnav.nav.run import dvl_stream
            dvl_log = DvlLog(early["dvl"], [], [], StreamStats("live"))
            streams.dvl = dvl_stream(dvl_log, self.config.dvl_sigma_m_s, self.config.dvl_sigma_floor_m_s)
        if early["depth"]:
            streams.depth = ScalarStream(*(np.array(x) for x in zip(*early["depth"][-1:])))
        period = float(np.median(np.diff(t)))
        if period > 0.05:
            self.notes.append(f"IMU at {1 / period:.0f} Hz: too slow for good strapdown between aiding updates; "
                              "ask the autopilot for more (--mavlink-rate) or use another IMU")
            log.warning(self.notes[-1])
        self.nav = start_navigator(streams, self.mounts, self.config, self.mode, notes=self.notes)
        self.nav.kf.keep_record = _kept_live                 # hours of depth and heading updates are not kept
        log.info(f"live: the filter started, levelled on {len(t)} IMU samples ({t[-1] - t[0]:.1f} s)")
        heading = [a for a in early["attitude"] if a[0] <= t[0] + self.config.init_window_s]
        if self.heading_sigma is not None and heading:
            _turn_to_heading(self.nav, heading[-1][3])
        for k in range(1, len(t)):
            self.nav.imu(t[k], f[k], w[k])
        for name, items in early.items():
            for item in items:
                self._push(name, item)
        self._imu_buffer, self._early = [], {name: [] for name in AIDING}

    def _handle(self, name: str, item) -> None:
        nav = self.nav
        if name == "dvl":
            self._dvl(item)
        elif name == "depth":
            nav.depth(float(item[0]), float(item[1]))
        elif name == "attitude" and self.heading_sigma is not None:
            from visnav.nav import updates
            m = updates.heading(nav.kf, float(item[3]), self.heading_sigma)
            nav.kf.update(m.kind, m.y, m.H, m.R, float(item[0]))
        elif name == "gps":
            self._gps(item)
        elif name == "vision":
            from visnav.nav.run import vision_stream
            v = vision_stream([item])
            nav.vision(float(v.t_s[0]), v.v_s[0], v.cov[0], bool(v.valid[0]), int(v.inliers[0]))

    def _dvl(self, r) -> None:
        """Handle a DVL report at the filter's time (it is at most one IMU step old, or late by its latency)."""
        from visnav.nav.run import report_covariance
        ok = bool(r.valid and np.all(np.isfinite(r.velocity_m_s)))
        cov = report_covariance(r.covariance, self.config.dvl_sigma_m_s, self.config.dvl_sigma_floor_m_s)
        alt = r.altitude_m if math.isfinite(r.altitude_m) else None
        self.nav.dvl(self.nav.t_s, r.velocity_m_s if ok else np.zeros(3), cov, ok, alt)

    def _gps(self, fix) -> None:
        """A fix: the first one sets the local origin (the horizontal position, dead-reckoned from an arbitrary
        start until then, becomes unknown: +- unknown_position_m)."""
        from stereo_rig.core.geodesy import geodetic_to_ned

        cfg, nav = self.config, self.nav
        if not fix.valid:
            nav.gps(fix.t_s, np.full(2, np.nan), False, cfg.gps_sigma_m, 0)
            return
        if self.origin is None:
            self.origin = LocalOrigin(fix.lat_deg, fix.lon_deg, f"first GPS fix (live, t {fix.t_s:.3f} s)")
            nav.kf.P[0:2, 0:2] += np.eye(2) * cfg.unknown_position_m ** 2
            self.notes.append(f"origin: first GPS fix {fix.lat_deg:.7f}, {fix.lon_deg:.7f}")
            log.info(self.notes[-1])
        ne = np.array(geodetic_to_ned(fix.lat_deg, fix.lon_deg, self.origin.lat_lon))
        hdop = fix.hdop if math.isfinite(fix.hdop) and fix.hdop > 0 else 1.0      # RMC gives none
        nav.gps(fix.t_s, ne, True, cfg.gps_sigma_m * hdop, fix.quality)

    def _output(self) -> None:
        nav = self.nav
        nav.sample()
        if self.record is not None:
            self._record(nav)
        if self.mavlink is None:
            return
        kf, t = nav.kf, nav.t_s
        if t - self._last_heartbeat >= 1.0:
            self.mavlink.heartbeat()
            self._last_heartbeat = t
        self.mavlink.speed_estimate(t, kf.nav.v_n, kf.P[3:6, 3:6])
        if self._last_sent is not None:
            t0, p0, R0 = self._last_sent
            dp_b = R0.T @ (kf.nav.p_n - p0)
            angles = Rotation.from_matrix(R0.T @ kf.nav.R_nb).as_euler("xyz")
            growth = float(np.linalg.norm(kf.sigma[0:2]))
            self.mavlink.position_delta(t, t - t0, dp_b, angles, confidence_pct=100.0 * math.exp(-growth))
        self._last_sent = (t, kf.nav.p_n.copy(), kf.nav.R_nb.copy())
        self.sent += 1

    def _record(self, nav: Navigator) -> None:
        """The pose just sampled into the record, flushed to disk once a second."""
        t, p_n, R_nb = nav.out[-1][0:3]
        self.record.add(t, p_n, Rotation.from_matrix(R_nb).as_quat())
        if t - self._flushed_s >= RECORD_FLUSH_S:
            self.record.flush()
            self._flushed_s = t

    def latency_summary(self) -> dict:
        """Percentiles (ms) of the latency from an IMU sample's receipt to the messages of its output step."""
        if not self.latency_s:
            return {}
        ms = np.array(self.latency_s) * 1e3
        return {"steps": int(len(ms)), "p50_ms": round(float(np.percentile(ms, 50)), 3),
                "p95_ms": round(float(np.percentile(ms, 95)), 3), "max_ms": round(float(ms.max()), 3)}

    def result(self) -> NavResult | None:
        return None if self.nav is None or not self.nav.out else self.nav.result(notes=self.notes)


@dataclass(frozen=True)
class LiveOptions:
    """What `visnav nav --live` reads and sends: the devices (host:port or serial port, None when absent), the
    autopilot's MAVLink URL and what to take from it, the capture folder of the stereo pairs, the dive whose
    dive.toml gives the mounts, when to stop, the aiding mode and the output."""
    out: Path
    aiding: str = "auto"
    dvl_tcp: str | None = None
    dvl_serial: str | None = None
    imu_udp: str | None = None
    imu_serial: str | None = None
    imu_baud: int = 115200
    mavlink: str | None = None
    mavlink_imu: str = "auto"
    mavlink_pressure: str | None = "SCALED_PRESSURE2"
    mavlink_rate_hz: float = 50.0
    autopilot_heading: bool = True
    water_density_kg_m3: float = 1025.0
    surface_pressure_pa: float = 101325.0
    pairs: Path | None = None
    mounts: Path | None = None
    idle_s: float = 5.0
    stale_s: float = 1.0
    duration_s: float | None = None
    gps_udp: str | None = None
    gps_serial: str | None = None
    gps_baud: int = 9600

    @property
    def csv_imu(self) -> bool:
        return bool(self.imu_udp or self.imu_serial)


def _links(args: LiveOptions):
    """(name, open_link, parser) for each byte-stream device named in the options."""
    from stereo_rig.dive.dvl import JsonStreamParser
    from stereo_rig.dive.gps import NmeaStream
    from stereo_rig.dive.imu import imu_stream
    from visnav.devices import dvl_a50
    from visnav.devices.transports import SerialLink, TcpLink, UdpLink

    stale = args.stale_s
    out = []
    if args.dvl_tcp:
        out.append(("dvl", partial(TcpLink, *_host_port(args.dvl_tcp, "--dvl-tcp"), max_idle_s=stale),
                    JsonStreamParser("dvl-tcp", host_time_s())))
    elif args.dvl_serial:
        out.append(("dvl", partial(SerialLink, args.dvl_serial, dvl_a50.BAUDRATE, max_idle_s=stale),
                    dvl_a50.SerialSentenceParser("dvl-serial", host_time_s())))
    if args.imu_udp:
        out.append(("imu", partial(UdpLink, *_host_port(args.imu_udp, "--imu-udp", listen=True), listen=True,
                                   line_per_datagram=True, max_idle_s=stale), imu_stream("imu-udp", live=True)))
    elif args.imu_serial:
        out.append(("imu", partial(SerialLink, args.imu_serial, args.imu_baud, max_idle_s=stale),
                    imu_stream("imu-serial", live=True)))
    if args.gps_udp:
        out.append(("gps", partial(UdpLink, *_host_port(args.gps_udp, "--gps-udp", listen=True), listen=True,
                                   max_idle_s=stale),
                    NmeaStream("gps-udp")))
    elif args.gps_serial:
        out.append(("gps", partial(SerialLink, args.gps_serial, args.gps_baud, max_idle_s=stale),
                    NmeaStream("gps-serial")))
    if not args.csv_imu and not args.mavlink:
        raise NavInputError("--live needs an IMU: the autopilot's (--mavlink URL) or CSV rows (--imu-udp HOST:PORT "
                            "or --imu-serial PORT)")
    return out


def _open_or_wait(name: str, opener):
    """The device's link, or None when it is not there yet (the live loop keeps trying, every second)."""
    try:
        return opener()
    except OSError as exc:
        log.warning(f"{name}: cannot open ({exc}); trying again every second")
        return None


def _mounts(path: Path | None) -> dict[str, Lever]:
    if not path:
        return {}
    from stereo_rig.dive.info import read_dive_info
    folder = Path(path).parent if Path(path).is_file() else Path(path)
    return {name: Lever.from_mount(m) for name, m in read_dive_info(folder).sensors.items()}


def _no_start_error(args: LiveOptions, config: FilterConfig, autopilot) -> NavInputError:
    """Why the filter never started, naming what was missing."""
    if autopilot is not None and not args.csv_imu and autopilot.reader.imu_type is None:
        seen = autopilot.reader.seen
        got = ", ".join(f"{k} x{n}" for k, n in sorted(seen.items())) or "no message from system " \
            f"{autopilot.reader.system} component 1"
        return NavInputError(f"live: no usable IMU message from the autopilot at {args.mavlink} (wanted "
                             f"{args.mavlink_imu if args.mavlink_imu != 'auto' else 'HIGHRES_IMU, SCALED_IMU*, RAW_IMU'}"
                             f"; got {got})")
    return NavInputError(f"live: not enough IMU data to start the filter ({config.init_window_s} s needed)")


def _open_record(out: Path):
    """The TumRecorder of a live run: TRAJ.partial-START.tum beside TRAJ.tum (START the run's UTC start), the
    poses as they come, flushed each second; a run killed outright (SIGKILL, a power cut) leaves it, one that
    ends removes it once its outputs are written. Each run has its own: one killed before is kept."""
    from stereo_rig.core.trajectory import TumRecorder
    from visnav.nav.run import TUM_SOURCE

    start = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    return TumRecorder(out.with_name(f"{out.stem}.partial-{start}{out.suffix}"), source=TUM_SOURCE)


@contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM (`docker stop`, systemd) ends the live loop as Ctrl-C does: the trajectory is still written."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    def interrupt(signum, frame):
        raise KeyboardInterrupt
    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def write_live_outputs(out: Path, live: LiveNavigator, result: NavResult, skips: dict, mounts: dict) -> list[Path]:
    """TRAJ.tum and its side files (visnav.nav.run.write_outputs) of a live run; with the origin of its first
    GPS fix also TRAJ.geojson and TRAJ.gpx."""
    from visnav.nav.run import NavInput, write_outputs

    empty = ImuStream(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))
    nav_input = NavInput(Streams(empty, skips=skips), mounts, live.origin)
    if live.latency_s:
        nav_input.notes.append(f"latency IMU sample receipt -> MAVLink sent: {live.latency_summary()}")
    if live.redated:
        nav_input.notes.append(f"items re-dated to their receipt (their clock off by more than {MAX_CLOCK_ERROR_S:g} s): "
                               f"{live.redated}")
    return write_outputs(out, result, nav_input)


def run_live(args: LiveOptions, config: FilterConfig) -> NavResult:
    """The live loop of `visnav nav --live`; writes args.out when it ends and returns the result."""
    from visnav.devices.transports import LiveMux

    mounts = _mounts(args.mounts)
    links = _links(args)
    mux = LiveMux()
    autopilot = None
    try:
        if args.mavlink:
            from visnav.devices.mavlink_in import AutopilotLink, AutopilotReader
            reader = AutopilotReader(None if args.csv_imu else args.mavlink_imu, args.mavlink_pressure,
                                     args.water_density_kg_m3, args.surface_pressure_pa)
            autopilot = AutopilotLink(args.mavlink, reader, args.mavlink_rate_hz, args.stale_s)
            mux.add_source("autopilot", autopilot.items(), autopilot.close)
        parsers = {}
        for name, opener, parser in links:
            mux.add(name, _open_or_wait(name, opener), parser, reopen=opener)
            parsers[name] = parser
        if args.pairs:
            from visnav.odometry.live import live_velocities
            stop = threading.Event()
            mux.add_source("pairs", (("vision", row) for row in live_velocities(args.pairs, stop)), stop.set)
        heading = config.mag_sigma_rad if autopilot is not None and args.autopilot_heading else None
        record = _open_record(args.out)
        live = LiveNavigator(mounts, config, args.aiding, autopilot.out if autopilot else None, heading, record)
        started = time.monotonic()
        with _sigterm_as_interrupt():
            try:
                for name, item in mux.items(idle_s=args.idle_s):
                    live.add(name, item, mux.received_s)
                    if args.duration_s is not None and time.monotonic() - started > args.duration_s:
                        break
            except KeyboardInterrupt:
                log.warning("live: stopped (Ctrl-C or SIGTERM): writing what was navigated")
    finally:
        mux.close()
        if autopilot is not None:
            autopilot.out.close()
    result = live.result()
    record.close()                                          # every pose on disk, whatever comes next
    if result is None:
        record.path.unlink()
        raise _no_start_error(args, config, autopilot)
    skips = {name: p.stats.summary() for name, p in parsers.items()}
    if autopilot is not None:
        skips.update({f"autopilot_{k}": v for k, v in autopilot.reader.stats.items()})
    write_live_outputs(args.out, live, result, skips, mounts)
    record.path.unlink()                                    # superseded by the outputs
    log.info(f"live: {len(result.t_s)} poses, {live.sent} MAVLink updates sent, aiding "
             f"{' -> '.join(s for _, s in result.timeline)}, latency {live.latency_summary() or 'n/a'}; "
             f"wrote {args.out}")
    return result
