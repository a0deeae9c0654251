"""The stages of a dive, in the order they run (STAGES, at the end of this file):

  sync      the rig's synchronisation, from the pairs' timestamps or two videos' content: the one-pixel rule
  stereo    dense stereo of a few example pairs: disparity maps and metric clouds
  odometry  stereo visual odometry: camera poses and vision velocities
  nav       the aided INS (IMU, DVL, depth, GPS, magnetometer, vision): the dive's trajectory
  sonar     the Ping360 log mapped along that trajectory: sonar map and optimised track
  map       the fused, refined 3D model, the sonar filling turbid stretches, and its georeferenced layers

Each stage is a function (DiveRun, its output folder) -> summary that calls its package's library
functions on the dive files it declares (`reads`) and on the products of the earlier stages it declares
(`uses`), and writes its products into its own folder; `skip` says why a dive cannot have it (None when it
can). visnav.pipeline.run chains them and owns caching, progress, parallelism and the manifest.
"""
from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Protocol

import numpy as np

from stereo_rig.core.errors import VisnavError
from stereo_rig.core.jsonio import write_json
from stereo_rig.dive import info as files
from stereo_rig.dive.info import Dive
from visnav.pipeline.settings import ProcessSettings

log = logging.getLogger(__name__)


class Progress(Protocol):
    """Progress bars: `progress(label, total)` opens one and gives its update(count done); `close` ends them."""

    def __call__(self, label: str, total: int | None) -> Callable[[int], None]: ...

    def close(self) -> None: ...


class StageError(VisnavError):
    """A stage that cannot run on what the dive and the earlier stages gave it."""


@dataclass(frozen=True)
class StageConfigs:
    """The settings files of the stages (configs/stereo.toml, nav.toml, sonar.toml, map.toml)."""
    stereo: object
    nav: object
    sonar: object
    map: object

    @classmethod
    def defaults(cls) -> "StageConfigs":
        from recon.dense import load_stereo_config
        from visnav.mapping.config import load_map_config
        from visnav.nav.filter_config import load_filter_config
        from visnav.sonar.map_dive import load_mapping_config

        return cls(load_stereo_config(), load_filter_config(), load_mapping_config(None), load_map_config())


@dataclass
class DiveRun:
    """One dive going through the pipeline: where its products go, what was chosen, what is done."""
    dive: Dive
    out: Path
    settings: ProcessSettings
    configs: StageConfigs
    progress: Progress
    workers: int = 2
    scheduler: str | None = None
    pool: object | None = None          # visnav.parallel.Workers shared by the dives of one run (None: its own)
    given: dict[tuple[str, str], Path] = dataclasses.field(default_factory=dict)    # (stage, file) -> path
    done: dict[str, Path] = dataclasses.field(default_factory=dict)
    failures: dict[str, str] = dataclasses.field(default_factory=dict)

    @property
    def pairs(self) -> Dive:
        """The dive whose stereo/ the pair stages read: the sync stage's, when it extracted pairs from videos."""
        extracted = self.done["sync"] / EXTRACTED if "sync" in self.done else None
        return Dive(extracted) if extracted is not None and extracted.is_dir() else self.dive

    def product(self, stage: str, name: str) -> Path | None:
        """The file `name` of an earlier stage: given in its stead (`given`), else of that stage when it ran;
        None when it did not run or wrote no such file."""
        if (stage, name) in self.given:
            return self.given[stage, name]
        path = self.done[stage] / name if stage in self.done else None
        return path if path is not None and path.is_file() else None


@dataclass(frozen=True)
class Stage:
    """A stage: its name, its function, why a dive may not have it, what it reads and the settings it uses."""
    name: str
    run: Callable[[DiveRun, Path], dict]
    skip: Callable[[DiveRun], str | None]
    reads: tuple[str, ...]
    uses: tuple[str, ...]
    settings: Callable[[DiveRun], dict]


def _no_pairs(run: DiveRun) -> str | None:
    if not (run.pairs.path(files.STEREO) / "frames.csv").is_file():
        return f"no stereo pairs ({run.pairs.path(files.STEREO) / 'frames.csv'} is absent)"
    if not run.pairs.has(files.CALIBRATION):
        return f"no calibration ({run.pairs.path(files.CALIBRATION)} is absent)"
    if "stereo" not in run.pairs.info.sensors:
        return f"no [sensors.stereo] in {run.pairs.path('dive.toml')}"
    return None


# --- sync ------------------------------------------------------------------------------------------------

VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov")
EXTRACTED = "dive"            # the sync stage's dive folder whose stereo/ holds the pairs it extracted


