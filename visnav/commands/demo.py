"""`visnav demo`: simulate the short default dive (configs/scenarios/demo.toml) and run every pipeline stage
that exists on it, writing each stage's outputs under one folder named at the end.

Stages, each scored against the dive's truth: the dive simulation itself (OUT/dive, a complete dive folder
with truth); dense stereo on a few evenly spaced pairs (OUT/stereo/NNNNNN: disparity.npy, cloud.ply in the left
camera frame, and cloud_world.ply placed in the world by the true trajectory); stereo visual odometry
(OUT/odometry: poses.txt, velocities.csv); the aided INS (OUT/nav: trajectory.tum, its covariance, report);
sonar mapping from the INS trajectory (OUT/sonar: trajectory.tum, map.png, map.npy, map.json). The later
stages run through their own commands (`visnav odometry`, `visnav nav`, `visnav sonar map`), so the demo
exercises exactly what a user runs. No network, no ../shared.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from recon.cloud import Cloud, write_ply
from recon.dense import METHODS, default_max_disparity, load_stereo_config
from recon.images import read_pair
from stereo_rig.calibration import load_calibration
from stereo_rig.core.errors import VisnavError
from stereo_rig.pairs import PairReader, image_name
from visnav import dive as dive_paths
from visnav.cli import main as visnav
from visnav.commands.stereo import run_stereo
from visnav.dive import Dive
from visnav.sim.scenario import load_scenario
from visnav.sim.simulate import Progress, simulate
from visnav.odometry.rigid import arun
from stereo_rig.core.trajectory import read_tum

DEMO_SCENARIO = Path(__file__).resolve().parents[2] / "configs" / "scenarios" / "demo.toml"


def pick_pairs(n_pairs: int, count: int) -> list[int]:
    """`count` pair positions spread evenly over `n_pairs` pairs."""
    return sorted(set(np.linspace(0, n_pairs - 1, min(count, n_pairs)).round().astype(int).tolist()))


def seabed_error_m(points_world: np.ndarray, seabed: dict) -> float:
    """Median |z - true seabed z| (m) of world points (N,3), the truth as truth/seabed.npz stores it."""
    z = seabed["z_down_m"]
    spacing, (n0, e0) = float(seabed["spacing_m"]), seabed["origin_ne_m"]
    i = np.clip(np.rint((points_world[:, 0] - n0) / spacing).astype(int), 0, z.shape[0] - 1)
    j = np.clip(np.rint((points_world[:, 1] - e0) / spacing).astype(int), 0, z.shape[1] - 1)
    return float(np.median(np.abs(points_world[:, 2] - z[i, j])))


def stereo_stage(dive_dir: Path, out: Path, count: int, method: str, config) -> list[dict]:
    """Dense stereo on `count` pairs of the dive; each cloud also placed in the world by the truth."""
    dive = Dive(dive_dir)
    reader = PairReader(dive.path(dive_paths.STEREO))
    truth = read_tum(dive.path(dive_paths.TRUTH))
    seabed = dict(np.load(dive.path("truth/seabed.npz")))
    T_body_left = dive.info.sensors["stereo"].T_body_sensor
    calib = load_calibration(dive.path(dive_paths.CALIBRATION))
    rows = []
    for k in pick_pairs(len(reader), count):
        record = reader.records[k]
        name = image_name(record.index)
        pair = read_pair(reader.folder / "left" / name, reader.folder / "right" / name)
        folder = out / f"{record.index:06d}"
        result = run_stereo(pair, calib, method, default_max_disparity(pair.size[0]), config, folder)
        row = {"pair": record.index, "t_s": record.t_left_s, "density": float(np.isfinite(result.disparity).mean()),
               "points": 0 if result.cloud is None else len(result.cloud), "seconds": result.seconds}
        if result.cloud is not None and len(result.cloud):
            T = truth.at(record.t_left_s).poses()[0] @ T_body_left
            world = result.cloud.points @ T[:3, :3].T + T[:3, 3]
            write_ply(Cloud(world, result.cloud.colours), folder / "cloud_world.ply")
            row["seabed_error_m"] = seabed_error_m(world, seabed)
        rows.append(row)
    return rows


def horizontal_error_m(estimate: Path, truth: Path) -> dict:
    """Mean and final horizontal distance (m) between a TUM trajectory and the truth at the estimate's times."""
    est, ref = read_tum(estimate), read_tum(truth)
    inside = (est.t_s >= ref.t_s[0]) & (est.t_s <= ref.t_s[-1])
    error = np.linalg.norm(est.position_m[inside, :2] - ref.at(est.t_s[inside]).position_m[:, :2], axis=1)
    return {"mean_m": float(error.mean()), "final_m": float(error[-1]), "poses": int(inside.sum())}


