"""`visnav demo`: simulate the short default dive (configs/scenarios/demo.toml) into OUT/dive, then
`visnav process` it into OUT (visnav.pipeline: sync, stereo, odometry, nav, sonar, map, with the manifest and
the report), and score the products against the dive's truth in OUT/demo.json: the example pairs' clouds
placed in the world by the true trajectory (OUT/scores/NNNNNN_cloud_world.ply) against the true seabed, the
INS and sonar trajectories against the true one, the fused mesh against the true seabed. No network, no
../shared.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from recon.cloud import Cloud, read_ply, write_ply
from stereo_rig.core.arrays import load_arrays
from stereo_rig.core.config import count
from stereo_rig.core.config_files import configs_dir
from stereo_rig.core.errors import VisnavError
from stereo_rig.core.jsonio import write_json
from stereo_rig.core.trajectory import read_tum
from stereo_rig.dive import info as dive_paths
from stereo_rig.dive.info import Dive
from visnav.odometry.rigid import arun
from visnav.pipeline.run import ProcessOptions, process_dive
from visnav.pipeline.settings import load_process_settings
from visnav.sim.scenario import load_scenario
from visnav.sim.simulate import Progress, simulate

DEMO_SCENARIO = configs_dir() / "scenarios" / "demo.toml"


def seabed_error_m(points_world: np.ndarray, seabed: dict) -> float:
    """Median |z - true seabed z| (m) of world points (N,3), the truth as truth/seabed.npz stores it."""
    z = seabed["z_down_m"]
    spacing, (n0, e0) = float(seabed["spacing_m"]), seabed["origin_ne_m"]
    i = np.clip(np.rint((points_world[:, 0] - n0) / spacing).astype(int), 0, z.shape[0] - 1)
    j = np.clip(np.rint((points_world[:, 1] - e0) / spacing).astype(int), 0, z.shape[1] - 1)
    return float(np.median(np.abs(points_world[:, 2] - z[i, j])))


def stereo_scores(dive_dir: Path, out: Path, scores: Path) -> list[dict]:
    """The stereo stage's example pairs (in `out`), each cloud placed in the world by the truth
    (scores/NNNNNN_cloud_world.ply: outside the stage's folder, whose files its stamp lists) and scored
    against the true seabed."""
    dive = Dive(dive_dir)
    truth = read_tum(dive.path(dive_paths.TRUTH))
    seabed = load_arrays(dive.path("truth/seabed.npz"))
    T_body_left = dive.info.sensors["stereo"].T_body_sensor
    rows = json.loads((out / "stereo.json").read_text())["pairs"]
    for row in rows:
        cloud_path = out / f"{row['pair']:06d}" / "cloud.ply"
        if cloud_path.is_file():
            cloud = read_ply(cloud_path)
            T = truth.at(row["t_s"]).poses()[0] @ T_body_left
            world = cloud.points @ T[:3, :3].T + T[:3, 3]
            scores.mkdir(parents=True, exist_ok=True)
            write_ply(Cloud(world, cloud.colours), scores / f"{row['pair']:06d}_cloud_world.ply")
            row["seabed_error_m"] = seabed_error_m(world, seabed)
    return rows


def horizontal_error_m(estimate: Path, truth: Path) -> dict:
    """Mean and final horizontal distance (m) between a TUM trajectory and the truth at the estimate's times."""
    est = read_tum(estimate)
    inside, at = read_tum(truth).associate(est.t_s, str(estimate))
    error = np.linalg.norm(est.position_m[inside, :2] - at.position_m[:, :2], axis=1)
    return {"mean_m": float(error.mean()), "final_m": float(error[-1]), "poses": int(inside.sum())}


class DemoError(VisnavError):
    """A demo stage that did not complete."""


def trajectory_errors(dive: Path, out: Path) -> dict:
    """Horizontal errors of the INS and the sonar trajectories against the truth, for those that were made."""
    paths = {"nav": out / "nav" / "trajectory.tum", "sonar": out / "sonar" / "trajectory.tum"}
    return {name: horizontal_error_m(path, dive / dive_paths.TRUTH) for name, path in paths.items() if path.is_file()}


def map_stage(dive: Path, out: Path) -> dict:
    """The fused map of the dive, scored against the true seabed as it lies (the INS's own position error
    included) and after one rigid fit of its trajectory to the truth."""
    import open3d as o3d

    doc = json.loads((out / "map" / "map.json").read_text())
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(o3d.io.read_triangle_mesh(str(dive / "truth" / "seabed.ply"))))
    vertices = np.asarray(o3d.io.read_triangle_mesh(str(out / "map" / "mesh.ply")).vertices)
    t = np.array([f["t_s"] for f in doc["frames"] if f["used"]])
    R, T = arun(read_tum(out / "map" / "trajectory.tum").at(t).position_m, read_tum(dive / dive_paths.TRUTH).at(t).position_m)
    median = lambda v: float(np.median(scene.compute_distance(o3d.core.Tensor(v.astype(np.float32))).numpy()))
    keys = ("pairs", "pairs_fused", "vertices", "low_visibility", "coverage")
    return {**{k: doc[k] for k in keys}, "median_distance_m": median(vertices),
            "median_distance_aligned_m": median(vertices @ R.T + T)}


