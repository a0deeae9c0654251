"""COLMAP pose refinement (`visnav map --refine colmap`) on simulated dives, against the simulator's truth.

For each scenario (configs/scenarios/demo.toml: 17 pairs at 480x360 along one line, 7 blinded by a silt cloud;
survey.toml: 123 pairs at 640x480 over three overlapping lawn-mower lines, a silt cloud on the middle one) the
true poses of the rectified left camera (truth/trajectory.tum, the stereo mount and R1) become a drifting
prior: positions scaled by 2 % about the first pose and turned about it, with the attitudes, by a heading error
(about world down) growing linearly in time to 1.5 deg, plus 5 mm and 0.1 deg of white noise a pose. The
prior is refined with COLMAP (default ColmapSettings) and both are scored on the registered pairs: position
(m) and rotation (deg) errors with no alignment, after one rigid alignment of all registered poses (rotation:
the chordal mean of R_true R_est^T; translation: the centroids), the errors of the motions between
consecutive registered pairs, and the path length's error (%). Also: registration, reprojection, time per
pair and per step (CPU; the machine's cores are recorded).
Writes benchmarks/results/map_colmap.json.  usage: python benchmarks/map_colmap.py [--scenarios demo survey]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from stereo_rig.calibration import load_calibration                   # noqa: E402
from stereo_rig.dive.info import Dive                                          # noqa: E402
from stereo_rig.dive.pairs import image_name, read_frames                  # noqa: E402
from stereo_rig.core.jsonio import write_json  # noqa: E402
from stereo_rig.core.trajectory import read_tum                                 # noqa: E402
from visnav.mapping.colmap_refine import ColmapSettings, refine_with_colmap  # noqa: E402
from visnav.mapping.poses import T_body_rectified                     # noqa: E402

SCALE, DRIFT_DEG, NOISE_M, NOISE_DEG, SEED = 1.02, 1.5, 0.005, 0.1, 4


def simulate(name: str, folder: Path) -> Path:
    """The dive of configs/scenarios/<name>.toml in `folder`, simulated unless already there."""
    scenario = ROOT / "configs" / "scenarios" / f"{name}.toml"
    used = folder.parent / f"{folder.name}_scenario.toml"
    if (folder / "truth" / "trajectory.tum").is_file() and used.is_file() and used.read_text() == scenario.read_text():
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    subprocess.run([str(ROOT / ".venv" / "bin" / "visnav"), "sim", str(scenario), "--out", str(folder), "--overwrite",
                    "--quiet"], check=True)
    used.write_text(scenario.read_text())
    return folder


def drifting_prior(truth: np.ndarray, t_s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Truth poses (N,4,4) scaled by SCALE about the first and turned about it by a heading error growing to
    DRIFT_DEG over the dive's span, plus white noise."""
    p0 = truth[0, :3, 3]
    out = truth.copy()
    for k, T in enumerate(truth):
        R = Rotation.from_euler("z", DRIFT_DEG * (t_s[k] - t_s[0]) / (t_s[-1] - t_s[0]), degrees=True).as_matrix()
        noise = Rotation.from_rotvec(np.radians(NOISE_DEG) * rng.normal(size=3)).as_matrix()
        out[k, :3, :3] = R @ T[:3, :3] @ noise
        out[k, :3, 3] = p0 + SCALE * R @ (T[:3, 3] - p0) + NOISE_M * rng.normal(size=3)
    return out


