"""Synthetic navigation runs with exact truth, for the filter's tests and benchmarks.

A smooth trajectory (quintic splines through NED positions and roll/pitch/yaw keyframes) gives, by exact
derivatives, the specific force f_b = R_bn (a_n - g_n) and the body rate from the Euler-angle rates.
Sensors sample it with white noise and (IMU) constant plus random-walk biases:
DVL velocity at its mount (valid only within its altitude range over a flat seabed), vision velocity of
the camera (usable only within `vision_max_altitude_m`), depth, magnetometer and, at the surface, GPS.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import make_interp_spline
from scipy.spatial.transform import Rotation

from visnav.nav.streams import GpsStream, ImuStream, MagStream, ScalarStream, Streams, VelocityStream
from visnav.nav.updates import Lever

G_M_S2 = 9.80665


@dataclass(frozen=True)
class SensorGrade:
    """Noise of the synthetic sensors (densities per sqrt(Hz), sigmas per sample)."""
    imu_rate_hz: float = 100.0
    accel_noise: float = 0.002          # m/s^2/sqrt(Hz)
    gyro_noise: float = 2e-4            # rad/s/sqrt(Hz)
    accel_bias_sigma: float = 0.02      # m/s^2, initial bias draw
    gyro_bias_sigma: float = 5e-4       # rad/s
    accel_bias_walk: float = 5e-5       # m/s^3/sqrt(Hz)
    gyro_bias_walk: float = 1e-6        # rad/s^2/sqrt(Hz)
    dvl_rate_hz: float = 5.0
    dvl_sigma_m_s: float = 0.005
    dvl_min_altitude_m: float = 0.5
    dvl_max_altitude_m: float = 50.0
    vision_rate_hz: float = 5.0
    vision_sigma_m_s: float = 0.005
    vision_max_altitude_m: float = 4.0
    depth_rate_hz: float = 10.0
    depth_sigma_m: float = 0.02
    mag_rate_hz: float = 10.0
    mag_sigma: float = 0.005            # per component, field of unit norm
    gps_rate_hz: float = 1.0
    gps_sigma_m: float = 1.5


class Motion:
    """Body pose over time from keyframes: times (K,), NED positions (K, 3) m, roll/pitch/yaw (K, 3) rad."""

    def __init__(self, t_s, ned_m, rpy_rad, degree: int = 5):
        t = np.asarray(t_s, float)
        self.t0, self.t1 = t[0], t[-1]
        self.pos = make_interp_spline(t, np.asarray(ned_m, float), k=degree, bc_type="clamped" if degree == 3 else None)
        self.rpy = make_interp_spline(t, np.unwrap(np.asarray(rpy_rad, float), axis=0), k=degree)

    def sample(self, t_s: np.ndarray):
        """Position (N,3), velocity (N,3), acceleration (N,3) in NED; R_nb (N,3,3); body rate (N,3) rad/s."""
        p, v, a = self.pos(t_s), self.pos(t_s, 1), self.pos(t_s, 2)
        e, de = self.rpy(t_s), self.rpy(t_s, 1)
        R = Rotation.from_euler("ZYX", e[:, ::-1]).as_matrix()
        r, th = e[:, 0], e[:, 1]
        dr, dth, dy = de.T
        w = np.stack([dr - dy * np.sin(th),
                      dth * np.cos(r) + dy * np.cos(th) * np.sin(r),
                      -dth * np.sin(r) + dy * np.cos(th) * np.cos(r)], axis=1)
        return p, v, a, R, w


@dataclass
class SyntheticRun:
    streams: Streams
    truth_t_s: np.ndarray
    truth_p_n: np.ndarray
    truth_R_nb: np.ndarray
    mounts: dict            # name -> Lever
    accel_bias: np.ndarray  # (N, 3) truth, body
    gyro_bias: np.ndarray


def _times(t0, t1, rate_hz):
    return np.arange(t0, t1, 1.0 / rate_hz)


def _walk(rng, n, dt, sigma0, density):
    steps = rng.normal(0.0, density * np.sqrt(dt), (n, 3))
    return rng.normal(0.0, sigma0, 3) + np.cumsum(steps, axis=0)


DEFAULT_MOUNTS = {
    "dvl": Lever(np.eye(3), np.array([-0.1, 0.0, 0.15])),
    # downward camera, image top towards the bow: R_body_camera = Rz(90 deg)
    "stereo": Lever(Rotation.from_euler("z", 90, degrees=True).as_matrix(), np.array([0.3, 0.0, 0.2])),
    "depth": Lever(np.eye(3), np.array([0.0, 0.0, -0.1])),
    "gps": Lever(np.eye(3), np.array([0.0, 0.0, -0.3])),
}


def simulate(motion: Motion, seabed_depth_m: float, grade: SensorGrade = SensorGrade(), seed: int = 0,
             t_start_s: float = 1.7e9, mounts: dict | None = None, field_ned=None,
             sensors=("dvl", "vision", "depth", "mag", "gps"), dvl_outages=(), mag_hard_iron=(0.0, 0.0, 0.0)) -> SyntheticRun:
    """Sample `motion` (its times are seconds from t_start_s) with the sensors of `grade`. The magnetometer sees
    `field_ned` (NED, any unit; default a unit field of inclination 60 deg pointing north) plus `mag_hard_iron`
    (body); the DVL has no bottom lock inside the (start, end) intervals of `dvl_outages` (s of motion time)."""
    rng = np.random.default_rng(seed)
    mounts = dict(DEFAULT_MOUNTS if mounts is None else mounts)
    g_n = np.array([0.0, 0.0, G_M_S2])
    ti = _times(motion.t0, motion.t1, grade.imu_rate_hz)
    dt = 1.0 / grade.imu_rate_hz
    p, v, a, R, w = motion.sample(ti)
    b_a = _walk(rng, len(ti), dt, grade.accel_bias_sigma, grade.accel_bias_walk)
    b_g = _walk(rng, len(ti), dt, grade.gyro_bias_sigma, grade.gyro_bias_walk)
    f = np.einsum("nji,nj->ni", R, a - g_n) + b_a + rng.normal(0, grade.accel_noise / np.sqrt(dt), (len(ti), 3))
    wm = w + b_g + rng.normal(0, grade.gyro_noise / np.sqrt(dt), (len(ti), 3))
    streams = Streams(ImuStream(ti + t_start_s, f, wm))

    def velocity_of(name, rate, sigma):
        t = _times(motion.t0, motion.t1, rate)
        p_, v_, _, R_, w_ = motion.sample(t)
        lever = mounts[name]
        v_b = np.einsum("nji,nj->ni", R_, v_) + np.cross(w_, lever.l_b)
        v_s = v_b @ lever.R_bs + rng.normal(0, sigma, (len(t), 3))
        altitude = seabed_depth_m - (p_[:, 2] + (R_ @ lever.l_b)[:, 2])
        cov = np.broadcast_to(np.eye(3) * sigma ** 2, (len(t), 3, 3)).copy()
        return t, v_s, cov, altitude

    if "dvl" in sensors:
        t, v_s, cov, alt = velocity_of("dvl", grade.dvl_rate_hz, grade.dvl_sigma_m_s)
        valid = (alt >= grade.dvl_min_altitude_m) & (alt <= grade.dvl_max_altitude_m)
        for t_a, t_b in dvl_outages:
            valid &= ~((t >= t_a) & (t < t_b))
        v_s[~valid] = 0.0      # what an A50 without lock reports: zeros that must never be fused
        streams.dvl = VelocityStream(t + t_start_s, v_s, cov, valid, np.where(valid, alt, -1.0))
    if "vision" in sensors:
        t, v_s, cov, alt = velocity_of("stereo", grade.vision_rate_hz, grade.vision_sigma_m_s)
        ok = alt <= grade.vision_max_altitude_m
        streams.vision = VelocityStream(t + t_start_s, v_s, cov, ok, None, np.where(ok, 200, 0))
    if "depth" in sensors:
        t = _times(motion.t0, motion.t1, grade.depth_rate_hz)
        p_, _, _, R_, _ = motion.sample(t)
        d = p_[:, 2] + (R_ @ mounts["depth"].l_b)[:, 2] + rng.normal(0, grade.depth_sigma_m, len(t))
        streams.depth = ScalarStream(t + t_start_s, d)
    if "mag" in sensors:
        t = _times(motion.t0, motion.t1, grade.mag_rate_hz)
        _, _, _, R_, _ = motion.sample(t)
        incl = np.radians(60.0)
        m_n = np.array([np.cos(incl), 0.0, np.sin(incl)]) if field_ned is None else np.asarray(field_ned, float)
        m_b = np.einsum("nji,j->ni", R_, m_n) + np.asarray(mag_hard_iron, float) \
            + rng.normal(0, grade.mag_sigma * np.linalg.norm(m_n), (len(t), 3))
        streams.mag = MagStream(t + t_start_s, m_b)
    if "gps" in sensors:
        t = _times(motion.t0, motion.t1, grade.gps_rate_hz)
        p_, _, _, R_, _ = motion.sample(t)
        ant = p_ + R_ @ mounts["gps"].l_b
        fix = ant[:, 2] < 0.05          # antenna out of the water
        ne = ant[:, :2] + rng.normal(0, grade.gps_sigma_m, (len(t), 2))
        streams.gps = GpsStream(t + t_start_s, ne, fix, np.full(len(t), grade.gps_sigma_m))
    return SyntheticRun(streams, ti + t_start_s, p, R, mounts, b_a, b_g)


def transect_motion(length_m: float = 200.0, speed_m_s: float = 0.5, altitude_m: float = 1.5,
                    low_altitude_m: float = 0.3, seabed_depth_m: float = 20.0, low_share: float = 1 / 3,
                    sway_m: float = 2.0) -> Motion:
    """A near-seabed transect north-east-wards: at `altitude_m`, dropping to `low_altitude_m` (inside the
    DVL's blanking range) for the middle `low_share` of the distance, with a gentle lateral S-curve and
    small roll/pitch oscillations. Starts and ends in steady motion at the transect's depth."""
    duration = length_m / speed_m_s
    t = np.linspace(0.0, duration, int(duration / 5) + 1)
    s = speed_m_s * t
    lateral = sway_m * np.sin(2 * np.pi * s / length_m * 2)
    heading = np.radians(30.0)
    north = s * np.cos(heading) - lateral * np.sin(heading)
    east = s * np.sin(heading) + lateral * np.cos(heading)
    frac = s / length_m
    lo, hi = 0.5 - low_share / 2, 0.5 + low_share / 2
    # altitude: a smooth step down for the middle share (ramps over 5 % of the distance)
    ramp = np.clip((frac - (lo - 0.05)) / 0.05, 0, 1) * np.clip(((hi + 0.05) - frac) / 0.05, 0, 1)
    alt = altitude_m + (low_altitude_m - altitude_m) * (3 * ramp ** 2 - 2 * ramp ** 3)
    down = seabed_depth_m - alt
    yaw = np.unwrap(np.arctan2(np.gradient(east, s), np.gradient(north, s)))
    roll = np.radians(2.0) * np.sin(2 * np.pi * t / 23.0)
    pitch = np.radians(1.5) * np.sin(2 * np.pi * t / 31.0)
    return Motion(t, np.stack([north, east, down], 1), np.stack([roll, pitch, yaw], 1))


def tank_motion(laps: int = 3, size_m=(4.0, 2.0), speed_m_s: float = 0.2, depth_m: float = 1.0,
                margin_m: float = 0.5) -> Motion:
    """Laps of a rounded rectangle (a superellipse, exponent 4) inside a tank of `size_m` (north x east), at
    constant depth, heading along the path."""
    a, b = size_m[0] / 2 - margin_m, size_m[1] / 2 - margin_m
    th = np.linspace(0, 2 * np.pi * laps, 200 * laps + 1)
    c, s = np.cos(th), np.sin(th)
    north = size_m[0] / 2 + a * np.sign(c) * np.abs(c) ** 0.5
    east = size_m[1] / 2 + b * np.sign(s) * np.abs(s) ** 0.5
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(north), np.diff(east)))])
    t = arc / speed_m_s
    yaw = np.unwrap(np.arctan2(np.gradient(east, arc), np.gradient(north, arc)))
    zeros = np.zeros(len(t))
    return Motion(t, np.stack([north, east, zeros + depth_m], 1), np.stack([zeros, zeros, yaw], 1))


