"""Sonar mapping on the simulated 4 m x 2 m tank: SSF against conventional scan SLAM and navigation alone.

Simulates configs/scenarios/tank.toml (a zig-zag with abrupt stops and turns, a continuously scanning
Ping360, dead reckoning with DVL scale factor and misalignment and a gyro bias) unless --dive gives an
existing simulated dive, runs the INS filter on it (navigation alone), then maps the same scan lines with
the same navigation: synthetic scan formation (scans re-rendered from the graph) and conventional scan SLAM
(scans formed once from dead reckoning), each with the graph's online odometry calibration (the default)
and without it (as the paper). The navigation is given its start: moved rigidly onto
the truth's first pose (the INS has no absolute fix in a tank). Position errors are horizontal distances to the truth
at every graph node (no alignment). Timings are measured on this machine; the sonar's acquisition time per
line is the log's own. Target (issue 6): SSF mean error <= 0.1 m with navigation alone near 0.4 m; the
paper (../shared/papers/sonar-synthetic-scan-formation-ping360.txt, Table I) has 0.38 / 0.14 / 0.096 m.

    python benchmarks/sonar_tank.py [--dive DIR] [--json PATH]
"""
from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stereo_rig.dive.info import TRUTH, Dive, Mount  # noqa: E402
from stereo_rig.core.jsonio import write_json  # noqa: E402
from stereo_rig.core.trajectory import read_tum  # noqa: E402
from visnav.sonar.map_dive import load_mapping_config, planar, read_lines, run_mapping  # noqa: E402

SCENARIO = ROOT / "configs" / "scenarios" / "tank.toml"


def simulate(out: Path) -> Path:
    """The tank dive, simulated into `out`/dive."""
    dive = out / "dive"
    subprocess.run([sys.executable, "-m", "visnav.cli", "sim", str(SCENARIO), "--out", str(dive), "--quiet",
                    "--overwrite"], check=True, cwd=ROOT)
    return dive


def navigate(dive: Path, out: Path):
    """The INS filter's trajectory of the dive (navigation alone) and its processing time."""
    from visnav.nav.filter_config import load_filter_config
    from visnav.nav.run import run_nav
    t0 = time.perf_counter()
    run_nav(dive, out / "nav.tum", "auto", load_filter_config(None))
    return read_tum(out / "nav.tum"), time.perf_counter() - t0


def anchored(nav, truth):
    """`nav` moved rigidly so that its first pose is the truth's at that time: the INS starts in its own
    local frame (origin at the start), a dead reckoning is compared given its start."""
    from stereo_rig.core.trajectory import Trajectory
    T = truth.at(nav.t_s[0]).poses()[0] @ np.linalg.inv(nav.poses()[0])
    return Trajectory.from_poses(nav.t_s, T @ nav.poses())


def raw_dead_reckoning(dive_dir: Path, truth):
    """DVL velocities rotated by the integrated gyro yaw rate, integrated from the truth's first pose: the
    dead reckoning with the scenario's sensor errors left in (scale, misalignment, gyro bias), as a plain
    DVL + gyro navigation has them; level, at the truth's depth."""
    from scipy.spatial.transform import Rotation
    from visnav.nav.filter_config import FilterConfig
    from visnav.nav.run import load_input
    from stereo_rig.core.trajectory import Trajectory
    streams = load_input(dive_dir, FilterConfig()).streams
    imu, dvl = streams.imu, streams.dvl
    t = imu.t_s[(imu.t_s >= max(truth.t_s[0], dvl.t_s[0])) & (imu.t_s <= min(truth.t_s[-1], dvl.t_s[-1]))]
    w = np.interp(t, imu.t_s, imu.w_b[:, 2])
    start = planar(truth.at(t[:1]))[0]
    yaw = start[2] + np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t))])
    R = Dive(dive_dir).info.sensors.get("dvl", Mount()).R_body_sensor
    v_b = (R @ dvl.v_s[dvl.valid].T).T
    vx, vy = (np.interp(t, dvl.t_s[dvl.valid], v_b[:, k]) for k in (0, 1))
    vn, ve = np.cos(yaw) * vx - np.sin(yaw) * vy, np.sin(yaw) * vx + np.cos(yaw) * vy
    dt = np.diff(t)
    north = start[0] + np.concatenate([[0.0], np.cumsum(0.5 * (vn[1:] + vn[:-1]) * dt)])
    east = start[1] + np.concatenate([[0.0], np.cumsum(0.5 * (ve[1:] + ve[:-1]) * dt)])
    z = truth.at(t).position_m[:, 2]
    return Trajectory(t, np.column_stack([north, east, z]), Rotation.from_euler("z", yaw[:, None]).as_quat())