def stereo_videos(dive: Dive) -> tuple[Path, Path] | None:
    """stereo/left.* and stereo/right.* (videos, dive format), or None."""
    found = [next((dive.path(files.STEREO) / f"{side}{x}" for x in VIDEO_SUFFIXES
                   if (dive.path(files.STEREO) / f"{side}{x}").is_file()), None) for side in ("left", "right")]
    return None if None in found else (found[0], found[1])


def _no_sync(run: DiveRun) -> str | None:
    videos_only = not (run.dive.path(files.STEREO) / "frames.csv").is_file() and stereo_videos(run.dive) is not None
    return _no_pairs(run) if not videos_only or not run.dive.has(files.CALIBRATION) else None


def sync(run: DiveRun, out: Path) -> dict:
    """sync.json: the offset between the two cameras and the one-pixel rule at the speed, distance and turn rate
    of configs/process.toml [sync]. From the pairs' capture times when the dive has pairs (the largest offset
    is judged); else from the content of its two videos (stereo_rig.sync), whose pairs, extracted at the left
    camera's times, go into a dive folder of this stage (`EXTRACTED`, the dive's other files linked), which
    the later stages read (the residual is the estimate's uncertainty)."""
    from stereo_rig.calibration import load_calibration
    from stereo_rig.dive.pairs import read_frames
    from stereo_rig.sync import sync_acceptance

    s = run.settings.sync
    focal_px = float(load_calibration(run.dive.path(files.CALIBRATION)).K1[0, 0])
    if (run.dive.path(files.STEREO) / "frames.csv").is_file():
        records = read_frames(run.dive.path(files.STEREO))
        if not records:
            raise StageError(f"{run.dive.path(files.STEREO) / 'frames.csv'}: no pair listed")
        offsets = np.array([r.t_right_s - r.t_left_s for r in records])
        doc = {"source": "pair timestamps (stereo/frames.csv: t_right_s - t_left_s)", "pairs": len(offsets),
               "offset_s": float(np.median(offsets)), "max_offset_s": float(np.abs(offsets).max()),
               "uncertainty_s": float(offsets.std())}
        error_s = doc["max_offset_s"]
    else:
        doc = _pairs_from_videos(run, out)
        error_s = doc["uncertainty_s"]
    acceptance = sync_acceptance(error_s, s.speed_m_s, s.distance_m, focal_px, s.rotation_deg_s, s.max_shift_px)
    doc |= {"focal_px": focal_px, "settings": dataclasses.asdict(s),
            "acceptance": {**acceptance.to_dict(), "ok": acceptance.meets}}
    write_json(doc, out / "sync.json")
    if not acceptance.meets:
        log.warning(f"the cameras' sync error of {1e3 * error_s:.2f} ms makes {acceptance.shift_px:.2f} px of image "
                    f"shift at {s.speed_m_s} m/s, {s.distance_m} m: over the {s.max_shift_px} px rule (the rig "
                    f"meets it up to {acceptance.max_speed_m_s:.2f} m/s)")
    return {"pairs": doc["pairs"], "sync_error_ms": 1e3 * error_s, "ok": acceptance.meets}


def _pairs_from_videos(run: DiveRun, out: Path) -> dict:
    """The videos' offset, and their pairs extracted into out/EXTRACTED/stereo (the dive's other files linked)."""
    from stereo_rig.sync import estimate_video_offset
    from stereo_rig.sync_pairs import extract_pairs

    left, right = stereo_videos(run.dive)
    s = run.settings.sync
    estimate = estimate_video_offset(left, right, s.max_lag_s)
    derived = out / EXTRACTED
    derived.mkdir()
    for entry in run.dive.folder.iterdir():
        if entry.name != files.STEREO:
            (derived / entry.name).symlink_to(entry.resolve())
    n = extract_pairs(left, right, estimate.offset_s, derived / files.STEREO, s.extract_rate_hz, "interpolate",
                      run.dive.info.start_time_s, fps=estimate.fps)
    log.info(f"{n} pairs extracted from {left.name} and {right.name} at {s.extract_rate_hz} Hz, the right video "
             f"{1e3 * estimate.offset_s:+.2f} ms from the left")
    return {"source": f"video content ({left.name}, {right.name}); pairs extracted at the left camera's times",
            "pairs": n, **estimate.to_dict()}


# --- stereo ----------------------------------------------------------------------------------------------

def example_pairs(n_pairs: int, count: int) -> list[int]:
    """`count` pair positions spread evenly over `n_pairs` pairs."""
    return sorted(set(np.linspace(0, n_pairs - 1, min(count, n_pairs)).round().astype(int).tolist()))


