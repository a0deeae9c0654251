"""The aided-inertial run over time-sorted streams: one pass, IMU-driven, aids applied as they arrive.

The interval between two IMU samples is mechanised with their mean (trapezoidal: second order for sampled
rates and forces); the aiding reports with times up to the end of the interval are then handled in time
order: the switch (`aiding.AidingPolicy`) is told about every GPS, DVL and vision report, and the report is
fused only when it is itself usable and its source is the active one (the DVL also while GPS is active, if
the DVL is available: GPS gives the position, the DVL the velocity). Depth and the heading (the magnetometer's,
or the autopilot's attitude where a dive has one: `heading_source`) are fused in every mode. The state is sampled at `output_rate_hz` (every IMU sample when 0).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation

from stereo_rig.core.errors import VisnavError
from visnav.nav import updates
from visnav.nav.aiding import AidingPolicy, Source, dvl_usable, gps_usable, vision_usable
from visnav.nav.eskf import BG, GE, N_STATES, P, V, ErrorStateKF, UpdateRecord
from visnav.nav.filter_config import FilterConfig
from visnav.nav.site_field import declination_rad, inclination_deg
from visnav.nav.smoother import RtsRecorder, Smoothed, smooth
from visnav.nav.strapdown import NavState, Strapdown, earth_rate_ned, level_attitude
from visnav.nav.streams import Streams
from visnav.nav.updates import IDENTITY, Lever

_DVL, _VISION, _GPS, _DEPTH, _MAG, _ATTITUDE = range(6)


class NavInputError(VisnavError):
    """Streams that cannot be navigated (no IMU samples, times not increasing)."""


@dataclass
class NavResult:
    """Sampled output: times (K,), positions (K,3) m NED, quaternions xyzw body->NED (K,4), one-sigmas of
    the N_STATES error states (K,N), position covariances (K,3,3); the switch's timeline, update records and counts."""
    t_s: np.ndarray
    p_n: np.ndarray
    quat_xyzw: np.ndarray
    sigma: np.ndarray
    cov_p: np.ndarray
    mode: str
    timeline: list[tuple[float, str]]
    durations_s: dict[str, float]
    records: list[UpdateRecord]
    accepted: dict[str, int]
    rejected: dict[str, int]
    resets: dict[str, int]               # runs of max_consecutive_rejections rejections ended by a reset
    processing_s: float                  # wall-clock seconds of the run
    cpu_s: float                         # CPU seconds of the run (what it costs on a machine shared with others)
    notes: list[str] = field(default_factory=list)
    smoothed: Smoothed | None = None     # the RTS smoother's trajectory at the same times (navigate(smooth=True))

    def smoothed_result(self) -> "NavResult":
        """This result with the smoother's positions, attitudes and covariances (the same times, timeline and
        records); itself when it was not smoothed."""
        if self.smoothed is None:
            return self
        sm = self.smoothed
        return replace(self, p_n=sm.p_n, quat_xyzw=sm.quat_xyzw, sigma=sm.sigma, cov_p=sm.cov_p, smoothed=None)

    @property
    def realtime_factor(self) -> float:
        """Seconds of data per wall-clock second of processing."""
        return float(self.t_s[-1] - self.t_s[0]) / max(self.processing_s, 1e-9)

    @property
    def realtime_factor_cpu(self) -> float:
        """Seconds of data per CPU second of processing."""
        return float(self.t_s[-1] - self.t_s[0]) / max(self.cpu_s, 1e-9)


@dataclass
class _Start:
    """The initial state, its velocity sigma, and per gyro axis the bias found over a still start (NaN:
    unknown, the prior applies) with its sigma."""
    state: NavState
    v_sigma: float
    gyro_bias: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    gyro_bias_sigma: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))