def errors(t_s: np.ndarray, poses: np.ndarray, truth) -> np.ndarray:
    """Horizontal distance (m) of `poses` (x, y, yaw) to the truth at `t_s`."""
    inside = (t_s >= truth.t_s[0]) & (t_s <= truth.t_s[-1])
    gt = planar(truth.at(t_s[inside]))
    return np.hypot(*(poses[inside, :2] - gt[:, :2]).T)


def stats(e: np.ndarray) -> dict:
    return {"mean_m": float(e.mean()), "std_m": float(e.std()), "max_m": float(e.max())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dive", type=Path, help="an existing simulated tank dive (default: simulate one)")
    ap.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" / "sonar_tank.json")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        dive_dir = args.dive or simulate(tmp)
        sim_s = time.perf_counter() - t0
        dive = Dive(dive_dir)
        truth = read_tum(dive.path(TRUTH))
        nav, nav_s = navigate(dive_dir, tmp)
        nav = anchored(nav, truth)
        mount = dive.info.sensors.get("sonar", Mount())
        base = load_mapping_config(None)
        runs = {}
        for source, navigation in (("ins", nav), ("dvl_gyro", raw_dead_reckoning(dive_dir, truth))):
            counts: dict = {}
            lines = list(read_lines(dive, navigation, counts))
            for calibrate in (True, False):
                for method in ("ssf", "conventional"):
                    cfg = replace(base, method=method, graph=replace(base.graph, calibrate_odometry=calibrate))
                    r = run_mapping(lines, navigation, mount, cfg)
                    acc = [d for d in r.diagnostics if d["accepted"]]
                    runs[f"{source}/{method}" + ("" if calibrate else "_uncalibrated")] = {
                        "error": stats(errors(r.t_s, r.poses, truth)), "registrations": len(r.diagnostics),
                        "accepted": len(acc), "type_b_accepted": sum(d["kind"] == "B" for d in acc),
                        "seconds_per_scan_line": r.seconds_total / r.lines,
                        "seconds_per_registration": float(np.mean(r.seconds_registration)),
                        "seconds_total": r.seconds_total}
            runs[f"{source}/navigation_alone"] = {"error": stats(errors(r.t_s, r.dr_poses, truth))}
    t_lines = np.array([l[0] for l in lines])
    acquisition_s = float(np.median(np.diff(t_lines)))
    result = {
        "benchmark": "sonar_tank", "scenario": str(SCENARIO.relative_to(ROOT)), "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(), "scan_lines": len(lines),
        "dive_duration_s": float(t_lines[-1] - t_lines[0]), "acquisition_s_per_line": acquisition_s,
        "navigation": {"ins": "the INS filter (visnav.nav), given its start pose",
                       "dvl_gyro": "DVL velocities rotated by the integrated gyro, the sensor errors left in"},
        "runs": runs, "target_ssf_mean_m": 0.1, "paper_table_i_m": {"nav": 0.3836, "sota_slam": 0.1449, "ssf": 0.0959},
        "seconds": {"simulation": sim_s, "navigation": nav_s},
        "skipped_lines": {k: v for k, v in counts.items() if k != "issues"},
    }
    for source in ("ins", "dvl_gyro"):
        ssf, conv, alone = (runs[f"{source}/{k}"]["error"]["mean_m"] for k in ("ssf", "conventional", "navigation_alone"))
        result[f"{source}/ratio_ssf_to_navigation"] = ssf / alone
        result[f"{source}/ratio_ssf_to_conventional"] = ssf / conv
        result[f"{source}/ssf_meets_target"] = ssf <= 0.1
        result[f"{source}/realtime_margin_ssf"] = acquisition_s / runs[f"{source}/ssf"]["seconds_per_scan_line"]
        print(f"{source}: navigation alone {alone:.3f} m; conventional scan SLAM {conv:.3f} m; SSF {ssf:.3f} m "
              f"(SSF / nav {ssf / alone:.2f}, SSF / conventional {ssf / conv:.2f}); without odometry calibration "
              f"(as the paper) conventional {runs[source + '/conventional_uncalibrated']['error']['mean_m']:.3f} m, "
              f"SSF {runs[source + '/ssf_uncalibrated']['error']['mean_m']:.3f} m; SSF "
              f"{runs[source + '/ssf']['seconds_per_scan_line'] * 1e3:.2f} ms per line against "
              f"{acquisition_s * 1e3:.1f} ms acquisition, "
              f"{runs[source + '/ssf']['seconds_per_registration'] * 1e3:.1f} ms per registration")
    write_json(result, args.json)
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