def write_dive(run: SyntheticRun, folder, name: str = "synthetic", vision_csv: str | None = "VEL.csv",
               origin_lat_lon: tuple[float, float] | None = None) -> Path:
    """Write `run` as a dive folder (dive.toml, nav/imu.csv, nav/dvl.jsonl, nav/depth.csv, nav/mag.csv,
    truth/trajectory.tum), nav/gps.nmea (GGA, when the run has GPS and `origin_lat_lon` is given: the
    geodetic origin of its local frame, not written to dive.toml) and the vision velocities as `vision_csv`
    (the columns of `visnav odometry --velocities`) in the folder; returns the folder."""
    from stereo_rig.core.geodesy import ned_to_geodetic
    from stereo_rig.dive import info as paths
    from stereo_rig.dive.depth import write_depth_csv
    from stereo_rig.dive.dvl import velocity_message, write_dvl_jsonl
    from stereo_rig.dive.gps import gga_sentence, write_gps_nmea
    from stereo_rig.dive.imu import write_imu_csv
    from stereo_rig.dive.info import DiveInfo, Mount, write_dive_info
    from stereo_rig.dive.mag import write_mag_csv
    from stereo_rig.dive.velocities import VelocityRow, write_velocities
    from stereo_rig.core.trajectory import Trajectory, write_tum

    folder = Path(folder)
    s = run.streams
    sensors = {"imu": Mount()}
    for name_, lever in run.mounts.items():
        rpy = Rotation.from_matrix(lever.R_bs).as_euler("ZYX", degrees=True)[::-1]
        sensors[name_] = Mount(tuple(float(x) for x in lever.l_b), tuple(float(x) for x in rpy))
    written = ("dvl", "depth", "mag") + (("gps",) if s.gps is not None and origin_lat_lon is not None else ())
    for name_ in written:                    # every stream written is declared (the format's rule)
        sensors.setdefault(name_, Mount())
    write_dive_info(folder, DiveInfo(name, float(s.imu.t_s[0]), sensors=sensors))
    write_imu_csv(folder / paths.IMU, s.imu.t_s, s.imu.f_b, s.imu.w_b, fmt="%.6f")
    since = np.diff(s.dvl.t_s, prepend=s.dvl.t_s[0])
    write_dvl_jsonl(folder / paths.DVL, [
        {**velocity_message(float(t), s.dvl.v_s[k], bool(s.dvl.valid[k]), float(s.dvl.altitude_m[k]), 0.002,
                            s.dvl.cov[k], since_last_s=float(since[k])), "host_time_s": float(t) + 0.003}
        for k, t in enumerate(s.dvl.t_s)])
    write_depth_csv(folder / paths.DEPTH, s.depth.t_s, s.depth.value, fmt="%.6f")
    write_mag_csv(folder / paths.MAG, s.mag.t_s, s.mag.m_b, fmt="%.6f")
    write_tum(folder / paths.TRUTH, Trajectory(run.truth_t_s, run.truth_p_n,
                                               Rotation.from_matrix(run.truth_R_nb).as_quat()),
              source="visnav nav synthetic run: true body FRD pose in the run's local NED (m)")
    if s.gps is not None and origin_lat_lon is not None:
        lat, lon = ned_to_geodetic(s.gps.ne_m[:, 0], s.gps.ne_m[:, 1], origin_lat_lon)
        write_gps_nmea(folder / paths.GPS, [(t, gga_sentence(float(t), lat[k], lon[k], quality=int(fix), hdop=1.0))
                                            for k, (t, fix) in enumerate(zip(s.gps.t_s, s.gps.fix))])
    if vision_csv and s.vision is not None:
        v, nan3 = s.vision, np.full(3, np.nan)
        write_velocities(folder / vision_csv, [
            VelocityRow(float(t), np.concatenate([v.v_s[k], nan3]), np.concatenate([np.diag(v.cov[k]), nan3]),
                        int(v.inliers[k]), bool(v.valid[k]), 1.0 if v.valid[k] else 0.0, "measured")
            for k, t in enumerate(v.t_s)])
    return folder


def matched_config(grade: SensorGrade = SensorGrade(), **filter_keys):
    """A FilterConfig whose noise model is the synthetic sensors' (what a well-tuned filter would use)."""
    from dataclasses import replace

    from visnav.nav.eskf import ImuNoise
    from visnav.nav.filter_config import FilterConfig

    imu = ImuNoise(accel_noise=grade.accel_noise, gyro_noise=grade.gyro_noise,
                   accel_bias_walk=grade.accel_bias_walk, gyro_bias_walk=grade.gyro_bias_walk,
                   initial_accel_bias=grade.accel_bias_sigma, initial_gyro_bias=grade.gyro_bias_sigma)
    heading_sigma = grade.mag_sigma / np.cos(np.radians(60.0))   # horizontal share of the unit field
    base = FilterConfig(imu=imu, depth_sigma_m=grade.depth_sigma_m, dvl_sigma_m_s=grade.dvl_sigma_m_s,
                        dvl_sigma_floor_m_s=0.0, vision_sigma_floor_m_s=1e-4, mag_sigma_rad=float(heading_sigma),
                        gps_sigma_m=grade.gps_sigma_m)
    return replace(base, **filter_keys)