def _still_axes(streams: Streams, sel: np.ndarray, config: FilterConfig) -> np.ndarray:
    """Per gyro axis, whether the vehicle kept still about it over the IMU samples `sel`.

    The specific force of every half-second segment must agree with the window's mean within 0.1 m/s^2 (no
    translation; a small wobble allowed), |f| must be g, and a valid DVL report in the window (if any) must
    say under 0.03 m/s. An axis is still when its rate in every segment agrees with the window's mean (to 4
    standard errors plus 2e-4 rad/s) and that mean is bias-sized (under 3 x the bias prior)."""
    f, w, t = streams.imu.f_b[sel], streams.imu.w_b[sel], streams.imu.t_s[sel]
    none = np.zeros(3, bool)
    if len(w) < 40:
        return none
    segments = np.array_split(np.arange(len(w)), max(2, int(round((t[-1] - t[0]) / 0.5))))
    f_mean = f.mean(axis=0)
    if abs(np.linalg.norm(f_mean) - 9.80665) > 0.1 or any(np.abs(f[g].mean(0) - f_mean).max() > 0.1 for g in segments):
        return none
    dvl = streams.dvl
    if dvl is not None:
        inside = dvl.valid & (dvl.t_s >= t[0]) & (dvl.t_s <= t[-1])
        if inside.any() and np.linalg.norm(dvl.v_s[inside], axis=1).max() > 0.03:
            return none
    mean, sd = w.mean(axis=0), w.std(axis=0)
    still = np.abs(mean) < 3 * config.imu.initial_gyro_bias
    for g in segments:
        still &= np.abs(w[g].mean(axis=0) - mean) <= 4 * sd / math.sqrt(len(g)) + 2e-4
    return still


def heading_source(streams: Streams, config: FilterConfig) -> str | None:
    """Where the heading comes from: "attitude" (the autopilot's, when given and use_attitude), else "mag"
    (when given and use_mag), else None."""
    if config.use_attitude and streams.attitude is not None and len(streams.attitude.t_s):
        return "attitude"
    if config.use_mag and streams.mag is not None and len(streams.mag.t_s):
        return "mag"
    return None


def _initial_state(streams: Streams, mounts: dict, config: FilterConfig, notes: list,
                   latitude_deg: float | None = None) -> _Start:
    """Roll and pitch from the mean specific force of the first init_window_s, yaw from the heading source
    (`heading_source`; else 0), depth from the first depth reading, velocity from the first valid DVL report. For each gyro axis about
    which the vehicle keeps still over the first `alignment_s` (long enough that a wave's rocking does not
    pass for a bias), the mean rate less the Earth rate is its bias."""
    imu = streams.imu
    t0 = imu.t_s[0]
    sel = imu.t_s < t0 + config.init_window_s
    f_mean = imu.f_b[sel].mean(axis=0)
    R = level_attitude(f_mean)
    source = heading_source(streams, config)
    if source == "attitude":
        R = level_attitude(f_mean, float(streams.attitude.rpy_rad[0, 2]))
        notes.append("heading from the autopilot's attitude (nav/attitude.csv), not the magnetometer")
    elif source == "mag":
        first = streams.mag.t_s < streams.mag.t_s[0] + config.init_window_s
        yaw = updates.magnetic_heading(R, streams.mag.m_b[first].mean(axis=0),
                                       declination_rad(config), config.mag_offset)
        R = level_attitude(f_mean, yaw)
    else:
        notes.append("no heading (no magnetometer or attitude, or both off): heading 0 at the start defines north")
    p = np.zeros(3)
    if streams.depth is not None and len(streams.depth.t_s):
        p[2] = streams.depth.value[0] - (R @ mounts.get("depth", IDENTITY).l_b)[2]
    k = _gps_at_start(streams, config)
    if k is not None:
        p[:2] = streams.gps.ne_m[k] - (R @ mounts.get("gps", IDENTITY).l_b)[:2]
    v, v_sigma = np.zeros(3), config.unknown_velocity_m_s
    dvl = streams.dvl
    if dvl is not None:
        ok = np.flatnonzero(dvl.valid & (dvl.t_s < t0 + config.init_window_s))
        if len(ok):
            v = R @ mounts.get("dvl", IDENTITY).R_bs @ dvl.v_s[ok[0]]
            v_sigma = config.imu.initial_velocity_m_s
    start = _Start(NavState(p, v, R), v_sigma)
    earth = R.T @ earth_rate_ned(latitude_deg) if latitude_deg is not None and config.earth_rate else np.zeros(3)
    window = imu.t_s < t0 + config.alignment_s
    axes = _still_axes(streams, window, config) if config.alignment_s > 0 else np.zeros(3, bool)
    if axes.any():
        w = imu.w_b[window]
        start.gyro_bias = np.where(axes, w.mean(axis=0) - earth, np.nan)
        start.gyro_bias_sigma = np.where(axes, w.std(axis=0) / math.sqrt(len(w)) + 2e-5, np.nan)
        start.v_sigma = min(v_sigma, config.imu.initial_velocity_m_s)
        notes.append(f"still for the first {config.alignment_s:.1f} s about gyro axes "
                     f"{''.join('xyz'[i] for i in np.flatnonzero(axes))}: bias "
                     f"{np.array2string(start.gyro_bias, precision=5)} rad/s from the mean rate")
    return start


