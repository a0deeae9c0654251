"""The filter on the real SONIA pool run (../shared/data/nav/sonia_pool_2016-03-05_square): it runs through,
the path closes its loop, and processing is at least 50 times real time.

usage: python benchmarks/nav_pool.py [--json FILE] [--repeats N]
Runs `visnav nav` (reading, filtering, writing) --repeats times; reports the best wall-clock and CPU rates
(seconds of data per second of processing) end to end and for the filter alone. There is no ground truth:
the loop closure (start-to-end distance over path length) is compared with a baseline computed in the same
run, DVL + gyro dead reckoning (heading from the integrated z rate, DVL velocity rotated into it), and with
the closure of the reference picture that team's own INS drew (about 3.1 m over some 21 m, read off
reference_path_from_source_ins.jpg). The magnetometer is off: the pool's steel makes it unusable.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from stereo_rig.core.jsonio import write_json
from visnav.nav.evaluate import path_length_m
from visnav.nav.filter_config import load_filter_config
from visnav.nav.run import run_nav

ROOT = Path(__file__).resolve().parents[1]
POOL = ROOT.parent / "shared" / "data" / "nav" / "sonia_pool_2016-03-05_square"
REFERENCE_CLOSURE_M, REFERENCE_LENGTH_M = 3.1, 21.0       # read off the reference picture (approximate)
TARGET_RATE = 50.0
REFERENCE_CSV = ROOT / "benchmarks" / "sonia_pool_reference_path.csv"   # benchmarks/pool_reference_path.py


def closure(p_ne: np.ndarray) -> dict:
    length = path_length_m(p_ne)
    gap = float(np.linalg.norm(p_ne[-1, :2] - p_ne[0, :2]))
    return {"path_length_m": length, "start_end_m": gap, "closure_ratio": gap / length,
            "extent_m": (np.ptp(p_ne[:, :2], axis=0)).tolist()}


def dvl_gyro_dead_reckoning(nav_input) -> np.ndarray:
    """Baseline: heading from the integrated body z rate (vehicle taken as level), valid DVL velocities rotated
    into it through the DVL mount and held until the next report; horizontal positions at the DVL times."""
    imu, dvl = nav_input.streams.imu, nav_input.streams.dvl
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (imu.w_b[1:, 2] + imu.w_b[:-1, 2]) * np.diff(imu.t_s))])
    R_bd = nav_input.mounts["dvl"].R_bs
    p, out, v_prev, t_prev = np.zeros(2), [], np.zeros(2), dvl.t_s[0]
    for t, v, ok in zip(dvl.t_s, dvl.v_s, dvl.valid):
        p = p + v_prev * (t - t_prev)
        if ok:
            psi = np.interp(t, imu.t_s, yaw)
            c, s = np.cos(psi), np.sin(psi)
            v_b = R_bd @ v
            v_prev = np.array([c * v_b[0] - s * v_b[1], s * v_b[0] + c * v_b[1]])
        out.append(p.copy())
        t_prev = t
    return np.array(out)


def against_team_path() -> dict:
    """The default configuration (magnetometer on) against the team's INS path digitised from its picture
    (benchmarks/sonia_pool_reference_path.csv, x east, y north): horizontal distance from each output sample to
    the nearest point of that path, and the run's rejected updates; with the issue's figures before this work."""
    ref = np.loadtxt(REFERENCE_CSV, delimiter=",")
    with tempfile.TemporaryDirectory() as tmp:
        result, _ = run_nav(POOL, Path(tmp) / "pool.tum", "auto", load_filter_config(None))
    off = np.linalg.norm(result.p_n[:, None, [1, 0]] - ref[None, :, :], axis=2).min(axis=1)
    return {"max_m": float(off.max()), "mean_m": float(off.mean()), "end_m": float(off[-1]),
            "rejected": result.rejected, "resets": result.resets,
            "inertial_s": result.durations_s["inertial"],
            "before": {"rejected": {"dvl": 12, "mag": 1271}, "forced": {"mag": 126, "dvl": 1},
                       "inertial_at_the_corner_s": 1.9, "overshoot_at_the_corner_m": 3.0}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "nav_pool.json"))
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    if not (POOL / "DATA_IMU.mat").exists():
        print(f"skipped: no pool run at {POOL}")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        cfg_path = Path(tmp) / "pool.toml"
        cfg_path.write_text("[filter]\nuse_mag = false\n")
        config = load_filter_config(cfg_path)
        runs = []
        for _ in range(args.repeats):
            wall, cpu = time.perf_counter(), time.process_time()
            result, nav_input = run_nav(POOL, Path(tmp) / "pool.tum", "auto", config)
            runs.append((time.perf_counter() - wall, time.process_time() - cpu, result))
    duration = float(result.t_s[-1] - result.t_s[0])
    best_wall, best_cpu = min(r[0] for r in runs), min(r[1] for r in runs)
    ours, baseline = closure(result.p_n), closure(dvl_gyro_dead_reckoning(nav_input))
    doc = {"data": str(POOL), "duration_s": duration, "poses": int(len(result.t_s)),
           "timeline": [{"t_s": float(t), "source": s} for t, s in result.timeline],
           "accepted": result.accepted, "rejected": result.rejected, "resets": result.resets,
           "filter": ours, "baseline_dvl_gyro_dead_reckoning": baseline,
           "reference_ins_picture": {"start_end_m": REFERENCE_CLOSURE_M, "path_length_m": REFERENCE_LENGTH_M,
                                     "closure_ratio": REFERENCE_CLOSURE_M / REFERENCE_LENGTH_M},
           "closure_over_baseline": ours["closure_ratio"] / baseline["closure_ratio"],
           "rate": {"end_to_end_wall": duration / best_wall, "end_to_end_cpu": duration / best_cpu,
                    "filter_wall": max(r[2].realtime_factor for r in runs),
                    "filter_cpu": max(r[2].realtime_factor_cpu for r in runs), "target": TARGET_RATE},
           "machine_note": "a shared 2-core machine: CPU-time rates are the stable figure, wall-clock ones vary "
                           "with the other work on it"}
    doc["default_config_against_team_path"] = against_team_path()
    doc["targets"] = {"runs_through": len(result.t_s) > 0.9 * duration * 10, "closed_loop": ours["closure_ratio"] < 0.1,
                      "rate_ge_50x_cpu": doc["rate"]["end_to_end_cpu"] >= TARGET_RATE,
                      "within_0.5_m_of_team_path": doc["default_config_against_team_path"]["max_m"] <= 0.5}
    write_json(doc, args.json, indent=1)
    rate = doc["rate"]
    print(f"pool run: {duration:.1f} s, path {ours['path_length_m']:.1f} m, start-end {ours['start_end_m']:.2f} m "
          f"(closure {100 * ours['closure_ratio']:.1f} %; DVL+gyro dead reckoning "
          f"{100 * baseline['closure_ratio']:.1f} %, ratio {doc['closure_over_baseline']:.2f}; reference INS picture "
          f"about {100 * REFERENCE_CLOSURE_M / REFERENCE_LENGTH_M:.0f} %)")
    print(f"rate: end to end {rate['end_to_end_wall']:.0f}x real time wall, {rate['end_to_end_cpu']:.0f}x CPU; "
          f"filter alone {rate['filter_wall']:.0f}x wall, {rate['filter_cpu']:.0f}x CPU (target {TARGET_RATE:.0f}x); "
          f"targets {doc['targets']}")
    team = doc["default_config_against_team_path"]
    print(f"default config against the team's path: max {team['max_m']:.2f} m, mean {team['mean_m']:.2f} m, end "
          f"{team['end_m']:.2f} m; rejected {team['rejected']}, resets {team['resets']}")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
