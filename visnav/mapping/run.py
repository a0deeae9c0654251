"""The map stage on dive folders: per-pair depth, refinement, fusion in tiles, and the files of the map.

Inputs are the earlier stages' products, never computed here: the body trajectory (TUM, local NED) and,
when the dive has one, the sonar stage's map (its folder). The pairs' depth and the tiles' fusion run on an
executor (visnav/parallel.py: local worker processes or a Dask cluster); the refinement of each dive's
poses runs here, in order. The trajectory's world is taken to be the dive's local NED about its geodetic
origin (stereo_rig.dive.origin), which georeferences cloud.laz, layers.tif and the trajectory's GeoJSON/GPX.
"""
from __future__ import annotations

import logging
import tempfile
import time
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recon.dense import load_stereo_config
from recon.tiles import fuse_tile
from stereo_rig.calibration import load_calibration
from stereo_rig.core.errors import VisnavError
from stereo_rig.dive import info as dive_files
from stereo_rig.dive.info import Dive
from stereo_rig.dive.pairs import PairReader
from visnav.mapping.build import FusedMap, PosedPairs, fused_map, register_frames, tile_jobs
from visnav.mapping.config import MapConfig
from visnav.mapping.frames import PairSource, frame_results
from stereo_rig.core.jsonio import write_json
from visnav.mapping.outputs import low_visibility_spans, write_cloud, write_mesh
from visnav.mapping.poses import T_body_rectified, camera_pose, corrected_trajectory, covered
from stereo_rig.core.geodesy import crs_doc, utm_crs
from stereo_rig.core.track_files import write_trajectory
from stereo_rig.core.trajectory import Trajectory, read_tum
from stereo_rig.dive.origin import LocalOrigin, local_origin
from visnav.parallel import Workers, open_workers

log = logging.getLogger("visnav.map")
REFINERS = ("icp", "colmap", "none")
TUM_SOURCE = ("visnav map: body FRD pose (T_world_body) refined at the fused pairs, in the dive's local NED "
              "(x north, y east, z down, m)")


class MapInputError(VisnavError):
    """A dive that cannot be mapped: no stereo, no calibration, no usable pose."""


@dataclass(frozen=True)
class MapRequest:
    """What the map of a dive is built from: the dive, the output folder, the body trajectory (and what it is,
    for map.json), the sonar stage's folder (None: no sonar layer), the options of the `visnav map` contract,
    and the local worker processes or the address of a Dask scheduler to run on instead (map_dive)."""
    dive: Path
    out: Path
    trajectory: Path
    source: str = ""                     # default: "given: TRAJECTORY"
    sonar: Path | None = None
    method: str = "propagation"
    refine: str = "icp"
    device: str = "cpu"
    workers: int = 2
    scheduler: str | None = None


def check_dive(dive: Dive) -> None:
    """MapInputError unless the dive has a stereo camera, its pairs and their calibration."""
    if "stereo" not in dive.info.sensors:
        raise MapInputError(f"{dive.folder / 'dive.toml'}: no [sensors.stereo]: the dive has no stereo camera to map with")
    if not (dive.path(dive_files.STEREO) / "frames.csv").is_file():
        raise MapInputError(f"{dive.path(dive_files.STEREO) / 'frames.csv'}: no such file: the dive has no stereo pairs")
    if not dive.has(dive_files.CALIBRATION):
        raise MapInputError(f"{dive.path(dive_files.CALIBRATION)}: no such file: the stereo pairs need a calibration")


def _check_device(device: str) -> None:
    """MapInputError unless torch and kornia (the gpu extra) are installed and can use `device`."""
    try:
        from recon.accelerated import resolve_device
        resolve_device(device)
    except (ImportError, ValueError) as exc:
        raise MapInputError(f"--device {device}: {exc}") from None


def make_refiner(kind: str, config: MapConfig, reader: PairReader, calib, out: Path):
    """The pose refiner of `--refine`: registration in a pose graph (icp), COLMAP bundle adjustment (colmap,
    its project in out/colmap) or none."""
    if kind == "icp":
        from visnav.mapping.refine import IcpRefiner
        return IcpRefiner(config.refine, config.fusion)
    if kind == "colmap":
        from visnav.mapping.colmap_refine import ColmapRefiner
        return ColmapRefiner(reader, calib, out / "colmap", config.colmap)
    return None


def map_dive(request: MapRequest, config: MapConfig) -> dict:
    """Build and write the map of a dive on `request.workers` local processes, or on the cluster of
    `request.scheduler`; returns the map.json document."""
    with open_workers(request.workers, request.scheduler) as workers:
        return map_dives([request], config, workers)[0]


