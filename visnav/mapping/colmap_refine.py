"""Offline refinement of the stereo pairs' camera poses with COLMAP (pycolmap, CPU): `visnav map --refine colmap`.

Frames: world = the dive's local NED (m); camera = the rectified left camera (x right, y down, z forward).
Poses in and out are T_world_cam (4x4, camera points to the world); COLMAP stores cam_from_world, converted
at the boundary (`colmap_pose`, `world_pose`).

1. Both images of each pair are rectified with the calibration and written to workdir/images: the poses are
   the rectified left camera's, the rig becomes a pure baseline and both cameras exact pinholes, with no
   distortion model to carry into COLMAP. SIFT on the CPU, on images scaled down to max_image_size_px.
2. Matching only where the views can overlap: the two images of a pair, and all four image pairs between a
   pair and each of its `neighbours` next pairs in time and `neighbours` nearest pairs of another pass over
   the same ground (prior positions within neighbour_radius_m, further than that along the trajectory);
   RANSAC two-view verification.
3. One rig (left camera the reference, right camera at the calibration's baseline), one frame per pair at
   its prior pose; points triangulated at those poses (pycolmap.triangulate_points, rig held fixed).
4. One bundle adjustment from the prior poses, intrinsics and rig fixed (the known baseline gives the
   scale), soft-L1 loss of scale ba_loss_scale_px, and the trajectory as priors. Positions: COLMAP's
   pose-prior adjuster, covariance position_sigma_m^2 I on the left camera's centre; the priors also fix the
   gauge. Rotations: pycolmap 4.2's PosePrior holds no rotation, so they enter as pseudo-observations: every
   frame also holds a virtual pinhole camera at the left camera that sees constant anchor points
   ANCHOR_DISTANCE_M away along fixed directions from the prior pose. Its focal length makes the anchors,
   at BA's unit pixel weight, a Gaussian rotation prior of rotation_sigma_deg about the camera x and y axes
   and ANCHOR_AXIS_RATIO (1.55) times that about the optical axis (the heading of a down-looking camera). At
   3 sigma their residuals are at most 0.35 px, where a soft-L1 loss of 1 px still weighs them at 0.94, and
   1 m of position moves them as much as 1e-4 rad of rotation. Observations further than OUTLIER_PX from
   their point after BA are then dropped from the model and its statistics.
A pair with fewer than min_points_per_pair observations of points that other pairs also see is not
registered: it keeps its input pose, and the result says why. workdir/sparse holds the adjusted model (the
virtual camera, images virtual/*, and the anchors included).
"""
from __future__ import annotations

import logging
import shutil
import time
from dataclasses import asdict, dataclass, field as dc_field
from pathlib import Path

import cv2
import numpy as np

from stereo_rig.calibration import StereoCalibration
from stereo_rig.core.config import field, positive
from stereo_rig.core.errors import VisnavError

log = logging.getLogger("visnav.map")

RIG_ID, LEFT, RIGHT, VIRTUAL = 1, 1, 2, 3          # camera ids, also the rig's sensor ids
ANCHOR_DISTANCE_M = 1.0e4
ANCHOR_XY = 2.0 ** 0.25 * np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])   # normalised, z = 1
ANCHOR_REPEATS = 32     # observations of each anchor: a track needs two, more keep each residual small
OUTLIER_PX = 4.0        # observations further off after BA are dropped from the model and its statistics
STATUS_REGISTERED, STATUS_NO_FEATURES, STATUS_FEW_MATCHES = "registered", "no features", "too few matches"


class ColmapError(VisnavError):
    """COLMAP refinement that cannot run: pycolmap missing, or inputs that do not fit together."""


@dataclass(frozen=True)
class ColmapSettings:
    """Settings of the COLMAP refinement (the module docstring says where each one acts)."""
    max_image_size_px: int = field(1600, lambda v: v >= 100, ">= 100 px")
    max_features: int = field(4000, lambda v: v >= 100, ">= 100")
    neighbours: int = field(3, lambda v: v >= 1, ">= 1")
    neighbour_radius_m: float = field(3.0, positive)
    position_sigma_m: float = field(0.1, positive)
    rotation_sigma_deg: float = field(2.0, lambda v: 0 < v <= 30, "in (0, 30] deg")
    ba_iterations: int = field(100, lambda v: v >= 1, ">= 1")
    ba_loss_scale_px: float = field(1.0, positive)
    min_points_per_pair: int = field(30, lambda v: v >= 6, ">= 6")


