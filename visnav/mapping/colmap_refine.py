"""Offline refinement of the stereo pairs' camera poses with COLMAP (pycolmap, CPU): `visnav map --refine colmap`.

Frames: world = the dive's local NED (m); camera = the rectified left camera (x right, y down, z forward).
Poses in and out are T_world_cam (4x4, camera points to the world); COLMAP stores cam_from_world, converted
at the boundary (`colmap_pose`, `world_pose`).

1. Both images of each pair are rectified with the calibration and written to workdir/images: the poses are
   the rectified left camera's, the rig becomes a pure baseline and both cameras exact pinholes, with no
   distortion model to carry into COLMAP. SIFT on the CPU, on images scaled down to max_image_size_px.
2. Matching only where the views can overlap: the two images of a pair, and all four image pairs between a
   pair and each of its `neighbours` next pairs in time and `neighbours` nearest pairs by prior position
   (within neighbour_radius_m); RANSAC two-view verification.
3. One rig (left camera the reference, right camera at the calibration's baseline), one frame per pair at
   its prior pose; points triangulated at those poses (pycolmap.triangulate_points).
4. Bundle adjustment with the intrinsics and the rig fixed (the known baseline gives the scale) and the
   trajectory as priors. Positions: COLMAP's pose-prior adjuster, covariance position_sigma_m^2 I on the
   left camera's centre (the priors also fix the gauge). Rotations: pycolmap 4.2's PosePrior holds no
   rotation, so they enter as pseudo-observations: every frame also holds a virtual pinhole camera at the
   left camera that sees constant anchor points ANCHOR_DISTANCE_M away along fixed directions from the
   prior pose, each observed twice (a track needs two). Its focal length is set so that, at BA's unit pixel
   weight, the anchors weigh as a Gaussian rotation prior of rotation_sigma_deg about the camera x and y
   axes and ANCHOR_AXIS_RATIO times that about the optical axis (the heading of a down-looking camera);
   their pull on the position is below 1e-3 of their pull on the rotation. Two rounds: BA, observations
   beyond max_reprojection_error_px dropped, BA.
A pair with fewer than min_points_per_pair observations of points that other pairs also see is not
registered: it keeps its input pose, and the result says why.
"""
from __future__ import annotations

import logging
import shutil
import time
from dataclasses import dataclass, field as dc_field
from pathlib import Path

import cv2
import numpy as np

from stereo_rig.calibration import StereoCalibration
from stereo_rig.config import field

log = logging.getLogger("visnav.map")

RIG_ID, LEFT, RIGHT, VIRTUAL = 1, 1, 2, 3          # camera ids are the rig's sensor ids
ANCHOR_DISTANCE_M = 1.0e4
ANCHOR_XY = 2.0 ** 0.25 * np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])   # normalised, z = 1
ANCHOR_REPEATS = 8      # observations of each anchor: a track needs two; more keep each residual small
STATUS_REGISTERED, STATUS_NO_FEATURES, STATUS_FEW_MATCHES = "registered", "no features", "too few matches"


class ColmapError(ValueError):
    """COLMAP refinement that cannot run: pycolmap missing, or inputs that do not fit together."""


@dataclass(frozen=True)
class ColmapSettings:
    """Settings of the COLMAP refinement (see the module docstring for where each one acts)."""
    max_image_size_px: int = field(1600, lambda v: v >= 100, ">= 100 px")
    max_features: int = field(4000, lambda v: v >= 100, ">= 100")
    neighbours: int = field(3, lambda v: v >= 1, ">= 1")
    neighbour_radius_m: float = field(3.0, lambda v: v > 0, "positive")
    position_sigma_m: float = field(0.1, lambda v: v > 0, "positive")
    rotation_sigma_deg: float = field(2.0, lambda v: 0 < v <= 45, "in (0, 45] deg")
    ba_iterations: int = field(100, lambda v: v >= 1, ">= 1")
    min_points_per_pair: int = field(30, lambda v: v >= 6, ">= 6")
    ba_loss_scale_px: float = field(1.0, lambda v: v > 0, "positive")


