"""Navigation without strapdown, for logs whose IMU is too slow to integrate (an ArduSub tlog streams RAW_IMU
at 2 Hz): the autopilot's attitude, the velocity reports (DVL, else vision) and depth, GPS fixes at the surface.

The horizontal position is a two-state Kalman filter: between reports it moves by the last usable velocity,
rotated into NED by the attitude at that time, with the report's covariance (plus a floor) integrated as
process noise (correlated over VELOCITY_ERROR_CORRELATION_S); with no usable velocity for `aiding.timeout_s` it stands still while its variance grows with
`unknown_velocity_m_s` times the time since (an unknown constant velocity); a usable GPS fix is a position update (its white and correlated parts
added: this filter has no GPS error state). Depth is the depth sensor's, interpolated. The aiding switch is
the INS's (`aiding.AidingPolicy`), so the timeline reads the same. Output: the NavResult of the INS, with
only the position one-sigmas known (the other error states NaN).
"""
from __future__ import annotations

import math
import time

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from visnav.nav.aiding import AidingPolicy, Source, dvl_usable, gps_usable, vision_usable
from visnav.nav.eskf import N_STATES
from visnav.nav.filter_config import FilterConfig
from visnav.nav.navigate import NavInputError, NavResult
from visnav.nav.streams import Streams
from visnav.nav.updates import IDENTITY

VELOCITY_ERROR_CORRELATION_S = 1.0   # scale, misalignment and attitude errors hold over seconds, not one report


class _Position:
    """North, east (m) and their 2x2 covariance, moved by a velocity and corrected by fixes."""

    def __init__(self, sigma_m: float):
        self.p, self.P = np.zeros(2), np.eye(2) * sigma_m ** 2
        self.accepted = {"gps": 0, "dvl": 0, "vision": 0}
        self.coast_s = 0.0

    def move(self, v_ne: np.ndarray | None, cov_ne: np.ndarray, dt: float) -> None:
        """Move by v_ne (m/s) for dt s; the velocity's error (covariance cov_ne) taken as correlated over
        VELOCITY_ERROR_CORRELATION_S, so the position variance grows by cov_ne * dt * that time. Without a
        velocity (None) the position stands and its error grows as an unknown constant velocity's (cov_ne) would:
        linearly with the time since the velocity was lost."""
        if v_ne is None:
            self.P = self.P + cov_ne * ((self.coast_s + dt) ** 2 - self.coast_s ** 2)
            self.coast_s += dt
            return
        self.coast_s = 0.0
        self.p = self.p + v_ne * dt
        self.P = self.P + cov_ne * dt * VELOCITY_ERROR_CORRELATION_S

    def fix(self, ne: np.ndarray, sigma_m: float) -> None:
        S = self.P + np.eye(2) * sigma_m ** 2
        K = self.P @ np.linalg.inv(S)
        self.p = self.p + K @ (ne - self.p)
        self.P = (np.eye(2) - K) @ self.P
        self.accepted["gps"] += 1
        self.coast_s = 0.0


def _velocity_events(streams: Streams, mounts: dict, config: FilterConfig) -> list:
    """(t_s, source, v_body (3,), cov_body (3,3), usable) of every DVL and vision report, in time order."""
    events = []
    for source, s, lever in ((Source.DVL, streams.dvl, mounts.get("dvl", IDENTITY)),
                             (Source.VISION, streams.vision, mounts.get("stereo", IDENTITY))):
        if s is None:
            continue
        for k in range(len(s.t_s)):
            if source == Source.DVL:
                alt = None if s.altitude_m is None else float(s.altitude_m[k])
                usable = dvl_usable(bool(s.valid[k]), alt, config.aiding)
            else:
                usable = vision_usable(bool(s.valid[k]), 0 if s.inliers is None else int(s.inliers[k]), config.aiding)
            R = lever.R_bs
            events.append((float(s.t_s[k]), source, R @ s.v_s[k], R @ s.cov[k] @ R.T, usable))
    return sorted(events, key=lambda e: e[0])


