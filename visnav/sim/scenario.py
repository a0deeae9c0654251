"""A simulation scenario (`configs/scenarios/*.toml`): typed sections read with `stereo_rig.core.config`.

Sections: [dive] (name, start time, sound speed, seed, origin), [world] (`world.WorldConfig`), [water]
(`camera_render.WaterConfig`), [trajectory] (`vehicle.TrajectoryConfig`), [turbidity] (segments of low
visibility), and one section per sensor, present when its table is: [stereo], [imu], [dvl], [depth], [gps],
[mag], [sonar] (mounts in the body frame FRD as dive.toml writes them, and error models), and any number of
[[moving]] rows (`moving.MovingBodyConfig`: ellipsoids moving through the world, seen by the cameras only;
the DVL and the sonar ignore them). Every key is optional (but a body's start_ned_m); an unknown section
or key, or an impossible value, is a ConfigError naming it.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stereo_rig.calibration import StereoCalibration
from stereo_rig.core.config import ConfigError, field, load_section, positive, read_toml
from stereo_rig.dive.info import rpy_to_matrix
from visnav.sim.camera_render import WaterConfig
from visnav.sim.moving import MovingBodyConfig, check_bodies
from visnav.sim.nav_sensors import DepthConfig, DvlConfig, GpsConfig, ImuConfig, MagConfig, Mounted, without_errors
from visnav.sim.sonar_scan import SonarConfig
from visnav.sonar.device import SonarSettingsError, sample_period_ticks
from visnav.sim.vehicle import TrajectoryConfig, survey_waypoints
from visnav.sim.world import WorldConfig


@dataclass(frozen=True)
class DiveConfig:
    """[dive]: what dive.toml records, the seed of every sensor error, and the truth's sample rate."""
    name: str = "simulated"
    start_time_s: float = field(1767225600.0, lambda v: v >= 0, "Unix seconds, non-negative")
    sound_speed_m_s: float = field(1500.0, lambda v: 1400 <= v <= 1600, "1400 to 1600 m/s")
    seed: int = 0
    origin_lat_lon_deg: tuple[float, ...] = field(
        (), lambda v: len(v) == 0 or (len(v) == 2 and abs(v[0]) < 90 and abs(v[1]) <= 180),
        "[lat, lon] degrees, or empty for no geographic origin")
    truth_rate_hz: float = field(100.0, lambda v: 1 <= v <= 1000, "1 to 1000 Hz")


@dataclass(frozen=True)
class TurbidityConfig:
    """[turbidity]: turbidity in [0, 1] (0 clear, 1 cameras nearly useless) over the dive: `base`, and
    `segments` rows [start_s, end_s, value] (seconds since the dive start) reached over `ramp_s`."""
    base: float = field(0.1, lambda v: 0 <= v <= 1, "0 to 1")
    segments: tuple[tuple[float, ...], ...] = field(
        (), lambda rows: all(len(r) == 3 and 0 <= r[0] < r[1] and 0 <= r[2] <= 1 for r in rows),
        "rows [start_s, end_s, value] with start_s < end_s and value in [0, 1]")
    ramp_s: float = field(3.0, lambda v: v >= 0, "seconds, non-negative")
    low_visibility_above: float = field(0.6, lambda v: 0 < v <= 1, "in (0, 1]")

    def validate(self, where: str = "") -> None:
        rows = sorted(self.segments)
        for a, b in zip(rows, rows[1:]):
            if b[0] < a[1]:
                raise ConfigError(f"{where}.segments: {list(a)} and {list(b)} overlap")

    def at(self, t_s) -> np.ndarray:
        """Turbidity at times t_s (s since the dive start)."""
        t = np.asarray(t_s, float)
        out = np.full(t.shape, self.base)
        ramp = max(self.ramp_s, 1e-9)
        for start, end, value in self.segments:
            w = np.clip(np.minimum(t - start, end - t) / ramp + 0.5, 0.0, 1.0)
            out = out + (value - self.base) * w
        return np.clip(out, 0.0, 1.0)


@dataclass(frozen=True)
class StereoConfig(Mounted):
    """[stereo]: the rig (pinhole cameras with OpenCV distortion k1 k2 p1 p2 k3); the mount is the LEFT
    camera's pose in the body frame (default: looking down, image top to the bow)."""
    position_m: tuple[float, ...] = field((0.3, 0.0, 0.2), lambda v: len(v) == 3, "[x, y, z] metres, body FRD")
    rotation_rpy_deg: tuple[float, ...] = field((0.0, 0.0, 90.0), lambda v: len(v) == 3, "[roll, pitch, yaw] degrees")
    image_size_px: tuple[int, ...] = field((640, 480), lambda v: len(v) == 2 and all(16 <= x <= 8192 for x in v),
                                           "[width, height], 16 to 8192 px")
    focal_px: float = field(500.0, positive, "pixels, positive")
    principal_point_px: tuple[float, ...] = field((), lambda v: len(v) in (0, 2), "[cx, cy], or empty: the centre")
    distortion: tuple[float, ...] = field((-0.02, 0.005, 0.0, 0.0, 0.0), lambda v: len(v) in (4, 5, 8),
                                          "OpenCV coefficients k1 k2 p1 p2 [k3 [k4 k5 k6]]")
    baseline_m: float = field(0.12, lambda v: 0 < v <= 2, "in (0, 2] metres")
    right_rotation_rpy_deg: tuple[float, ...] = field((0.0, 0.0, 0.0), lambda v: len(v) == 3,
                                                      "the right camera's attitude in the left camera's frame")
    rate_hz: float = field(1.0, lambda v: 0 < v <= 60, "in (0, 60] Hz")
    exposure_s: float = field(0.004, lambda v: 0 < v < 1, "in (0, 1) seconds")
    right_time_offset_s: float = field(0.0, lambda v: abs(v) < 1, "|offset| < 1 s")
    capture_window_s: tuple[float, ...] = field((), lambda v: len(v) == 0 or (len(v) == 2 and 0 <= v[0] < v[1]),
                                                "[start_s, stop_s] since the dive start, or empty: the whole dive")

    def calibration(self) -> StereoCalibration:
        """The rig's true calibration: X_right = R X_left + T (metres), the right camera `baseline_m` along
        the left camera's x axis."""
        w, h = self.image_size_px
        cx, cy = self.principal_point_px or ((w - 1) / 2.0, (h - 1) / 2.0)
        K = np.array([[self.focal_px, 0.0, cx], [0.0, self.focal_px, cy], [0.0, 0.0, 1.0]])
        D = np.asarray(self.distortion, float)
        R_left_right = rpy_to_matrix(self.right_rotation_rpy_deg)
        R = R_left_right.T
        T = -R @ np.array([self.baseline_m, 0.0, 0.0])
        return StereoCalibration((int(w), int(h)), K, D, K.copy(), D.copy(), R, T, source="simulated rig")