@dataclass
class PairStatus:
    """One pair: registered or why not, its SIFT keypoints (left, right), its observations of points also
    seen by other pairs, its RMS reprojection error (px, NaN when not registered) and how far refinement
    moved it from its input pose (m, deg)."""
    status: str
    keypoints: tuple[int, int] = (0, 0)
    shared_observations: int = 0
    reprojection_rms_px: float = float("nan")
    moved_m: float = 0.0
    moved_deg: float = 0.0

    @property
    def registered(self) -> bool:
        return self.status == STATUS_REGISTERED


@dataclass
class ColmapResult:
    """Refined poses (pair index -> 4x4 T_world_cam, the input pose where a pair is not registered), the
    status of every pair, the sparse model's counts and errors, and the time of each step (s)."""
    poses: dict[int, np.ndarray]
    pairs: dict[int, PairStatus]
    points: int = 0
    observations: int = 0
    verified_image_pairs: int = 0
    reprojection_px: dict[str, float] = dc_field(default_factory=dict)    # mean before / after BA
    bundle_adjustment: dict = dc_field(default_factory=dict)              # the solver's summary
    timings_s: dict[str, float] = dc_field(default_factory=dict)
    settings: ColmapSettings = dc_field(default_factory=ColmapSettings)

    @property
    def registered(self) -> list[int]:
        return [i for i, p in self.pairs.items() if p.registered]

    def report(self) -> dict:
        fallback = {}
        for p in self.pairs.values():
            if not p.registered:
                fallback[p.status] = fallback.get(p.status, 0) + 1
        n = max(len(self.pairs), 1)
        return {"method": "colmap", "pairs": len(self.pairs), "registered": len(self.registered),
                "fallback_to_input_pose": fallback, "points": self.points, "observations": self.observations,
                "verified_image_pairs": self.verified_image_pairs,
                "reprojection_px": {k: round(v, 3) for k, v in self.reprojection_px.items()},
                "bundle_adjustment": self.bundle_adjustment,
                "timings_s": {k: round(v, 3) for k, v in self.timings_s.items()},
                "time_per_pair_s": round(self.timings_s.get("total", 0.0) / n, 3),
                "settings": vars(self.settings),
                "per_pair": [{"index": i, "status": p.status, "keypoints": list(p.keypoints),
                              "shared_observations": p.shared_observations,
                              "reprojection_rms_px": None if np.isnan(p.reprojection_rms_px)
                              else round(p.reprojection_rms_px, 3),
                              "moved_m": round(p.moved_m, 4), "moved_deg": round(p.moved_deg, 3)}
                             for i, p in self.pairs.items()]}


def _pycolmap():
    try:
        import pycolmap
    except ImportError as exc:
        raise ColmapError(f"--refine colmap needs pycolmap, which cannot be imported ({exc}): "
                          "pip install pycolmap (the CPU build is enough)") from None
    return pycolmap


def colmap_pose(T_world_cam: np.ndarray):
    """pycolmap.Rigid3d cam_from_world of a 4x4 T_world_cam."""
    pycolmap = _pycolmap()
    T = np.linalg.inv(np.asarray(T_world_cam, float))
    return pycolmap.Rigid3d(pycolmap.Rotation3d(T[:3, :3]), T[:3, 3])


def world_pose(cam_from_world) -> np.ndarray:
    """4x4 T_world_cam of a pycolmap.Rigid3d cam_from_world."""
    T = np.eye(4)
    T[:3, :4] = cam_from_world.matrix()
    return np.linalg.inv(T)