def _first_fix(streams: Streams, config: FilterConfig) -> int | None:
    """Index of the first GPS fix (not a dead-reckoned position), or None."""
    gps = streams.gps
    if gps is None:
        return None
    fixes = (int(k) for k in np.flatnonzero(gps.fix) if config.gps_fix_model(gps.quality_at(k)) is not None)
    return next(fixes, None)


def _gps_at_start(streams: Streams, config: FilterConfig) -> int | None:
    """Index of the first GPS fix when it lies within the first init_window_s, or None."""
    k = _first_fix(streams, config)
    return k if k is not None and streams.gps.t_s[k] < streams.imu.t_s[0] + config.init_window_s else None


def _events(streams: Streams, heading: str | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times, stream codes and indices of every aiding report, in time order (of the `heading` source only)."""
    aids = [(streams.dvl, _DVL), (streams.vision, _VISION), (streams.gps, _GPS), (streams.depth, _DEPTH),
            (streams.mag if heading == "mag" else None, _MAG),
            (streams.attitude if heading == "attitude" else None, _ATTITUDE)]
    parts = [(s.t_s, code) for s, code in aids if s is not None]
    if not parts:
        return np.zeros(0), np.zeros(0, int), np.zeros(0, int)
    t = np.concatenate([p[0] for p in parts])
    code = np.concatenate([np.full(len(p[0]), p[1]) for p in parts])
    idx = np.concatenate([np.arange(len(p[0])) for p in parts])
    order = np.argsort(t, kind="stable")
    return t[order], code[order], idx[order]


class Navigator:
    """The aided INS, fed one item at a time in time order (what both `navigate` and live mode drive):
    `imu(t, f, w)` mechanises up to t, the `dvl`, `vision`, `gps`, `depth` and `mag` methods handle one report
    each (the switch decides whether it is fused), `sample()` records the current state."""

    def __init__(self, start: _Start, t0_s: float, f0_b, w0_b, mounts: dict,
                 config: FilterConfig, mode: str = "auto", latitude_deg: float | None = None,
                 gps_sigma_at_start: float | None = None, gps_quality_at_start: int = 1,
                 position_unknown: bool = False, mag_reference: tuple[float, float] | None = None,
                 smooth: bool = False):
        self.config = config
        strap = Strapdown(latitude_deg, config.gravity_m_s2 or None, config.earth_rate)
        known = np.isfinite(start.gyro_bias)
        self.kf = kf = ErrorStateKF(start.state, config.imu, strap, config.gate_probability,
                                    gyro_bias=np.where(known, start.gyro_bias, 0.0),
                                    max_consecutive_rejections=config.max_consecutive_rejections,
                                    dvl_errors=config.dvl, gps_sigma_m=gps_sigma_at_start or config.gps_sigma_m,
                                    gps_correlation_s=config.gps_correlation_s)
        kf.P[V, V] = np.eye(3) * start.v_sigma ** 2
        kf.P[BG, BG] = np.diag(np.where(known, start.gyro_bias_sigma, config.imu.initial_gyro_bias) ** 2)
        kf.t_s = float(t0_s)
        self.gps_kind = None        # the kind of fix (GpsFixModel.kind) whose correlated error the GPS state holds
        if position_unknown:
            kf.P[0:2, 0:2] = np.eye(2) * config.unknown_position_m ** 2
        if gps_sigma_at_start is not None:
            # the start position is a fix: its error is (corr / sigma_gps) e_g, the share of its kind in the GPS
            # error state (sigma_gps: gps_sigma_at_start), plus its white part
            model = config.gps_fix_model(gps_quality_at_start)
            hdop = gps_sigma_at_start / config.gps_sigma_m
            corr, white = model.sigma_m * hdop, model.white_sigma_m * hdop
            kf.P[0:2, 0:2] = np.eye(2) * (corr ** 2 + white ** 2)
            kf.P[0:2, GE] = kf.P[GE, 0:2] = -np.eye(2) * corr * gps_sigma_at_start
            self.gps_kind = model.kind
        self.policy = AidingPolicy(config.aiding, mode)
        self.mode = mode
        self.lever = {name: mounts.get(name, IDENTITY) for name in ("dvl", "stereo", "depth", "gps")}
        self.last_gps_s = kf.t_s if gps_sigma_at_start is not None else -math.inf
        self._last_imu = (float(t0_s), np.asarray(f0_b, float), np.asarray(w0_b, float))
        incl = inclination_deg(config)
        self.field_n = None if math.isnan(incl) else \
            updates.field_direction(math.degrees(declination_rad(config)), incl)
        self.mag_reference = mag_reference
        self.out: list[tuple] = []
        if smooth:
            kf.recorder = RtsRecorder(np.flatnonzero(np.diag(kf.P) > 0))

    @property
    def t_s(self) -> float:
        return self.kf.t_s

    def imu(self, t_s: float, f_b, w_b) -> bool:
        """Mechanise from the last IMU sample to this one (mean of the two); False (sample ignored) when its time
        does not increase."""
        t0, f0, w0 = self._last_imu
        if not t_s > t0:
            return False
        f_b, w_b = np.asarray(f_b, float), np.asarray(w_b, float)
        self.kf.propagate(0.5 * (f0 + f_b), 0.5 * (w0 + w_b), t_s - t0)
        self.kf.t_s = float(t_s)
        self._last_imu = (float(t_s), f_b, w_b)
        return True

    def depth(self, t_s: float, depth_m: float) -> None:
        m = updates.depth(self.kf, depth_m, self.config.depth_sigma_m, self.lever["depth"])
        self.kf.update(m.kind, m.y, m.H, m.R, t_s)

    def mag(self, t_s: float, m_b) -> None:
        cfg = self.config
        if cfg.use_mag and self.mag_reference is not None and self._mag_disturbed(np.asarray(m_b, float)):
            self.kf.rejected["mag_disturbed"] = self.kf.rejected.get("mag_disturbed", 0) + 1
            return
        if cfg.use_mag and self.field_n is not None:
            m = updates.magnetic_field(self.kf, m_b, self.field_n, cfg.mag_direction_sigma, cfg.mag_offset)
            self.kf.update(m.kind, m.y, m.H, m.R, t_s)
        elif cfg.use_mag:
            h = updates.magnetic_heading(self.kf.nav.R_nb, m_b, declination_rad(cfg), cfg.mag_offset)
            m = updates.heading(self.kf, h, cfg.mag_sigma_rad)
            self.kf.update(m.kind, m.y, m.H, m.R, t_s)

    def attitude(self, t_s: float, heading_rad: float) -> None:
        """The autopilot's heading (rad from north towards east)."""
        m = updates.heading(self.kf, heading_rad, self.config.attitude_heading_sigma_rad, "attitude")
        self.kf.update(m.kind, m.y, m.H, m.R, t_s)

    def _mag_disturbed(self, m_b: np.ndarray) -> bool:
        """Whether a sample's magnitude or inclination (levelled with the filter's attitude) is off the
        reference (magnitude, inclination deg) by more than mag_max_magnitude_error (relative) or
        mag_max_inclination_error_deg: a field bent by iron nearby, whose heading cannot be trusted."""
        magnitude, incl_ref = self.mag_reference
        m = m_b - np.asarray(self.config.mag_offset, float)
        norm = float(np.linalg.norm(m))
        m_n = self.kf.nav.R_nb @ m
        incl = math.degrees(math.atan2(m_n[2], math.hypot(m_n[0], m_n[1])))
        c = self.config
        return (c.mag_max_magnitude_error > 0 and abs(norm / magnitude - 1.0) > c.mag_max_magnitude_error) or \
            (c.mag_max_inclination_error_deg > 0 and abs(incl - incl_ref) > c.mag_max_inclination_error_deg)

    def dvl(self, t_s: float, v_s, cov, valid: bool, altitude_m: float | None) -> bool:
        """A DVL report (velocity in the DVL frame); True when it was fused."""
        usable = dvl_usable(valid, altitude_m, self.config.aiding)
        self.policy.report(Source.DVL, t_s, usable)
        active = self.policy.active(t_s)
        # at the surface GPS fixes the position and a DVL with bottom lock still gives the velocity
        if not (usable and (active == Source.DVL or (active == Source.GPS and self.policy.available(Source.DVL, t_s)))):
            return False
        m = updates.sensor_velocity(self.kf, "dvl", v_s, cov, self.lever["dvl"])
        return self.kf.update(m.kind, m.y, m.H, m.R, t_s)

    def vision(self, t_s: float, v_c, cov, valid: bool, inliers: int) -> bool:
        """A vision velocity (camera frame); True when it was fused."""
        usable = vision_usable(valid, inliers, self.config.aiding)
        self.policy.report(Source.VISION, t_s, usable)
        if not (usable and self.policy.active(t_s) == Source.VISION):
            return False
        cov = cov + np.eye(3) * self.config.vision_sigma_floor_m_s ** 2
        m = updates.sensor_velocity(self.kf, "vision", v_c, cov, self.lever["stereo"])
        return self.kf.update(m.kind, m.y, m.H, m.R, t_s)

    def gps(self, t_s: float, ne_m, fix: bool, sigma_m: float, quality: int = 1) -> bool:
        """A GPS fix (north, east in the local frame; sigma_m: gps_sigma_m times its HDOP; GGA `quality`, whose
        error model FilterConfig.gps_fix_model gives); True when fused. A dead-reckoned position (quality 6) is
        never fused: it is counted as rejected ("gps_estimated")."""
        model = self.config.gps_fix_model(quality)
        if fix and model is None:
            self.kf.rejected["gps_estimated"] = self.kf.rejected.get("gps_estimated", 0) + 1
        usable = model is not None and gps_usable(fix, float(self.kf.nav.p_n[2]), self.config.aiding)
        self.policy.report(Source.GPS, t_s, usable)
        if not (usable and self.policy.active(t_s) == Source.GPS) or t_s - self.last_gps_s < self.config.gps_interval_s:
            return False
        self.last_gps_s = t_s
        if model.kind != self.gps_kind:
            self._restart_gps_error(model.kind)
        hdop = sigma_m / self.config.gps_sigma_m
        m = updates.gps_position(self.kf, ne_m, model.white_sigma_m * hdop, self.lever["gps"],
                                 model.sigma_m * hdop / self.kf.gps_sigma_m)
        return self.kf.update(m.kind, m.y, m.H, m.R, t_s)

    def _restart_gps_error(self, kind: str) -> None:
        """A fix of another kind (RTK after autonomous, autonomous after RTK...) has an error of its own,
        independent of the last kind's: the GPS error state is marginalised out (its estimate and correlations
        dropped, the position's estimate and covariance kept) and starts again from its prior."""
        kf = self.kf
        kf.flush()
        kf.gps_bias[:] = 0.0
        Phi = np.eye(N_STATES)
        Phi[GE, GE] = 0.0
        P_next = Phi @ kf.P @ Phi
        P_next[GE, GE] = np.eye(2) * kf.gps_sigma_m ** 2
        kf.transition(Phi, P_next)
        self.gps_kind = kind

    def sample(self) -> None:
        """Record the state now: time, position, attitude, one-sigmas, position covariance."""
        kf = self.kf
        kf.flush()
        self.policy.active(kf.t_s)
        self.out.append((kf.t_s, kf.nav.p_n.copy(), kf.nav.R_nb.copy(), kf.sigma, kf.P[P, P].copy()))
        if kf.recorder is not None:
            kf.recorder.node(kf.nav.p_n, kf.nav.R_nb, kf.P)

    def result(self, processing_s: float = 0.0, cpu_s: float = 0.0, notes=()) -> NavResult:
        t, p, R, sig, cov = (np.array(x) for x in zip(*self.out))
        kf, policy = self.kf, self.policy
        smoothed = None if kf.recorder is None else smooth(kf.recorder, sig)
        return NavResult(t, p, Rotation.from_matrix(R).as_quat(), sig, cov, self.mode,
                         [(tt, s.value) for tt, s in policy.timeline], policy.durations(float(kf.t_s)), kf.records,
                         dict(kf.accepted), dict(kf.rejected), dict(kf.resets), processing_s, cpu_s, list(notes),
                         smoothed)


def mag_reference(streams: Streams, config: FilterConfig, R_nb0: np.ndarray) -> tuple[float, float] | None:
    """(magnitude, inclination deg) a magnetometer sample is checked against: the median magnitude of the
    stream, and the site's inclination (the model's, when resolved) or the one measured over the first
    init_window_s with the initial attitude R_nb0. None without a magnetometer or with the check off."""
    mag = streams.mag
    if mag is None or len(mag.t_s) == 0 or not config.use_mag or \
            (config.mag_max_magnitude_error == 0 and config.mag_max_inclination_error_deg == 0):
        return None
    m = mag.m_b - np.asarray(config.mag_offset, float)
    incl = inclination_deg(config)
    if math.isnan(incl):
        m_n = R_nb0 @ np.median(m[mag.t_s < mag.t_s[0] + config.init_window_s], axis=0)
        incl = math.degrees(math.atan2(m_n[2], math.hypot(m_n[0], m_n[1])))
    return float(np.median(np.linalg.norm(m, axis=1))), incl


def start_navigator(streams: Streams, mounts: dict, config: FilterConfig, mode: str = "auto",
                    latitude_deg: float | None = None, notes: list | None = None, smooth: bool = False) -> Navigator:
    """A Navigator initialised from the first init_window_s of `streams` (see _initial_state), at the first
    IMU sample; with `smooth`, recording for the RTS smoother (offline only: it keeps kB per output sample)."""
    notes = [] if notes is None else notes
    start = _initial_state(streams, mounts, config, notes, latitude_deg)
    k = _gps_at_start(streams, config)
    gps, imu = streams.gps, streams.imu
    later = k is None and _first_fix(streams, config) is not None
    if later:
        notes.append(f"no GPS fix at the start but later ones: the start position is unknown among them "
                     f"(+- {config.unknown_position_m:g} m horizontally until the first fix)")
    return Navigator(start, imu.t_s[0], imu.f_b[0], imu.w_b[0], mounts, config, mode, latitude_deg,
                     None if k is None else float(gps.sigma_m[k]), 1 if k is None else gps.quality_at(k), later,
                     mag_reference(streams, config, start.state.R_nb), smooth)


def navigate(streams: Streams, mounts: dict[str, Lever], config: FilterConfig = FilterConfig(), mode: str = "auto",
             latitude_deg: float | None = None, smooth: bool = False) -> NavResult:
    """Run the aided INS over `streams` with the sensor `mounts` (names dvl, stereo, depth, gps); with `smooth`,
    the RTS smoother's trajectory too (`NavResult.smoothed`)."""
    started, started_cpu = time.perf_counter(), time.process_time()
    imu = streams.imu
    if len(imu.t_s) < 2:
        raise NavInputError("fewer than two IMU samples: nothing to navigate")
    if np.any(np.diff(imu.t_s) <= 0):
        raise NavInputError("IMU times do not increase (the readers should have dropped such samples)")
    notes: list[str] = []
    nav = start_navigator(streams, mounts, config, mode, latitude_deg, notes, smooth)
    s = streams
    handlers = {
        _DEPTH: lambda i, t: nav.depth(t, float(s.depth.value[i])),
        _MAG: lambda i, t: nav.mag(t, s.mag.m_b[i]),
        _ATTITUDE: lambda i, t: nav.attitude(t, float(s.attitude.rpy_rad[i, 2])),
        _DVL: lambda i, t: nav.dvl(t, s.dvl.v_s[i], s.dvl.cov[i], bool(s.dvl.valid[i]),
                                   None if s.dvl.altitude_m is None else float(s.dvl.altitude_m[i])),
        _VISION: lambda i, t: nav.vision(t, s.vision.v_s[i], s.vision.cov[i], bool(s.vision.valid[i]),
                                         0 if s.vision.inliers is None else int(s.vision.inliers[i])),
        _GPS: lambda i, t: nav.gps(t, s.gps.ne_m[i], bool(s.gps.fix[i]), float(s.gps.sigma_m[i]),
                                   s.gps.quality_at(i)),
    }
    ev_t, ev_code, ev_idx = _events(streams, heading_source(streams, config))
    j = int(np.searchsorted(ev_t, imu.t_s[0], side="left"))    # reports before the first sample are skipped
    period = 1.0 / config.output_rate_hz if config.output_rate_hz > 0 else 0.0
    next_out = imu.t_s[0]
    t, f, w = imu.t_s, imu.f_b, imu.w_b
    for i in range(1, len(t)):
        nav.imu(t[i], f[i], w[i])
        while j < len(ev_t) and ev_t[j] <= t[i]:
            handlers[int(ev_code[j])](int(ev_idx[j]), float(ev_t[j]))
            j += 1
        if t[i] >= next_out or i == len(t) - 1:
            nav.sample()
            next_out = max(next_out + period, t[i]) if period else t[i]
    return nav.result(time.perf_counter() - started, time.process_time() - started_cpu, notes)
