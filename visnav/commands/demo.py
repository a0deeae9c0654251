"""`visnav demo`: simulate the short default dive (configs/scenarios/demo.toml) and run every pipeline stage
that exists on it, writing each stage's outputs under one folder named at the end.

Stages now: the dive simulation itself (OUT/dive, a complete dive folder with truth), and dense stereo on a
few evenly spaced pairs (OUT/stereo/NNNNNN: disparity.npy, cloud.ply in the left camera frame, and
cloud_world.ply placed in the world by the true trajectory), scored against the true seabed. No network,
no ../shared.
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
from stereo_rig.pairs import PairReader, image_name
from visnav import dive as dive_paths
from visnav.commands.stereo import run_stereo
from visnav.dive import Dive
from visnav.sim.scenario import load_scenario
from visnav.sim.simulate import Progress, simulate
from visnav.trajectory import read_tum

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


def demo_command(args) -> int:
    """`visnav demo`: see the sub-command's help."""
    started = time.perf_counter()
    out = Path(args.out)
    scenario = load_scenario(args.scenario)
    summary = simulate(scenario, out / "dive", overwrite=True, progress=Progress(enabled=not args.quiet))
    print(f"simulated {summary.line()}")
    rows = stereo_stage(out / "dive", out / "stereo", args.pairs, args.method, load_stereo_config(args.config))
    for r in rows:
        error = f", {100 * r['seabed_error_m']:.1f} cm median from the true seabed" if "seabed_error_m" in r else ""
        print(f"stereo pair {r['pair']}: density {r['density']:.2f}, {r['points']} points{error}")
    report = {"dive": summary.counts, "stereo": rows, "seconds": time.perf_counter() - started}
    (out / "demo.json").write_text(json.dumps(report, indent=1) + "\n")
    print(f"demo outputs in {out} (dive/, stereo/NNNNNN/cloud.ply and cloud_world.ply, demo.json), "
          f"{report['seconds']:.0f} s")
    return 0


def _count(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a count >= 1")
    return int(text)


def add_demo(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav demo`."""
    parser.epilog = "example:\n  visnav demo --out out/demo"
    parser.add_argument("--out", default="out/demo", metavar="DIR",
                        help="output folder: dive/, stereo/, demo.json (default: %(default)s)")
    parser.add_argument("--pairs", type=_count, default=3, metavar="N",
                        help="pairs to run dense stereo on (default: %(default)s)")
    parser.add_argument("--method", choices=METHODS, default="propagation",
                        help="matching method (default: %(default)s)")
    parser.add_argument("--config", metavar="FILE", help="stereo settings TOML (default: configs/stereo.toml)")
    parser.add_argument("--scenario", default=str(DEMO_SCENARIO), metavar="FILE",
                        help="scenario to simulate (default: configs/scenarios/demo.toml)")
    parser.add_argument("--quiet", action="store_true", help="no simulation progress on stderr")
    parser.set_defaults(run=demo_command)


PARSERS = {"demo": add_demo}
