"""`visnav nav --live`: the filter on live devices, the aided velocity and position to ArduSub as MAVLink.

Inputs (visnav.devices.transports, one thread each, merged in arrival order): the A50 DVL over TCP (its JSON
stream) or a serial port (its sentences), and the IMU as CSV rows `t_s,ax,ay,az,gx,gy,gz` (body FRD, after the
[sensors.imu] mount of `--mounts`) over a serial port or UDP. The IMU rows carry their own times and the DVL
reports their time of validity (else the receive time): both clocks must be the host's (NTP/PPS on the
vehicle). The first init_window_s of IMU levels the filter; afterwards each IMU row is mechanised and every
DVL report whose time has been reached is handled (the switch decides whether it is fused; a report older
than the filter's time is applied at once, its latency neglected).
Outputs at output_rate_hz: VISION_SPEED_ESTIMATE (NED velocity and its covariance) and VISION_POSITION_DELTA
(body-frame displacement and attitude change since the previous message, confidence from the position sigma
growth), as the BlueOS DVL extension feeds ArduSub; a heartbeat each second; and the trajectory as TUM text
(`--out`) when the devices go quiet or `--duration` has passed.
"""
from __future__ import annotations

import heapq
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from visnav.nav.filter_config import FilterConfig
from visnav.nav.navigate import Navigator, NavInputError, NavResult, start_navigator
from visnav.nav.streams import ImuStream, Streams
from visnav.nav.updates import Lever

log = logging.getLogger(__name__)


