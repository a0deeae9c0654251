"""Navigation sensors of the simulator with datasheet-like error models: IMU, Water Linked A50 DVL, pressure
depth, GPS and magnetometer.

Each sensor has a config section (its mount in the body frame FRD plus its error parameters; `ERRORS` lists
the fields that `without_errors` zeroes) and a function sampling it along a `VehiclePath`. Times are seconds
since the dive start; `simulate.py` adds the dive's start time and writes the files (`nav_files.py`).

- IMU: specific force f = R_sensor_world (a - g) (NED gravity down, so level at rest f_z = -g) and angular
  rate, both at the sensor's position and in its frame (lever-arm terms included), with white noise given
  as a density (per sqrt(Hz)) and a bias per axis: fixed part, random initial part, random walk.
- DVL (Water Linked A50): 4 beams tilted `beam_angle_deg` from the sensor z axis at azimuths 45 + 90 k deg,
  ray-cast against the world. A beam counts when its echo comes from within the altitude range
  (0.05-50 m by default), from ground no steeper than `max_incidence_deg` to the beam and not soft mud;
  `min_valid_beams` beams give a velocity. The velocity of the sensor in its frame is scaled by
  (1 + scale_factor), plus white noise and a slowly varying (Gauss-Markov) bias; the true mount may
  differ from the nominal one by `misalignment_rpy_deg` (a mounting error a filter has to live with). The ping rate falls with altitude
  (`max_rate_hz` up to `rate_altitude_m`, then as 1/altitude, at least `min_rate_hz`); while it searches
  for the bottom it pings at `search_rate_hz`.
- depth: the pressure sensor's depth (or its absolute pressure) with white noise and a bias.
- GPS: fixes only while the antenna is out of the water, with a first-order Gauss-Markov position error; the
  receiver's kind is the GGA fix quality it reports (1 GPS, 2 DGPS/SBAS, 4 RTK fixed, 5 RTK float), its
  error `horizontal_noise_m` / `correlation_s` whatever the kind (a survey RTK receiver: 0.02 m, 1 s).
- magnetometer: a constant world field (NED, uT; by default the World Magnetic Model's at the scenario's origin
  and date) in the sensor frame, plus hard-iron offset and noise.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from stereo_rig.core.config import ConfigError, field, non_negative, positive
from stereo_rig.dive.info import Mount, rpy_to_matrix
from visnav.sim.vehicle import VehiclePath, VehicleState


def _three(v) -> bool:
    return len(v) == 3


@dataclass(frozen=True)
class Mounted:
    """The pose of a sensor in the body frame, as dive.toml writes it."""
    position_m: tuple[float, ...] = field((0.0, 0.0, 0.0), _three, "[x, y, z] metres, body FRD")
    rotation_rpy_deg: tuple[float, ...] = field((0.0, 0.0, 0.0), _three, "[roll, pitch, yaw] degrees")

    ERRORS: ClassVar[tuple[str, ...]] = ()

    @property
    def mount(self) -> Mount:
        return Mount(tuple(self.position_m), tuple(self.rotation_rpy_deg))


def without_errors(cfg):
    """A copy of the sensor config `cfg` with every field of its ERRORS zeroed (tuples element-wise)."""
    zero = {name: (tuple(0.0 for _ in getattr(cfg, name)) if isinstance(getattr(cfg, name), tuple) else 0.0)
            for name in cfg.ERRORS}
    return dataclasses.replace(cfg, **zero)


def sensor_points(state: VehicleState, mount: Mount, R_body_sensor: np.ndarray | None = None):
    """(position (N,3) in the world, R_world_sensor (N,3,3)) of a sensor on the vehicle."""
    R_bs = mount.R_body_sensor if R_body_sensor is None else R_body_sensor
    position = state.position_m + np.einsum("nij,j->ni", state.R_world_body, np.asarray(mount.position_m))
    return position, state.R_world_body @ R_bs


def gauss_markov(t_s: np.ndarray, sigma: float, correlation_s: float, dims: int, rng) -> np.ndarray:
    """(N, dims) first-order Gauss-Markov errors at times t_s: stationary std `sigma`, correlation time."""
    out = np.zeros((len(t_s), dims))
    e = rng.normal(0.0, 1.0, dims) * sigma
    for k in range(len(t_s)):
        out[k] = e
        if k + 1 < len(t_s):
            a = np.exp(-(t_s[k + 1] - t_s[k]) / correlation_s)
            e = a * e + np.sqrt(1 - a * a) * sigma * rng.normal(0.0, 1.0, dims)
    return out


def sample_times(duration_s: float, rate_hz: float) -> np.ndarray:
    """Regular sample times 0, 1/rate, ... up to duration_s."""
    return np.arange(0.0, duration_s + 1e-9, 1.0 / rate_hz)


# ---------------------------------------------------------------------------------------------------- IMU

@dataclass(frozen=True)
class ImuConfig(Mounted):
    """[imu]: a MEMS IMU. Noise densities per sqrt(Hz), bias walks per sqrt(s)."""
    rate_hz: float = field(100.0, lambda v: 50 <= v <= 1000, "50 to 1000 Hz")
    gravity_m_s2: float = field(9.81, lambda v: 9.7 <= v <= 9.9, "9.7 to 9.9 m/s^2")
    accel_noise_density: float = field(0.0015, non_negative, "m/s^2/sqrt(Hz), non-negative")
    gyro_noise_density: float = field(0.00015, non_negative, "rad/s/sqrt(Hz), non-negative")
    accel_bias_m_s2: tuple[float, ...] = field((0.0, 0.0, 0.0), _three, "fixed bias [x, y, z] m/s^2")
    gyro_bias_rad_s: tuple[float, ...] = field((0.0, 0.0, 0.0), _three, "fixed bias [x, y, z] rad/s")
    accel_bias_sigma: float = field(0.02, non_negative, "m/s^2, non-negative")
    gyro_bias_sigma: float = field(0.0003, non_negative, "rad/s, non-negative")
    accel_bias_walk: float = field(0.0002, non_negative, "m/s^2/sqrt(s), non-negative")
    gyro_bias_walk: float = field(0.00002, non_negative, "rad/s/sqrt(s), non-negative")

    ERRORS: ClassVar[tuple[str, ...]] = ("accel_noise_density", "gyro_noise_density", "accel_bias_m_s2",
                                         "gyro_bias_rad_s", "accel_bias_sigma", "gyro_bias_sigma",
                                         "accel_bias_walk", "gyro_bias_walk")


def imu_ideal(state: VehicleState, cfg: ImuConfig) -> tuple[np.ndarray, np.ndarray]:
    """Error-free (specific force (N,3) m/s^2, angular rate (N,3) rad/s) in the IMU frame at its position."""
    r = np.asarray(cfg.position_m, float)
    w, dw = state.omega_rad_s, state.omega_dot_rad_s2
    g = np.array([0.0, 0.0, cfg.gravity_m_s2])
    f_body = (np.einsum("nji,nj->ni", state.R_world_body, state.accel_m_s2 - g)
              + np.cross(dw, r) + np.cross(w, np.cross(w, r)))
    R_sb = cfg.mount.R_body_sensor.T
    return f_body @ R_sb.T, w @ R_sb.T


def _bias(n: int, dt: float, fixed, sigma: float, walk: float, rng) -> np.ndarray:
    """(n,3) bias: fixed + N(0, sigma) initial + random walk of `walk` per sqrt(s)."""
    start = np.asarray(fixed, float) + rng.normal(0.0, 1.0, 3) * sigma
    steps = rng.normal(0.0, 1.0, (n, 3)) * walk * np.sqrt(dt)
    steps[0] = 0.0
    return start + np.cumsum(steps, axis=0)


def simulate_imu(path: VehiclePath, cfg: ImuConfig, rng: np.random.Generator):
    """(t_s (N,), specific force (N,3), angular rate (N,3)) at cfg.rate_hz over the whole path."""
    t = sample_times(path.duration_s, cfg.rate_hz)
    f, w = imu_ideal(path.state(t), cfg)
    dt, n = 1.0 / cfg.rate_hz, len(t)
    f = f + _bias(n, dt, cfg.accel_bias_m_s2, cfg.accel_bias_sigma, cfg.accel_bias_walk, rng) \
        + rng.normal(0.0, 1.0, (n, 3)) * cfg.accel_noise_density * np.sqrt(cfg.rate_hz)
    w = w + _bias(n, dt, cfg.gyro_bias_rad_s, cfg.gyro_bias_sigma, cfg.gyro_bias_walk, rng) \
        + rng.normal(0.0, 1.0, (n, 3)) * cfg.gyro_noise_density * np.sqrt(cfg.rate_hz)
    return t, f, w


# ---------------------------------------------------------------------------------------------------- DVL

@dataclass(frozen=True)
class DvlConfig(Mounted):
    """[dvl]: a Water Linked A50 (nominal mount in position_m / rotation_rpy_deg)."""
    min_altitude_m: float = field(0.05, positive, "metres, positive")
    max_altitude_m: float = field(50.0, positive, "metres, positive")
    beam_angle_deg: float = field(22.5, lambda v: 0 < v < 60, "in (0, 60) degrees")
    max_incidence_deg: float = field(60.0, lambda v: 0 < v < 90, "in (0, 90) degrees")
    min_valid_beams: int = field(3, lambda v: 3 <= v <= 4, "3 or 4")
    max_rate_hz: float = field(15.0, positive, "Hz, positive")
    min_rate_hz: float = field(2.0, positive, "Hz, positive")
    search_rate_hz: float = field(4.0, positive, "Hz, positive")
    rate_altitude_m: float = field(4.0, positive, "metres, positive")
    velocity_noise_m_s: float = field(0.002, non_negative, "m/s per axis, non-negative")
    velocity_bias_m_s: float = field(0.001, non_negative, "m/s per axis (Gauss-Markov std), non-negative")
    velocity_bias_correlation_s: float = field(60.0, positive, "seconds, positive")
    scale_factor: float = field(0.0, lambda v: abs(v) < 0.2, "relative, |v| < 0.2")
    misalignment_rpy_deg: tuple[float, ...] = field((0.0, 0.0, 0.0), _three, "[roll, pitch, yaw] degrees")
    processing_latency_s: float = field(0.04, non_negative, "seconds from validity to transmission")
    host_latency_s: float = field(0.003, non_negative, "seconds from transmission to host receipt")

    ERRORS: ClassVar[tuple[str, ...]] = ("velocity_noise_m_s", "velocity_bias_m_s", "scale_factor",
                                         "misalignment_rpy_deg")

    def validate(self, where: str = "") -> None:
        if self.min_altitude_m >= self.max_altitude_m:
            raise ConfigError(f"{where}.min_altitude_m: {self.min_altitude_m} must be below max_altitude_m")
        if self.min_rate_hz > self.max_rate_hz:
            raise ConfigError(f"{where}.min_rate_hz: {self.min_rate_hz} must not exceed max_rate_hz")

    @property
    def R_body_dvl_true(self) -> np.ndarray:
        """The true mounting rotation: the nominal one followed by the misalignment."""
        return self.mount.R_body_sensor @ rpy_to_matrix(self.misalignment_rpy_deg)

    def beam_dirs(self) -> np.ndarray:
        """(4,3) unit beam directions in the DVL frame (z along the transducer axis)."""
        b = np.radians(self.beam_angle_deg)
        az = np.radians(45.0 + 90.0 * np.arange(4))
        return np.stack([np.sin(b) * np.cos(az), np.sin(b) * np.sin(az), np.full(4, np.cos(b))], axis=1)


@dataclass(frozen=True)
class DvlBeams:
    """Beam geometry at N times: slant ranges (N,4) m (inf: no echo), beam validity (N,4), lock (N,), and per
    beam why an echo was refused: out of the altitude range, too steep, soft ground (each (N,4))."""
    range_m: np.ndarray
    valid: np.ndarray
    lock: np.ndarray
    out_of_range: np.ndarray
    steep: np.ndarray
    soft: np.ndarray

    def why_no_lock(self, k: int) -> str:
        """What kept the beams of time k from a velocity, for the truth's event log."""
        causes = [f"{int(flags[k].sum())} beams {name}" for name, flags in (
            ("out of the altitude range", self.out_of_range), ("on steep ground", self.steep),
            ("on soft ground", self.soft), ("without echo", ~np.isfinite(self.range_m))) if flags[k].any()]
        return "; ".join(causes) or "no lock"

    def altitude_m(self, beam_angle_deg: float) -> np.ndarray:
        """Mean vertical distance of the valid beams (N,), -1 without lock (as the A50 reports)."""
        vertical = np.where(self.valid, self.range_m, np.nan) * np.cos(np.radians(beam_angle_deg))
        with np.errstate(invalid="ignore"):
            mean = np.nanmean(np.where(self.valid.any(axis=1, keepdims=True), vertical, 0.0), axis=1)
        return np.where(self.lock, mean, -1.0)