def stereo(run: DiveRun, out: Path) -> dict:
    """NNNNNN/disparity.npy and cloud.ply (left camera frame) for a few pairs spread over the dive."""
    from recon.dense import default_max_disparity
    from recon.images import read_pair
    from recon.stereo_pair import run_stereo
    from stereo_rig.calibration import load_calibration
    from stereo_rig.dive.pairs import PairReader, image_name

    reader = PairReader(run.pairs.path(files.STEREO))
    calib = load_calibration(run.pairs.path(files.CALIBRATION))
    picked = example_pairs(len(reader), run.settings.stereo.example_pairs)
    update, rows = run.progress("stereo pairs", len(picked)), []
    for n, k in enumerate(picked):
        record = reader.records[k]
        name = image_name(record.index)
        pair = read_pair(reader.folder / "left" / name, reader.folder / "right" / name)
        result = run_stereo(pair, calib, run.settings.stereo.method, default_max_disparity(pair.size[0]),
                            run.configs.stereo, out / f"{record.index:06d}")
        rows.append({"pair": record.index, "t_s": record.t_left_s, "density": float(np.isfinite(result.disparity).mean()),
                     "points": 0 if result.cloud is None else len(result.cloud), "seconds": result.seconds})
        update(n + 1)
    write_json({"method": run.settings.stereo.method, "pairs": rows}, out / "stereo.json")
    return {"pairs": len(rows), "mean_density": float(np.mean([r["density"] for r in rows]))}


# --- odometry --------------------------------------------------------------------------------------------

def odometry(run: DiveRun, out: Path) -> dict:
    """poses.txt (KITTI: rectified left camera to world), velocities.csv (VEL.csv) and trajectory.tum (the body
    trajectory they imply, for a dive without inertial navigation)."""
    from stereo_rig.calibration import load_calibration
    from visnav.mapping.poses import T_body_rectified
    from visnav.odometry.dive_odometry import BODY_TUM_SOURCE, body_trajectory, dive_odometry
    from stereo_rig.dive.velocities import write_velocities
    from stereo_rig.core.trajectory import write_kitti_poses, write_tum

    from stereo_rig.dive.pairs import read_frames

    n = len(read_frames(run.pairs.path(files.STEREO)))
    update = run.progress("odometry frames", n)
    vo = dive_odometry(run.pairs.folder, report=log.debug, progress=lambda k: update(k + 1))
    write_kitti_poses(out / "poses.txt", vo.result.poses)
    write_velocities(out / "velocities.csv", vo.result.rows)
    calib = load_calibration(run.pairs.path(files.CALIBRATION)).rectify()
    T_bc = T_body_rectified(run.pairs.info.sensors["stereo"].T_body_sensor, calib.R1)
    write_tum(out / "trajectory.tum", body_trajectory(vo, T_bc), source=BODY_TUM_SOURCE)
    valid = sum(r.valid for r in vo.result.rows)
    if valid < len(vo.result.rows):
        log.warning(f"{len(vo.result.rows) - valid} of {len(vo.result.rows)} motions not measured "
                    f"({len(vo.result.predicted)} poses predicted at constant velocity)")
    return {"frames": n, "motions_measured": valid, "motions": len(vo.result.rows)}


# --- nav -------------------------------------------------------------------------------------------------

def _no_imu(run: DiveRun) -> str | None:
    if run.dive.stream("imu", files.IMU) is None:
        return f"no IMU stream ({run.dive.path(files.IMU)} with [sensors.imu]): no inertial navigation"
    return None


def nav(run: DiveRun, out: Path) -> dict:
    """trajectory.tum (the RTS smoother's: offline, the dive's future is known), trajectory.cov.csv,
    trajectory.filter.tum (the forward filter's), trajectory.nav.json and the navigation report, aided by the
    odometry's velocities when that stage ran."""
    from visnav.nav.run import run_nav, vision_file

    velocities = run.product("odometry", "velocities.csv")
    vision = vision_file(velocities) if velocities is not None else None
    result, nav_input = run_nav(run.dive.folder, out / "trajectory.tum", "auto", run.configs.nav, vision, out,
                                smooth=True)
    for note in nav_input.notes + result.notes:
        log.info(note)
    return {"poses": len(result.t_s), "duration_s": float(result.t_s[-1] - result.t_s[0]),
            "aiding": " -> ".join(s for _, s in result.timeline), "rejected_updates": sum(result.rejected.values())}


# --- sonar -----------------------------------------------------------------------------------------------

