"""Speed of the simulator's renderers: a 640x480 stereo pair and Ping360 scan lines.

Scene: the default seabed world (40 x 40 m, rocks, ripples, the wreck), a downward stereo rig
(f = 480 px, 12 cm baseline, radial distortion) 2 m above the floor, moving along a line, at
turbidity 0.2. Baseline, timed in the same run: one cv2.remap of a 640x480 colour image (the
cost of a lens-distortion warp of one image), so `ratio` = pair time / remap time. Ping360:
1200 samples over 10 m in a 4 x 2 m tank. Times are medians over the repeats after a warm-up
call (numba compiles or loads its cache on the first); wall and CPU time (all threads) are both
given, with the machine's load average, since a shared machine makes wall times erratic.
First run: a fresh process with an empty numba cache (a new machine) builds the world and
renders one pair; its CPU times include compiling the kernels (`--no-first-run` skips it).

usage: python benchmarks/sim_render.py [--repeats N] [--json PATH] [--no-first-run]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from stereo_rig.calibration import StereoCalibration
from stereo_rig.core.config import load_section
from stereo_rig.core.jsonio import write_json
from visnav.sim.camera_render import WaterConfig, render_pair
from visnav.sim.sonar_sim import ping360_samples
from visnav.sonar.device import sample_period_ticks
from visnav.sim.world import WorldConfig, make_world

RESULTS = Path(__file__).resolve().parent / "results" / "sim_render.json"


def median_time(fn, repeats: int) -> tuple[float, float]:
    """(median wall time, median CPU time of all threads) in s of fn() over `repeats` calls,
    after one warm-up call. On a shared machine the CPU time is the steadier figure."""
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return float(np.median(wall)), float(np.median(cpu))


def stereo_case(repeats: int) -> dict:
    world = make_world(WorldConfig())
    K = np.array([[480.0, 0, 320], [0, 480, 240], [0, 0, 1]])
    D = np.array([-0.06, 0.01, 0.0, 0.0, 0.0])
    calib = StereoCalibration((640, 480), K, D, K.copy(), D.copy(), np.eye(3), np.array([-0.12, 0.0, 0.0]))
    water, rng = WaterConfig(), np.random.default_rng(0)
    poses = []
    for k in range(repeats + 1):
        T = np.eye(4)
        T[:3, :3] = np.column_stack([[0, 1, 0], [-1, 0, 0], [0, 0, 1]])  # down, image top north
        T[:3, 3] = [-6.0 + 0.5 * k, 3.0, world.seabed_depth_m(-6.0 + 0.5 * k, 3.0) - 2.0]
        poses.append(T)
    it = iter(poses)
    pair_s, pair_cpu_s = median_time(lambda: render_pair(world, next(it), calib, water, 0.2, 0.008, rng), repeats)
    image = np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    mx, my = cv2.initUndistortRectifyMap(K, D, None, K, (640, 480), cv2.CV_32FC1)
    remap_s, remap_cpu_s = median_time(lambda: cv2.remap(image, mx, my, cv2.INTER_LINEAR), max(repeats, 20))
    return {"pair_640x480_s": pair_s, "pair_640x480_cpu_s": pair_cpu_s,
            "baseline_cv2_remap_640x480_s": remap_s, "baseline_cv2_remap_640x480_cpu_s": remap_cpu_s,
            "ratio": pair_s / remap_s, "ratio_cpu": pair_cpu_s / remap_cpu_s}


def sonar_case(repeats: int) -> dict:
    tank = make_world(load_section(WorldConfig, {"kind": "tank", "size_m": [4.0, 2.0], "depth_m": 2.0}))
    T = np.eye(4)
    T[:3, 3] = [0.2, 0.1, 0.6]
    ticks = sample_period_ticks(10.0, 1200, 1500.0)
    rng = np.random.default_rng(0)
    angles = iter(range(10 ** 6))
    per_ping, per_ping_cpu = median_time(
        lambda: ping360_samples(tank, T, next(angles) % 400, 1200, ticks, 1500.0, rng), 20 * repeats)
    return {"ping_1200_samples_s": per_ping, "ping_1200_samples_cpu_s": per_ping_cpu}


FIRST_RUN = """
import time
import numpy as np
from stereo_rig.calibration import StereoCalibration
from visnav.sim.camera_render import WaterConfig, render_pair
from visnav.sim.world import WorldConfig, make_world
c0 = time.process_time()
world = make_world(WorldConfig())
c1 = time.process_time()
K = np.array([[480.0, 0, 320], [0, 480, 240], [0, 0, 1]])
calib = StereoCalibration((640, 480), K, np.zeros(5), K, np.zeros(5), np.eye(3), np.array([-0.12, 0.0, 0.0]))
T = np.eye(4)
T[:3, 3] = [0.0, 3.0, 8.0]
render_pair(world, T, calib, WaterConfig(), 0.2, 0.008, np.random.default_rng(0))
print(c1 - c0, time.process_time() - c1)
"""


def first_run_case() -> dict:
    """CPU time of building the world and of the first pair in a process with an empty numba
    cache (compiling every kernel), as on a fresh machine."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        out = subprocess.run([sys.executable, "-c", FIRST_RUN], env=env, check=True, capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parents[1]).stdout.split()
    return {"first_run_world_cpu_s": float(out[-2]), "first_run_pair_cpu_s": float(out[-1])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", type=Path, default=RESULTS)
    ap.add_argument("--no-first-run", action="store_true", help="skip the fresh-cache first run")
    args = ap.parse_args()
    result = {"benchmark": "sim_render", "machine": platform.machine(), "cpus": os.cpu_count(),
              "load_average_1min": os.getloadavg()[0], "repeats": args.repeats,
              **stereo_case(args.repeats), **sonar_case(args.repeats),
              **({} if args.no_first_run else first_run_case())}
    write_json(result, args.json)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
