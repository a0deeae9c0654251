"""Registration of consecutive stereo clouds with a moving body in the view: ICP against spectral registration.

Four small simulated dives, identical but for one moving body (a diver-sized ellipsoid swimming along with
the vehicle, 0.8 m above the seabed, a little slower than it and swaying across) sized to cover about 0, 10,
20 and 30 % of the left view (`truth/moving.csv`'s left_view_share gives the measured share). For each pair k
and its predecessor k - 1: the clouds come from the rectified pair (recon.dense.compute_disparity,
recon.depth.depth_from_disparity, pooled to one sample per centimetre like `visnav map`), placed in the world
by the true trajectory and the stereo mount (T_world_body T_body_left [R1^T 0; 0 1]). Pair k's pose is
perturbed by a known offset (rotation 1-3 deg about a random axis, translation 3-10 cm, seeded), and
registered to pair k - 1's cloud at its true pose by point-to-plane ICP (Open3D), the project's coloured ICP
(recon.register.register_to_cloud) and spectral registration (recon.spectral_registration, sizes 64 and 128,
the lamp-flattened grey level and the squared range (each sample's area) as the voxel weight), all from the
same perturbed pose. Reported: the residual pose error of the rectified left camera against the truth (deg,
mm), failures (beyond 1 deg or 20 mm), the time of each method, and per pair how far the body moved (a
registration that followed the body is off by about that much).
Both ICPs run coarse to fine, correspondences within 20, 10 then 5 cm (the first covers the largest
perturbation at the seabed), each on the source within the target's cover (10 cm): a single 20 cm stage
left point-to-plane ICP 15 cm off even from a 6 mm start. A body moving less than 20 cm between pairs is
within reach of the first stage's correspondences.
Writes benchmarks/results/map_moving.json.

    python benchmarks/map_moving.py [--out DIR] [--json PATH] [--size 640x480] [--pairs 9]
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from recon.dense import compute_disparity, default_max_disparity, load_stereo_config  # noqa: E402
from recon.depth import DepthMap, depth_from_disparity, pool_depth, pooling_factor  # noqa: E402
from recon.register import organized_normals, register_to_cloud  # noqa: E402
from recon.spectral_registration import spectral_register, view_weights  # noqa: E402
from stereo_rig.calibration import load_calibration  # noqa: E402
from stereo_rig.dive.info import CALIBRATION, TRUTH, Dive  # noqa: E402
from stereo_rig.dive.pairs import PairReader  # noqa: E402
from stereo_rig.core.jsonio import write_json  # noqa: E402
from stereo_rig.core.trajectory import read_tum  # noqa: E402
from visnav.mapping.poses import T_body_rectified  # noqa: E402
from visnav.sim.moving import MOVING_TRUTH  # noqa: E402
from visnav.sim.scenario import scenario_from_dict  # noqa: E402
from visnav.sim.simulate import Progress, rng_for, simulate  # noqa: E402
from visnav.sim.vehicle import plan_path  # noqa: E402
from visnav.sim.world import make_world  # noqa: E402

CAPTURE_S = 24.0                     # first pair, s since the dive start (steady speed on the line)
RATE_HZ = 2.0
BODY_DEPTH_ABOVE_FLOOR_M = 0.8
# semi-axes [along, across, vertical] of the body for each target share of the view (tuned at 640x480)
BODIES = {0: None, 10: (0.31, 0.145, 0.12), 20: (0.44, 0.205, 0.15), 30: (0.55, 0.26, 0.18)}
VOXEL_M = 0.01                       # depth pooling, as configs/map.toml
ICP_SCHEDULE_M = (0.2, 0.1, 0.05)    # correspondence distances, coarse to fine: the first covers the largest
ICP_ITERATIONS = 30                  # perturbation (10 cm and 3 deg at 2 m); iterations per stage
FAIL_DEG, FAIL_MM = 1.0, 20.0
SPECTRAL = ((64, 0.04), (128, 0.02))  # (grid size, voxel m): both span 2.56 m, the view at 2 m


def scenario(coverage: int, size_wh: tuple[int, int], pairs: int) -> dict:
    """The dive of one coverage level (a plain dict: scenario_from_dict)."""
    doc = {
        "dive": {"name": f"moving{coverage}", "seed": 4},
        "world": {"size_m": [16.0, 8.0], "depth_m": 6.0, "grid_spacing_m": 0.02, "rocks_per_100m2": 10.0,
                  "wreck": False, "soft_fraction": 0.0, "seed": 11},
        "trajectory": {"start_ne_m": [-6.0, 0.0], "survey_start_ne_m": [-6.0, 0.0], "line_length_m": 12.0,
                       "n_lines": 1, "speed_m_s": 0.5, "altitude_m": 2.0, "surface_s": 1.0,
                       "descent_speed_m_s": 0.5, "return_home": False},
        "turbidity": {"base": 0.05},
        "stereo": {"image_size_px": list(size_wh), "focal_px": 500.0 * size_wh[0] / 640, "rate_hz": RATE_HZ,
                   "capture_window_s": [CAPTURE_S, CAPTURE_S + (pairs - 0.5) / RATE_HZ]},
    }
    radii = BODIES[coverage]
    if radii is not None:
        s = scenario_from_dict(doc)
        world = make_world(s.world)
        path = plan_path(s.trajectory, world.seabed_depth_m, rng_for(s.dive.seed, "trajectory"))
        state = path.state(np.array([CAPTURE_S]))
        north, east, _ = state.position_m[0]
        floor = float(world.seabed_depth_m(north + 0.3, east))
        # 0.16 m ahead of the camera (0.3 m ahead of the body origin) at the first pair, 0.16 m behind at the last
        lead_s, speed = 0.25, 0.5 - 0.32 / ((pairs - 1) / RATE_HZ)
        doc["moving"] = [{"name": "diver", "radii_m": list(radii), "colour_rgb": [0.12, 0.14, 0.18],
                          "texture_contrast": 1.0, "velocity_ned_m_s": [speed, 0.0, 0.0], "follow_course": False,
                          "start_ned_m": [north + 0.46 - speed * lead_s, east, floor - BODY_DEPTH_ABOVE_FLOOR_M],
                          "oscillation_m": [0.0, 0.12, 0.03], "oscillation_period_s": 3.0,
                          "window_s": [CAPTURE_S - lead_s, CAPTURE_S + pairs / RATE_HZ]}]
    return doc


def simulated(folder: Path, doc: dict) -> Path:
    """The dive of `doc` in `folder`, simulated unless it already holds that scenario's dive."""
    text = json.dumps(doc, sort_keys=True)
    used = folder / "scenario.json"
    if used.is_file() and used.read_text() == text and (folder / TRUTH).is_file():
        return folder
    simulate(scenario_from_dict(doc, doc["dive"]["name"]), folder, overwrite=True, progress=Progress(enabled=False))
    used.write_text(text)
    return folder