def refine_with_colmap(pairs: list[tuple[int, float, Path, Path]], calib: StereoCalibration,
                       poses_in: dict[int, np.ndarray], workdir: Path, config: ColmapSettings) -> ColmapResult:
    """Refined T_world_cam of the pairs (index, left time Unix s, raw left image, raw right image) that have
    a pose in `poses_in`, starting from and held to those poses; workdir receives a COLMAP project (images/,
    database.db, sparse/), replaced when it exists."""
    pycolmap = _pycolmap()
    started = time.perf_counter()
    pairs = sorted((p for p in pairs if p[0] in poses_in), key=lambda p: p[1])
    if not pairs:
        raise ColmapError("--refine colmap: no pair has an input pose")
    rect = calib if calib.P1 is not None else calib.rectify()
    workdir = Path(workdir)
    shutil.rmtree(workdir / "images", ignore_errors=True)
    shutil.rmtree(workdir / "sparse", ignore_errors=True)
    (workdir / "database.db").unlink(missing_ok=True)
    (workdir / "sparse").mkdir(parents=True)
    prior = np.array([poses_in[p[0]] for p in pairs])
    timings = {}
    keypoints = _extract(pycolmap, pairs, rect, workdir, config)
    timings["features"] = time.perf_counter() - started
    verified = _match(pycolmap, workdir, _image_pairs(prior, config), keypoints)
    timings["matching"] = time.perf_counter() - started - sum(timings.values())
    model = _triangulate(pycolmap, workdir, prior)
    timings["triangulation"] = time.perf_counter() - started - sum(timings.values())
    shared = _shared_observations(model, len(pairs))
    status = [STATUS_REGISTERED if s >= config.min_points_per_pair else
              STATUS_NO_FEATURES if kp[0] < config.min_points_per_pair else STATUS_FEW_MATCHES
              for s, kp in zip(shared, keypoints)]
    keep = [k for k, s in enumerate(status) if s == STATUS_REGISTERED]
    result = ColmapResult(poses={p[0]: poses_in[p[0]].copy() for p in pairs}, pairs={}, settings=config,
                          verified_image_pairs=verified)
    rms = {}
    if len(keep) >= 2:
        rec = _with_rotation_priors(pycolmap, model, keep, prior, config)
        result.reprojection_px["before"] = _mean_error(rec)
        result.bundle_adjustment = _adjust(pycolmap, rec, keep, prior, config)
        result.reprojection_px["after"] = _mean_error(rec)
        result.points, result.observations = _real_counts(rec)
        rms = _pair_rms(rec, keep)
        for k in keep:
            result.poses[pairs[k][0]] = world_pose(rec.frame(k + 1).rig_from_world)
        rec.write(str(workdir / "sparse"))
    else:
        status = [STATUS_FEW_MATCHES if s == STATUS_REGISTERED else s for s in status]
    timings["bundle_adjustment"] = time.perf_counter() - started - sum(timings.values())
    timings["total"] = time.perf_counter() - started
    result.timings_s = timings
    for k, (index, *_rest) in enumerate(pairs):
        d = np.linalg.inv(poses_in[index]) @ result.poses[index]
        angle = np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1)))
        result.pairs[index] = PairStatus(status[k], keypoints[k], int(shared[k]), rms.get(k, float("nan")),
                                         float(np.linalg.norm(d[:3, 3])), float(angle))
    log.info("colmap: %d of %d pairs registered, %d points, %.2f px after BA, %.1f s", len(result.registered),
             len(pairs), result.points, result.reprojection_px.get("after", float("nan")), timings["total"])
    return result


def _sensor(pycolmap, camera_id: int):
    return pycolmap.sensor_t(type=pycolmap.SensorType.CAMERA, id=camera_id)


def _data(pycolmap, camera_id: int, image_id: int):
    return pycolmap.data_t(sensor_id=_sensor(pycolmap, camera_id), id=image_id)


def _image_id(k: int, camera_id: int) -> int:
    """Image id of camera `camera_id` in the k-th pair (frame id k + 1)."""
    return 3 * k + camera_id


