"""`visnav nav` on a recorded run: read the streams, navigate, write the trajectory and its side files.

Inputs, guessed from the folder's contents:
- a dive folder (docs/dive-format.md): nav/imu.csv, nav/dvl.jsonl, nav/depth.csv, nav/gps.nmea, nav/mag.csv,
  mounts from dive.toml; vision velocities only when given (the odometry stage's, `vision_stream` of its rows
  or `vision_file` of its VEL.csv): navigation never runs the odometry itself;
- a SONIA pool-run folder (DATA_IMU.mat ...), read by visnav.devices.pool_run.
The IMU's mount rotates its samples into the body frame (the body origin is taken at the IMU).
Local NED origin: dive.toml's [origin], else the first GPS fix, else the start position (north = east = 0).

Outputs beside TRAJ.tum (one line per output step, `output_rate_hz` of configs/nav.toml, 10 Hz by default;
with an origin also TRAJ.geojson and TRAJ.gpx, the track in WGS-84 latitude and longitude):
TRAJ.cov.csv (one-sigma of the 24 error states and the position covariance's off-diagonal terms per line)
and TRAJ.nav.json (aiding timeline, time per source, accepted and rejected update counts, readers' skips,
processing time); `read_sigma_csv` reads the one-sigmas back. Smoothed (`smooth`), TRAJ.tum and TRAJ.cov.csv
are the RTS smoother's (visnav.nav.smoother) and TRAJ.filter.tum, TRAJ.filter.cov.csv the forward filter's.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from visnav.nav.aiding import switch_delays
from visnav.nav.filter_config import FilterConfig
from visnav.nav.navigate import NavInputError, NavResult, navigate
from visnav.nav.streams import AttitudeStream, GpsStream, ImuStream, MagStream, ScalarStream, Streams, VelocityStream
from stereo_rig.core.files import atomic_path
from stereo_rig.core.geodesy import geodetic_to_ned
from stereo_rig.core.jsonio import write_json
from stereo_rig.dive.origin import LocalOrigin, origin_of
from visnav.nav.updates import Lever

STATE_NAMES = ("pn", "pe", "pd", "vn", "ve", "vd", "roll", "pitch", "yaw",
               "bax", "bay", "baz", "bgx", "bgy", "bgz", "dvl_scale", "dvl_mis_roll", "dvl_mis_pitch", "dvl_mis_yaw",
               "dvl_bias_x", "dvl_bias_y", "dvl_bias_z", "gps_err_n", "gps_err_e")
TUM_SOURCE = "visnav nav: body FRD pose (T_world_body) in the dive's local NED (x north, y east, z down, m)"


@dataclass
class NavInput:
    """What a run reads: the streams, the sensor levers, the origin and where truth lies (if any)."""
    streams: Streams
    mounts: dict[str, Lever]
    origin: LocalOrigin | None = None
    truth_path: Path | None = None
    notes: list[str] = field(default_factory=list)
    start_time_s: float | None = None     # Unix s, the dive's start (the date of the site's magnetic field)
    magnetic: dict = field(default_factory=dict)   # the field used, the calibration and the check, for the JSON

    @property
    def origin_lat_lon(self) -> tuple[float, float] | None:
        return None if self.origin is None else self.origin.lat_lon

    @property
    def latitude_deg(self) -> float | None:
        return None if self.origin is None else self.origin.lat_deg

    @property
    def origin_from(self) -> str:
        """Where the origin came from (dive.toml [origin], the first GPS fix)."""
        return "origin" if self.origin is None else self.origin.source


def _velocity_stream(t, v, cov, valid, altitude=None, inliers=None) -> VelocityStream:
    return VelocityStream(np.asarray(t, float), np.nan_to_num(np.asarray(v, float).reshape(-1, 3)),
                          np.asarray(cov, float).reshape(-1, 3, 3), np.asarray(valid, bool),
                          None if altitude is None else np.asarray(altitude, float),
                          None if inliers is None else np.asarray(inliers, int))


def report_covariance(c, sigma_m_s: float, floor_m_s: float) -> np.ndarray:
    """A DVL report's covariance when it has a positive definite one (plus floor_m_s^2, for the scale-factor and
    alignment errors that the DVL's own figure leaves out), else sigma_m_s^2 on the diagonal."""
    if c is not None and np.all(np.isfinite(c)) and np.linalg.eigvalsh(0.5 * (c + c.T)).min() > 0:
        return c + np.eye(3) * floor_m_s ** 2
    return np.eye(3) * sigma_m_s ** 2