def _host_port(text: str, what: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise NavInputError(f"{what}: expected HOST:PORT, got {text!r}")
    return host, int(port)


class LiveNavigator:
    """Turns live items (IMU rows, DVL reports) into filter steps and MAVLink messages."""

    def __init__(self, mounts: dict[str, Lever], config: FilterConfig, mode: str = "auto", mavlink=None):
        self.mounts, self.config, self.mode, self.mavlink = mounts, config, mode, mavlink
        self.R_bi = mounts["imu"].R_bs if "imu" in mounts else np.eye(3)
        self.nav: Navigator | None = None
        self._imu_buffer: list[tuple[float, np.ndarray, np.ndarray]] = []
        self._dvl_buffer: list = []
        self._pending: list = []          # heap of (t_s, seq, report)
        self._seq = 0
        self._next_out = -math.inf
        self._last_sent: tuple[float, np.ndarray, np.ndarray] | None = None
        self._last_heartbeat = -math.inf
        self.sent = 0
        self.period = 1.0 / config.output_rate_hz if config.output_rate_hz > 0 else 0.0

    def add(self, name: str, item) -> None:
        if name == "imu":
            t, values = item
            self._imu(float(t), self.R_bi @ np.asarray(values[0:3], float), self.R_bi @ np.asarray(values[3:6], float))
        elif hasattr(item, "velocity_m_s"):            # a DvlReport (dead-reckoning and beam items are ignored)
            if self.nav is None:
                self._dvl_buffer.append(item)
            else:
                heapq.heappush(self._pending, (item.t_s, self._seq, item))
                self._seq += 1

    def _imu(self, t: float, f_b: np.ndarray, w_b: np.ndarray) -> None:
        if self.nav is None:
            if not self._imu_buffer or t > self._imu_buffer[-1][0]:
                self._imu_buffer.append((t, f_b, w_b))
            if t - self._imu_buffer[0][0] >= self.config.init_window_s:
                self._start()
            return
        if self.nav.imu(t, f_b, w_b):
            while self._pending and self._pending[0][0] <= t:
                self._dvl(heapq.heappop(self._pending)[2])
            if t >= self._next_out:
                self._output()
                self._next_out = max(self._next_out + self.period, t) if self.period else t

    def _start(self) -> None:
        t, f, w = (np.array(x) for x in zip(*self._imu_buffer))
        streams = Streams(ImuStream(t, f, w))
        if self._dvl_buffer:
            from stereo_rig.dive.dvl import DvlLog
            from stereo_rig.dive.stream_stats import StreamStats
            from visnav.nav.run import dvl_stream
            log = DvlLog(self._dvl_buffer, [], [], StreamStats("live"))
            streams.dvl = dvl_stream(log, self.config.dvl_sigma_m_s, self.config.dvl_sigma_floor_m_s)
        self.nav = start_navigator(streams, self.mounts, self.config, self.mode)
        for k in range(1, len(t)):
            self.nav.imu(t[k], f[k], w[k])
        for r in self._dvl_buffer:
            heapq.heappush(self._pending, (r.t_s, self._seq, r))
            self._seq += 1
        self._imu_buffer, self._dvl_buffer = [], []

    def _dvl(self, r) -> None:
        """Handle a DVL report at the filter's time (it is at most one IMU step old, or late by its latency)."""
        from visnav.nav.run import report_covariance
        ok = bool(r.valid and np.all(np.isfinite(r.velocity_m_s)))
        cov = report_covariance(r.covariance, self.config.dvl_sigma_m_s, self.config.dvl_sigma_floor_m_s)
        alt = r.altitude_m if math.isfinite(r.altitude_m) else None
        self.nav.dvl(self.nav.t_s, r.velocity_m_s if ok else np.zeros(3), cov, ok, alt)

    def _output(self) -> None:
        nav = self.nav
        nav.sample()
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

    def result(self) -> NavResult | None:
        return None if self.nav is None or not self.nav.out else self.nav.result()


@dataclass(frozen=True)
class LiveOptions:
    """What `visnav nav --live` reads and sends: the devices (host:port or serial port, None when absent),
    MAVLink's URL, the dive whose dive.toml gives the mounts, when to stop, the aiding mode and the output."""
    out: Path
    aiding: str = "auto"
    dvl_tcp: str | None = None
    dvl_serial: str | None = None
    imu_udp: str | None = None
    imu_serial: str | None = None
    imu_baud: int = 115200
    mavlink: str | None = None
    mounts: Path | None = None
    idle_s: float = 5.0
    duration_s: float | None = None


def _sources(args: LiveOptions):
    """(name, link, parser) for each live device named in the options."""
    from stereo_rig.dive.dvl import JsonStreamParser
    from stereo_rig.dive.imu import imu_stream
    from visnav.devices import dvl_a50
    from visnav.devices.transports import SerialLink, TcpLink, UdpLink

    idle = args.idle_s
    out = []
    if args.dvl_tcp:
        out.append(("dvl", TcpLink(*_host_port(args.dvl_tcp, "--dvl-tcp"), max_idle_s=idle),
                    JsonStreamParser("dvl-tcp", time.time())))
    elif args.dvl_serial:
        out.append(("dvl", SerialLink(args.dvl_serial, dvl_a50.BAUDRATE, max_idle_s=idle),
                    dvl_a50.SerialSentenceParser("dvl-serial", time.time())))
    if args.imu_udp:
        out.append(("imu", UdpLink(*_host_port(args.imu_udp, "--imu-udp"), listen=True, line_per_datagram=True,
                                   max_idle_s=idle), imu_stream("imu-udp", live=True)))
    elif args.imu_serial:
        out.append(("imu", SerialLink(args.imu_serial, args.imu_baud, max_idle_s=idle),
                    imu_stream("imu-serial", live=True)))
    if not any(name == "imu" for name, _, _ in out):
        raise NavInputError("--live needs an IMU: --imu-udp HOST:PORT or --imu-serial PORT")
    return out


def run_live(args: LiveOptions, config: FilterConfig) -> NavResult:
    """The live loop of `visnav nav --live`; writes args.out when it ends and returns the result."""
    from visnav.devices.transports import LiveMux
    from visnav.nav.run import NavInput, write_outputs

    mounts = {}
    if args.mounts:
        from stereo_rig.dive.info import read_dive_info
        folder = Path(args.mounts).parent if Path(args.mounts).is_file() else Path(args.mounts)
        mounts = {name: Lever.from_mount(m) for name, m in read_dive_info(folder).sensors.items()}
    mavlink = None
    if args.mavlink:
        from visnav.devices.mavlink_out import MavlinkOut
        mavlink = MavlinkOut(args.mavlink)
    live = LiveNavigator(mounts, config, args.aiding, mavlink)
    mux = LiveMux()
    parsers = {}
    for name, link, parser in _sources(args):
        mux.add(name, link, parser)
        parsers[name] = parser
    started = time.monotonic()
    try:
        for name, item in mux.items(idle_s=args.idle_s):
            live.add(name, item)
            if args.duration_s is not None and time.monotonic() - started > args.duration_s:
                break
    finally:
        mux.close()
        if mavlink is not None:
            mavlink.close()
    result = live.result()
    if result is None:
        raise NavInputError(f"live: not enough IMU data to start the filter ({config.init_window_s} s needed)")
    skips = {name: p.stats.summary() for name, p in parsers.items()}
    empty = ImuStream(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))
    write_outputs(args.out, result, NavInput(Streams(empty, skips=skips), mounts))
    log.info(f"live: {len(result.t_s)} poses, {live.sent} MAVLink updates sent, aiding "
             f"{' -> '.join(s for _, s in result.timeline)}; wrote {args.out}")
    return result