def dvl_beams(world, state: VehicleState, cfg: DvlConfig) -> DvlBeams:
    """Ray-cast the four beams at every state and decide which echoes the DVL can use."""
    origin, R_ws = sensor_points(state, cfg.mount, cfg.R_body_dvl_true)
    dirs = np.einsum("nij,kj->nki", R_ws, cfg.beam_dirs())
    cos_b = np.cos(np.radians(cfg.beam_angle_deg))
    n = len(state.t_s)
    rng_m, normal = world.raycast(np.repeat(origin, 4, axis=0), dirs.reshape(-1, 3), cfg.max_altitude_m / cos_b)
    rng_m, normal = rng_m.reshape(n, 4), normal.reshape(n, 4, 3)
    hit = np.isfinite(rng_m)
    vertical = np.where(hit, rng_m, 0.0) * cos_b
    incidence = np.degrees(np.arccos(np.clip(-np.einsum("nki,nki->nk", dirs, normal), -1.0, 1.0)))
    points = origin[:, None, :] + dirs * np.where(hit, rng_m, 0.0)[..., None]
    soft = world.is_soft(points[..., 0], points[..., 1])
    out_of_range = hit & ((vertical < cfg.min_altitude_m) | (vertical > cfg.max_altitude_m))
    steep = hit & (incidence > cfg.max_incidence_deg)
    soft = hit & soft
    valid = hit & ~out_of_range & ~steep & ~soft
    return DvlBeams(np.where(hit, rng_m, np.inf), valid, valid.sum(axis=1) >= cfg.min_valid_beams,
                    out_of_range, steep, soft)