def dvl_stream(log, sigma_m_s: float, floor_m_s: float) -> VelocityStream:
    """Velocity reports of a visnav.devices DvlLog (covariances by `report_covariance`)."""
    covs = [report_covariance(r.covariance, sigma_m_s, floor_m_s) for r in log.velocity]
    return _velocity_stream(log.t_s, log.velocity_m_s, np.array(covs).reshape(-1, 3, 3), log.valid, log.altitude_m)


def _rotate(R: np.ndarray, x: np.ndarray) -> np.ndarray:
    return x @ R.T


def load_dive(folder: str | Path, config: FilterConfig, vision: VelocityStream | None = None) -> NavInput:
    """The streams of a dive folder (see the module text), with `vision` as its vision velocities."""
    from stereo_rig.dive import attitude as attitude_mod, depth as depth_mod, imu as imu_mod, mag as mag_mod
    from stereo_rig.dive.dvl import read_dvl_jsonl
    from stereo_rig.dive.gps import read_gps_nmea
    from stereo_rig.dive.info import ATTITUDE, DEPTH, DVL, GPS, IMU, MAG, TRUTH, Dive

    dive = Dive(folder)
    info = dive.info
    imu_path = dive.stream("imu", IMU)
    if imu_path is None:
        raise NavInputError(f"{dive.path(IMU)}: no IMU stream (the file with [sensors.imu] in dive.toml): the "
                            "filter needs one")
    mounts = {name: Lever.from_mount(m) for name, m in info.sensors.items()}
    imu = imu_mod.read_imu_csv(imu_path)
    R_bi = mounts["imu"].R_bs
    streams = Streams(ImuStream(imu.t_s, _rotate(R_bi, imu.accel_m_s2), _rotate(R_bi, imu.gyro_rad_s)),
                      vision=vision, skips={"imu": imu.stats.summary()})
    if dive.stream("dvl", DVL):
        log = read_dvl_jsonl(dive.path(DVL), info.start_time_s)
        streams.dvl = dvl_stream(log, config.dvl_sigma_m_s, config.dvl_sigma_floor_m_s)
        streams.skips["dvl"] = log.stats.summary()
    if dive.stream("depth", DEPTH):
        d = depth_mod.read_depth_csv(dive.path(DEPTH), info.water_density_kg_m3)
        streams.depth, streams.skips["depth"] = ScalarStream(d.t_s, d.depth_m), d.stats.summary()
    if dive.stream("mag", MAG):
        m = mag_mod.read_mag_csv(dive.path(MAG))
        streams.mag = MagStream(m.t_s, _rotate(mounts["mag"].R_bs, m.field))
        streams.skips["mag"] = m.stats.summary()
    if dive.stream("attitude", ATTITUDE):
        a = attitude_mod.read_attitude_csv(dive.path(ATTITUDE))
        streams.attitude = AttitudeStream(a.t_s, np.radians(a.rpy_deg))
        streams.skips["attitude"] = a.stats.summary()
    gps = read_gps_nmea(dive.path(GPS)) if dive.stream("gps", GPS) else None
    origin = origin_of(info.origin_lat_lon, gps)
    notes = [] if origin is None or info.origin_lat_lon else [
        f"origin: {origin.source}: {origin.lat_deg:.7f}, {origin.lon_deg:.7f}"]
    if gps is not None:
        streams.skips["gps"] = gps.stats.summary()
        fixes = gps.position_fixes                        # RMC (quality 1) when there is no GGA: autonomous
        if origin is not None and fixes:
            ne = np.array([geodetic_to_ned(f.lat_deg, f.lon_deg, origin.lat_lon) if f.valid else (math.nan, math.nan)
                           for f in fixes])
            hdop = np.array([f.hdop if math.isfinite(f.hdop) and f.hdop > 0 else 1.0 for f in fixes])
            streams.gps = GpsStream(np.array([f.t_s for f in fixes]), ne, np.array([f.valid for f in fixes]),
                                    config.gps_sigma_m * hdop, np.array([f.quality for f in fixes]))
    return NavInput(streams, mounts, origin, dive.path(TRUTH) if dive.has(TRUTH) else None, notes,
                    info.start_time_s)


def vision_file(path: str | Path) -> VelocityStream:
    """The vision velocities of a VEL.csv (stereo_rig.dive.velocities), in the camera frame."""
    from stereo_rig.dive.velocities import read_velocities_csv

    v = read_velocities_csv(path)
    return _velocity_stream(v.t_s, v.velocity_m_s, v.covariance, v.valid, None, v.inliers)


def vision_stream(rows) -> VelocityStream | None:
    """The vision velocities of the odometry's VelocityRows (visnav.odometry.velocity), in the left camera frame
    of the rectified pair; None without rows."""
    if not rows:
        return None
    return _velocity_stream([r.t_s for r in rows], np.nan_to_num(np.array([r.velocity[:3] for r in rows])),
                            np.array([np.diag(np.nan_to_num(r.variance[:3], nan=1.0)) for r in rows]),
                            [r.valid for r in rows], None, [r.inliers for r in rows])