def _no_sonar(run: DiveRun) -> str | None:
    if run.dive.stream("sonar", files.SONAR) is None:
        return f"no sonar log ({run.dive.path(files.SONAR)} with [sensors.sonar])"
    return None


def sonar(run: DiveRun, out: Path) -> dict:
    """The sonar map along the nav stage's trajectory (held still without one): map.npy, map.png, map.tif,
    map_preview.png, map.json, trajectory.tum (.geojson, .gpx with an origin), registrations.csv."""
    from visnav.sonar.map_dive import map_sonar, write_sonar
    from stereo_rig.core.trajectory import read_tum

    traj_path = run.product("nav", "trajectory.tum")
    update = run.progress("sonar scan lines", None)
    result = map_sonar(run.dive, read_tum(traj_path) if traj_path else None, run.configs.sonar, progress=update)
    for note in result.notes:
        log.warning(note)
    info = write_sonar(out, result, run.configs.sonar, title=f"Sonar map, dive {run.dive.info.name}")
    return {"scan_lines": info["scan_lines"], "closures_accepted": info["closures_accepted"],
            "georeferenced": info["georeferenced"]}


# --- map -------------------------------------------------------------------------------------------------

def body_poses(run: DiveRun) -> tuple[Path | None, str]:
    """The trajectory the map is built on: one given, else the nav stage's, else the odometry's body trajectory."""
    if ("nav", "trajectory.tum") in run.given:
        return run.given["nav", "trajectory.tum"], f"given: {run.given['nav', 'trajectory.tum']}"
    nav_path = run.product("nav", "trajectory.tum")
    if nav_path is not None:
        return nav_path, "aided INS (the nav stage's nav/trajectory.tum)"
    return run.product("odometry", "trajectory.tum"), ("stereo visual odometry alone (the odometry stage's "
                                                       "odometry/trajectory.tum: the body starts at the origin, "
                                                       "level, heading north)")


def fused_map(run: DiveRun, out: Path) -> dict:
    """mesh.ply, cloud.ply, cloud.laz, trajectory.tum, layers.tif, layers.png and map.json (visnav.mapping), on
    the trajectory of `body_poses`, with the sonar stage's map as its sonar layer when that stage ran."""
    from visnav.mapping.run import MapRequest, map_dive, map_dives

    traj, source = body_poses(run)
    if traj is None:
        raise StageError("map: no trajectory: neither the nav nor the odometry stage produced one")
    m = run.settings.map
    request = MapRequest(run.pairs.folder, out, traj, source, run.done.get("sonar"), m.method, m.refine, m.device,
                         run.workers, run.scheduler)
    doc = map_dive(request, run.configs.map) if run.pool is None else map_dives([request], run.configs.map, run.pool)[0]
    if doc["pairs_skipped"]:
        log.warning(f"{doc['pairs_skipped']} of {doc['pairs']} pairs not fused (reasons in map/map.json)")
    return {"pairs_fused": doc["pairs_fused"], "pairs": doc["pairs"], "vertices": doc["vertices"],
            "low_visibility_spans": len(doc["low_visibility"])}


def _no_map(run: DiveRun) -> str | None:
    reason = _no_pairs(run)
    if reason is None and body_poses(run)[0] is None:
        reason = "no trajectory: neither the nav nor the odometry stage made one"
    return reason


def _section(*parts) -> Callable[[DiveRun], dict]:
    """The settings a stage's result depends on: sections of ProcessSettings / StageConfigs by dotted name."""
    def settings(run: DiveRun) -> dict:
        out = {}
        for part in parts:
            owner, name = part.split(".")
            value = getattr(run.settings if owner == "process" else run.configs, name)
            out[part] = dataclasses.asdict(value)
        return out
    return settings


PAIRS = (files.STEREO, files.CALIBRATION, "dive.toml")
STAGES = (
    Stage("sync", sync, _no_sync, PAIRS, (), _section("process.sync")),
    Stage("stereo", stereo, _no_pairs, PAIRS, ("sync",), _section("process.stereo", "configs.stereo")),
    Stage("odometry", odometry, _no_pairs, PAIRS, ("sync",), _section()),
    Stage("nav", nav, _no_imu, ("nav", "dive.toml"), ("odometry",), _section("configs.nav")),
    Stage("sonar", sonar, _no_sonar, ("sonar", "dive.toml"), ("nav",), _section("configs.sonar")),
    Stage("map", fused_map, _no_map, PAIRS, ("sync", "nav", "odometry", "sonar"),
          _section("process.map", "configs.map", "configs.stereo")),
)