SENSORS = {"stereo": StereoConfig, "imu": ImuConfig, "dvl": DvlConfig, "depth": DepthConfig,
           "gps": GpsConfig, "mag": MagConfig, "sonar": SonarConfig}


@dataclass(frozen=True)
class ScenarioConfig:
    """A whole scenario; a sensor section is None when the scenario has no table for it."""
    dive: DiveConfig
    world: WorldConfig
    water: WaterConfig
    trajectory: TrajectoryConfig
    turbidity: TurbidityConfig
    stereo: StereoConfig | None = None
    imu: ImuConfig | None = None
    dvl: DvlConfig | None = None
    depth: DepthConfig | None = None
    gps: GpsConfig | None = None
    mag: MagConfig | None = None
    sonar: SonarConfig | None = None
    moving: tuple[MovingBodyConfig, ...] = ()
    source: str = ""

    def sensors(self) -> dict:
        """{name: config} of the sensors present, in dive.toml's order."""
        return {name: getattr(self, name) for name in SENSORS if getattr(self, name) is not None}

    def with_seed(self, seed: int) -> "ScenarioConfig":
        """The same scenario with another sensor-error seed."""
        return dataclasses.replace(self, dive=dataclasses.replace(self.dive, seed=int(seed)))

    def without_errors(self) -> "ScenarioConfig":
        """The same scenario with every sensor error model zeroed (noise, biases, scale, misalignment)."""
        return dataclasses.replace(self, **{name: without_errors(cfg) for name, cfg in self.sensors().items()})


COMMON = {"dive": DiveConfig, "world": WorldConfig, "water": WaterConfig, "trajectory": TrajectoryConfig,
          "turbidity": TurbidityConfig}


def scenario_from_dict(doc: dict, where: str = "scenario") -> ScenarioConfig:
    """The scenario of a parsed TOML document; errors are prefixed with `where` (the file)."""
    known = {**COMMON, **SENSORS, "moving": MovingBodyConfig}
    for name, table in doc.items():
        if name not in known:
            raise ConfigError(f"{where}: unknown section [{name}] (known: {', '.join(known)})")
        if name == "moving":
            if not isinstance(table, list) or not all(isinstance(row, dict) for row in table):
                raise ConfigError(f"{where}: moving must be an array of tables [[moving]], one per body")
        elif not isinstance(table, dict):
            raise ConfigError(f"{where}: {name} must be a table [{name}]")
    sections = {name: load_section(kind, doc.get(name), f"{where}: [{name}]") for name, kind in COMMON.items()}
    sensors = {name: load_section(kind, doc[name], f"{where}: [{name}]") for name, kind in SENSORS.items()
               if name in doc}
    moving = tuple(load_section(MovingBodyConfig, row, f"{where}: [[moving]][{k}]")
                   for k, row in enumerate(doc.get("moving", [])))
    check_bodies(moving, where)
    scenario = ScenarioConfig(**sections, **sensors, moving=moving, source=where)
    _check(scenario, where)
    return scenario


def load_scenario(path: str | Path) -> ScenarioConfig:
    """Read the scenario file at `path`."""
    return scenario_from_dict(read_toml(path), str(path))


def _check(s: ScenarioConfig, where: str) -> None:
    """Checks across sections."""
    if s.gps is not None and not s.dive.origin_lat_lon_deg:
        raise ConfigError(f"{where}: [dive].origin_lat_lon_deg: a scenario with [gps] needs a geographic origin")
    if s.sonar is not None:
        try:
            sample_period_ticks(s.sonar.range_m, s.sonar.number_of_samples, s.dive.sound_speed_m_s)
        except SonarSettingsError as exc:
            raise ConfigError(f"{where}: [sonar].range_m: {exc}") from None
    half = np.asarray(s.world.size_m) / 2
    points = np.vstack([survey_waypoints(s.trajectory), s.trajectory.start_ne_m])
    outside = np.abs(points) > half - (0.2 if s.world.kind == "tank" else 0.0)
    if outside.any():
        bad = points[np.flatnonzero(outside.any(axis=1))[0]]
        raise ConfigError(f"{where}: [trajectory]: waypoint ({bad[0]:.1f}, {bad[1]:.1f}) m lies outside the "
                          f"{s.world.kind} of [world].size_m {list(s.world.size_m)} (centred on 0, 0)")