def _image_name(k: int, camera_id: int) -> str:
    return f"{('left', 'right')[camera_id - 1]}/{k:06d}.png"


def _rig_baseline(rect: StereoCalibration) -> np.ndarray:
    """Right camera from the left one in the rectified frames: X_right = X_left + t, t (m)."""
    return np.linalg.solve(rect.P2[:, :3], rect.P2[:, 3])


def _extract(pycolmap, pairs, rect: StereoCalibration, workdir: Path, config: ColmapSettings) -> list[tuple[int, int]]:
    """Database with the cameras, the rig, one frame a pair and the SIFT features of the rectified images
    (written to workdir/images); returns the keypoint counts (left, right) per pair."""
    width, height = rect.image_size
    maps = rect.rectify_maps()
    options = pycolmap.FeatureExtractionOptions()
    options.sift.max_num_features = config.max_features
    options.num_threads = 1
    extractor = pycolmap.FeatureExtractor.create(options, pycolmap.Device.cpu)
    scale = min(1.0, config.max_image_size_px / max(width, height))
    counts = []
    with pycolmap.Database.open(str(workdir / "database.db")) as db:
        rig = pycolmap.Rig(rig_id=RIG_ID)
        rig.add_ref_sensor(_sensor(pycolmap, LEFT))
        rig.add_sensor(_sensor(pycolmap, RIGHT), pycolmap.Rigid3d(pycolmap.Rotation3d(), _rig_baseline(rect)))
        for camera_id, P in ((LEFT, rect.P1), (RIGHT, rect.P2)):     # COLMAP puts pixel centres at +0.5
            db.write_camera(pycolmap.Camera(model="PINHOLE", width=width, height=height, camera_id=camera_id,
                                            params=[P[0, 0], P[1, 1], P[0, 2] + 0.5, P[1, 2] + 0.5]), True)
        db.write_rig(rig, True)
        for k, (index, _t, left_path, right_path) in enumerate(pairs):
            frame = pycolmap.Frame(frame_id=k + 1, rig_id=RIG_ID)
            for camera_id in (LEFT, RIGHT):
                frame.add_data_id(_data(pycolmap, camera_id, _image_id(k, camera_id)))
            db.write_frame(frame, True)
            pair_counts = []
            for camera_id, path in ((LEFT, left_path), (RIGHT, right_path)):
                raw = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
                if raw is None:
                    raise ColmapError(f"{path}: cannot read the image")
                rect.check_image_size(raw.shape[1], raw.shape[0], str(path))
                image = cv2.remap(raw, *maps[2 * camera_id - 2: 2 * camera_id], cv2.INTER_LINEAR)
                out = workdir / "images" / _image_name(k, camera_id)
                out.parent.mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(out), image)
                small = image if scale == 1.0 else cv2.resize(image, None, fx=scale, fy=scale,
                                                              interpolation=cv2.INTER_AREA)
                kp, desc = extractor.extract_from_uint8_array(np.ascontiguousarray(small))
                kp = pycolmap.keypoints_to_matrix(kp)
                kp[:, :3] /= scale                                    # x, y (corner origin) and scale
                image_id = _image_id(k, camera_id)
                im = pycolmap.Image(name=_image_name(k, camera_id), camera_id=camera_id, image_id=image_id)
                im.frame_id = k + 1
                db.write_image(im, True)
                db.write_keypoints(image_id, kp)
                db.write_descriptors(image_id, desc)
                pair_counts.append(len(kp))
            counts.append(tuple(pair_counts))
    return counts