@dataclass
class _Staged:
    """A dive whose poses are final and whose tiles are being fused."""
    request: MapRequest
    dive: Dive
    traj: Trajectory
    source: str
    posed: PosedPairs
    tiles: list
    spool: tempfile.TemporaryDirectory
    fusion_started: float
    started: float


def map_dives(requests: list[MapRequest], config: MapConfig, workers: Workers) -> list[dict]:
    """Build and write the maps of several dives on `workers` (visnav.parallel.open_workers); each request's
    own workers and scheduler are not used. Each dive's pairs are computed in parallel and its poses refined
    in turn; its tiles are submitted as soon as its poses are final, so they fuse while the next dive's pairs
    are computed; then its files are written. Returns the map.json documents, in order."""
    dives = [Dive(r.dive) for r in requests]
    for request, dive in zip(requests, dives):
        check_dive(dive)
        if request.device != "cpu":
            _check_device(request.device)
    docs, previous = [], None
    with ExitStack() as spools:
        for request, dive in zip(requests, dives):
            staged = _stage(request, dive, config, workers, spools)
            if previous is not None:
                docs.append(_finish(previous, config))
            previous = staged
        if previous is not None:
            docs.append(_finish(previous, config))
    return docs


def _stage(request: MapRequest, dive: Dive, config: MapConfig, workers: Workers, spools: ExitStack) -> _Staged:
    """Poses, the pairs' depth (written to a spool folder in the output folder, removed by _finish or, on an
    error, with `spools`), the refinement, and the dive's tiles submitted."""
    started = time.perf_counter()
    out = request.out
    out.mkdir(parents=True, exist_ok=True)
    traj, source = read_tum(request.trajectory), request.source or f"given: {request.trajectory}"
    log.info("poses from %s", source)
    reader = PairReader(dive.path(dive_files.STEREO))
    calib = load_calibration(dive.path(dive_files.CALIBRATION)).rectify()
    spool = tempfile.TemporaryDirectory(prefix=".depth-", dir=out)
    spools.callback(spool.cleanup)
    pairs = PairSource(reader.folder, dive.path(dive_files.CALIBRATION), request.method, load_stereo_config(),
                       config, request.device, Path(spool.name))
    T_bc = T_body_rectified(dive.info.sensors["stereo"].T_body_sensor, calib.R1)
    pose_of = lambda t: camera_pose(traj, t, T_bc) if covered(traj, t) else None
    posed = register_frames(frame_results(pairs, len(reader), workers, _progress), pose_of,
                            make_refiner(request.refine, config, reader, calib, out))
    if not posed.poses_in:
        reasons = "; ".join(sorted({f.reason for f in posed.frames}))[:300]
        raise MapInputError(f"{reader.folder}: none of the {len(posed.frames)} pairs could be fused ({reasons})")
    jobs = tile_jobs(posed, config.fusion, config.tiles)
    log.info("fusing %d tiles of %g m", len(jobs), config.tiles.size_m)
    return _Staged(request, dive, traj, source, posed, [workers.submit(fuse_tile, job) for job in jobs], spool,
                   time.perf_counter(), started)


def _finish(staged: _Staged, config: MapConfig) -> dict:
    """The dive's tiles merged, its files written; returns its map.json document."""
    request, dive, traj = staged.request, staged.dive, staged.traj
    pieces = [t.result() for t in staged.tiles]
    staged.spool.cleanup()
    fused = fused_map(staged.posed, pieces, time.perf_counter() - staged.fusion_started)
    refined = _refined_trajectory(traj, fused)
    origin = local_origin(dive)
    doc = map_document(dive, request, config, fused, staged.source, origin)
    _write(request.out, fused, refined, doc, None if origin is None else origin.lat_lon)
    sonar = _sonar(request.sonar, refined)
    doc["coverage"] = coverage(fused, sonar, refined)
    doc["layers"] = _write_layers(request.out, dive, fused, refined, sonar, doc["low_visibility"], config,
                                  None if origin is None else origin.lat_lon)
    if sonar is not None:
        doc["sonar"] = {"scan_lines": sonar.lines, "T_map_sonar": sonar.T_map_sonar.as_dict()}
    doc["seconds"] = round(time.perf_counter() - staged.started, 2)
    write_json(doc, request.out / "map.json", indent=1)
    return doc


def _sonar(folder: Path | None, refined: Trajectory):
    if folder is None:
        return None
    from visnav.mapping.sonar_layer import sonar_layer

    layer = sonar_layer(folder, refined)
    log.info("sonar layer: %d scan lines, registered onto the map's track (RMS %.3f m)", layer.lines,
             layer.T_map_sonar.rms_m)
    return layer


