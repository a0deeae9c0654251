"""Stereo visual odometry on real KITTI snippets against a plain frame-to-frame SIFT + PnP baseline.

For each sequence folder (default: ../shared/data/vo/kitti_seq_*) and each variant -- all frames, every 2nd,
3rd and 5th frame (faster motion, larger rotations between frames; every 5th, 6 m between frames, is a stress
test) and the sequence reversed -- both methods run in the same process, one after the other (on all frames
also the fast setting, SIFT on the half-size image, the earlier default, SIFT on the full-size image, and the
Harris + Lucas-Kanade option), and are scored with visnav.trajectory_metrics
(end-point error % of distance, rotation drift deg/m, ATE). Speed: frame pairs per second, measured here
(the machine may be shared: compare the ratio) and
CPU seconds per pair (all threads; less sensitive to other load than wall time). For ours on all frames also:
the reference checked against a five-point estimate (`reference_check`) and the velocity errors in units of
the reported sigma (`velocity_errors_from_frame_12`). Every variant also runs ours with the sliding-window
bundle adjustment (`ours_window`, `--window`; `ours` is the default, frame to frame).
Turns (`simulated_turns` in the JSON): a simulated dive with a forward-looking camera tilted 35 deg down and a 180 deg
turn in 10 s (up to 31 deg/s, 3.1 deg a frame at 10 Hz), 200 pairs with truth, forward, reversed and every 2nd frame.
Writes benchmarks/results/vo_kitti.json.
usage: python benchmarks/vo_kitti.py [SEQ_DIR ...] [--variants all,step2,step3,step5,reversed] [--json PATH]
                                     [--turns-dive DIR | --no-turns]
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import tomllib
from dataclasses import replace

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from stereo_rig.core.jsonio import write_json  # noqa: E402
from stereo_rig.core.trajectory import read_kitti_poses                        # noqa: E402
from visnav.odometry.features import match_descriptors              # noqa: E402
from visnav.odometry.features import FeatureConfig                   # noqa: E402
from visnav.odometry.pipeline import run_odometry                    # noqa: E402
from visnav.odometry.sequences import read_dive_stereo, read_kitti   # noqa: E402
from visnav.odometry.stereo import (FULL_SIZE_SIFT, StereoOdometry, StereoOdometryConfig, fast_config,  # noqa: E402
                                    odometry_config)
from visnav.odometry.window import WindowConfig                      # noqa: E402
from visnav.trajectory_metrics import compare                        # noqa: E402
from benchmarks.vo_sim import simulate, true_camera_poses            # noqa: E402

VARIANTS = {"all": (1, False), "step2": (2, False), "step3": (3, False), "step5": (5, False), "reversed": (1, True)}
TURN_VARIANTS = ("all", "step2", "reversed")
WINDOW = WindowConfig(enabled=True)


class SiftPnpBaseline:
    """Plain frame-to-frame stereo VO: SIFT in both images, left-right descriptor matches on the same row,
    triangulation, SIFT matches to the next left image, cv2.solvePnPRansac; no refinement. `equalize`: CLAHE
    on both images first, as ours does under water."""

    def __init__(self, camera, equalize: bool = False):
        self.cam, self.equalize = camera, equalize
        self.K = np.array([[camera.fx, 0, camera.cx], [0, camera.fy, camera.cy], [0, 0, 1]])
        self.sift = cv2.SIFT_create(nfeatures=2000)

    def frame(self, left, right):
        if self.equalize:
            clahe = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8))
            left, right = clahe.apply(left), clahe.apply(right)
        kl, dl = self.sift.detectAndCompute(left, None)
        kr, dr = self.sift.detectAndCompute(right, None)
        pl, pr = cv2.KeyPoint_convert(kl), cv2.KeyPoint_convert(kr)
        i, j = match_descriptors(dl, dr, 0.8)
        d = pl[i, 0] - pr[j, 0]
        ok = (np.abs(pl[i, 1] - pr[j, 1]) < 2) & (d > 1)
        i, d = i[ok], d[ok]
        return pl[i], dl[i], self.cam.triangulate(pl[i].astype(np.float64), d)

    def motion(self, prev, curr, right=None):
        from visnav.odometry.stereo import Motion, invalid_motion
        ia, ib = match_descriptors(prev[1], curr[1], 0.8)
        if len(ia) < 6:
            return invalid_motion(len(ia), 0, "too few matches")
        ok, rv, tv, inl = cv2.solvePnPRansac(prev[2][ia], curr[0][ib].astype(np.float64), self.K, None,
                                             reprojectionError=2.0, iterationsCount=200)
        if not ok or inl is None:
            return invalid_motion(len(ia), 0, "PnP failed")
        T_c_p = np.eye(4)
        T_c_p[:3, :3], T_c_p[:3, 3] = cv2.Rodrigues(rv)[0], tv.ravel()
        return Motion(np.linalg.inv(T_c_p), np.eye(6) * 1e-6, len(inl), len(ia), 0.0, True, 1.0)


def five_point_rotation(a: np.ndarray, b: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Rotation of camera b in camera a's frame from the left images alone: SIFT matches, OpenCV's five-point
    essential matrix in RANSAC and recoverPose (independent of the stereo pipeline and of the reference)."""
    sift = cv2.SIFT_create(4000)
    (ka, da), (kb, db) = sift.detectAndCompute(a, None), sift.detectAndCompute(b, None)
    i, j = match_descriptors(da, db, 0.8)
    pa, pb = cv2.KeyPoint_convert(ka)[i].astype(np.float64), cv2.KeyPoint_convert(kb)[j].astype(np.float64)
    E, mask = cv2.findEssentialMat(pa, pb, K, cv2.RANSAC, 0.999, 0.5)
    _, R, _, _ = cv2.recoverPose(E, pa, pb, K, mask=mask)
    return R.T