def _image_pairs(prior: np.ndarray, config: ColmapSettings) -> list[tuple[int, int]]:
    """Pairs (k, j), k <= j, of stereo pairs (in time order) to match: each with itself, with its `neighbours`
    next ones in time, and with its `neighbours` nearest by prior position among those within
    neighbour_radius_m of it but further than that along the trajectory: another pass over the same ground."""
    n, m, radius = len(prior), config.neighbours, config.neighbour_radius_m
    centres = prior[:, :3, 3]
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(centres, axis=0), axis=1))])
    out = {(k, k) for k in range(n)}
    for k in range(n):
        out |= {(k, j) for j in range(k + 1, min(n, k + 1 + m))}
        dist = np.linalg.norm(centres - centres[k], axis=1)
        near = [j for j in np.argsort(dist) if dist[j] <= radius < abs(along[j] - along[k])]
        out |= {(min(k, j), max(k, j)) for j in near[:m]}
    return sorted(out)


def _match(pycolmap, workdir: Path, pairs: list[tuple[int, int]], keypoints) -> int:
    """SIFT matching and two-view verification of the images of `pairs` (the left-right pair of a stereo
    pair, all four between two stereo pairs); returns the number of verified image pairs."""
    views = []
    for k, j in pairs:
        views += [((k, LEFT), (k, RIGHT))] if k == j else [((k, a), (j, b)) for a in (LEFT, RIGHT) for b in (LEFT, RIGHT)]
    has_features = lambda view: keypoints[view[0]][view[1] - 1] > 0
    path = workdir / "image_pairs.txt"
    path.write_text("".join(f"{_image_name(*a)} {_image_name(*b)}\n" for a, b in views
                            if has_features(a) and has_features(b)))
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = 0
    pycolmap.match_image_pairs(str(workdir / "database.db"), pycolmap.FeatureMatchingOptions(),
                               pycolmap.ImportedPairingOptions(match_list_path=path), verification,
                               pycolmap.Device.cpu)
    with pycolmap.Database.open(str(workdir / "database.db")) as db:
        return db.num_verified_image_pairs()


def _triangulate(pycolmap, workdir: Path, prior: np.ndarray):
    """Points triangulated from the verified matches with every frame at its prior pose."""
    rec = pycolmap.Reconstruction()
    with pycolmap.Database.open(str(workdir / "database.db")) as db:
        for camera in db.read_all_cameras():
            rec.add_camera(camera)
        for rig in db.read_all_rigs():
            rec.add_rig(rig)
        for frame in db.read_all_frames():
            frame.rig_from_world = colmap_pose(prior[frame.frame_id - 1])
            rec.add_frame(frame)
        for image in db.read_all_images():
            rec.add_image(image)
    for frame_id in list(rec.frames):
        rec.register_frame(frame_id)
    options = pycolmap.IncrementalPipelineOptions()
    options.triangulation.random_seed = 0
    options.ba_refine_sensor_from_rig = options.ba_refine_focal_length = options.ba_refine_extra_params = False
    out = workdir / "triangulated"
    out.mkdir(exist_ok=True)
    model = pycolmap.triangulate_points(rec, str(workdir / "database.db"), str(workdir / "images"), str(out),
                                        True, options, False)
    shutil.rmtree(out)
    return model


def _shared_observations(model, n: int) -> np.ndarray:
    """Per pair: its images' observations of points that another pair also sees."""
    frame_of = {image_id: image.frame_id for image_id, image in model.images.items()}
    shared = np.zeros(n, int)
    for point in model.points3D.values():
        frames = [frame_of[e.image_id] for e in point.track.elements]
        if len(set(frames)) > 1:
            np.add.at(shared, np.array(frames) - 1, 1)
    return shared


def _anchor_information() -> np.ndarray:
    """3x3 information on the camera's rotation (rad) of the anchors' observations, per unit focal length
    and per observation of each: d(x, y)/d(theta) of a point at normalised (x, y) rotating with the camera."""
    J = []
    for x, y in ANCHOR_XY:
        J += [(x * y, -(1 + x * x), y), (1 + y * y, -x * y, -x)]
    J = np.array(J)
    return J.T @ J


