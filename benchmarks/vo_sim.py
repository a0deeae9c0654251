"""Visual odometry velocities on a simulated near-seabed dive against the simulator's truth.

The dive is `configs/scenarios/demo.toml` changed for this benchmark: no sonar (speed), the survey 1 m (and,
in a second dive, 2 m: the cloud then defeats the method) over the seabed, stereo pairs at 2 Hz along the first line, and a silt cloud ramping up over 4 s in the middle of
it. Both modes run on it: stereo (6-DoF) and planar (left camera + DVL altitude, the paper's method). For each
frame pair the camera's true mean velocity comes from truth/trajectory.tum and the camera mount.
Reported: velocity error statistics (m/s and % of speed) on clear and turbid pairs, the RMS of the errors
in units of the reported standard deviations (1 when the covariance is honest), the quality flag against
the error over the cloud's onset (the flag must fall before the error rises, and before an error beyond 3
reported sigma), planar vx, vy errors in % at 1 m.
Writes benchmarks/results/vo_sim.json.  usage: python benchmarks/vo_sim.py [--dive DIR] [--json PATH]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from stereo_rig.dive.info import Dive                                          # noqa: E402
from stereo_rig.core.jsonio import write_json  # noqa: E402
from stereo_rig.core.trajectory import read_tum                                 # noqa: E402
from visnav.odometry.pipeline import run_odometry                     # noqa: E402
from visnav.odometry.planar import open_planar                        # noqa: E402
from visnav.odometry.stereo import open_stereo                        # noqa: E402
from visnav.odometry.velocity import twist                            # noqa: E402

CLOUD = [36.0, 41.0, 0.92]        # s since the dive start, turbidity
RAMP_S = 4.0


ALTITUDES_M = (1.0, 2.0)


def scenario(altitude_m: float = 1.0) -> dict:
    doc = tomllib.loads((ROOT / "configs" / "scenarios" / "demo.toml").read_text())
    doc.pop("sonar", None)
    doc["trajectory"]["altitude_m"] = altitude_m
    doc["stereo"].update(rate_hz=2.0, capture_window_s=[24.0, 44.0])
    doc["turbidity"].update(segments=[CLOUD], ramp_s=RAMP_S)
    return doc


def _toml(doc: dict) -> str:
    """A TOML text of tables of scalars and lists (all this scenario needs)."""
    value = lambda v: json.dumps(v) if not isinstance(v, bool) else str(v).lower()
    lines = []
    for name, table in doc.items():
        lines.append(f"[{name}]")
        lines += [f"{k} = {value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def simulate(folder: Path, doc: dict) -> Path:
    """The dive of scenario `doc` in `folder`, simulated unless the folder holds that scenario's dive."""
    text = _toml(doc)
    used = folder.parent / f"{folder.name}_scenario.toml"
    if (folder / "truth" / "trajectory.tum").is_file() and used.is_file() and used.read_text() == text:
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    used.write_text(text)
    subprocess.run([sys.executable, "-m", "visnav.cli", "sim", str(used), "--out", str(folder), "--overwrite",
                    "--quiet"], check=True, cwd=ROOT)
    return folder


def true_camera_poses(dive: Path, t_s: np.ndarray) -> np.ndarray:
    """(N, 4, 4) true left-camera-to-world poses at times t_s (Unix s), from truth/trajectory.tum and the mount."""
    d = Dive(dive)
    return read_tum(d.path("truth/trajectory.tum")).at(t_s).poses() @ d.info.sensors["stereo"].T_body_sensor


def true_twists(dive: Path, t_s: np.ndarray) -> np.ndarray:
    """(N-1, 6) true camera twists (camera frame of the earlier frame) between consecutive frame times."""
    T_w_c = true_camera_poses(dive, t_s)
    return np.array([twist(np.linalg.inv(a) @ b, tb - ta) for a, b, ta, tb in zip(T_w_c, T_w_c[1:], t_s, t_s[1:])])