def reference_check(seq, gt: np.ndarray, ours: np.ndarray, window: int = 6) -> list[dict]:
    """Per window of frames: angle (deg) between the relative rotations of the reference, ours and the
    five-point estimate. Where the reference disagrees with two independent image-based estimates that agree
    with each other, the reference is what is wrong."""
    K = np.array([[seq.camera.fx, 0, seq.camera.cx], [0, seq.camera.fy, seq.camera.cy], [0, 0, 1]])
    angle = lambda A, B: float(np.degrees(np.linalg.norm(cv2.Rodrigues(A.T @ B)[0])))
    out = []
    for a in range(0, len(gt) - window, window):
        b = a + window
        R5 = five_point_rotation(seq.load(a)[0], seq.load(b)[0], K)
        R_ref, R_ours = gt[a][:3, :3].T @ gt[b][:3, :3], ours[a][:3, :3].T @ ours[b][:3, :3]
        out.append({"frames": [a, b], "reference_vs_five_point_deg": round(angle(R_ref, R5), 3),
                    "ours_vs_five_point_deg": round(angle(R_ours, R5), 3),
                    "ours_vs_reference_deg": round(angle(R_ours, R_ref), 3)})
    return out


def run(method, seq, idx):
    """(poses, seconds, CPU seconds, invalid motions, velocity rows) of `method` over frames `idx` of `seq`."""
    t = seq.t_s[idx] if np.all(np.diff(seq.t_s[idx]) > 0) else seq.t_s[idx[::-1]]
    start, cpu = time.perf_counter(), time.process_time()

    def prepare(k):
        left, right = seq.load(idx[k])
        return method.frame(left, right), right
    result = run_odometry(len(idx), t, prepare, lambda p, c: method.motion(p[0], c[0], c[1]))
    return (result.poses, time.perf_counter() - start, time.process_time() - cpu,
            sum(not r.valid for r in result.rows), result.rows)