ANCHOR_AXIS_RATIO = float(np.sqrt(_anchor_information()[0, 0] / _anchor_information()[2, 2]))


def _anchor_focal_px(config: ColmapSettings) -> float:
    """Focal length (px/rad) of the virtual camera: sigma about the camera x and y axes is rotation_sigma_deg."""
    return 1.0 / (np.radians(config.rotation_sigma_deg) * np.sqrt(ANCHOR_REPEATS * _anchor_information()[0, 0]))


def _with_rotation_priors(pycolmap, model, keep: list[int], prior: np.ndarray, config: ColmapSettings):
    """The registered frames of `model` (and the points they share) in a new reconstruction whose rig also
    holds the virtual camera, each frame's virtual image observing its constant anchors."""
    f = _anchor_focal_px(config)
    side = 4 * f * np.abs(ANCHOR_XY).max()
    rec = pycolmap.Reconstruction()
    for camera_id in (LEFT, RIGHT):
        rec.add_camera(model.camera(camera_id))
    rec.add_camera(pycolmap.Camera(model="PINHOLE", width=int(side), height=int(side), camera_id=VIRTUAL,
                                   params=[f, f, side / 2, side / 2]))
    rig = pycolmap.Rig(rig_id=RIG_ID)
    rig.add_ref_sensor(_sensor(pycolmap, LEFT))
    rig.add_sensor(_sensor(pycolmap, RIGHT), model.rig(RIG_ID).sensor_from_rig(_sensor(pycolmap, RIGHT)))
    rig.add_sensor(_sensor(pycolmap, VIRTUAL), pycolmap.Rigid3d())
    rec.add_rig(rig)
    anchors_xy = np.repeat(f * ANCHOR_XY + side / 2, ANCHOR_REPEATS, axis=0)
    for k in keep:
        frame = pycolmap.Frame(frame_id=k + 1, rig_id=RIG_ID)
        for camera_id in (LEFT, RIGHT, VIRTUAL):
            frame.add_data_id(_data(pycolmap, camera_id, _image_id(k, camera_id)))
        frame.rig_from_world = model.frame(k + 1).rig_from_world
        rec.add_frame(frame)
        for camera_id in (LEFT, RIGHT, VIRTUAL):
            xy = (anchors_xy if camera_id == VIRTUAL else
                  np.array([p.xy for p in model.image(_image_id(k, camera_id)).points2D]).reshape(-1, 2))
            image = pycolmap.Image(name=f"virtual/{k:06d}" if camera_id == VIRTUAL else _image_name(k, camera_id),
                                   keypoints=xy, camera_id=camera_id, image_id=_image_id(k, camera_id))
            image.frame_id = k + 1
            rec.add_image(image)
        rec.register_frame(k + 1)
    kept = {_image_id(k, c) for k in keep for c in (LEFT, RIGHT)}
    for point in model.points3D.values():
        track = [e for e in point.track.elements if e.image_id in kept]
        if len({e.image_id // 3 for e in track}) > 1:
            rec.add_point3D(point.xyz, pycolmap.Track(track), point.color)
    for k in keep:
        T = prior[k]
        for j, (x, y) in enumerate(ANCHOR_XY):
            direction = np.array([x, y, 1.0]) / np.linalg.norm([x, y, 1.0])
            track = pycolmap.Track()
            for r in range(ANCHOR_REPEATS):
                track.add_element(_image_id(k, VIRTUAL), ANCHOR_REPEATS * j + r)
            rec.add_point3D(T[:3, :3] @ (ANCHOR_DISTANCE_M * direction) + T[:3, 3], track)
    return rec


def _anchor_ids(rec) -> set[int]:
    return {p for p in rec.point3D_ids()
            if rec.image(rec.point3D(p).track.elements[0].image_id).camera_id == VIRTUAL}


def _adjust(pycolmap, rec, keep: list[int], prior: np.ndarray, config: ColmapSettings) -> dict:
    """One pose-prior BA from the prior poses (intrinsics and rig fixed, soft-L1 loss); its summary.

    One round only: COLMAP's pose-prior adjuster first fits a similarity of the model to the priors, which
    also scales the rig's baseline; from the prior poses that similarity is the identity, from a refined
    model it would hand the baseline the priors' scale error."""
    options = pycolmap.BundleAdjustmentOptions(refine_focal_length=False, refine_principal_point=False,
                                               refine_extra_params=False, refine_sensor_from_rig=False,
                                               print_summary=False)
    options.ceres.solver_options.max_num_iterations = config.ba_iterations
    options.ceres.loss_function_type = pycolmap.LossFunctionType.SOFT_L1
    options.ceres.loss_function_scale = config.ba_loss_scale_px
    covariance = np.eye(3) * config.position_sigma_m ** 2
    priors = [pycolmap.PosePrior(corr_data_id=_data(pycolmap, LEFT, _image_id(k, LEFT)), position=prior[k][:3, 3],
                                 position_covariance=covariance,
                                 coordinate_system=pycolmap.PosePriorCoordinateSystem.CARTESIAN) for k in keep]
    ba_config = pycolmap.BundleAdjustmentConfig()
    for k in keep:
        for camera_id in (LEFT, RIGHT, VIRTUAL):
            ba_config.add_image(_image_id(k, camera_id))
    for p in _anchor_ids(rec):
        ba_config.add_constant_point(p)
    adjuster = pycolmap.create_pose_prior_bundle_adjuster(options, pycolmap.PosePriorBundleAdjustmentOptions(),
                                                          ba_config, priors, rec)
    summary = adjuster.solve()
    ceres, n = summary.ceres_summary, max(summary.num_residuals, 1)
    return {"iterations": ceres.num_successful_steps + ceres.num_unsuccessful_steps,
            "termination": summary.termination_type.name, "residuals": summary.num_residuals,
            "initial_rms": round(float(np.sqrt(2 * ceres.initial_cost / n)), 4),
            "final_rms": round(float(np.sqrt(2 * ceres.final_cost / n)), 4),
            "time_s": round(ceres.total_time_in_seconds, 3)}


def _observations(rec, image_id: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) observed pixels and (N, 2) reprojected pixels of an image's triangulated points."""
    image = rec.image(image_id)
    points = [(p.xy, rec.point3D(p.point3D_id).xyz) for p in image.points2D if p.has_point3D()]
    if not points:
        return np.zeros((0, 2)), np.zeros((0, 2))
    xy, xyz = map(np.array, zip(*points))
    cam = image.cam_from_world() * xyz
    return xy, image.camera.img_from_cam(cam, False)


def _pair_rms(rec, keep: list[int]) -> dict[int, float]:
    """RMS reprojection error (px) of each registered pair's left and right observations."""
    out = {}
    for k in keep:
        obs = [_observations(rec, _image_id(k, c)) for c in (LEFT, RIGHT)]
        err = np.concatenate([np.linalg.norm(a - b, axis=1) for a, b in obs])
        out[k] = float(np.sqrt(np.mean(err ** 2))) if len(err) else float("nan")
    return out


def _mean_error(rec) -> float:
    """Mean reprojection error (px) of the real points' observations (anchors excluded)."""
    anchors = _anchor_ids(rec)
    rec.update_point_3d_errors()
    pts = [rec.point3D(p) for p in rec.point3D_ids() if p not in anchors]
    weight = sum(p.track.length() for p in pts)
    return float(sum(p.error * p.track.length() for p in pts) / max(weight, 1))


def _real_counts(rec) -> tuple[int, int]:
    """Points and observations of the sparse model, anchors excluded."""
    anchors = _anchor_ids(rec)
    pts = [rec.point3D(p) for p in rec.point3D_ids() if p not in anchors]
    return len(pts), sum(p.track.length() for p in pts)
