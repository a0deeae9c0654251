"""The fused map (`visnav map`) on simulated stereo surveys, against OpenCV SGBM depth fused by Open3D's TSDF.

Dives: configs/scenarios/survey.toml (640x480 at 2 Hz, three overlapping lines over a wreck and rocks, a silt
cloud on the middle line) and, for memory, the same survey over a larger area. Measured in one run:
- accuracy with the true trajectory: the mesh's distance to the true seabed (median, 95th percentile, mm),
  completeness (share of the surveyed true surface within 2 cm of the mesh; "surveyed": true-surface points
  within 5 cm of the baseline's mesh, as ../shared/checks/dive-map defines it), floaters (vertices > 5 cm
  from the truth), for ours with and without refinement and for the baseline (SGBM block 5, 3-way, fused by
  Open3D VoxelBlockGrid at 1 cm, truncation 4 voxels, weight >= 3: the check's settings);
- a drifting trajectory (the truth with a 2 % scale error about the first pose and a heading drift growing
  to 1.5 degrees): the mesh after one rigid alignment of its trajectory to the truth, refined and not;
- throughput: pairs per second from images to a fused mesh, ours and the baseline's, and their ratio;
- the silt cloud: the low-visibility span found against the truth's visibility events;
- memory: bytes of the TSDF per square metre of mapped seabed at 2 cm voxels on the two survey sizes.
Writes benchmarks/results/map_survey.json.  usage: python benchmarks/map_survey.py [--work DIR] [--json PATH]
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from stereo_rig.core.arrays import load_arrays                        # noqa: E402
from stereo_rig.dive.events import read_events                        # noqa: E402
from stereo_rig.core.jsonio import write_json                          # noqa: E402
from stereo_rig.core.trajectory import Trajectory, read_tum, write_tum         # noqa: E402
from visnav.mapping.config import load_map_config                     # noqa: E402
from visnav.mapping.run import MapRequest, map_dive                   # noqa: E402
from visnav.odometry.rigid import arun                                 # noqa: E402
from visnav.sim.scenario import load_scenario, scenario_from_dict     # noqa: E402
from visnav.sim.simulate import Progress, simulate                    # noqa: E402

SURVEY = ROOT / "configs" / "scenarios" / "survey.toml"


def large_survey() -> dict:
    """survey.toml over twice the area: five lines of 12 m."""
    doc = tomllib.loads(SURVEY.read_text())
    doc["dive"]["name"] = "survey-large"
    doc["world"]["size_m"] = [30.0, 20.0]
    doc["trajectory"].update(n_lines=5, line_length_m=12.0, survey_start_ne_m=[-6.0, -3.0], start_ne_m=[-7.0, -3.0])
    doc["stereo"]["capture_window_s"] = [16.0, 150.0]
    doc["turbidity"]["segments"] = []
    doc.pop("sonar")
    return doc


def dive_folder(work: Path, name: str, doc: dict | None) -> Path:
    folder = work / name
    if not (folder / "truth" / "seabed.ply").is_file():
        scenario = load_scenario(SURVEY) if doc is None else scenario_from_dict(doc, name)
        simulate(scenario, folder, overwrite=True, progress=Progress(enabled=False))
    return folder


def baseline(dive: Path, traj: np.ndarray):
    """The check's baseline: SGBM on rectified pairs, fused by Open3D VoxelBlockGrid (1 cm, 4-voxel band,
    weight >= 3) on the true poses; returns (legacy mesh, pairs per second)."""
    import cv2
    import open3d as o3d
    from scipy.spatial.transform import Rotation as Rot

    fs = cv2.FileStorage(str(dive / "calibration.yaml"), cv2.FILE_STORAGE_READ)
    K1, D1, K2, D2, R, T = (fs.getNode(k).mat() for k in ("K1", "D1", "K2", "D2", "R", "T"))
    size = (int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real()))
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(K1, D1, K2, D2, size, R, T, alpha=0)
    maps = [cv2.initUndistortRectifyMap(K, Dd, Rr, P, size, cv2.CV_32FC1)
            for K, Dd, Rr, P in ((K1, D1, R1, P1), (K2, D2, R2, P2))]
    f, B = P1[0, 0], abs(P2[0, 3] / P2[0, 0])
    mount = tomllib.loads((dive / "dive.toml").read_text())["sensors"]["stereo"]
    r, p, y = np.radians(mount["rotation_rpy_deg"])
    R_b_c = Rot.from_euler("ZYX", [y, p, r]).as_matrix() @ R1.T
    sgbm = cv2.StereoSGBM_create(0, 128, 5, 8 * 25, 32 * 25, 1, 0, 10, 100, 1, cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    vbg = o3d.t.geometry.VoxelBlockGrid(("tsdf", "weight"), (o3d.core.float32, o3d.core.float32), ((1), (1)),
                                        0.01, 16, 60000, o3d.core.Device("CPU:0"))
    Kt = o3d.core.Tensor(P1[:3, :3], o3d.core.float64)
    frames = np.atleast_2d(np.loadtxt(dive / "stereo" / "frames.csv", delimiter=",", skiprows=1))
    t0 = time.perf_counter()
    for row in frames:
        i = int(row[0])
        L = cv2.remap(cv2.imread(str(dive / f"stereo/left/{i:06d}.png"), 0), *maps[0], cv2.INTER_LINEAR)
        Rr = cv2.remap(cv2.imread(str(dive / f"stereo/right/{i:06d}.png"), 0), *maps[1], cv2.INTER_LINEAR)
        d = sgbm.compute(L, Rr).astype(np.float32) / 16
        depth = o3d.t.geometry.Image(np.where(d > 1, f * B / np.maximum(d, 1e-3), 0).astype(np.float32))
        k = min(np.searchsorted(traj[:, 0], row[1]), len(traj) - 1)
        Rb = Rot.from_quat(traj[k, 4:8]).as_matrix()
        Rwc, C = Rb @ R_b_c, traj[k, 1:4] + Rb @ np.asarray(mount["position_m"], float)
        E = np.eye(4)
        E[:3, :3], E[:3, 3] = Rwc.T, -Rwc.T @ C
        E = o3d.core.Tensor(E, o3d.core.float64)
        blocks = vbg.compute_unique_block_coordinates(depth, Kt, E, 1.0, 4.0)
        vbg.integrate(blocks, depth, Kt, E, 1.0, 4.0, 4.0)
    mesh = vbg.extract_triangle_mesh(weight_threshold=3.0).to_legacy()
    return mesh, len(frames) / (time.perf_counter() - t0)


def seabed_mesh(dive: Path):
    """The true floor at the simulator's full grid (truth/seabed.npz; truth/seabed.ply is subsampled, which
    turns the wreck's walls into ramps that sharp reconstructed edges lie centimetres from)."""
    import open3d as o3d

    z = load_arrays(dive / "truth" / "seabed.npz")
    Z, spacing, (n0, e0) = z["z_down_m"], float(z["spacing_m"]), z["origin_ne_m"]
    h, w = Z.shape
    i, j = np.mgrid[0:h, 0:w]
    V = np.stack([n0 + i * spacing, e0 + j * spacing, Z], -1).reshape(-1, 3)
    a = (i[:-1, :-1] * w + j[:-1, :-1]).ravel()
    F = np.concatenate([np.stack([a, a + 1, a + w], 1), np.stack([a + 1, a + w + 1, a + w], 1)])
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F))