def coverage(fused: FusedMap, sonar, refined: Trajectory) -> list[dict]:
    """The source covering each stretch of the stereo survey: runs of pairs that are fused ('stereo'), and
    runs that are not, covered by the sonar map where it saw the seabed under the track ('sonar') or not
    ('none')."""
    parts, frames = [], fused.frames
    for f in frames:
        source = "stereo" if f.used else _uncovered_source(f.t_s, sonar, refined)
        if parts and parts[-1]["source"] == source:
            parts[-1]["t_end_s"] = f.t_s
        else:
            parts.append({"t_start_s": f.t_s, "t_end_s": f.t_s, "source": source})
    return parts


def _uncovered_source(t_s: float, sonar, refined: Trajectory) -> str:
    if sonar is None or not covered(refined, t_s):
        return "none"
    ne = refined.at(t_s).position_m[:, :2]
    seen = np.isfinite(sonar.grid.sample(*sonar.T_map_sonar.inverse(ne).T))
    return "sonar" if seen.all() else "none"


def _write_layers(out: Path, dive: Dive, fused: FusedMap, refined: Trajectory, sonar, spans, config,
                  origin_lat_lon) -> dict:
    """layers.tif and layers.png: seabed elevation from the mesh, the sonar's intensity, the source per cell."""
    from visnav.mapping.layers import write_layers

    track = refined.position_m[:, :2]
    low = np.zeros(len(track), bool)
    for a, b in spans:
        low |= (refined.t_s >= a) & (refined.t_s <= b)
    return write_layers(out, fused.mesh if len(fused.mesh.vertices) else None, track, config.layers.cell_m,
                        sonar=None if sonar is None else sonar.grid,
                        T_map_sonar=None if sonar is None else sonar.T_map_sonar, low_visibility=low,
                        origin_lat_lon=origin_lat_lon, title=f"Dive {dive.info.name}")


def _progress(done: int, total: int) -> None:
    if done == total or done % max(1, total // 10) == 0:
        log.info("pairs %d/%d", done, total)


def _refined_trajectory(traj: Trajectory, fused: FusedMap) -> Trajectory:
    """`traj` moved by the corrections the refinement found at the fused pairs' times."""
    keys = sorted(fused.poses_out)
    time_of = {f.index: f.t_s for f in fused.frames}
    t_s = np.array([time_of[k] for k in keys])
    before = np.array([fused.poses_in[k] for k in keys])
    after = np.array([fused.poses_out[k] for k in keys])
    return corrected_trajectory(traj, t_s, before, after)


def map_document(dive: Dive, request: MapRequest, config: MapConfig, fused: FusedMap, source: str,
                 origin: LocalOrigin | None) -> dict:
    """map.json: frame, origin and projection, voxel, pairs fused and skipped with reasons, counts,
    low-visibility spans."""
    frames = fused.frames
    t_s = np.array([f.t_s for f in frames])
    unusable = np.array([(f.visibility is not None and not f.visibility.usable) or f.reason.startswith("no match")
                         for f in frames])
    spans = low_visibility_spans(t_s, unusable)
    return {
        "frame": "local NED of the dive (x north, y east, z down), metres",
        "origin": None if origin is None else origin.as_dict(),
        "projection": None if origin is None else crs_doc(utm_crs(*origin.lat_lon)),
        "voxel_m": config.fusion.voxel_m,
        "method": request.method, "refine": request.refine, "device": request.device,
        "trajectory_source": source,
        "pairs": len(frames), "pairs_fused": len(fused.fused), "pairs_skipped": len(fused.skipped),
        "skipped": [{"index": f.index, "t_s": f.t_s, "reason": f.reason} for f in fused.skipped],
        "vertices": len(fused.mesh.vertices), "triangles": len(fused.mesh.triangles),
        "points": len(fused.cloud.points),
        "low_visibility": spans,
        "fusion": fused.stats,
        "frames": [f.as_dict() for f in frames],
    }


def _write(out: Path, fused: FusedMap, refined: Trajectory, doc: dict, origin) -> None:
    """mesh.ply, cloud.ply, cloud.laz (with an origin), trajectory.tum (and with an origin .geojson, .gpx)."""
    if len(fused.mesh.vertices):
        write_mesh(fused.mesh, out / "mesh.ply")
    cloud = fused.cloud
    if len(cloud.points):
        write_cloud(cloud, out / "cloud.ply")
        if origin is not None:
            from visnav.mapping.georef import write_laz

            doc["laz"] = write_laz(np.asarray(cloud.points), np.asarray(cloud.colors),
                                   np.asarray(cloud.normals) if cloud.has_normals() else None, origin,
                                   out / "cloud.laz")
    write_trajectory(out / "trajectory.tum", refined, TUM_SOURCE, origin)