@dataclass
class PairStatus:
    """One pair: registered or why not, its SIFT keypoints (left, right), its observations of points that
    other pairs also see, its RMS reprojection error after BA (px, NaN when not registered) and how far the
    refinement moved it from its input pose (m, deg)."""
    status: str
    keypoints: tuple[int, int]
    shared_observations: int
    reprojection_rms_px: float = float("nan")
    moved_m: float = 0.0
    moved_deg: float = 0.0

    @property
    def registered(self) -> bool:
        return self.status == STATUS_REGISTERED


@dataclass
class ColmapResult:
    """Refined poses (pair index -> 4x4 T_world_cam; the input pose where a pair is not registered), every
    pair's status, the sparse model's counts (after BA, anchors excluded: observations beyond OUTLIER_PX
    dropped, then points and observations kept), mean reprojection errors (px) at the prior poses and after
    BA, the solver's summary and each step's time (s)."""
    poses: dict[int, np.ndarray]
    pairs: dict[int, PairStatus]
    settings: ColmapSettings
    without_input_pose: int = 0
    verified_image_pairs: int = 0
    outlier_observations: int = 0
    points: int = 0
    observations: int = 0
    reprojection_px: dict[str, float] = dc_field(default_factory=dict)
    bundle_adjustment: dict = dc_field(default_factory=dict)
    timings_s: dict[str, float] = dc_field(default_factory=dict)

    @property
    def registered(self) -> list[int]:
        return [i for i, p in self.pairs.items() if p.registered]

    def report(self) -> dict:
        fallback = {}
        for p in self.pairs.values():
            if not p.registered:
                fallback[p.status] = fallback.get(p.status, 0) + 1
        rounded = lambda v, n: None if np.isnan(v) else round(float(v), n)
        return {"method": "colmap", "pairs": len(self.pairs), "registered": len(self.registered),
                "fallback_to_input_pose": fallback, "pairs_without_input_pose": self.without_input_pose,
                "verified_image_pairs": self.verified_image_pairs,
                "outlier_observations": self.outlier_observations, "points": self.points,
                "observations": self.observations,
                "reprojection_px": {k: rounded(v, 3) for k, v in self.reprojection_px.items()},
                "bundle_adjustment": self.bundle_adjustment,
                "timings_s": {k: round(v, 3) for k, v in self.timings_s.items()},
                "time_per_pair_s": round(self.timings_s.get("total", 0.0) / max(len(self.pairs), 1), 3),
                "settings": asdict(self.settings),
                "per_pair": [{"index": i, "status": p.status, "keypoints": list(p.keypoints),
                              "shared_observations": p.shared_observations,
                              "reprojection_rms_px": rounded(p.reprojection_rms_px, 3),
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
    a pose in `poses_in`, starting from and held to those poses. workdir receives a COLMAP project (images/,
    database.db, sparse/), replacing one there."""
    pycolmap = _pycolmap()
    level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = max(level, 1)        # COLMAP's info lines are noise here; warnings stay
    try:
        return _refine(pycolmap, pairs, calib, poses_in, Path(workdir), config)
    finally:
        pycolmap.logging.minloglevel = level


def _refine(pycolmap, pairs, calib, poses_in, workdir: Path, config: ColmapSettings) -> ColmapResult:
    clock = [time.perf_counter()]
    timings = {}

    def lap(name: str):
        clock.append(time.perf_counter())
        timings[name] = clock[-1] - clock[-2]

    posed = sorted((p for p in pairs if p[0] in poses_in), key=lambda p: p[1])
    if not posed:
        raise ColmapError("--refine colmap: none of the pairs has an input pose")
    rect = calib if calib.P1 is not None else calib.rectify()
    shutil.rmtree(workdir / "images", ignore_errors=True)
    shutil.rmtree(workdir / "sparse", ignore_errors=True)
    (workdir / "database.db").unlink(missing_ok=True)
    (workdir / "sparse").mkdir(parents=True)
    prior = np.array([np.asarray(poses_in[p[0]], float) for p in posed])
    keypoints = _extract(pycolmap, posed, rect, workdir, config)
    lap("features")
    verified = _match(pycolmap, workdir, _image_pairs(prior, config), keypoints)
    lap("matching")
    model = _triangulate(pycolmap, workdir, prior)
    lap("triangulation")
    shared = _shared_observations(model, len(posed))
    status = [STATUS_REGISTERED if s >= config.min_points_per_pair else
              STATUS_NO_FEATURES if min(kp) < config.min_points_per_pair else STATUS_FEW_MATCHES
              for s, kp in zip(shared, keypoints)]
    keep = [k for k, s in enumerate(status) if s == STATUS_REGISTERED]
    if len(keep) < 2:
        status = [STATUS_FEW_MATCHES if s == STATUS_REGISTERED else s for s in status]
        keep = []
    result = ColmapResult(poses={p[0]: prior[k].copy() for k, p in enumerate(posed)}, pairs={}, settings=config,
                          without_input_pose=len(pairs) - len(posed), verified_image_pairs=verified)
    rms = {}
    if keep:
        rec = _with_rotation_priors(pycolmap, model, keep, prior, config)
        result.reprojection_px["at_prior_poses"] = _mean_error(rec)
        result.bundle_adjustment = _adjust(pycolmap, rec, keep, prior, config)
        real = {i for i, p in rec.points3D.items() if not _is_anchor(rec, p)}
        result.outlier_observations = pycolmap.ObservationManager(rec).filter_points3D_with_large_reprojection_error(
            OUTLIER_PX, real)
        result.reprojection_px["after_ba"] = _mean_error(rec)
        result.points, result.observations = _counts(rec)
        rms = {k: _pair_rms(rec, k) for k in keep}
        for k in keep:
            result.poses[posed[k][0]] = world_pose(rec.frame(k + 1).rig_from_world)
        rec.write(str(workdir / "sparse"))
    lap("bundle_adjustment")
    timings["total"] = clock[-1] - clock[0]
    result.timings_s = timings
    for k, (index, *_) in enumerate(posed):
        d = np.linalg.inv(prior[k]) @ result.poses[index]
        angle = np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1)))
        result.pairs[index] = PairStatus(status[k], keypoints[k], int(shared[k]), rms.get(k, float("nan")),
                                         float(np.linalg.norm(d[:3, 3])), float(angle))
    log.info("colmap: %d of %d pairs registered, %d points, %.2f px after BA, %.1f s", len(keep), len(posed),
             result.points, result.reprojection_px.get("after_ba", float("nan")), timings["total"])
    return result


def _sensor(pycolmap, camera_id: int):
    return pycolmap.sensor_t(type=pycolmap.SensorType.CAMERA, id=camera_id)


def _data(pycolmap, camera_id: int, image_id: int):
    return pycolmap.data_t(sensor_id=_sensor(pycolmap, camera_id), id=image_id)


def _image_id(k: int, camera_id: int) -> int:
    """Image id of camera `camera_id` in the k-th pair (in time order; frame id k + 1)."""
    return 3 * k + camera_id


def _image_name(k: int, camera_id: int) -> str:
    return f"{('left', 'right', 'virtual')[camera_id - 1]}/{k:06d}.png"


def _baseline_m(rect: StereoCalibration) -> np.ndarray:
    """The rectified rig: X_right = X_left + t (m), t from P2 = K [I | t]."""
    return np.linalg.solve(rect.P2[:, :3], rect.P2[:, 3])


def _rig(pycolmap, baseline_m: np.ndarray, virtual: bool):
    """The rig: left camera the reference, right camera at the baseline, the virtual camera (when asked) at
    the left camera."""
    rig = pycolmap.Rig(rig_id=RIG_ID)
    rig.add_ref_sensor(_sensor(pycolmap, LEFT))
    rig.add_sensor(_sensor(pycolmap, RIGHT), pycolmap.Rigid3d(pycolmap.Rotation3d(), baseline_m))
    if virtual:
        rig.add_sensor(_sensor(pycolmap, VIRTUAL), pycolmap.Rigid3d())
    return rig


def _extract(pycolmap, pairs, rect: StereoCalibration, workdir: Path,
             config: ColmapSettings) -> list[tuple[int, int]]:
    """A database with the cameras, the rig, one frame a pair and the SIFT features of the rectified images
    (written to workdir/images); the keypoint counts (left, right) of each pair."""
    width, height = rect.image_size
    maps = rect.rectify_maps()
    options = pycolmap.FeatureExtractionOptions()
    options.sift.max_num_features = config.max_features
    extractor = pycolmap.FeatureExtractor.create(options, pycolmap.Device.cpu)
    scale = min(1.0, config.max_image_size_px / max(width, height))
    counts = []
    with pycolmap.Database.open(str(workdir / "database.db")) as db:
        for camera_id, P in ((LEFT, rect.P1), (RIGHT, rect.P2)):     # COLMAP's pixel centres are at +0.5
            db.write_camera(pycolmap.Camera(model="PINHOLE", width=width, height=height, camera_id=camera_id,
                                            params=[P[0, 0], P[1, 1], P[0, 2] + 0.5, P[1, 2] + 0.5]), True)
        db.write_rig(_rig(pycolmap, _baseline_m(rect), virtual=False), True)
        for k, (_index, _t, *paths) in enumerate(pairs):
            frame = pycolmap.Frame(frame_id=k + 1, rig_id=RIG_ID)
            for camera_id in (LEFT, RIGHT):
                frame.add_data_id(_data(pycolmap, camera_id, _image_id(k, camera_id)))
            db.write_frame(frame, True)
            pair_counts = []
            for camera_id, path in zip((LEFT, RIGHT), paths):
                raw = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
                if raw is None:
                    raise ColmapError(f"{path}: cannot read the image")
                rect.check_image_size(raw.shape[1], raw.shape[0], str(path))
                image = cv2.remap(raw, *maps[2 * camera_id - 2: 2 * camera_id], cv2.INTER_LINEAR)
                out = workdir / "images" / _image_name(k, camera_id)
                out.parent.mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(out), image)
                if scale < 1.0:
                    image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
                kp, desc = extractor.extract_from_uint8_array(np.ascontiguousarray(image))
                kp = pycolmap.keypoints_to_matrix(kp)
                kp[:, :3] /= scale                                    # x, y (corner origin) and size
                image_id = _image_id(k, camera_id)
                entry = pycolmap.Image(name=_image_name(k, camera_id), camera_id=camera_id, image_id=image_id)
                entry.frame_id = k + 1
                db.write_image(entry, True)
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
    """SIFT matching and two-view verification of the images of `pairs` (left-right within a stereo pair,
    all four between two), skipping images without features; the number of verified image pairs."""
    views = []
    for k, j in pairs:
        views += [((k, LEFT), (k, RIGHT))] if k == j else [((k, a), (j, b)) for a in (LEFT, RIGHT)
                                                            for b in (LEFT, RIGHT)]
    featured = lambda view: keypoints[view[0]][view[1] - 1] > 0
    path = workdir / "image_pairs.txt"
    path.write_text("".join(f"{_image_name(*a)} {_image_name(*b)}\n" for a, b in views
                            if featured(a) and featured(b)))
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = 0
    pycolmap.match_image_pairs(str(workdir / "database.db"), pycolmap.FeatureMatchingOptions(),
                               pycolmap.ImportedPairingOptions(match_list_path=path), verification,
                               pycolmap.Device.cpu)
    with pycolmap.Database.open(str(workdir / "database.db")) as db:
        return db.num_verified_image_pairs()


def _triangulate(pycolmap, workdir: Path, prior: np.ndarray):
    """Points triangulated from the verified matches, every frame at its prior pose, rig and intrinsics
    fixed (the triangulator would otherwise fit the baseline to the priors' errors)."""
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
    """Per pair (in time order): its images' observations of points that another pair also sees."""
    shared = np.zeros(n, int)
    for point in model.points3D.values():
        frames = [(e.image_id - 1) // 3 for e in point.track.elements]
        if len(set(frames)) > 1:
            np.add.at(shared, frames, 1)
    return shared


def _anchor_information() -> np.ndarray:
    """3x3 information on the camera's rotation (rad) of one observation of each anchor, per unit focal
    length: d(x, y)/d(theta) of a point at normalised (x, y) rotating with the camera."""
    J = []
    for x, y in ANCHOR_XY:
        J += [(x * y, -(1 + x * x), y), (1 + y * y, -x * y, -x)]
    J = np.array(J)
    return J.T @ J


ANCHOR_AXIS_RATIO = float(np.sqrt(_anchor_information()[0, 0] / _anchor_information()[2, 2]))


def anchor_focal_px(rotation_sigma_deg: float) -> float:
    """Focal length (px/rad) of the virtual camera for a rotation prior of rotation_sigma_deg about the
    camera x and y axes."""
    return 1.0 / (np.radians(rotation_sigma_deg) * np.sqrt(ANCHOR_REPEATS * _anchor_information()[0, 0]))


def anchors(T_world_cam: np.ndarray, focal_px: float) -> tuple[np.ndarray, np.ndarray]:
    """(4, 3) world positions (m) of a camera's anchor points and (4, 2) their pixels in the virtual camera
    (focal_px, principal point at 2 focal_px, COLMAP's pixel convention) at that pose."""
    T = np.asarray(T_world_cam, float)
    rays = np.column_stack([ANCHOR_XY, np.ones(len(ANCHOR_XY))])
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    return (ANCHOR_DISTANCE_M * rays) @ T[:3, :3].T + T[:3, 3], focal_px * (ANCHOR_XY + 2.0)


def _with_rotation_priors(pycolmap, model, keep: list[int], prior: np.ndarray, config: ColmapSettings):
    """The registered frames of `model` and the points they share (points seen by one pair only say nothing
    of the poses) in a new reconstruction whose rig also holds the virtual camera, each frame's virtual image
    observing its anchors ANCHOR_REPEATS times."""
    f = anchor_focal_px(config.rotation_sigma_deg)
    rec = pycolmap.Reconstruction()
    for camera_id in (LEFT, RIGHT):
        rec.add_camera(model.camera(camera_id))
    side = int(np.ceil(4 * f)) + 1
    rec.add_camera(pycolmap.Camera(model="PINHOLE", width=side, height=side, camera_id=VIRTUAL,
                                   params=[f, f, 2 * f, 2 * f]))
    rec.add_rig(_rig(pycolmap, model.rig(RIG_ID).sensor_from_rig(_sensor(pycolmap, RIGHT)).translation, True))
    for k in keep:
        frame = pycolmap.Frame(frame_id=k + 1, rig_id=RIG_ID)
        for camera_id in (LEFT, RIGHT, VIRTUAL):
            frame.add_data_id(_data(pycolmap, camera_id, _image_id(k, camera_id)))
        frame.rig_from_world = model.frame(k + 1).rig_from_world
        rec.add_frame(frame)
        xyz, pixels = anchors(prior[k], f)
        for camera_id in (LEFT, RIGHT, VIRTUAL):
            xy = (np.repeat(pixels, ANCHOR_REPEATS, axis=0) if camera_id == VIRTUAL else
                  np.array([p.xy for p in model.image(_image_id(k, camera_id)).points2D]).reshape(-1, 2))
            image = pycolmap.Image(name=_image_name(k, camera_id), keypoints=xy, camera_id=camera_id,
                                   image_id=_image_id(k, camera_id))
            image.frame_id = k + 1
            rec.add_image(image)
        rec.register_frame(k + 1)
        for j, point in enumerate(xyz):
            image_id = _image_id(k, VIRTUAL)
            track = [pycolmap.TrackElement(image_id, ANCHOR_REPEATS * j + r) for r in range(ANCHOR_REPEATS)]
            rec.add_point3D(point, pycolmap.Track(track))
    kept = {_image_id(k, c) for k in keep for c in (LEFT, RIGHT)}
    for point in model.points3D.values():
        track = [e for e in point.track.elements if e.image_id in kept]
        if len({(e.image_id - 1) // 3 for e in track}) > 1:
            rec.add_point3D(point.xyz, pycolmap.Track(track), point.color)
    return rec


def _is_anchor(rec, point) -> bool:
    return rec.image(point.track.elements[0].image_id).camera_id == VIRTUAL


def _adjust(pycolmap, rec, keep: list[int], prior: np.ndarray, config: ColmapSettings) -> dict:
    """One pose-prior BA from the prior poses (intrinsics and rig fixed); the solver's summary.

    One round only: COLMAP's pose-prior adjuster first fits a similarity of the model to the priors, which
    also scales the rig's baseline. From the prior poses that similarity is the identity; from a refined
    model it would hand the baseline the priors' scale error. Outliers are left to the robust loss."""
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
    for point_id, point in rec.points3D.items():
        if _is_anchor(rec, point):
            ba_config.add_constant_point(point_id)
    baseline = lambda: np.linalg.norm(rec.rig(RIG_ID).sensor_from_rig(_sensor(pycolmap, RIGHT)).translation)
    before = baseline()
    summary = pycolmap.create_pose_prior_bundle_adjuster(options, pycolmap.PosePriorBundleAdjustmentOptions(),
                                                         ba_config, priors, rec).solve()
    ceres, n = summary.ceres_summary, max(summary.num_residuals, 1)
    return {"iterations": ceres.num_successful_steps + ceres.num_unsuccessful_steps,
            "baseline_scale": float(baseline() / before),                       # 1 unless the rig was rescaled
            "termination": summary.termination_type.name, "residuals": summary.num_residuals,
            "initial_rms": round(float(np.sqrt(2 * ceres.initial_cost / n)), 4),
            "final_rms": round(float(np.sqrt(2 * ceres.final_cost / n)), 4),
            "time_s": round(ceres.total_time_in_seconds, 3)}


def _real_points(rec) -> list:
    return [p for p in rec.points3D.values() if not _is_anchor(rec, p)]


def _mean_error(rec) -> float:
    """Mean reprojection error (px) over the real points' observations."""
    rec.update_point_3d_errors()
    points = _real_points(rec)
    weight = sum(p.track.length() for p in points)
    return float(sum(p.error * p.track.length() for p in points) / weight) if weight else float("nan")


def _counts(rec) -> tuple[int, int]:
    """Real points and their observations."""
    points = _real_points(rec)
    return len(points), sum(p.track.length() for p in points)


def _pair_rms(rec, k: int) -> float:
    """RMS reprojection error (px) of the k-th pair's left and right observations."""
    err = []
    for camera_id in (LEFT, RIGHT):
        image = rec.image(_image_id(k, camera_id))
        seen = [(p.xy, rec.point3D(p.point3D_id).xyz) for p in image.points2D if p.has_point3D()]
        if seen:
            xy, xyz = map(np.array, zip(*seen))
            err.append(np.linalg.norm(image.camera.img_from_cam(image.cam_from_world() * xyz, False) - xy, axis=1))
    return float(np.sqrt(np.mean(np.concatenate(err) ** 2))) if err else float("nan")


class ColmapRefiner:
    """`--refine colmap` as a refiner of visnav.mapping.build.register_frames: the pairs are collected as they
    come, and `poses()` refines them all in one COLMAP run in `workdir`."""

    def __init__(self, reader, calib: StereoCalibration, workdir: Path, config: ColmapSettings):
        self.reader, self.calib, self.workdir, self.config = reader, calib, Path(workdir), config
        self.times = {r.index: r.t_left_s for r in reader.records}
        self.inputs: dict[int, np.ndarray] = {}
        self.result: ColmapResult | None = None

    def add(self, key: int, T_input: np.ndarray, depth) -> None:
        self.inputs[key] = T_input

    def poses(self) -> dict[int, np.ndarray]:
        from stereo_rig.dive.pairs import image_name

        folder = self.reader.folder
        pairs = [(k, self.times[k], folder / "left" / image_name(k), folder / "right" / image_name(k))
                 for k in self.inputs]
        self.result = refine_with_colmap(pairs, self.calib, self.inputs, self.workdir, self.config)
        return {k: self.result.poses.get(k, T) for k, T in self.inputs.items()}

    def report(self) -> dict:
        return {} if self.result is None else self.result.report()