class Scorer:
    """Distances to the dive's true seabed (full grid; floaters also against truth/seabed.ply, as the check
    sees them), and completeness over the baseline's surveyed surface."""

    def __init__(self, dive: Path, base_mesh):
        import open3d as o3d

        self.o3d = o3d
        truth = seabed_mesh(dive)
        self.truth = self._scene(truth)
        self.truth_ply = self._scene(o3d.io.read_triangle_mesh(str(dive / "truth" / "seabed.ply")))
        tv = np.asarray(truth.sample_points_uniformly(300000, use_triangle_normal=False).points)
        near = self._scene(base_mesh).compute_distance(o3d.core.Tensor(tv.astype(np.float32))).numpy() < 0.05
        self.surveyed = tv[near].astype(np.float32)

    def _scene(self, mesh):
        scene = self.o3d.t.geometry.RaycastingScene()
        scene.add_triangles(self.o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        return scene

    def __call__(self, mesh, T_align: np.ndarray | None = None) -> dict:
        V = np.asarray(mesh.vertices)
        if T_align is not None:
            V = V @ T_align[:3, :3].T + T_align[:3, 3]
            mesh = self.o3d.geometry.TriangleMesh(self.o3d.utility.Vector3dVector(V), mesh.triangles)
        points = self.o3d.core.Tensor(V.astype(np.float32))
        d = self.truth.compute_distance(points).numpy()
        c = self._scene(mesh).compute_distance(self.o3d.core.Tensor(self.surveyed)).numpy()
        return {"vertices": len(V), "median_mm": 1000 * float(np.median(d)), "p95_mm": 1000 * float(np.percentile(d, 95)),
                "completeness": float(np.mean(c < 0.02)), "floaters": float(np.mean(d > 0.05)),
                "floaters_vs_seabed_ply": float(np.mean(self.truth_ply.compute_distance(points).numpy() > 0.05))}


def drifted(traj: Trajectory, scale: float = 1.02, heading_deg: float = 1.5) -> Trajectory:
    """The trajectory with its displacements from the first pose scaled and turned by a heading drift that grows
    linearly with time to `heading_deg` (about the down axis), attitudes turned alike."""
    from scipy.spatial.transform import Rotation

    a = np.radians(heading_deg) * (traj.t_s - traj.t_s[0]) / (traj.t_s[-1] - traj.t_s[0])
    Rz = Rotation.from_euler("z", a[:, None])
    p0 = traj.position_m[0]
    position = p0 + Rz.apply(scale * (traj.position_m - p0))
    return Trajectory(traj.t_s, position, (Rz * traj.rotations).as_quat())


def rigid_alignment(est: Trajectory, ref: Trajectory, t_s: np.ndarray) -> np.ndarray:
    """4 x 4 rigid transform (no scale) taking `est`'s positions onto `ref`'s at times t_s (Arun's SVD)."""
    R, t = arun(est.at(t_s).position_m, ref.at(t_s).position_m)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def run_map(dive: Path, out: Path, trajectory: Path, refine: str, config) -> tuple[dict, object, float]:
    import open3d as o3d

    t0 = time.perf_counter()
    doc = map_dive(MapRequest(dive, out, trajectory, refine=refine), config)
    seconds = time.perf_counter() - t0
    return doc, o3d.io.read_triangle_mesh(str(out / "mesh.ply")), seconds


def visibility_error(dive: Path, doc: dict) -> dict:
    """The found low-visibility spans against the truth's visibility_low / visibility_restored events (s)."""
    rows = read_events(dive / "truth" / "events.csv")
    low = [t for t, event, _ in rows if event == "visibility_low"]
    high = [t for t, event, _ in rows if event == "visibility_restored"]
    found = doc["low_visibility"]
    t = np.array([f["t_s"] for f in doc["frames"]])
    return {"truth": [[a, b] for a, b in zip(low, high)], "found": found,
            "pair_interval_s": float(np.median(np.diff(t))),
            "start_error_s": [abs(f[0] - a) for f, a in zip(found, low)],
            "end_error_s": [abs(f[1] - b) for f, b in zip(found, high)]}


def mapped_area_m2(mesh) -> float:
    """Horizontal (north-east) area of a mesh's triangles, m^2."""
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    a, b, c = V[F[:, 0], :2], V[F[:, 1], :2], V[F[:, 2], :2]
    return float(0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])).sum())


