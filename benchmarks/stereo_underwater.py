"""Dense stereo under water: our propagation against OpenCV SGBM, on real checkerboard pairs and on simulated
pairs with true depth, in one run.

Real: ../shared/data/underwater/stereopi_berm1 (320x240 StereoPi pairs, a checkerboard over sand). Its
reference calibration is wrong in translation, so the rig is calibrated here from its own pairs
(`stereo_rig.calibrate.calibrate_stereo`, board 9x6, square 1: what `visnav calibrate --board 9x6 --square 1`
writes). On the first `--pairs` even-numbered pairs (left_02, left_04 ...) with a board in both images, each method runs through
`recon.stereo_pair.run_stereo` (same rectification and cloud for all) and the cloud is measured against the
board: the corners found in both images, triangulated, give the plane and the square; coverage is the share
of the board's pixels (convex hull of its corners in the first image) hit by a projected point, off-plane the
median distance of those points to the plane, in squares. "roles exchanged": the same pairs given right image
first with the calibration exchanged (the cloud then lies in the right camera's frame and is measured there).
Medians over the pairs.

Simulated: the simulator's default seabed (rocks, ripples, a wreck; `visnav.sim`), a rectified downward rig
(480x360, f 360 px, 12 cm baseline, no distortion) 2 m over the seabed at three places, each at turbidity 0.1,
0.2, 0.3 and 0.4 (attenuation, backscatter and range blur grow with it, the grey-level spread falls from about
13 to 4; shot and read noise throughout). Against the true depth: density (share of pixels with a true depth
that get an estimate), bad-1 (share more than 1 px off), the median disparity error (px) and the median
relative depth error |Z - Z_true| / Z_true; medians over the places (errors over the pairs with estimates).

Methods: propagation (configs/stereo.toml, or --config), the same without the interpolation of weakly
localised pixels (min_peak_ratio 0: the method before it), and SGBM with the [sgbm] settings (block 5, 3-way,
P1/P2 200/800), all with the same disparity range (`visnav stereo`'s default).
Writes benchmarks/results/stereo_underwater.json.
With --candidates, each suspect of the noise (window size, ZNCC and texture thresholds, flat continuation,
left-right tolerance, hole filling, step re-decision: CANDIDATES) is measured on berm1 as a change of the
method before the interpolation.
usage: python benchmarks/stereo_underwater.py [--pairs N] [--config TOML] [--json PATH] [--no-sim] [--candidates]
"""
from __future__ import annotations

import argparse
import dataclasses
import glob
import logging
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from recon.dense import StereoConfig, compute_disparity, default_max_disparity, load_stereo_config  # noqa: E402
from recon.evaluate import machine_info                                         # noqa: E402
from recon.images import read_pair                                              # noqa: E402
from recon.stereo_pair import run_stereo                                        # noqa: E402
from stereo_rig.calibrate import Board, calibrate_stereo, detect_views          # noqa: E402
from stereo_rig.calibration import StereoCalibration                            # noqa: E402
from stereo_rig.core.jsonio import write_json                                   # noqa: E402

BERM1 = ROOT.parent / "shared" / "data" / "underwater" / "stereopi_berm1"
RESULTS = ROOT / "benchmarks" / "results" / "stereo_underwater.json"
BOARD = Board(9, 6, 1.0)
SIM_PLACES_NE_M = ((-3.0, 1.0), (4.0, -5.0), (-8.0, 6.0))
SIM_TURBIDITIES = (0.1, 0.2, 0.3, 0.4)


# The suspects of the noise, each a change of the method before the interpolation (min_peak_ratio 0).
CANDIDATES = {
    "before (min_peak_ratio 0)": {},
    "window 7x7": {"window_radius": 3},
    "window 9x9": {"window_radius": 4},
    "min_ncc 0.8": {"min_ncc": 0.8},
    "min_ncc 0.9": {"min_ncc": 0.9},
    "min_texture_std 3": {"min_texture_std": 3.0},
    "min_texture_std 6": {"min_texture_std": 6.0},
    "no flat continuation": {"flat_max_rms": 0.0},
    "left-right tolerance 1 px": {"left_right_tolerance_px": 1.0},
    "left-right tolerance 0.5 px": {"left_right_tolerance_px": 0.5},
    "no hole or occlusion filling": {"fill_max_area_px": 0, "fill_occlusions": False},
    "no step re-decision": {"step_band_px": 0},
}


def with_propagation(config: StereoConfig, **changes) -> StereoConfig:
    return dataclasses.replace(config, propagation=dataclasses.replace(config.propagation, **changes))


def methods(config: StereoConfig) -> dict[str, tuple[str, StereoConfig]]:
    """Row name -> (method, settings)."""
    return {"propagation": ("propagation", config),
            "propagation, no interpolation": ("propagation", with_propagation(config, min_peak_ratio=0.0)),
            "sgbm": ("sgbm", config)}


