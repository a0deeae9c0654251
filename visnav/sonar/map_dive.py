"""The sonar stage of a dive: its Ping360 log mapped along its navigation, and the stage's files.

Reads the dive's Ping Viewer log (sonar/ping360.bin; record times from dive.toml's sonar log start) and the
sonar's mounting (dive.toml [sensors.sonar]); the navigation is an input (the nav stage's trajectory), never
computed here. Each scan line's beam is the sensor's x axis turned by the head angle about the sensor's z
axis, projected on the horizontal plane of the body. A dive without navigation is mapped with the vehicle
held still, the scan registrations alone then giving its motion (reported). `write_sonar` writes
DIR/trajectory.tum (the optimised poses of the graph's nodes: horizontal position and yaw from the graph;
depth, roll and pitch from the navigation; with a geodetic origin also DIR/trajectory.geojson and .gpx),
DIR/map.png, DIR/map.npy, DIR/map.tif and DIR/map_preview.png (visnav.sonar.map_georef), DIR/map.json and
DIR/registrations.csv (one row per registration attempted). The navigation is taken to be in the dive's
local NED about its origin (stereo_rig.dive.origin), as `visnav nav` writes it; without navigation, or
without an origin, the map is local.
"""
from __future__ import annotations

import csv
import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from stereo_rig.core.config import load_section, read_toml
from stereo_rig.core.config_files import configs_dir
from stereo_rig.core.files import atomic_path
from stereo_rig.dive.info import SONAR, Dive, Mount
from visnav.sonar.device import grad_to_rad
from stereo_rig.core.errors import VisnavError
from visnav.sonar.mapping import MappingConfig, MappingResult, SonarMapper
from stereo_rig.core.jsonio import write_json
from visnav.sonar.scan_formation import SonarMap
from stereo_rig.core.track_files import write_trajectory
from stereo_rig.core.trajectory import Trajectory
from stereo_rig.dive.origin import LocalOrigin, local_origin
from visnav.mapping.layers import SonarGrid

DEFAULT_CONFIG = configs_dir() / "sonar.toml"
TUM_SOURCE = ("visnav sonar: body FRD pose (T_world_body) of the sonar pose graph's nodes in the dive's local NED "
              "(x north, y east, z down, m)")
MAP_FRAME = ("world NED seen from above: rows run north to south, columns west to east; pixel (row, col) "
             "is centred at north = origin_north_m - row * metres_per_pixel, east = origin_east_m + col * "
             "metres_per_pixel; values are mean echo strength above the threshold (0..1), NaN unseen")


class SonarMapError(VisnavError):
    """A dive that cannot be mapped (no sonar log, no scan line inside the navigation)."""


def load_mapping_config(path: str | Path | None) -> MappingConfig:
    """The [map] section of `path` (default configs/sonar.toml)."""
    path = Path(path or DEFAULT_CONFIG)
    return load_section(MappingConfig, read_toml(path).get("map"), f"{path}: [map]")