def flatten(rgb: np.ndarray) -> np.ndarray:
    """RGB over its own low-pass (Gaussian of 1/16 of the width): the lamps' fall-off moves with the camera, so
    it is taken out before colour or grey levels are compared between views (uint8, 128 = the local mean)."""
    c = rgb.astype(np.float32)
    low = cv2.GaussianBlur(c, (0, 0), max(1.0, c.shape[1] / 16))
    return np.clip(c / np.maximum(low, 1.0) * 128.0, 0, 255).astype(np.uint8)


def depth_maps(dive: Path) -> tuple[list, list, list]:
    """(DepthMaps pooled to VOXEL_M, true T_world_cam of the rectified left camera, seconds per pair)."""
    d = Dive(dive)
    calib = load_calibration(d.path(CALIBRATION))
    rect = calib.rectify()
    m1x, m1y, m2x, m2y = rect.rectify_maps()
    K = np.asarray(rect.P1[:3, :3], np.float64)
    T_body_cam = T_body_rectified(d.info.sensors["stereo"].T_body_sensor, rect.R1)
    truth = read_tum(d.path(TRUTH))
    reader, config = PairReader(d.path("stereo")), load_stereo_config()
    maps, poses, seconds = [], [], []
    for i, record in enumerate(reader.records):
        t0 = time.perf_counter()
        left, right = reader.load(i, cv2.IMREAD_COLOR)
        left, right = cv2.remap(left, m1x, m1y, cv2.INTER_LINEAR), cv2.remap(right, m2x, m2y, cv2.INTER_LINEAR)
        grey_l, grey_r = cv2.cvtColor(left, cv2.COLOR_BGR2GRAY), cv2.cvtColor(right, cv2.COLOR_BGR2GRAY)
        disparity = compute_disparity(grey_l, grey_r, "propagation", default_max_disparity(grey_l.shape[1]), config)
        depth = DepthMap(depth_from_disparity(disparity, rect.Q, 6.0), flatten(left[:, :, ::-1]), K)
        factor = pooling_factor(float(np.median(depth.depth_m[depth.depth_m > 0])), K[0, 0], VOXEL_M)
        maps.append(pool_depth(depth, factor, max(3, factor + 1 - factor % 2), 0.5, 0.005))
        seconds.append(time.perf_counter() - t0)
        poses.append(truth.at(record.t_left_s).poses()[0] @ T_body_cam)
    return maps, poses, seconds