def candidates(config: StereoConfig) -> dict[str, tuple[str, StereoConfig]]:
    """Row name -> (method, settings) of each suspect of the noise, and the interpolation."""
    rows = {name: ("propagation", with_propagation(config, min_peak_ratio=0.0, **changes))
            for name, changes in CANDIDATES.items()}
    return {**rows, "interpolation of weak pixels (now)": ("propagation", config), "sgbm": ("sgbm", config)}


def board_measure(points: np.ndarray, first: str, second: str, calib: StereoCalibration) -> dict | None:
    """Coverage and median off-plane distance (squares) of a cloud (N x 3, first camera's frame) on the board
    seen in the images `first` and `second`; None where the board is not found in both."""
    view = detect_views([(first, second)], BOARD)[0][0]
    if view.status != "used" or len(view.object_points) != len(BOARD.object_points):
        return None
    u1 = cv2.undistortPoints(view.corners_left, calib.K1, calib.D1).reshape(-1, 2).T
    u2 = cv2.undistortPoints(view.corners_right, calib.K2, calib.D2).reshape(-1, 2).T
    X = cv2.triangulatePoints(np.eye(3, 4), np.hstack([calib.R, calib.T.reshape(3, 1)]), u1, u2)
    X = (X[:3] / X[3]).T
    centre = X.mean(0)
    normal = np.linalg.svd(X - centre)[2][2]
    grid = X.reshape(BOARD.rows, BOARD.cols, 3)
    square = float(np.median(np.linalg.norm(np.diff(grid, axis=1), axis=2)))
    h, w = cv2.imread(first, cv2.IMREAD_GRAYSCALE).shape
    mask = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(mask, cv2.convexHull(view.corners_left.reshape(-1, 2)).astype(np.int32), 1)
    uv = cv2.projectPoints(points.astype(np.float64), np.zeros(3), np.zeros(3), calib.K1, calib.D1)[0].reshape(-1, 2)
    px = np.round(uv).astype(int)
    inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    px, points = px[inside], points[inside]
    on = mask[px[:, 1], px[:, 0]] == 1
    if not on.any():
        return {"coverage": 0.0, "off_plane_sq": float("nan")}
    covered = len(np.unique(px[on, 1] * w + px[on, 0])) / int(mask.sum())
    return {"coverage": covered, "off_plane_sq": float(np.median(np.abs((points[on] - centre) @ normal)) / square)}


def board_pairs(folder: Path, n: int) -> list[tuple[str, str]]:
    """The first n even-numbered pairs (left_02, left_04 ...) with the board in both images."""
    files = [(f, f.replace("left_", "right_")) for f in sorted(glob.glob(str(folder / "pairs" / "left_*.png")))
             if int(Path(f).stem.split("_")[-1]) % 2 == 0]
    views = detect_views(files, BOARD)[0]
    return [(v.left, v.right) for v in views if v.status == "used"][:n]


def berm1_case(folder: Path, n_pairs: int, rows: dict, roles=("given", "roles exchanged"), show=print) -> dict:
    """Board coverage and off-plane per method and camera roles, on the self-made calibration."""
    files = [(f, f.replace("left_", "right_")) for f in sorted(glob.glob(str(folder / "pairs" / "left_*.png")))]
    calib, report = calibrate_stereo(files, BOARD)
    pairs = board_pairs(folder, n_pairs)
    max_d = default_max_disparity(calib.image_size[0])
    doc = {"set": folder.name, "pairs": [Path(p[0]).name for p in pairs], "max_disparity_px": max_d,
           "calibration": {"model": report.model, "epipolar_rms_px": report.epipolar_rms_px,
                           "square_size": report.square_size, "baseline": report.baseline}, "roles": {}}
    for role in roles:
        rig = calib if role == "given" else calib.exchanged()
        table = {}
        for name, (method, config) in rows.items():
            per_pair = []
            for left, right in pairs:
                first, second = (left, right) if role == "given" else (right, left)
                with tempfile.TemporaryDirectory() as out:
                    result = run_stereo(read_pair(first, second), rig, method, max_d, config, Path(out))
                m = board_measure(result.cloud.points, first, second, rig)
                if m is not None:
                    per_pair.append({"pair": Path(left).name, **m, "seconds": result.seconds})
            cov = float(np.median([p["coverage"] for p in per_pair]))
            off = float(np.nanmedian([p["off_plane_sq"] for p in per_pair]))
            table[name] = {"coverage": cov, "off_plane_sq": off, "per_pair": per_pair}
            show(f"berm1 {role:16s} {name:36s} coverage {cov:.3f}  off-plane {off:.4f} squares")
        doc["roles"][role] = table
    return doc


