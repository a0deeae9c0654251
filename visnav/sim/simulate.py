"""Run a scenario and write the complete dive folder (docs/dive-format.md, docs/simulator.md).

Everything is deterministic from the scenario: the world from [world].seed, the vehicle's attitude
oscillations and every sensor error from [dive].seed (one independent random stream per sensor, so adding a
sensor does not change the others' noise). Progress goes to stderr.
"""
from __future__ import annotations

import logging
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from stereo_rig.calibration import write_calibration_yaml
from stereo_rig.dive import info as dive_paths
from stereo_rig.dive.depth import write_depth_csv
from stereo_rig.dive.dvl import write_dvl_jsonl
from stereo_rig.dive.events import write_events
from stereo_rig.dive.imu import write_imu_csv
from stereo_rig.dive.info import DiveInfo, write_dive_info
from stereo_rig.dive.mag import write_mag_csv
from stereo_rig.dive.manifest import PARTIAL, partial_writer, write_manifest, writing_dive
from stereo_rig.dive.pairs import PairWriter
from stereo_rig.core.errors import VisnavError
from stereo_rig.core.trajectory import Trajectory, write_tum
from visnav.sim import nav_files
from visnav.sim import moving
from visnav.sim.camera_render import pixel_rays, render_view
from visnav.sim.nav_sensors import (DvlReports, dvl_beams, sample_times, sensor_points, simulate_depth, simulate_dvl,
                                    simulate_gps, simulate_imu, simulate_mag, site_field_ned_uT)
from visnav.sim.scenario import ScenarioConfig
from visnav.sim.sonar_scan import log_date, simulate_sonar
from visnav.sim.vehicle import VehiclePath, plan_path
from visnav.sim.world import World, make_world

log = logging.getLogger(__name__)
WRITER = "visnav sim"
STREAMS = ("trajectory", "imu", "dvl", "depth", "gps", "mag", "sonar", "stereo")


class SimulationError(VisnavError):
    """A simulation that cannot be written (for example into a folder holding other files)."""


@dataclass
class SimSummary:
    """What a run wrote: the folder, the dive's duration (s) and counts per stream."""
    folder: Path
    duration_s: float
    counts: dict = field(default_factory=dict)
    seconds: float = 0.0

    def line(self) -> str:
        parts = ", ".join(f"{v} {k}" for k, v in self.counts.items())
        return f"{self.duration_s:.0f} s dive: {parts} ({self.seconds:.1f} s) -> {self.folder}"


class Progress:
    """Short progress records (INFO, so they follow the log level): a stream's start and every tenth of it;
    `enabled=False` silences them whatever the level."""

    def __init__(self, enabled: bool = True):
        self.enabled, self._last = enabled, {}

    def say(self, text: str) -> None:
        if self.enabled:
            log.info(text)

    def step(self, name: str, done: int, total: int) -> None:
        tenth = 10 * done // max(total, 1)
        if tenth != self._last.get(name):
            self._last[name] = tenth
            if tenth and done < total:
                self.say(f"{name} {done}/{total}")


def rng_for(seed: int, stream: str) -> np.random.Generator:
    """The random stream of one part of the simulation."""
    return np.random.default_rng(np.random.SeedSequence([seed, STREAMS.index(stream)]))


def prepare_folder(out: Path, overwrite: bool) -> None:
    """Make `out` an empty folder: refuse one holding files unless `overwrite` and it is a dive folder, or it is
    a simulation that was interrupted (marked partial by visnav sim: written again)."""
    interrupted = (partial_writer(out) or "").startswith(WRITER) if out.exists() else False
    if out.exists() and any(out.iterdir()):
        if interrupted:
            log.warning(f"{out}: an interrupted simulation ({PARTIAL} still there): writing it again")
        elif not overwrite:
            raise SimulationError(f"{out}: folder exists and is not empty (use --overwrite to replace a dive)")
        elif not (out / "dive.toml").is_file():
            raise SimulationError(f"{out}: not a dive folder (no dive.toml): refusing to overwrite it")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)


def simulate(scenario: ScenarioConfig, out, overwrite: bool = False, progress: Progress | None = None) -> SimSummary:
    """Simulate `scenario` into the dive folder `out`; returns what was written."""
    started = time.perf_counter()
    out, progress = Path(out), progress or Progress()
    prepare_folder(out, overwrite)
    progress.say(f"building the world ({scenario.world.kind}, {scenario.world.size_m[0]:g} x "
                 f"{scenario.world.size_m[1]:g} m)")
    world = make_world(scenario.world)
    path = plan_path(scenario.trajectory, world.seabed_depth_m, rng_for(scenario.dive.seed, "trajectory"))
    summary = SimSummary(out, path.duration_s)
    with writing_dive(out, WRITER):
        write_dive_info(out, dive_info(scenario))
        summary.counts["truth poses"] = write_truth(out, world, path, scenario)
        events = []
        for name, writer in WRITERS.items():
            if getattr(scenario, name) is not None:
                label, count, more = writer(out, world, path, scenario, progress)
                summary.counts[label] = count
                events += more
        write_events(out / dive_paths.EVENTS, events)
        write_manifest(out, WRITER, {"scenario": scenario.dive.name, "seed": scenario.dive.seed,
                                     "duration_s": path.duration_s, "counts": summary.counts})
    summary.seconds = time.perf_counter() - started
    return summary