def evaluate(dive: Path, mode: str, altitude_m: float) -> dict:
    n, t_s, prepare, measure = (open_planar(dive) if mode == "planar" else open_stereo(dive, "dive"))
    rows = run_odometry(n, t_s, prepare, measure).rows
    truth = true_twists(dive, t_s)
    start = Dive(dive).info.start_time_s
    turb = np.array([_turbidity(r.t_s - start) for r in rows])
    valid = np.array([r.valid for r in rows])
    v_est = np.array([r.velocity[:3] for r in rows])
    speed = np.linalg.norm(truth[:, :3], axis=1)
    axes = [0, 1] if mode == "planar" else [0, 1, 2]
    err = np.linalg.norm(v_est[:, axes] - truth[:, axes], axis=1)
    quality = np.array([r.quality for r in rows])
    clear = turb < 0.3
    out = {"mode": mode, "altitude_m": altitude_m, "pairs": len(rows), "valid": int(valid.sum()),
           "clear": _stats(err[clear & valid], speed[clear & valid]),
           "turbid": _stats(err[~clear & valid], speed[~clear & valid]),
           "invalid_turbid_pairs": int((~valid & ~clear).sum()), "invalid_clear_pairs": int((~valid & clear).sum())}
    z = (np.array([r.velocity for r in rows]) - truth) / np.sqrt(np.array([r.variance for r in rows]))
    sel = valid & np.all(np.isfinite(z[:, axes]), axis=1)
    out["normalised_error_rms"] = {k: round(float(np.sqrt(np.mean(z[sel, i] ** 2))), 2)
                                   for i, k in enumerate(("vx", "vy", "vz", "wx", "wy", "wz"))
                                   if np.all(np.isfinite(z[sel, i]))}
    if mode == "planar":
        comp = lambda k: float(np.median(np.abs(v_est[clear & valid, k] - truth[clear & valid, k]))
                               / np.median(speed[clear & valid]) * 100)
        out["planar_vx_error_percent_of_speed"], out["planar_vy_error_percent_of_speed"] = comp(0), comp(1)
    z_max = np.where(valid, np.abs(np.nan_to_num(z[:, axes])).max(axis=1), np.nan)
    out["onset"] = _onset(t_s, rows, err, quality, valid, clear, start, z_max)
    out["per_pair"] = [{"t_rel_s": round(r.t_s - start, 2), "turbidity": round(float(tu), 2), "valid": bool(r.valid),
                        "quality": round(r.quality, 3), "speed_error_m_s": None if not r.valid else round(float(e), 4),
                        "max_error_sigma": None if not r.valid else round(float(zm), 2)}
                       for r, tu, e, zm in zip(rows, turb, err, z_max)]
    return out


def _turbidity(t_rel: float) -> float:
    start, end, value = CLOUD
    base = scenario()["turbidity"].get("base", 0.1)
    w = np.clip(min(t_rel - start, end - t_rel) / RAMP_S + 0.5, 0.0, 1.0)
    return float(base + (value - base) * w)


def _stats(err: np.ndarray, speed: np.ndarray) -> dict:
    if len(err) == 0:
        return {"pairs": 0}
    rel = 100 * err / np.maximum(speed, 1e-6)
    return {"pairs": int(len(err)), "median_m_s": round(float(np.median(err)), 4),
            "p95_m_s": round(float(np.percentile(err, 95)), 4), "median_percent": round(float(np.median(rel)), 2),
            "max_percent": round(float(rel.max()), 2)}


def _onset(t_s, rows, err, quality, valid, clear, start, z_max) -> dict:
    """First pair (s since the dive start) whose quality falls below half the clear median, first pair whose
    error exceeds three times the clear median (or that is invalid: no velocity at all), and first valid pair
    whose error exceeds 3 reported sigma on an axis (the filter would be misled), entering the cloud."""
    q0, e0 = np.median(quality[clear & valid]), np.median(err[clear & valid])
    t = np.array([r.t_s - start for r in rows])
    entering = (t > CLOUD[0] - RAMP_S / 2 - 3.0) & (t < CLOUD[0] + (CLOUD[1] - CLOUD[0]) / 2)
    q_low = np.flatnonzero(entering & (quality < 0.5 * q0))
    e_high = np.flatnonzero(entering & (~valid | (np.nan_to_num(err, nan=np.inf) > 3 * e0)))
    tq = float(t[q_low[0]]) if len(q_low) else None
    te = float(t[e_high[0]]) if len(e_high) else None
    ok = te is None or (tq is not None and tq <= te)       # an error that never rises needs no warning
    z_high = np.flatnonzero(entering & valid & (np.nan_to_num(z_max) > 3))
    tz = float(t[z_high[0]]) if len(z_high) else None
    return {"quality_drop_t_rel_s": tq, "error_rise_t_rel_s": te, "quality_falls_first": ok,
            "beyond_3_sigma_t_rel_s": tz, "quality_falls_before_3_sigma": tz is None or (tq is not None and tq <= tz)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dive", type=Path, default=ROOT / "out" / "vo_sim_dive",
                        help="dive folder at 1 m (simulated when absent; out/ is not committed); the 2 m dive "
                             "goes beside it with the suffix _2m")
    parser.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" / "vo_sim.json")
    args = parser.parse_args()
    results = []
    for altitude_m in ALTITUDES_M:
        name = args.dive.name + ("" if altitude_m == 1.0 else f"_{altitude_m:g}m")
        dive = simulate(args.dive.with_name(name), scenario(altitude_m))
        results += [evaluate(dive, mode, altitude_m) for mode in ("stereo", "planar")]
    for r in results:
        print(json.dumps({k: v for k, v in r.items() if k != "per_pair"}))
    write_json({"scenario": f"demo.toml, altitudes {list(ALTITUDES_M)} m, 2 Hz pairs, silt cloud "
                f"{CLOUD} ramp {RAMP_S} s", "results": results}, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