def sim_pairs():
    """(place, turbidity, left grey, right grey, true disparity px (NaN: no hit)) of the simulated rig."""
    from visnav.sim.camera_render import WaterConfig, render_pair
    from visnav.sim.world import WorldConfig, make_world

    world = make_world(WorldConfig())
    f_px, baseline_m, size = 360.0, 0.12, (480, 360)
    K = np.array([[f_px, 0, size[0] / 2], [0, f_px, size[1] / 2], [0, 0, 1]])
    rig = StereoCalibration(size, K, np.zeros(5), K.copy(), np.zeros(5), np.eye(3), np.array([-baseline_m, 0, 0]))
    for k, (n, e) in enumerate(SIM_PLACES_NE_M):
        T = np.eye(4)
        T[:3, :3] = np.column_stack([[0, 1, 0], [-1, 0, 0], [0, 0, 1]])      # looking down, image top north
        T[:3, 3] = [n, e, world.seabed_depth_m(n, e) - 2.0]
        for j, turbidity in enumerate(SIM_TURBIDITIES):
            left, right, depth = render_pair(world, T, rig, WaterConfig(), turbidity, 0.004,
                                             np.random.default_rng(10 * k + j))
            grey = [cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) for img in (left, right)]
            with np.errstate(divide="ignore"):
                truth = np.where(np.isfinite(depth), f_px * baseline_m / depth, np.nan).astype(np.float32)
            yield k, turbidity, grey[0], grey[1], truth, f_px * baseline_m


def depth_scores(disparity: np.ndarray, truth: np.ndarray, fb: float) -> dict:
    """Density, bad-1, median |disparity error| (px) and median relative depth error against the truth (NaN
    but the density without an estimate)."""
    known = np.isfinite(truth)
    est = known & np.isfinite(disparity)
    if not est.any():
        return {"density": 0.0, "bad1": float("nan"), "median_error_px": float("nan"),
                "median_depth_error_rel": float("nan")}
    err = np.abs(disparity[est] - truth[est])
    rel = np.abs(fb / disparity[est] - fb / truth[est]) / (fb / truth[est])
    return {"density": float(est.sum() / known.sum()), "bad1": float((err > 1).mean()),
            "median_error_px": float(np.median(err)), "median_depth_error_rel": float(np.median(rel))}


def sim_case(rows: dict, show=print) -> dict:
    """Depth error against the truth per method, per simulated pair and per turbidity."""
    per_pair = []
    for place, turbidity, left, right, truth, fb in sim_pairs():
        max_d = default_max_disparity(left.shape[1])
        for name, (method, config) in rows.items():
            start = time.perf_counter()
            disparity = compute_disparity(left, right, method, max_d, config)
            per_pair.append({"place": place, "turbidity": turbidity, "method": name,
                             **depth_scores(disparity, truth, fb), "seconds": time.perf_counter() - start})
    keys = ("density", "bad1", "median_error_px", "median_depth_error_rel")
    summary = {}
    for name in rows:
        summary[name] = {}
        for turbidity in SIM_TURBIDITIES + ("all",):
            sel = [p for p in per_pair if p["method"] == name and turbidity in ("all", p["turbidity"])]
            summary[name][str(turbidity)] = {k: float(np.nanmedian([p[k] for p in sel])) for k in keys}
            s = summary[name][str(turbidity)]
            show(f"sim turbidity {str(turbidity):4s} {name:30s} density {s['density']:.3f}  bad-1 {s['bad1']:.3f}  "
                 f"median error {s['median_error_px']:.3f} px  depth {100 * s['median_depth_error_rel']:.2f} %")
    return {"places_ne_m": SIM_PLACES_NE_M, "turbidities": SIM_TURBIDITIES, "summary": summary, "per_pair": per_pair}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=6, help="berm1 pairs to measure (default: %(default)s)")
    parser.add_argument("--config", help="stereo settings TOML (default: configs/stereo.toml)")
    parser.add_argument("--json", default=str(RESULTS))
    parser.add_argument("--no-sim", action="store_true", help="leave out the simulated pairs")
    parser.add_argument("--candidates", action="store_true",
                        help="also measure each suspect of the noise on berm1 (given roles)")
    args = parser.parse_args(argv)
    logging.getLogger("recon.stereo_pair").setLevel(logging.ERROR)    # the role-exchange notice on every pair
    config = load_stereo_config(args.config)
    doc = {"machine": machine_info()}
    if BERM1.is_dir():
        doc["berm1"] = berm1_case(BERM1, args.pairs, methods(config))
        if args.candidates:
            doc["berm1_candidates"] = berm1_case(BERM1, args.pairs, candidates(config), roles=("given",))
    else:
        print(f"skipped berm1: no {BERM1}")
    if not args.no_sim:
        doc["sim"] = sim_case(methods(config))
    write_json(doc, args.json)
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