def rigid_alignment(est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """4x4 rigid motion taking poses `est` (N,4,4) onto `ref`: rotation the chordal mean of R_ref R_est^T,
    translation matching the centroids."""
    U, _, Vt = np.linalg.svd(np.einsum("nij,nkj->ik", ref[:, :3, :3], est[:, :3, :3]))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    A = np.eye(4)
    A[:3, :3], A[:3, 3] = R, ref[:, :3, 3].mean(0) - R @ est[:, :3, 3].mean(0)
    return A


def pose_errors(est: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and rotation (deg) errors of poses (N,4,4)."""
    dR = np.einsum("nji,njk->nik", ref[:, :3, :3], est[:, :3, :3])
    return (np.linalg.norm(est[:, :3, 3] - ref[:, :3, 3], axis=1),
            np.degrees(np.linalg.norm(Rotation.from_matrix(dR).as_rotvec(), axis=1)))


def scores(est: np.ndarray, ref: np.ndarray, consecutive: np.ndarray) -> dict:
    """Errors with no alignment, after one rigid alignment, of the motions between the consecutive pairs
    (k, k + 1) flagged in `consecutive` (N-1,), and of the path length through them."""
    stats = lambda pos, rot: {"position_mean_m": round(float(pos.mean()), 4),
                              "position_max_m": round(float(pos.max()), 4),
                              "rotation_mean_deg": round(float(rot.mean()), 3),
                              "rotation_max_deg": round(float(rot.max()), 3)}
    motion = lambda P: np.einsum("nij,njk->nik", np.linalg.inv(P[:-1]), P[1:])[consecutive]
    step = lambda P: np.linalg.norm(motion(P)[:, :3, 3], axis=1).sum()
    return {"none": stats(*pose_errors(est, ref)), "rigid": stats(*pose_errors(rigid_alignment(est, ref) @ est, ref)),
            "consecutive": stats(*pose_errors(motion(est), motion(ref))),
            "path_length_error_percent": round(float(100 * (step(est) / step(ref) - 1)), 3)}


def evaluate(name: str, dive: Path, work: Path) -> dict:
    calib = load_calibration(dive / "calibration.yaml").rectify()
    records = read_frames(dive / "stereo")
    t_s = np.array([r.t_left_s for r in records])
    T_bc = T_body_rectified(Dive(dive).info.sensors["stereo"].T_body_sensor, calib.R1)
    truth = read_tum(dive / "truth" / "trajectory.tum").at(t_s).poses() @ T_bc
    prior = drifting_prior(truth, t_s, np.random.default_rng(SEED))
    pairs = [(r.index, r.t_left_s, dive / "stereo" / "left" / image_name(r.index),
              dive / "stereo" / "right" / image_name(r.index)) for r in records]
    result = refine_with_colmap(pairs, calib, {r.index: T for r, T in zip(records, prior)}, work, ColmapSettings())
    refined = np.array([result.poses[r.index] for r in records])
    reg = np.array([result.pairs[r.index].registered for r in records])
    consecutive = np.diff(np.flatnonzero(reg)) == 1
    report = result.report()
    per_pair = report.pop("per_pair")
    for key, P in (("prior", prior), ("refined", refined)):
        err = pose_errors(rigid_alignment(P[reg], truth[reg]) @ P, truth)[0]
        for row, e in zip(per_pair, err):
            row[f"{key}_rigid_position_error_m"] = round(float(e), 4)
    return {"scenario": f"{name}.toml", "pairs": len(records), "registered": int(reg.sum()),
            "prior": scores(prior[reg], truth[reg], consecutive),
            "refined": scores(refined[reg], truth[reg], consecutive),
            "colmap": report, "per_pair": per_pair}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", choices=("demo", "survey"), default=["demo", "survey"])
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "map_colmap",
                        help="dives (simulated when absent) and COLMAP work folders; out/ is not committed")
    parser.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" / "map_colmap.json")
    args = parser.parse_args()
    results = []
    for name in args.scenarios:
        dive = simulate(name, args.out / f"{name}_dive")
        results.append(evaluate(name, dive, args.out / f"{name}_colmap"))
        r = results[-1]
        print(json.dumps({"scenario": r["scenario"], "registered": f"{r['registered']}/{r['pairs']}",
                          "prior": r["prior"], "refined": r["refined"],
                          "time_per_pair_s": r["colmap"]["time_per_pair_s"]}))
    write_json({"prior": f"scale {SCALE} about the first pose, heading drift to {DRIFT_DEG} deg, "
                         f"noise {NOISE_M} m and {NOISE_DEG} deg, seed {SEED}",
                "cpus": os.cpu_count(), "results": results}, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