def dvl_rate_hz(altitude_m: np.ndarray, lock: np.ndarray, cfg: DvlConfig) -> np.ndarray:
    """Ping rate (Hz) for the altitude: max_rate_hz up to rate_altitude_m, then falling as 1/altitude."""
    rate = cfg.max_rate_hz * cfg.rate_altitude_m / np.maximum(altitude_m, cfg.rate_altitude_m)
    return np.where(lock, np.clip(rate, cfg.min_rate_hz, cfg.max_rate_hz), cfg.search_rate_hz)


def dvl_schedule(world, path: VehiclePath, cfg: DvlConfig, grid_s: float = 0.05) -> np.ndarray:
    """Report times (s): each ping follows the last after 1 / rate at the altitude of the last."""
    grid = np.arange(0.0, path.duration_s + grid_s, grid_s)
    beams = dvl_beams(world, path.state(grid), cfg)
    rate = dvl_rate_hz(beams.altitude_m(cfg.beam_angle_deg), beams.lock, cfg)
    times, t = [], 1.0 / cfg.search_rate_hz
    while t <= path.duration_s:
        times.append(t)
        t += 1.0 / rate[min(int(round(t / grid_s)), len(rate) - 1)]
    return np.array(times)


@dataclass(frozen=True)
class DvlReports:
    """Simulated A50 reports at times t_s (N,) (time of validity): velocity (N,3) m/s in the DVL frame
    (zero where not valid, as the A50 sends it), valid (N,), figure of merit (N,) m/s, altitude (N,) m
    (-1 without lock), beam velocities (N,4) m/s, beam ranges (N,4) m (-1: no echo), beam validity (N,4)."""
    t_s: np.ndarray
    velocity_m_s: np.ndarray
    valid: np.ndarray
    fom_m_s: np.ndarray
    altitude_m: np.ndarray
    beam_velocity_m_s: np.ndarray
    beam_range_m: np.ndarray
    beam_valid: np.ndarray