def body_truth(dive: Path, n: int) -> tuple[list[float], np.ndarray]:
    """(the body's share of each pair's left view, its centre at each pair (n, 3), NaN without a body)."""
    share, centre = [0.0] * n, np.full((n, 3), np.nan)
    path = dive / MOVING_TRUTH
    if path.is_file():
        for row in csv.DictReader(path.open()):
            k = int(row["pair"])
            share[k] += float(row["left_view_share"])
            centre[k] = [float(row[c]) for c in ("north_m", "east_m", "down_m")]
    return share, centre


def perturbation(rng: np.random.Generator) -> np.ndarray:
    """A camera-frame offset: rotation 1-3 deg about a random axis, translation 3-10 cm in a random direction."""
    axis, direction = rng.standard_normal(3), rng.standard_normal(3)
    rvec = axis / np.linalg.norm(axis) * math.radians(rng.uniform(1.0, 3.0))
    D = np.eye(4)
    D[:3, :3] = cv2.Rodrigues(rvec)[0]
    D[:3, 3] = direction / np.linalg.norm(direction) * rng.uniform(0.03, 0.10)
    return D


def surface(depth: DepthMap, T: np.ndarray):
    """(world points, world normals, colours in [0, 1]) of a depth map at pose T."""
    points, normals = organized_normals(depth)
    keep = np.linalg.norm(normals, axis=-1) > 0
    R, t = T[:3, :3], T[:3, 3]
    return points[keep] @ R.T + t, normals[keep] @ R.T, depth.colour[keep].astype(np.float64) / 255.0


def o3d_cloud(points, normals, colours):
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.normals = o3d.utility.Vector3dVector(normals)
    cloud.colors = o3d.utility.Vector3dVector(colours)
    return cloud


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(rotation deg, translation mm) of T_true^-1 T_est (camera poses)."""
    E = np.linalg.inv(T_true) @ T_est
    angle = math.degrees(math.acos(float(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1))))
    return angle, 1000 * float(np.linalg.norm(E[:3, 3]))


def register_all(source: DepthMap, T_pert: np.ndarray, target: DepthMap, T_target: np.ndarray) -> dict:
    """{method: (world correction D, seconds, ...)} taking the source placed at T_pert towards the target."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    reg = o3d.pipelines.registration
    tp, tn, tc = surface(target, T_target)
    sp, sn, sc = surface(source, T_pert)
    target_cloud = o3d_cloud(tp, tn, tc)
    criteria = reg.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7, max_iteration=ICP_ITERATIONS)
    out = {}
    t0 = time.perf_counter()
    # the source within the target's cover (as register_to_cloud does), then coarse to fine
    cover = cKDTree(tp).query(sp, distance_upper_bound=ICP_SCHEDULE_M[0] / 2)[0] < ICP_SCHEDULE_M[0] / 2
    source_cloud, D = o3d_cloud(sp[cover], sn[cover], sc[cover]), np.eye(4)
    for distance in ICP_SCHEDULE_M:
        D = np.asarray(reg.registration_icp(source_cloud, target_cloud, distance, D,
                                            reg.TransformationEstimationPointToPlane(), criteria).transformation)
    out["icp_point_to_plane"] = (D, time.perf_counter() - t0)
    t0 = time.perf_counter()
    model = target_cloud.voxel_down_sample(2 * VOXEL_M)
    model.normalize_normals()
    D = np.eye(4)
    for distance in ICP_SCHEDULE_M:
        D = register_to_cloud(source, D @ T_pert, model, distance, ICP_ITERATIONS, 0.003).correction @ D
    out["coloured_icp"] = (D, time.perf_counter() - t0)
    grey_s, grey_t = sc.mean(axis=1), tc.mean(axis=1)
    area_s, area_t = view_weights(sp, T_pert[:3, 3]), view_weights(tp, T_target[:3, 3])
    for size, voxel in SPECTRAL:
        t0 = time.perf_counter()
        r = spectral_register(sp, tp, voxel, size, source_values=grey_s, target_values=grey_t,
                              source_weights=area_s, target_weights=area_t)
        out[f"spectral_{size}"] = (r.transform, time.perf_counter() - t0, round(r.peak, 3), round(r.peak_ratio, 2))
    return out