def write_imu(out: Path, world: World, path: VehiclePath, s: ScenarioConfig, progress: Progress):
    """nav/imu.csv."""
    t, f, w = simulate_imu(path, s.imu, rng_for(s.dive.seed, "imu"))
    write_imu_csv(out / dive_paths.IMU, s.dive.start_time_s + t, f, w)
    return "imu samples", len(t), []


def write_dvl(out: Path, world: World, path: VehiclePath, s: ScenarioConfig, progress: Progress):
    """nav/dvl.jsonl and the DVL lock events."""
    progress.say("DVL")
    reports = simulate_dvl(world, path, s.dvl, rng_for(s.dive.seed, "dvl"))
    write_dvl_jsonl(out / dive_paths.DVL, nav_files.dvl_messages(reports, s.dive.start_time_s, s.dvl))
    return "dvl reports", len(reports.t_s), dvl_events(world, path, reports, s)


def write_depth(out: Path, world: World, path: VehiclePath, s: ScenarioConfig, progress: Progress):
    """nav/depth.csv."""
    t, z = simulate_depth(path, s.depth, rng_for(s.dive.seed, "depth"))
    values = z if s.depth.output == "depth_m" else s.depth.pressure_pa(z)
    write_depth_csv(out / dive_paths.DEPTH, s.dive.start_time_s + t, values, s.depth.output)
    return "depth samples", len(t), []


def write_gps(out: Path, world: World, path: VehiclePath, s: ScenarioConfig, progress: Progress):
    """nav/gps.nmea and the GPS fix events."""
    t, p, v, fix = simulate_gps(path, s.gps, rng_for(s.dive.seed, "gps"))
    t = s.dive.start_time_s + t
    nav_files.write_nmea(out / dive_paths.GPS, t, p, v, fix, tuple(s.dive.origin_lat_lon_deg), s.gps.satellites,
                         s.gps.hdop, s.gps.fix_quality, s.gps.minute_decimals)
    events = transitions(t, fix, "gps_fix", "gps_fix_lost", lambda k: "antenna out of the water",
                         lambda k: "antenna under water")
    return "gps epochs", len(t), events


def write_mag(out: Path, world: World, path: VehiclePath, s: ScenarioConfig, progress: Progress):
    """nav/mag.csv."""
    field = site_field_ned_uT(s.mag, s.dive.origin_lat_lon_deg, s.dive.start_time_s)
    t, m = simulate_mag(path, s.mag, rng_for(s.dive.seed, "mag"), field)
    write_mag_csv(out / dive_paths.MAG, s.dive.start_time_s + t, m)
    return "mag samples", len(t), []


def write_sonar(out: Path, world: World, path: VehiclePath, s: ScenarioConfig, progress: Progress):
    """sonar/ping360.bin."""
    progress.say("Ping360 scan")
    count = simulate_sonar(world, path, s.sonar, s.dive.sound_speed_m_s, rng_for(s.dive.seed, "sonar"),
                           out / dive_paths.SONAR, log_date(s.dive.start_time_s + s.sonar.log_start_offset_s),
                           lambda done, total: progress.step("sonar pings", done, total))
    return "sonar pings", count, []


def dive_info(s: ScenarioConfig) -> DiveInfo:
    """dive.toml of the scenario: the nominal mounts of the sensors present."""
    origin = tuple(s.dive.origin_lat_lon_deg) if s.dive.origin_lat_lon_deg else None
    log_start = None
    if s.sonar is not None and s.sonar.log_start_offset_s != 0:
        log_start = s.dive.start_time_s + s.sonar.log_start_offset_s
    density = s.depth.water_density_kg_m3 if s.depth is not None else DiveInfo.water_density_kg_m3
    return DiveInfo(name=s.dive.name, start_time_s=s.dive.start_time_s, sound_speed_m_s=s.dive.sound_speed_m_s,
                    water_density_kg_m3=density, origin_lat_lon=origin, sensors={name: cfg.mount for name, cfg in s.sensors().items()},
                    sonar_log_start_time_s=log_start)


def truth_trajectory(path: VehiclePath, rate_hz: float, start_time_s: float) -> Trajectory:
    """The body frame's true pose in the world at `rate_hz`, times in Unix seconds."""
    state = path.state(sample_times(path.duration_s, rate_hz))
    return Trajectory(start_time_s + state.t_s, state.position_m, Rotation.from_matrix(state.R_world_body).as_quat())