def load_pool_run(folder: str | Path, config: FilterConfig) -> NavInput:
    """A SONIA pool run (MATLAB files) as navigation streams."""
    from stereo_rig.dive.info import Mount
    from visnav.devices.pool_run import read_pool_run

    run = read_pool_run(folder)
    mounts = {name: Lever.from_mount(Mount(*m)) for name, m in run.mounts.items()}
    streams = Streams(ImuStream(run.imu.t_s, run.imu.accel_m_s2, run.imu.gyro_rad_s),
                      dvl=dvl_stream(run.dvl, config.dvl_sigma_m_s, config.dvl_sigma_floor_m_s),
                      depth=ScalarStream(run.depth.t_s, run.depth.depth_m),
                      mag=MagStream(run.mag.t_s, run.mag.field),
                      skips={name: s.stats.summary() for name, s in
                             (("imu", run.imu), ("dvl", run.dvl), ("depth", run.depth), ("mag", run.mag))})
    return NavInput(streams, mounts, None, None, [], float(run.imu.t_s[0]))


def load_input(folder: str | Path, config: FilterConfig, vision: VelocityStream | None = None) -> NavInput:
    """A dive folder (with `vision` as its vision velocities) or a pool-run folder, told apart by their files."""
    folder = Path(folder)
    if not folder.is_dir():
        raise NavInputError(f"{folder}: not a folder")
    if (folder / "dive.toml").exists():
        return load_dive(folder, config, vision)
    if (folder / "DATA_IMU.mat").exists():
        return load_pool_run(folder, config)
    raise NavInputError(f"{folder}: neither a dive folder (dive.toml) nor a pool run (DATA_IMU.mat)")


def side_paths(out: Path) -> tuple[Path, Path]:
    """TRAJ.cov.csv and TRAJ.nav.json beside TRAJ.tum."""
    stem = out.with_suffix("") if out.suffix else out
    return stem.with_name(stem.name + ".cov.csv"), stem.with_name(stem.name + ".nav.json")


def filter_path(out: Path) -> Path:
    """TRAJ.filter.tum: the forward filter's trajectory beside a smoothed TRAJ.tum."""
    stem = out.with_suffix("") if out.suffix else out
    return stem.with_name(stem.name + ".filter.tum")


def summary(result: NavResult, nav_input: NavInput) -> dict:
    """The JSON summary of a run (TRAJ.nav.json)."""
    return {"mode": result.mode, "samples": int(len(result.t_s)),
            "duration_s": float(result.t_s[-1] - result.t_s[0]),
            "processing_s": round(result.processing_s, 3), "cpu_s": round(result.cpu_s, 3),
            "realtime_factor": round(result.realtime_factor, 1),
            "realtime_factor_cpu": round(result.realtime_factor_cpu, 1),
            "origin_lat_lon_deg": nav_input.origin_lat_lon,
            "origin": None if nav_input.origin is None else nav_input.origin.as_dict(),
            "timeline": [{"t_s": float(t), "source": s} for t, s in result.timeline],
            # per switch, the time without any fused GPS, DVL or vision update around it
            "switches": switch_delays(result.timeline, result.records),
            "time_per_source_s": {k: round(float(v), 3) for k, v in result.durations_s.items()},
            "accepted_updates": result.accepted, "rejected_updates": result.rejected,
            "reset_updates": result.resets,
            "final_sigma_m": [round(float(x), 4) for x in result.sigma[-1, :3]],
            # the RTS smoother's trajectory is TRAJ.tum (with TRAJ.cov.csv), the forward filter's TRAJ.filter.tum
            "smoothed": result.smoothed is not None,
            "smoothed_max_sigma_m": None if result.smoothed is None else
            [round(float(x), 4) for x in result.smoothed.sigma[:, :3].max(axis=0)],
            "filter_max_sigma_m": [round(float(x), 4) for x in result.sigma[:, :3].max(axis=0)],
            "magnetic": nav_input.magnetic,
            "inputs": nav_input.streams.skips, "notes": nav_input.notes + result.notes}


def _write_trajectory(out: Path, result: NavResult, origin_lat_lon=None) -> list[Path]:
    """TRAJ.tum (and, with an origin, TRAJ.geojson and TRAJ.gpx: stereo_rig.core.track_files) and TRAJ.cov.csv
    of `result`."""
    from stereo_rig.core.track_files import write_trajectory
    from stereo_rig.core.trajectory import Trajectory

    tracks = write_trajectory(out, Trajectory(result.t_s, result.p_n, result.quat_xyzw), TUM_SOURCE, origin_lat_lon)
    cov_path, _ = side_paths(out)
    with atomic_path(cov_path) as temp, temp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s"] + [f"sd_{n}" for n in STATE_NAMES] + ["cov_pn_pe", "cov_pn_pd", "cov_pe_pd"])
        for t, sd, c in zip(result.t_s, result.sigma, result.cov_p):
            w.writerow([f"{t:.6f}"] + [f"{x:.6g}" for x in sd] + [f"{c[0, 1]:.6g}", f"{c[0, 2]:.6g}", f"{c[1, 2]:.6g}"])
    return tracks + [cov_path]