def dvl_true_velocity(state: VehicleState, cfg: DvlConfig) -> np.ndarray:
    """(N,3) velocity of the DVL (lever arm included) in its true frame, m/s."""
    r = np.asarray(cfg.position_m, float)
    v_body = state.velocity_body() + np.cross(state.omega_rad_s, r)
    return v_body @ cfg.R_body_dvl_true


def simulate_dvl(world, path: VehiclePath, cfg: DvlConfig, rng: np.random.Generator) -> DvlReports:
    """The A50's reports along the path."""
    t = dvl_schedule(world, path, cfg)
    state = path.state(t)
    beams = dvl_beams(world, state, cfg)
    n = len(t)
    v = (1.0 + cfg.scale_factor) * dvl_true_velocity(state, cfg) + rng.normal(0.0, 1.0, (n, 3)) * cfg.velocity_noise_m_s \
        + gauss_markov(t, cfg.velocity_bias_m_s, cfg.velocity_bias_correlation_s, 3, rng)
    v = np.where(beams.lock[:, None], v, 0.0)
    fom = np.where(beams.lock, np.sqrt(3.0) * max(cfg.velocity_noise_m_s, 1e-4), 2.0)
    beam_v = np.where(beams.valid, v @ cfg.beam_dirs().T, 0.0)
    ranges = np.where(np.isfinite(beams.range_m), beams.range_m, -1.0)
    return DvlReports(t, v, beams.lock, fom, beams.altitude_m(cfg.beam_angle_deg), beam_v, ranges, beams.valid)