def write_truth(out: Path, world: World, path: VehiclePath, s: ScenarioConfig) -> int:
    """truth/trajectory.tum and the seabed (truth/seabed.npz, .ply); returns the number of poses."""
    traj = truth_trajectory(path, s.dive.truth_rate_hz, s.dive.start_time_s)
    write_tum(out / dive_paths.TRUTH, traj, source="visnav sim: true body FRD pose in the dive's local NED (m)")
    world.save_truth(out)
    return len(traj)


def transitions(t_s: np.ndarray, flag: np.ndarray, on: str, off: str, why_on, why_off) -> list:
    """Events where a boolean stream switches: (t, on or off, detail from why_on(k) / why_off(k))."""
    change = np.flatnonzero(np.diff(flag.astype(int))) + 1
    return [(float(t_s[k]), on if flag[k] else off, (why_on if flag[k] else why_off)(k)) for k in change]


def dvl_events(world: World, path: VehiclePath, reports: DvlReports, s: ScenarioConfig) -> list:
    """dvl_lock_lost / dvl_lock_regained at the first report of each change, with the beams' reasons."""
    state = path.state(reports.t_s)
    beams = dvl_beams(world, state, s.dvl)
    position, _ = sensor_points(state, s.dvl.mount)
    altitude = world.seabed_depth_m(position[:, 0], position[:, 1]) - position[:, 2]
    return transitions(s.dive.start_time_s + reports.t_s, reports.valid, "dvl_lock_regained", "dvl_lock_lost",
                       lambda k: f"altitude {altitude[k]:.2f} m",
                       lambda k: f"{beams.why_no_lock(k)} (altitude {altitude[k]:.2f} m)")


def visibility_events(path: VehiclePath, s: ScenarioConfig) -> list:
    """visibility_low / visibility_restored where the turbidity crosses its threshold (10 Hz grid)."""
    t = np.arange(0.0, path.duration_s, 0.1)
    turbidity = s.turbidity.at(t)
    low = turbidity > s.turbidity.low_visibility_above
    return transitions(s.dive.start_time_s + t, ~low, "visibility_restored", "visibility_low",
                       lambda k: f"turbidity {turbidity[k]:.2f}", lambda k: f"turbidity {turbidity[k]:.2f}")


def capture_times(path: VehiclePath, s: ScenarioConfig) -> np.ndarray:
    """Left-camera capture times (s since the dive start) inside the capture window and the dive."""
    st = s.stereo
    start, stop = st.capture_window_s or (0.0, path.duration_s)
    t = np.arange(start, min(stop, path.duration_s) + 1e-9, 1.0 / st.rate_hz)
    return t[(t + st.right_time_offset_s >= 0) & (t + st.right_time_offset_s <= path.duration_s)]


def write_stereo(out: Path, world: World, path: VehiclePath, s: ScenarioConfig, progress: Progress):
    """calibration.yaml and the rendered pairs (stereo/), the visibility events, and truth/moving.csv (each
    moving body at each pair's left time, with the share of the left view it covers) when there are bodies."""
    st, calib = s.stereo, s.stereo.calibration()
    write_calibration_yaml(calib, out / dive_paths.CALIBRATION)
    T_body_left = st.mount.T_body_sensor
    T_right_left = np.eye(4)
    T_right_left[:3, :3], T_right_left[:3, 3] = calib.R, calib.T
    T_body_right = T_body_left @ np.linalg.inv(T_right_left)
    writer, rng = PairWriter(out / dive_paths.STEREO), rng_for(s.dive.seed, "stereo")
    times = capture_times(path, s)
    progress.say(f"rendering {len(times)} stereo pairs ({st.image_size_px[0]}x{st.image_size_px[1]})")
    truth = []
    for k, t_left in enumerate(times):
        t_right = t_left + st.right_time_offset_s
        images = []
        for side, (t, T_body_cam, K, D) in enumerate(((t_left, T_body_left, calib.K1, calib.D1),
                                                      (t_right, T_body_right, calib.K2, calib.D2))):
            T_world_body = path.state(t).T_world_body()[0]
            bodies = moving.body_rows(s.moving, t)
            image, depth = render_view(world, T_world_body @ T_body_cam, K, D, calib.image_size, s.water,
                                       float(s.turbidity.at(t)), st.exposure_s, rng, T_world_body, bodies)
            images.append(image)
            if s.moving and side == 0:
                shares = moving.view_shares(bodies, T_world_body @ T_body_cam, pixel_rays(K, D, calib.image_size),
                                            depth)
                truth += moving.truth_lines(s.moving, t, s.dive.start_time_s + t, k, shares)
        writer.write(images[0], images[1], s.dive.start_time_s + t_left, s.dive.start_time_s + t_right,
                     st.exposure_s)
        progress.step("stereo pairs", k + 1, len(times))
    writer.close()
    if s.moving:
        moving.write_truth(out, truth)
    return "stereo pairs", len(times), visibility_events(path, s)


# The streams in the order they are written: each writer returns (label, count, truth events).
WRITERS = {"imu": write_imu, "dvl": write_dvl, "depth": write_depth, "gps": write_gps, "mag": write_mag,
           "sonar": write_sonar, "stereo": write_stereo}