def run_stage(name: str, argv: list[str]) -> None:
    """Run one `visnav` command as a demo stage; a failure stops the demo with the stage's name."""
    print(f"-- {name}: visnav {' '.join(argv)}")
    if visnav(argv) != 0:
        raise DemoError(f"the {name} stage failed (visnav {' '.join(argv)})")


class DemoError(VisnavError):
    """A demo stage that did not complete."""


def navigation_stages(dive: Path, out: Path) -> dict:
    """Odometry, the aided INS and sonar mapping on the simulated dive, each through its command and each only
    when the dive has its inputs; returns each trajectory's horizontal error against the truth."""
    truth = dive / dive_paths.TRUTH
    vel, nav, sonar = out / "odometry" / "velocities.csv", out / "nav" / "trajectory.tum", out / "sonar"
    errors = {}
    if (dive / dive_paths.STEREO / "frames.csv").is_file():
        run_stage("odometry", ["odometry", str(dive), "--format", "dive", "--out", str(out / "odometry" / "poses.txt"),
                               "--velocities", str(vel)])
    if not (dive / dive_paths.IMU).is_file():
        print("-- navigation and sonar map skipped: the dive has no IMU")
        return errors
    run_stage("navigation", ["nav", str(dive), "--out", str(nav), "--report", str(out / "nav")]
              + (["--velocities", str(vel)] if vel.is_file() else []))
    errors["nav"] = horizontal_error_m(nav, truth)
    if (dive / dive_paths.SONAR).is_file():
        run_stage("sonar map", ["sonar", "map", str(dive), "--trajectory", str(nav), "--out", str(sonar)])
        errors["sonar"] = horizontal_error_m(sonar / "trajectory.tum", truth)
    return errors


def map_stage(dive: Path, out: Path) -> dict:
    """The fused map of the dive (`visnav map`) on the INS trajectory, scored against the true seabed as it
    lies (the INS's own position error included) and after one rigid fit of its trajectory to the truth."""
    import open3d as o3d

    nav = out / "nav" / "trajectory.tum"
    run_stage("map", ["map", str(dive), "--out", str(out / "map")] + (["--trajectory", str(nav)] if nav.is_file() else []))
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
    scenario = load_scenario(args.scenario)
    summary = simulate(scenario, out / "dive", overwrite=True, progress=Progress())
    print(f"simulated {summary.line()}")
    rows = stereo_stage(out / "dive", out / "stereo", args.pairs, args.method, load_stereo_config(args.config))
    for r in rows:
        error = f", {100 * r['seabed_error_m']:.1f} cm median from the true seabed" if "seabed_error_m" in r else ""
        print(f"stereo pair {r['pair']}: density {r['density']:.2f}, {r['points']} points{error}")
    errors = navigation_stages(out / "dive", out)
    fused = map_stage(out / "dive", out)
    report = {"dive": summary.counts, "stereo": rows, "errors_vs_truth": errors, "map": fused,
              "seconds": time.perf_counter() - started}
    (out / "demo.json").write_text(json.dumps(report, indent=1) + "\n")
    for stage, e in errors.items():
        print(f"{stage} trajectory against the truth: horizontal error mean {e['mean_m']:.2f} m, "
              f"final {e['final_m']:.2f} m over {e['poses']} poses")
    print(f"fused map: {fused['pairs_fused']} of {fused['pairs']} pairs, {fused['vertices']} vertices, "
          f"{1000 * fused['median_distance_m']:.0f} mm median from the true seabed where the INS puts it, "
          f"{1000 * fused['median_distance_aligned_m']:.1f} mm once its track is fitted to the truth; "
          + "; ".join(f"{p['t_end_s'] - p['t_start_s'] + 1:.0f} s by {p['source']}" for p in fused["coverage"]))
    print(f"demo outputs in {out} (dive/, stereo/, odometry/, nav/, sonar/, map/, demo.json), {report['seconds']:.0f} s")
    return 0


def _count(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a count >= 1")
    return int(text)


def add_demo(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav demo`."""
    parser.epilog = "example:\n  visnav demo --out out/demo"
    parser.add_argument("--out", default="out/demo", metavar="DIR",
                        help="output folder: dive/, stereo/, odometry/, nav/, sonar/, demo.json (default: %(default)s)")
    parser.add_argument("--pairs", type=_count, default=3, metavar="N",
                        help="pairs to run dense stereo on (default: %(default)s)")
    parser.add_argument("--method", choices=METHODS, default="propagation",
                        help="matching method (default: %(default)s)")
    parser.add_argument("--config", metavar="FILE", help="stereo settings TOML (default: configs/stereo.toml)")
    parser.add_argument("--scenario", default=str(DEMO_SCENARIO), metavar="FILE",
                        help="scenario to simulate (default: configs/scenarios/demo.toml)")
    parser.set_defaults(run=demo_command)


PARSERS = {"demo": add_demo}