def velocity_errors(rows, gt: np.ndarray, t_s: np.ndarray, first: int = 12) -> dict:
    """Velocity errors against the reference (4x4 poses) over the pairs from `first` on (where the reference is
    measured), in units of the reported standard deviation, RMS per axis (1: the covariance is honest), as
    they are and with their mean removed; and that mean: the translation per pair's length ratio and its
    direction's yaw and pitch (deg) against the reference's."""
    err, sigma, true = [], [], []
    for k, r in enumerate(rows[first:], first):
        if r.valid:
            dt = t_s[k + 1] - t_s[k]
            true.append((np.linalg.inv(gt[k]) @ gt[k + 1])[:3, 3])
            err.append(r.velocity[:3] * dt - true[-1])
            sigma.append(np.sqrt(r.variance[:3]) * dt)
    err, sigma, true = np.array(err), np.array(sigma), np.array(true)
    rms = lambda z: {axis: round(float(v), 2) for axis, v in zip(("vx", "vy", "vz"), np.sqrt(np.mean(z ** 2, axis=0)))}
    est = true + err
    angle = lambda a, b: round(float(np.degrees(np.mean(np.arctan2(a, est[:, 2]) - np.arctan2(b, true[:, 2])))), 3)
    return {"over_sigma_rms": rms(err / sigma), "over_sigma_rms_mean_removed": rms((err - err.mean(0)) / sigma),
            "length_ratio": round(float(np.mean(np.linalg.norm(est, axis=1) / np.linalg.norm(true, axis=1))), 4),
            "direction_yaw_deg": angle(est[:, 0], true[:, 0]), "direction_pitch_deg": angle(est[:, 1], true[:, 1])}


def frame_indices(n: int, variant: str) -> np.ndarray:
    step, reverse = VARIANTS[variant]
    idx = np.arange(0, n, step)
    return idx[::-1] if reverse else idx


def score(method, seq, gt: np.ndarray, idx: np.ndarray) -> tuple[dict, np.ndarray, list]:
    """(metrics, poses, velocity rows) of `method` over frames `idx` of `seq` against the reference poses `gt`."""
    method.frame(*seq.load(idx[0]))                    # warm-up (numba compilation, OpenCV buffers)
    poses, seconds, cpu_s, invalid, rows = run(method, seq, idx)
    e = compare(poses, gt[idx])
    return ({"end_error_percent": round(e.end_error_percent, 3),
             "rotation_drift_deg_per_m": round(e.rotation_drift_deg_per_m, 5),
             "ate_rmse_m": round(e.ate_rmse_m, 3), "rpe_rot_rmse_deg": round(e.rpe_rot_rmse_deg, 4),
             "invalid_motions": invalid, "pairs_per_s": round((len(idx) - 1) / seconds, 2),
             "cpu_s_per_pair": round(cpu_s / (len(idx) - 1), 4)}, poses, rows)


def speed_ratios(entry: dict) -> None:
    """Each of our methods' wall-clock and CPU speed as a ratio to the baseline's in the same run."""
    base = entry["baseline_sift_pnp"]
    for label, value in entry.items():
        if label.startswith("ours"):
            value["speed_ratio_to_baseline"] = round(value["pairs_per_s"] / base["pairs_per_s"], 2)
            value["cpu_ratio_to_baseline"] = round(base["cpu_s_per_pair"] / value["cpu_s_per_pair"], 2)


def evaluate(folder: Path, variants) -> list[dict]:
    seq = read_kitti(folder)
    gt = read_kitti_poses(folder / "poses.txt")
    out = []
    for name in variants:
        idx = frame_indices(len(seq), name)
        entry = {"sequence": folder.name, "variant": name, "frames": len(idx)}
        methods = {"ours": lambda: StereoOdometry(seq.camera),
                   "ours_window": lambda: StereoOdometry(seq.camera, StereoOdometryConfig(window=WINDOW)),
                   "baseline_sift_pnp": lambda: SiftPnpBaseline(seq.camera)}
        if name == "all":
            methods.update({"ours_fast": lambda: StereoOdometry(seq.camera, fast_config()),
                            "ours_full_size_sift": lambda: StereoOdometry(seq.camera, StereoOdometryConfig(
                                features=FeatureConfig(**FULL_SIZE_SIFT))),
                            "ours_harris": lambda: StereoOdometry(seq.camera, StereoOdometryConfig(
                                features=FeatureConfig(detector="harris")))})
        for label, make in methods.items():
            entry[label], poses, rows = score(make(), seq, gt, idx)
            if len(idx) > 13 and name == "all":
                late = compare(poses[12:], gt[idx][12:])   # see docs/odometry.md: reference frames 0-11
                entry[label]["from_frame_12"] = {"end_error_percent": round(late.end_error_percent, 3),
                                                 "rotation_drift_deg_per_m": round(late.rotation_drift_deg_per_m, 5)}
            if label == "ours" and name == "all":
                entry["reference_check"] = reference_check(seq, gt, poses)
                entry[label]["velocity_errors_from_frame_12"] = velocity_errors(rows, gt, seq.t_s)
        speed_ratios(entry)
        print(json.dumps(entry), flush=True)
        out.append(entry)
    return out