def dead_reckon(streams: Streams, mounts: dict, config: FilterConfig, mode: str = "auto") -> NavResult:
    """The run described in the module text, sampled at `output_rate_hz` over the attitude stream's span."""
    started, started_cpu = time.perf_counter(), time.process_time()
    att = streams.attitude
    if att is None or len(att.t_s) < 2:
        raise NavInputError("no attitude stream: without it a slow IMU cannot be navigated")
    t_att, keep = np.unique(att.t_s, return_index=True)
    rotation = Slerp(t_att, Rotation.from_euler("ZYX", att.rpy_rad[keep][:, ::-1]))
    period = 1.0 / config.output_rate_hz if config.output_rate_hz > 0 else 0.1
    t_out = np.arange(t_att[0], t_att[-1], period)
    gps = streams.gps
    fixes = [] if gps is None else [(float(gps.t_s[k]), k) for k in range(len(gps.t_s))]
    first_fix = next((t for t, k in fixes if gps.fix[k]), None)
    # the start defines the horizontal frame, unless fixes come later: then it lies somewhere among them
    later = first_fix is not None and first_fix > t_att[0] + config.init_window_s
    policy, pos = AidingPolicy(config.aiding, mode), _Position(config.unknown_position_m if later else 0.0)
    events = sorted([(e[0], "velocity", e) for e in _velocity_events(streams, mounts, config)] +
                    [(t, "gps", k) for t, k in fixes], key=lambda x: x[0])
    depth = streams.depth
    v_ne, cov_ne, last_t = np.zeros(2), np.eye(2) * config.unknown_velocity_m_s ** 2, t_att[0]
    out_p, out_cov, j = [], [], 0
    for t in t_out:
        while j < len(events) and events[j][0] <= t:
            te, kind, item = events[j]
            j += 1
            if te < t_att[0]:
                continue
            pos.move(*_velocity(policy, te, v_ne, cov_ne, config), te - last_t)
            last_t = te
            if kind == "gps":
                z = float(np.interp(te, depth.t_s, depth.value)) if depth is not None else 0.0
                usable = bool(gps.fix[item]) and gps_usable(True, z, config.aiding)
                policy.report(Source.GPS, te, usable)
                if usable and policy.active(te) == Source.GPS:
                    model = config.gps_fix_model(gps.quality_at(item))
                    hdop = float(gps.sigma_m[item]) / config.gps_sigma_m
                    if model is not None:
                        pos.fix(gps.ne_m[item], math.hypot(model.sigma_m, model.white_sigma_m) * hdop)
            else:
                _, source, v_b, cov_b, usable = item
                policy.report(source, te, usable)
                if usable and policy.active(te) == source:
                    R = rotation(te).as_matrix()
                    v_ne = (R @ v_b)[:2]
                    floor = config.dvl_sigma_floor_m_s if source == Source.DVL else config.vision_sigma_floor_m_s
                    cov_ne = (R @ cov_b @ R.T)[:2, :2] + np.eye(2) * floor ** 2
                    pos.accepted[source.value] += 1
        pos.move(*_velocity(policy, t, v_ne, cov_ne, config), t - last_t)
        last_t = t
        d = float(np.interp(t, depth.t_s, depth.value)) if depth is not None else 0.0
        out_p.append([*pos.p, d])
        c = np.zeros((3, 3))
        c[:2, :2] = pos.P
        c[2, 2] = config.depth_sigma_m ** 2 if depth is not None else math.inf
        out_cov.append(c)
    return _result(t_out, out_p, out_cov, rotation, policy, pos, mode, started, started_cpu)


def _velocity(policy: AidingPolicy, t: float, v_ne, cov_ne, config: FilterConfig):
    """The velocity to move by at t and its covariance: the last usable one while a velocity source is active,
    else None with the covariance of an unknown velocity."""
    if policy.active(t) in (Source.DVL, Source.VISION):
        return v_ne, cov_ne
    return None, np.eye(2) * config.unknown_velocity_m_s ** 2


def _result(t_out, out_p, out_cov, rotation, policy, pos, mode, started, started_cpu) -> NavResult:
    p, cov = np.array(out_p), np.array(out_cov)
    sigma = np.full((len(t_out), N_STATES), np.nan)
    sigma[:, :3] = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    accepted = {k: v for k, v in pos.accepted.items() if v}
    note = ("dead reckoning on the autopilot's attitude (the IMU is too slow for strapdown): position from the "
            "velocity reports and GPS fixes, depth from the depth sensor")
    return NavResult(t_out, p, rotation(t_out).as_quat(), sigma, cov, mode,
                     [(t, s.value) for t, s in policy.timeline], policy.durations(float(t_out[-1])), [],
                     accepted, {}, {}, time.perf_counter() - started, time.process_time() - started_cpu, [note])