def evaluate(dive: Path, coverage: int, seed: int) -> dict:
    maps, poses, stereo_s = depth_maps(dive)
    share, centre = body_truth(dive, len(maps))
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(1, len(maps)):
        P = perturbation(rng)
        T_pert = poses[k] @ P
        moved = float(np.linalg.norm(centre[k] - centre[k - 1]))
        row = {"pair": k, "body_share": round(share[k], 4), "previous_body_share": round(share[k - 1], 4),
               "body_moved_mm": None if math.isnan(moved) else round(1000 * moved, 1),
               "samples": int((maps[k].depth_m > 0).sum()),
               "perturbation": [round(v, 2) for v in pose_error(T_pert, poses[k])]}
        for name, (D, seconds, *extra) in register_all(maps[k], T_pert, maps[k - 1], poses[k - 1]).items():
            deg, mm = pose_error(D @ T_pert, poses[k])
            row[name] = {"deg": round(deg, 3), "mm": round(mm, 2), "s": round(seconds, 3)}
            if extra:
                row[name]["peak"], row[name]["peak_ratio"] = extra
        rows.append(row)
        print(json.dumps(row), flush=True)
    methods = [m for m in rows[0] if isinstance(rows[0][m], dict)]
    summary = {}
    for m in methods:
        deg = np.array([r[m]["deg"] for r in rows])
        mm = np.array([r[m]["mm"] for r in rows])
        summary[m] = {"median_deg": round(float(np.median(deg)), 3), "max_deg": round(float(deg.max()), 3),
                      "median_mm": round(float(np.median(mm)), 2), "max_mm": round(float(mm.max()), 2),
                      "failures": int(((deg > FAIL_DEG) | (mm > FAIL_MM)).sum()),
                      "median_s": round(float(np.median([r[m]["s"] for r in rows])), 3)}
    return {"coverage_target_percent": coverage, "body_share_mean": round(float(np.mean(share)), 4),
            "body_share_max": round(float(np.max(share)), 4), "registrations": len(rows),
            "stereo_s_per_pair": round(float(np.median(stereo_s)), 3), "methods": summary, "per_pair": rows}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "map_moving",
                        help="dive folders (simulated when absent or of another scenario; out/ is not committed)")
    parser.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" / "map_moving.json")
    parser.add_argument("--size", default="640x480", help="image size WxH (default 640x480)")
    parser.add_argument("--pairs", type=int, default=9, help="pairs per dive (default 9: 8 registrations)")
    parser.add_argument("--coverage", type=int, nargs="*", default=list(BODIES), choices=list(BODIES))
    args = parser.parse_args()
    size_wh = tuple(int(v) for v in args.size.lower().split("x"))
    results, started = [], time.perf_counter()
    for coverage in args.coverage:
        dive = simulated(args.out / f"coverage_{coverage}", scenario(coverage, size_wh, args.pairs))
        result = evaluate(dive, coverage, seed=100 + coverage)
        print(json.dumps({k: v for k, v in result.items() if k != "per_pair"}), flush=True)
        results.append(result)
    write_json({
        "benchmark": "map_moving", "image_size": list(size_wh), "pairs_per_dive": args.pairs,
        "perturbation": "camera frame: 1-3 deg about a random axis, 3-10 cm in a random direction",
        "icp_schedule_m": list(ICP_SCHEDULE_M), "icp_iterations_per_stage": ICP_ITERATIONS,
        "failure": f"> {FAIL_DEG} deg or > {FAIL_MM} mm", "machine": f"{platform.machine()}, {os.cpu_count()} CPUs",
        "seconds": round(time.perf_counter() - started, 1), "results": results}, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