def demo_command(args) -> int:
    """`visnav demo`: see the sub-command's help."""
    started = time.perf_counter()
    out = Path(args.out)
    summary = simulate(load_scenario(args.scenario), out / "dive", overwrite=True, progress=Progress())
    print(f"simulated {summary.line()}")
    settings = load_process_settings()
    settings = dataclasses.replace(settings, stereo=dataclasses.replace(settings.stereo, example_pairs=args.pairs,
                                                                         method=args.method))
    earlier_demo = (out / "demo.json").is_file()          # a demo's own folder, from an earlier version too
    process = process_dive(out / "dive", out, ProcessOptions(settings, overwrite=earlier_demo, progress=not args.quiet))
    failed = [s for s in process["stages"] if s["status"] == "failed"]
    if failed:
        raise DemoError(f"the {failed[0]['name']} stage failed: {failed[0]['reason']}")
    rows = stereo_scores(out / "dive", out / "stereo", out / "scores")
    for r in rows:
        error = f", {100 * r['seabed_error_m']:.1f} cm median from the true seabed" if "seabed_error_m" in r else ""
        print(f"stereo pair {r['pair']}: density {r['density']:.2f}, {r['points']} points{error}")
    errors = trajectory_errors(out / "dive", out)
    fused = map_stage(out / "dive", out)
    report = {"dive": summary.counts, "stereo": rows, "errors_vs_truth": errors, "map": fused,
              "stages": {s["name"]: s["status"] for s in process["stages"]}, "seconds": time.perf_counter() - started}
    write_json(report, out / "demo.json")
    for stage, e in errors.items():
        print(f"{stage} trajectory against the truth: horizontal error mean {e['mean_m']:.2f} m, "
              f"final {e['final_m']:.2f} m over {e['poses']} poses")
    print(f"fused map: {fused['pairs_fused']} of {fused['pairs']} pairs, {fused['vertices']} vertices, "
          f"{1000 * fused['median_distance_m']:.0f} mm median from the true seabed where the INS puts it, "
          f"{1000 * fused['median_distance_aligned_m']:.1f} mm once its track is fitted to the truth; "
          + "; ".join(f"{p['t_end_s'] - p['t_start_s'] + 1:.0f} s by {p['source']}" for p in fused["coverage"]))
    print(f"demo outputs in {out} (dive/, sync/, stereo/, odometry/, nav/, sonar/, map/, report.html, outputs.json, "
          f"scores/, demo.json), {report['seconds']:.0f} s")
    return 0


def add_demo(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav demo`."""
    parser.epilog = "example:\n  visnav demo --out out/demo"
    parser.add_argument("--out", default="out/demo", metavar="DIR",
                        help="output folder: dive/ and the outputs of `visnav process` (default: %(default)s)")
    parser.add_argument("--pairs", type=count.arg_type(int), default=3, metavar="N",
                        help="example pairs of the stereo stage (default: %(default)s)")
    parser.add_argument("--method", choices=("propagation", "sgbm", "quasidense"), default="propagation",
                        help="matching method of the stereo stage (default: %(default)s)")
    parser.add_argument("--scenario", default=str(DEMO_SCENARIO), metavar="FILE",
                        help="scenario to simulate (default: configs/scenarios/demo.toml)")
    parser.set_defaults(run=demo_command)


PARSERS = {"demo": add_demo}