def turns_scenario() -> dict:
    """configs/scenarios/demo.toml changed: no sonar, clear water, a forward-looking camera tilted 35 deg down
    (rpy 55, 0, 90), two sharp 90 deg corners 2 m apart (a 180 deg turn over 20-30 s since the start), stereo pairs
    at 10 Hz over 14-34 s (straight, the turn, straight)."""
    doc = tomllib.loads((ROOT / "configs" / "scenarios" / "demo.toml").read_text())
    doc.pop("sonar", None)
    doc["trajectory"].update(start_ne_m=[-5.0, -2.0], survey_start_ne_m=[-5.0, -2.0], line_length_m=5.0,
                             line_spacing_m=2.0, n_lines=2, return_home=False, corner_smoothing_s=0.5,
                             yaw_smoothing_s=1.0, surface_s=1.0)
    doc["turbidity"].update(segments=[], base=0.05)
    doc["stereo"].update(rotation_rpy_deg=[55.0, 0.0, 90.0], rate_hz=10.0, capture_window_s=[14.0, 34.0])
    return doc


def evaluate_turns(dive: Path) -> list[dict]:
    """Ours (frame to frame and with the window) and the baseline on the simulated turn, against the truth."""
    seq = read_dive_stereo(simulate(dive, turns_scenario()))
    gt = true_camera_poses(dive, seq.t_s)
    base = odometry_config("dive")
    out = []
    for name in TURN_VARIANTS:
        idx = frame_indices(len(seq), name)
        turn = np.degrees(np.linalg.norm(cv2.Rodrigues((np.linalg.inv(gt[idx[0]]) @ gt[idx[-1]])[:3, :3])[0]))
        entry = {"sequence": "simulated_turns", "variant": name, "frames": len(idx), "turn_deg": round(float(turn), 1),
                 "path_m": round(float(np.linalg.norm(np.diff(gt[idx, :3, 3], axis=0), axis=1).sum()), 2)}
        methods = {"ours": lambda: StereoOdometry(seq.camera, base),
                   "ours_window": lambda: StereoOdometry(seq.camera, replace(base, window=WINDOW)),
                   "baseline_sift_pnp": lambda: SiftPnpBaseline(seq.camera, equalize=True)}
        for label, make in methods.items():
            entry[label] = score(make(), seq, gt, idx)[0]
        speed_ratios(entry)
        print(json.dumps(entry), flush=True)
        out.append(entry)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sequences", nargs="*", type=Path)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" / "vo_kitti.json")
    parser.add_argument("--turns-dive", type=Path, default=ROOT / "out" / "vo_turns_dive",
                        help="the simulated turn's dive folder (simulated when absent; out/ is not committed)")
    parser.add_argument("--no-turns", action="store_true", help="leave out the simulated turn")
    args = parser.parse_args()
    seqs = args.sequences or sorted((ROOT.parent / "shared" / "data" / "vo").glob("kitti_seq_*"))
    variants = [v for v in args.variants.split(",") if v]
    results = [r for s in seqs for r in evaluate(s, variants)]
    turns = [] if args.no_turns else evaluate_turns(args.turns_dive)
    write_json({"machine": f"{platform.processor() or platform.machine()}, "
                           f"{__import__('os').cpu_count()} cores",
                "results": results, "simulated_turns": turns}, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