# -------------------------------------------------------------------------------------------------- depth

@dataclass(frozen=True)
class DepthConfig(Mounted):
    """[depth]: a pressure sensor (Bar30-like), written as depth or as absolute pressure."""
    rate_hz: float = field(10.0, lambda v: 0 < v <= 200, "in (0, 200] Hz")
    noise_m: float = field(0.005, non_negative, "metres, non-negative")
    bias_m: float = 0.0
    output: Literal["depth_m", "pressure_pa"] = "depth_m"
    water_density_kg_m3: float = field(1025.0, lambda v: 990 <= v <= 1050, "990 to 1050 kg/m^3")
    atmosphere_pa: float = field(101325.0, positive, "Pa, positive")
    gravity_m_s2: float = field(9.81, lambda v: 9.7 <= v <= 9.9, "9.7 to 9.9 m/s^2")

    ERRORS: ClassVar[tuple[str, ...]] = ("noise_m", "bias_m")

    def pressure_pa(self, depth_m: np.ndarray) -> np.ndarray:
        return self.atmosphere_pa + self.water_density_kg_m3 * self.gravity_m_s2 * depth_m


def simulate_depth(path: VehiclePath, cfg: DepthConfig, rng: np.random.Generator):
    """(t_s (N,), depth (N,) m) of the pressure sensor."""
    t = sample_times(path.duration_s, cfg.rate_hz)
    position, _ = sensor_points(path.state(t), cfg.mount)
    return t, position[:, 2] + cfg.bias_m + rng.normal(0.0, 1.0, len(t)) * cfg.noise_m


# ---------------------------------------------------------------------------------------------------- GPS

RTK_QUALITIES = (4, 5)


