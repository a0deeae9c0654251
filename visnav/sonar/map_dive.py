"""`visnav sonar map DIVE_DIR --out DIR`: the sonar map and optimised trajectory of a dive.

Reads the dive's Ping Viewer log (sonar/ping360.bin; record times from dive.toml's sonar log start), the
sonar's mounting (dive.toml [sensors.sonar]) and the dive's navigation: a trajectory given with
--trajectory, else the INS filter's (visnav.nav, written to DIR/nav.tum). Each scan line's beam is the
sensor's x axis turned by the head angle about the sensor's z axis, projected on the horizontal plane of
the body. A dive without navigation is mapped with the vehicle held still, the scan registrations alone
then giving its motion (reported). Writes DIR/trajectory.tum (the optimised poses of the graph's nodes:
horizontal position and yaw from the graph; depth, roll and pitch from the navigation), DIR/map.png,
DIR/map.npy, DIR/map.json and DIR/registrations.csv (one row per registration attempted).
"""
from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from stereo_rig.core.config import load_section, read_toml
from stereo_rig.core.errors import VisnavError
from visnav.dive import SONAR, Dive, Mount
from visnav.sonar.mapping import MappingConfig, MappingResult, SonarMapper
from visnav.sonar.scan_formation import SonarMap
from stereo_rig.core.trajectory import Trajectory, read_tum, write_tum

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "sonar.toml"
GRAD_TO_RAD = 2 * math.pi / 400
MAP_FRAME = ("world NED seen from above: rows run north to south, columns west to east; pixel (row, col) "
             "is centred at north = origin_north_m - row * metres_per_pixel, east = origin_east_m + col * "
             "metres_per_pixel; values are mean echo strength above the threshold (0..1), NaN unseen")


class SonarMapError(VisnavError):
    """A dive that cannot be mapped (no sonar log, no scan line inside the navigation)."""


def load_mapping_config(path: str | Path | None) -> MappingConfig:
    """The [map] section of `path` (default configs/sonar.toml; defaults if that file is absent)."""
    if path is None and not DEFAULT_CONFIG.exists():
        return MappingConfig()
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


def navigation(dive: Dive, args, out: Path, notes: list[str]) -> Trajectory | None:
    """The trajectory to map with: --trajectory, else the INS filter's, else None (no navigation)."""
    if args.trajectory:
        return read_tum(args.trajectory)
    from visnav.dive import IMU
    if not dive.has(IMU):
        notes.append(f"no navigation: {dive.path(IMU)} is absent and no --trajectory given; the vehicle is "
                     "held still and its motion comes from the scan registrations alone")
        return None
    from visnav.nav.filter_config import load_filter_config
    from visnav.nav.run import run_nav
    result, _ = run_nav(dive.folder, out / "nav.tum", "auto", load_filter_config(None))
    notes.append(f"navigation: INS filter over {result.t_s[-1] - result.t_s[0]:.1f} s, written to {out / 'nav.tum'}")
    return read_tum(out / "nav.tum")


def read_lines(dive: Dive, traj: Trajectory | None, counts: dict) -> Iterator[tuple]:
    """The usable scan lines (t_s, angle_rad, samples 0..1, range_m), streamed; once read through, `counts`
    holds the reader's skips by kind (first issues with their byte offsets) and the lines outside the
    navigation's time span."""
    from visnav.sonar.viewer_log import ScanLineReader
    path = dive.path(SONAR)
    if not path.exists():
        raise SonarMapError(f"{path}: no sonar log in this dive")
    t0, c = dive.info.sonar_log_start, dive.info.sound_speed_m_s
    reader = ScanLineReader(path)
    for line in reader:
        t = t0 + line.time_s
        if traj is not None and not traj.t_s[0] <= t <= traj.t_s[-1]:
            counts["outside_navigation"] = counts.get("outside_navigation", 0) + 1
            continue
        d = line.data
        yield t, d.angle_grad * GRAD_TO_RAD, np.asarray(d.data, dtype=np.float32) / 255.0, d.range_m(c)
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
    np.save(out / "map.npy", m.mean)
    seen = np.isfinite(m.mean)
    top = float(np.percentile(m.mean[seen], 99.5)) if seen.any() else 1.0
    img = np.where(seen, np.clip(m.mean / max(top, 1e-6), 0, 1) * 255, 0).astype(np.uint8)
    if not cv2.imwrite(str(out / "map.png"), img):
        raise OSError(f"{out / 'map.png'}: could not write")


def write_diagnostics(path: Path, diagnostics: list[dict]) -> None:
    """One CSV row per registration attempted."""
    if not diagnostics:
        path.write_text("kind,t_s,node_ref,node_mov,accepted,reason\n")
        return
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(diagnostics[0]))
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


def run_map(args: argparse.Namespace) -> int:
    """The `visnav sonar map` command."""
    dive, out = Dive(args.dive), Path(args.out)
    cfg = load_mapping_config(args.config)
    if args.method:
        cfg = replace(cfg, method=args.method)
    if args.size:
        cfg = replace(cfg, scan=replace(cfg.scan, size_px=args.size))
    out.mkdir(parents=True, exist_ok=True)
    notes: list[str] = []
    counts: dict = {}
    traj = navigation(dive, args, out, notes)
    result = run_mapping(read_lines(dive, traj, counts), traj, dive.info.sensors.get("sonar", Mount()), cfg,
                         progress=lambda n: print(f"visnav sonar map: {n} scan lines mapped", file=sys.stderr))
    write_tum(out / "trajectory.tum", optimised_trajectory(result, traj))
    m = result.sonar_map(cfg.map_cell_m)
    write_map(out, m)
    write_diagnostics(out / "registrations.csv", result.diagnostics)
    info = summary(result, m, counts, notes, cfg)
    (out / "map.json").write_text(json.dumps(info, indent=2) + "\n")
    skipped = sum(v for k, v in counts.items() if k != "issues")
    for note in notes:
        print(f"visnav sonar map: {note}", file=sys.stderr)
    print(f"visnav sonar map: {result.lines} scan lines ({skipped} skipped), {info['registrations']} registrations, "
          f"{info['closures_accepted']} closures accepted; {info['seconds_per_scan_line'] * 1e3:.2f} ms per line, "
          f"{info['realtime_factor']:.0f}x real time; wrote {out}/trajectory.tum, map.png, map.npy, map.json",
          file=sys.stderr)
    return 0


def add_map_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav sonar map`."""
    parser.epilog = ("example:\n  visnav sonar map out/tank/dive --out out/tank/sonar\n"
                     "  visnav sonar map DIVE --trajectory nav.tum --method conventional --out out/scan_slam")
    parser.add_argument("dive", metavar="DIVE_DIR", help="a dive folder with sonar/ping360.bin and dive.toml")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--trajectory", metavar="TUM", help="navigation to map with (default: run the INS filter)")
    parser.add_argument("--config", metavar="FILE", help="settings TOML, section [map] (default: configs/sonar.toml)")
    parser.add_argument("--method", choices=("ssf", "conventional"),
                        help="ssf: scans re-rendered from the graph; conventional: scans formed once (default: config)")
    parser.add_argument("--size", type=int, choices=(128, 256), help="scan grid N (default: config)")