def tsdf_backends(dive: Path, config, score) -> dict:
    """The same pooled depth maps at the true poses into Open3D's VoxelBlockGrid (ours, with the weight cap and
    filter) and into its legacy ScalableTSDFVolume (same voxel and band, no cap or filter): time and mesh."""
    import tempfile

    import open3d as o3d

    from recon.dense import load_stereo_config
    from recon.tsdf import TsdfVolume
    from stereo_rig.calibration import load_calibration
    from stereo_rig.dive.info import Dive
    from stereo_rig.dive.pairs import PairReader
    from visnav.mapping.frames import PairSource, frame_results
    from visnav.mapping.poses import T_body_rectified, camera_pose
    from visnav.parallel import open_workers

    calib = load_calibration(dive / "calibration.yaml").rectify()
    truth = read_tum(dive / "truth" / "trajectory.tum")
    T_bc = T_body_rectified(Dive(dive).info.sensors["stereo"].T_body_sensor, calib.R1)
    with tempfile.TemporaryDirectory() as spool, open_workers(2) as workers:
        source = PairSource(dive / "stereo", dive / "calibration.yaml", "propagation", load_stereo_config(), config,
                            "cpu", Path(spool))
        frames = [(f.depth, camera_pose(truth, f.t_s, T_bc))
                  for f in frame_results(source, len(PairReader(dive / "stereo")), workers) if f.used]
    t0 = time.perf_counter()
    volume = TsdfVolume(config.fusion)
    for depth, T in frames:
        volume.integrate(depth, T)
    ours = volume.extract_mesh()
    ours_s = time.perf_counter() - t0
    fusion = config.fusion
    t0 = time.perf_counter()
    legacy = o3d.pipelines.integration.ScalableTSDFVolume(fusion.voxel_m, fusion.trunc_voxels * fusion.voxel_m,
                                                          o3d.pipelines.integration.TSDFVolumeColorType.RGB8)
    for depth, T in frames:
        h, w = depth.depth_m.shape
        K = depth.K
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(depth.colour)), o3d.geometry.Image(depth.depth_m),
            depth_scale=1.0, depth_trunc=fusion.max_depth_m, convert_rgb_to_intensity=False)
        legacy.integrate(rgbd, o3d.camera.PinholeCameraIntrinsic(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2]),
                         np.linalg.inv(T))
    legacy_mesh = legacy.extract_triangle_mesh()
    legacy_s = time.perf_counter() - t0
    row = lambda mesh, s: {**(score(mesh) if len(mesh.vertices) else {"vertices": 0}), "seconds": s,
                           "per_pair_ms": 1000 * s / len(frames)}
    return {"pairs": len(frames), "voxel_block_grid": row(ours, ours_s), "scalable_tsdf": row(legacy_mesh, legacy_s)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", default=str(ROOT / "out" / "bench" / "map_survey"), help="dives and maps go here")
    parser.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "map_survey.json"))
    args = parser.parse_args()
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    config = load_map_config()
    dive = dive_folder(work, "survey", None)
    truth_path = dive / "truth" / "trajectory.tum"
    truth = read_tum(truth_path)
    base_mesh, base_rate = baseline(dive, np.loadtxt(truth_path))
    score = Scorer(dive, base_mesh)
    pairs = len(np.atleast_2d(np.loadtxt(dive / "stereo" / "frames.csv", delimiter=",", skiprows=1)))
    result = {"dive": str(dive), "pairs": pairs, "baseline": {**score(base_mesh), "pairs_per_s": base_rate}}
    print(f"baseline SGBM + Open3D TSDF: {result['baseline']}")
    drift_path = work / "drifted.tum"
    write_tum(drift_path, drifted(truth), source="benchmarks/map_survey.py: the true body pose with a 3 % scale drift")
    for name, traj_path, refine in (("truth_refined", truth_path, "icp"), ("truth_unrefined", truth_path, "none"),
                                    ("drift_refined", drift_path, "icp"), ("drift_unrefined", drift_path, "none")):
        doc, mesh, seconds = run_map(dive, work / name, traj_path, refine, config)
        fused_t = np.array([f["t_s"] for f in doc["frames"] if f["used"]])
        align = None if name.startswith("truth") else rigid_alignment(read_tum(work / name / "trajectory.tum"), truth,
                                                                      fused_t)
        row = {**score(mesh, align), "pairs_per_s": pairs / seconds, "seconds": seconds,
               "refine": {k: v for k, v in doc["fusion"].get("refine", {}).items() if k != "pairs_log"},
               "memory_bytes": doc["fusion"]["memory_bytes"]}
        if name == "truth_refined":
            row["visibility"] = visibility_error(dive, doc)
            row["rate_ratio_to_baseline"] = row["pairs_per_s"] / base_rate
        result[name] = row
        print(f"{name}: {row}")
    result["tsdf_backends"] = tsdf_backends(dive, config, score)
    print(f"TSDF backends: {result['tsdf_backends']}")
    coarse = dataclasses.replace(config, fusion=dataclasses.replace(config.fusion, voxel_m=0.02))
    result["memory_2cm"] = {}
    for name, doc in (("survey", None), ("survey-large", large_survey())):
        folder = dive_folder(work, name, doc)
        map_doc, mesh, _ = run_map(folder, work / f"{name}_2cm", folder / "truth" / "trajectory.tum", "none", coarse)
        area = mapped_area_m2(mesh)
        result["memory_2cm"][name] = {"area_m2": area, "memory_bytes": map_doc["fusion"]["memory_bytes"],
                                      "mib_per_m2": map_doc["fusion"]["memory_bytes"] / 2 ** 20 / area}
        print(f"memory at 2 cm, {name}: {result['memory_2cm'][name]}")
    result["machine"] = {"cpu_count": os.cpu_count()}
    write_json(result, args.json, indent=1)
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