@dataclass(frozen=True)
class GpsConfig(Mounted):
    """[gps]: a GNSS receiver whose antenna (the mount position) has a fix only above the water. Defaults: a
    consumer GPS (fix quality 1, 1 m per axis, 30 s correlation, GGA to 0.0001 minute)."""
    position_m: tuple[float, ...] = field((0.0, 0.0, -0.3), _three, "[x, y, z] metres, body FRD")
    rate_hz: float = field(1.0, lambda v: 0 < v <= 20, "in (0, 20] Hz")
    horizontal_noise_m: float = field(1.0, non_negative, "metres (per axis), non-negative")
    correlation_s: float = field(30.0, positive, "seconds, positive")
    max_antenna_depth_m: float = field(0.0, lambda v: -1 <= v <= 1, "-1 to 1 metres")
    satellites: int = field(10, lambda v: 0 <= v <= 40, "0 to 40")
    hdop: float = field(0.9, positive, "positive")
    fix_quality: int = field(1, lambda v: v in (1, 2, 4, 5), "1 (GPS), 2 (DGPS), 4 (RTK fixed) or 5 (RTK float)")
    minute_decimals: int = field(4, lambda v: 4 <= v <= 8, "4 to 8 decimals of minutes in GGA")

    ERRORS: ClassVar[tuple[str, ...]] = ("horizontal_noise_m",)

    def validate(self, where: str = "") -> None:
        if self.fix_quality in RTK_QUALITIES and self.minute_decimals < 6:
            raise ConfigError(f"{where}.minute_decimals: {self.minute_decimals} rounds to "
                              f"{1852 * 10.0 ** -self.minute_decimals:.3f} m: an RTK receiver (fix_quality "
                              f"{self.fix_quality}) writes 7")


def simulate_gps(path: VehiclePath, cfg: GpsConfig, rng: np.random.Generator):
    """(t_s (N,), antenna position with error (N,3) m NED, velocity (N,3) m/s, fix (N,) bool)."""
    t = sample_times(path.duration_s, cfg.rate_hz)
    state = path.state(t)
    position, _ = sensor_points(state, cfg.mount)
    position[:, :2] += gauss_markov(t, cfg.horizontal_noise_m, cfg.correlation_s, 2, rng)
    return t, position, state.velocity_m_s, position[:, 2] <= cfg.max_antenna_depth_m


# ------------------------------------------------------------------------------------------- magnetometer

DEFAULT_FIELD_NED_UT = (24.0, 0.8, 39.0)     # a mid-latitude field, for scenarios without a geographic origin


@dataclass(frozen=True)
class MagConfig(Mounted):
    """[mag]: a 3-axis magnetometer in uT. `field_ned_uT` empty: the World Magnetic Model's field at the
    scenario's origin and start time (DEFAULT_FIELD_NED_UT without an origin), see `site_field_ned_uT`."""
    rate_hz: float = field(20.0, lambda v: 0 < v <= 200, "in (0, 200] Hz")
    field_ned_uT: tuple[float, ...] = field((), lambda v: len(v) in (0, 3),
                                            "[north, east, down] uT, or empty: the model's at the origin")
    noise_uT: float = field(0.3, non_negative, "uT, non-negative")
    hard_iron_uT: tuple[float, ...] = field((0.0, 0.0, 0.0), _three, "[x, y, z] uT")

    ERRORS: ClassVar[tuple[str, ...]] = ("noise_uT", "hard_iron_uT")


def site_field_ned_uT(cfg: MagConfig, origin_lat_lon: tuple[float, ...], start_time_s: float) -> np.ndarray:
    """The world field (NED, uT) the magnetometer sees: the configured one, else the World Magnetic Model's at
    the origin and date (visnav.nav.site_field), else DEFAULT_FIELD_NED_UT."""
    if cfg.field_ned_uT:
        return np.asarray(cfg.field_ned_uT, float)
    if origin_lat_lon:
        from visnav.nav.site_field import model_field
        site = model_field(origin_lat_lon[0], origin_lat_lon[1], start_time_s)
        if site is not None:
            return np.asarray(site.ned_nT) / 1000.0
    return np.asarray(DEFAULT_FIELD_NED_UT, float)


def simulate_mag(path: VehiclePath, cfg: MagConfig, rng: np.random.Generator, field_ned_uT=DEFAULT_FIELD_NED_UT):
    """(t_s (N,), field (N,3) uT in the sensor frame) of the world field `field_ned_uT` (used when the config
    gives none)."""
    t = sample_times(path.duration_s, cfg.rate_hz)
    _, R_ws = sensor_points(path.state(t), cfg.mount)
    m = np.einsum("nji,j->ni", R_ws, np.asarray(cfg.field_ned_uT or field_ned_uT, float))
    return t, m + np.asarray(cfg.hard_iron_uT, float) + rng.normal(0.0, 1.0, m.shape) * cfg.noise_uT