def write_outputs(out: str | Path, result: NavResult, nav_input: NavInput) -> list[Path]:
    """TRAJ.tum (with an origin also TRAJ.geojson, TRAJ.gpx), TRAJ.cov.csv and TRAJ.nav.json: the smoother's when
    `result` was smoothed, with the forward filter's as TRAJ.filter.tum and TRAJ.filter.cov.csv; returns their
    paths."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    paths = _write_trajectory(out, result.smoothed_result(), nav_input.origin_lat_lon)
    if result.smoothed is not None:
        paths += _write_trajectory(filter_path(out), result)
    json_path = side_paths(out)[1]
    write_json(summary(result, nav_input), json_path, indent=1)
    return paths + [json_path]


def read_sigma_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """TRAJ.cov.csv: times t_s (K,) and the one-sigmas (K, len(STATE_NAMES)) of the error states, in
    STATE_NAMES order (positions m NED first)."""
    path = Path(path)
    header = ["t_s"] + [f"sd_{n}" for n in STATE_NAMES]
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows or rows[0][:len(header)] != header:
        raise NavInputError(f"{path}:1: not a covariance file of `visnav nav` (header t_s, {header[1]}, ...)")
    values = []
    for line, row in enumerate(rows[1:], start=2):
        if len(row) < len(header):
            raise NavInputError(f"{path}:{line}: {len(row)} columns, expected at least {len(header)}")
        try:
            values.append([float(x) for x in row[:len(header)]])
        except ValueError as exc:
            raise NavInputError(f"{path}:{line}: {exc}") from None
    if not values:
        raise NavInputError(f"{path}: no rows")
    values = np.array(values)
    return values[:, 0], values[:, 1:]


def imu_rate_hz(streams: Streams) -> float:
    """The IMU's median sample rate (Hz)."""
    dt = np.diff(streams.imu.t_s)
    return float(1.0 / np.median(dt)) if len(dt) else 0.0


def navigate_input(nav_input: NavInput, config: FilterConfig, mode: str = "auto", smooth: bool = False) -> NavResult:
    """Navigate what `load_input` read (with `smooth`, the RTS smoother too): the site's field and the
    magnetometer calibration first (visnav.nav.mag_setup), the measured field checked against the model
    afterwards. Where the IMU is slower than strapdown allows (STRAPDOWN_MIN_RATE_HZ): dead reckoning on the
    autopilot's attitude when the dive has one (no smoother), else an error saying what is missing."""
    from stereo_rig.dive.imu import STRAPDOWN_MIN_RATE_HZ
    from visnav.nav import mag_setup

    streams, rate = nav_input.streams, imu_rate_hz(nav_input.streams)
    if rate < STRAPDOWN_MIN_RATE_HZ:
        if streams.attitude is None:
            raise NavInputError(f"the IMU runs at {rate:.1f} Hz, too slow for strapdown (at least "
                                f"{STRAPDOWN_MIN_RATE_HZ:.0f} Hz), and the dive has no attitude stream "
                                "(nav/attitude.csv) to dead-reckon on")
        from visnav.nav.dead_reckoning import dead_reckon

        nav_input.notes.append(f"IMU at {rate:.1f} Hz: below {STRAPDOWN_MIN_RATE_HZ:.0f} Hz, not integrated")
        return dead_reckon(streams, nav_input.mounts, config, mode)
    config = mag_setup.prepare(nav_input, config)
    result = navigate(streams, nav_input.mounts, config, mode, nav_input.latitude_deg, smooth)
    mag_setup.check(nav_input, result)
    return result


def run_nav(folder, out, mode: str = "auto", config: FilterConfig | None = None,
            vision: VelocityStream | None = None, report_dir=None, smooth: bool = False) -> tuple[NavResult, NavInput]:
    """Read, navigate (with `smooth`, filter and RTS smoother), write; with `report_dir`, the report too."""
    config = config or FilterConfig()
    nav_input = load_input(folder, config, vision)
    result = navigate_input(nav_input, config, mode, smooth)
    write_outputs(out, result, nav_input)
    if report_dir is not None:
        from visnav.nav.report import write_report
        write_report(report_dir, result, nav_input)
    return result, nav_input