def beam_yaw_body(R_body_sensor: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Yaw (rad, from body x towards body y) of beams at head angles `angle_rad` of a sonar mounted with
    R_body_sensor: the direction (cos a, sin a, 0) of the sensor frame taken to the body and projected."""
    d = R_body_sensor @ np.stack([np.cos(angle_rad), np.sin(angle_rad), np.zeros_like(angle_rad)])
    return np.arctan2(d[1], d[0])


def planar(traj: Trajectory) -> np.ndarray:
    """(N, 3) x north, y east, yaw of a body trajectory in NED."""
    return np.column_stack([traj.position_m[:, :2], traj.rotations.as_euler("ZYX")[:, 0]])


def read_lines(dive: Dive, traj: Trajectory | None, counts: dict) -> Iterator[tuple]:
    """The usable scan lines (t_s, angle_rad, samples 0..1, range_m), streamed; once read through, `counts`
    holds the reader's skips by kind (first issues with their byte offsets) and the lines outside the
    navigation's time span."""
    from visnav.sonar.viewer_log import ScanLineReader
    path = dive.stream("sonar", SONAR)
    if path is None:
        raise SonarMapError(f"{dive.path(SONAR)}: no sonar log in this dive (the file, with [sensors.sonar] in "
                            "dive.toml)")
    t0, c = dive.info.sonar_log_start, dive.info.sound_speed_m_s
    reader = ScanLineReader(path)
    for line in reader:
        t = t0 + line.time_s
        if traj is not None and not traj.t_s[0] <= t <= traj.t_s[-1]:
            counts["outside_navigation"] = counts.get("outside_navigation", 0) + 1
            continue
        d = line.data
        yield t, grad_to_rad(d.angle_grad), np.asarray(d.data, dtype=np.float32) / 255.0, d.range_m(c)
    for kind, n in reader.counts().items():
        counts[kind] = counts.get(kind, 0) + n
    counts["issues"] = [str(issue) for issue in reader.issues[:20]]


def run_mapping(lines: Iterable[tuple], traj: Trajectory | None, mount: Mount, cfg: MappingConfig,
                chunk: int = 2048, progress: Callable[[int], None] | None = None) -> MappingResult:
    """Feed the lines with their dead-reckoning poses (looked up `chunk` lines at a time) to a SonarMapper
    whose radial grid reaches the first chunk's longest range (cfg.scan.range_m if set); `progress` gets
    the number of lines fed after each chunk."""
    mapper, lines = None, iter(lines)
    for batch in iter(lambda: list(itertools.islice(lines, chunk)), []):
        t = np.array([l[0] for l in batch])
        dr = planar(traj.at(t)) if traj is not None else np.zeros((len(t), 3))
        beam = beam_yaw_body(mount.R_body_sensor, np.array([l[1] for l in batch]))
        if mapper is None:
            mapper = SonarMapper(cfg, cfg.scan.range_m or max(l[3] for l in batch), mount.position_m[:2])
        for i, (ti, _, samples, range_m) in enumerate(batch):
            mapper.add_line(ti, dr[i], beam[i], samples, range_m)
        if progress is not None:
            progress(len(mapper.store))
    if mapper is None:
        raise SonarMapError("no usable scan line" + (" inside the navigation's time span" if traj else ""))
    return mapper.finish()


def optimised_trajectory(result: MappingResult, traj: Trajectory | None) -> Trajectory:
    """The graph's nodes as a 3D trajectory: x, y, yaw from the graph; depth, roll, pitch from `traj`."""
    t = result.t_s
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, poses = t[keep], result.poses[keep]
    if traj is None:
        z, roll_pitch = np.zeros(len(t)), np.zeros((len(t), 2))
    else:
        nav = traj.at(t)
        z, roll_pitch = nav.position_m[:, 2], nav.rotations.as_euler("ZYX")[:, 1:]
    quat = Rotation.from_euler("ZYX", np.column_stack([poses[:, 2], roll_pitch])).as_quat()
    return Trajectory(t, np.column_stack([poses[:, :2], z]), quat)


def write_map(out: Path, m: SonarMap) -> None:
    """map.npy (float32, NaN unseen) and map.png (8-bit, stretched to the 99.5th percentile, 0 unseen)."""
    import cv2
    with atomic_path(out / "map.npy") as temp:
        np.save(temp, m.mean)
    seen = np.isfinite(m.mean)
    top = float(np.percentile(m.mean[seen], 99.5)) if seen.any() else 1.0
    img = np.where(seen, np.clip(m.mean / max(top, 1e-6), 0, 1) * 255, 0).astype(np.uint8)
    with atomic_path(out / "map.png") as temp:
        if not cv2.imwrite(str(temp), img):
            raise OSError(f"{out / 'map.png'}: could not write")


def write_diagnostics(path: Path, diagnostics: list[dict]) -> None:
    """One CSV row per registration attempted."""
    fields = list(diagnostics[0]) if diagnostics else ["kind", "t_s", "node_ref", "node_mov", "accepted", "reason"]
    with atomic_path(path) as temp, temp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(diagnostics)


def summary(result: MappingResult, m: SonarMap, counts: dict, notes: list[str], cfg: MappingConfig) -> dict:
    """map.json: the map's geometry and frame, what was read and skipped, closures and timings."""
    acc = [d for d in result.diagnostics if d["accepted"]]
    duration = float(result.t_s[-1] - result.t_s[0]) if len(result.t_s) > 1 else 0.0
    return {"origin_north_m": m.north0_m, "origin_east_m": m.east0_m, "metres_per_pixel": m.cell_m,
            "shape": list(m.mean.shape), "frame": MAP_FRAME, "method": cfg.method,
            "scan_size_px": cfg.scan.size_px, "scan_lines": result.lines, "nodes": len(result.t_s),
            "skipped": counts, "notes": notes,
            "registrations": len(result.diagnostics), "closures_accepted": len(acc),
            "closures_by_kind": {k: sum(d["kind"] == k for d in acc) for k in ("A", "B")},
            "seconds_per_scan_line": result.seconds_total / max(result.lines, 1),
            "seconds_per_registration": float(np.mean(result.seconds_registration)) if result.seconds_registration else 0.0,
            "realtime_factor": duration / max(result.seconds_total, 1e-9)}


@dataclass
class SonarRun:
    """A dive's sonar mapping: the graph's result, its map, the optimised trajectory, the reader's skips by
    kind, notes for the user, and the geodetic origin of its world (None: local, `local_reason` says why)."""
    result: MappingResult
    map: SonarMap
    trajectory: Trajectory
    counts: dict
    notes: list[str] = field(default_factory=list)
    origin: LocalOrigin | None = None
    local_reason: str | None = None


def map_sonar(dive: Dive, traj: Trajectory | None, cfg: MappingConfig,
              progress: Callable[[int], None] | None = None) -> SonarRun:
    """Map the dive's Ping360 log along `traj` (body poses, local NED; None: the vehicle held still)."""
    notes = [] if traj is not None else [
        "no navigation given: the vehicle is held still and its motion comes from the scan registrations alone"]
    counts: dict = {}
    result = run_mapping(read_lines(dive, traj, counts), traj, dive.info.sensors.get("sonar", Mount()), cfg,
                         progress=progress)
    origin = local_origin(dive) if traj is not None else None
    reason = None if origin is not None else (
        "no navigation: the map's world starts at the vehicle's first pose, not at a known place" if traj is None
        else "the dive has no geodetic origin ([origin] in dive.toml, or a GPS position fix)")
    return SonarRun(result, result.sonar_map(cfg.map_cell_m), optimised_trajectory(result, traj), counts, notes,
                    origin, reason)


def write_sonar(out: Path, run: SonarRun, cfg: MappingConfig, title: str = "Sonar map") -> dict:
    """trajectory.tum (.geojson, .gpx), map.npy, map.png, map.tif, map_preview.png, registrations.csv and
    map.json (last) in `out`; returns map.json."""
    from visnav.sonar.map_georef import write_georeferenced

    out.mkdir(parents=True, exist_ok=True)
    write_trajectory(out / "trajectory.tum", run.trajectory, TUM_SOURCE,
                     None if run.origin is None else run.origin.lat_lon)
    write_map(out, run.map)
    grid = SonarGrid(run.map.mean, run.map.north0_m, run.map.east0_m, run.map.cell_m)
    georef = write_georeferenced(out, grid, run.trajectory.position_m[:, :2], run.origin, run.local_reason, title)
    write_diagnostics(out / "registrations.csv", run.result.diagnostics)
    info = {**summary(run.result, run.map, run.counts, run.notes, cfg), **georef}
    write_json(info, out / "map.json")
    return info
