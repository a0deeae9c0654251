"""INS aiding on simulated runs with truth (issue 7): a 200 m near-seabed transect whose DVL is out of range for
a third of the time, and 4 m x 2 m tank runs compared with the SSF paper's EKF (0.38 +- 0.22 m).

usage: python benchmarks/nav_sim.py [--json FILE] [--seeds N] [--transect-dive DIR [--velocities VEL.csv]]
                                    [--tank-dive DIR] [--tank-paper-dive DIR] [--no-sim-tank]
Transect (visnav.nav.synthetic: exact truth, sensor errors as SensorGrade says; vision velocities simulated
with the odometry's kind of noise): the same run with `--aiding auto` (vision through the DVL gap) and with
`--aiding dvl` (inertial + depth through the gap, the baseline): final horizontal error as % of the distance,
3-sigma containment and NEES, the position correction at each switch against the filter's 3 sigma.
`--transect-dive` adds a dive of `visnav sim configs/scenarios/transect.toml` (vision from VEL.csv or its pairs),
evaluated up to its resurfacing; "drift" there is the error's growth since GPS aiding ended, and
"gps_start_error_m" the error of the mean of the fixes at the start against truth (what no velocity aid removes).
The scenario's GPS is the survey team's RTK receiver (transect_sim); the same dive is evaluated again with the
simulator's default consumer GPS (transect_sim_consumer_gps): only its nav/gps.nmea is simulated anew (from
the scenario, `--transect-scenario`, with [gps] reset to the defaults but the antenna's mount), in a folder
linking the dive's other files, with the same vision velocities; the dive's truth must be the scenario's.
Tanks (no GPS indoors, start aligned; mean +- std of the horizontal error): `configs/scenarios/tank_paper.toml`
(datasheet-level A50 and Xsens-class IMU: the comparison with the paper) and `configs/scenarios/tank.toml`
(a deliberately degraded DVL: 4 % scale factor, 3 deg mount yaw, a 4 mm/s slowly varying bias), the latter
with the datasheet priors and with its declared bias as the DVL bias prior. Dives are simulated here unless
given (--no-sim-tank: the synthetic tank instead).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from stereo_rig.core.jsonio import write_json
from visnav.nav.evaluate import evaluate, submerged_end_s
from visnav.nav.filter_config import FilterConfig, load_filter_config
from visnav.nav.navigate import navigate
from visnav.nav.run import navigate_input
from visnav.nav.synthetic import SensorGrade, matched_config, simulate, tank_motion, transect_motion

ROOT = Path(__file__).resolve().parents[1]
PAPER_TANK_M = (0.38, 0.22)
DEGRADED_TANK_DVL_BIAS_M_S = 0.004     # configs/scenarios/tank.toml [dvl] velocity_bias_m_s (echoes off the walls)
TARGET_PERCENT, TARGET_CONTAINMENT = 0.5, 0.95


def _figures(ev: dict) -> dict:
    keys = ("t_end_s", "distance_m", "final_horizontal_error_m", "final_error_percent_of_distance",
            "drift_since_last_fix_m", "distance_since_last_fix_m", "drift_percent_of_distance",
            "horizontal_error_mean_m", "horizontal_error_std_m", "horizontal_error_max_m", "containment_3sigma",
            "nees_mean", "switch_jumps")
    return {k: ev[k] for k in keys}


def _pair(res_auto, res_dvl, truth_t, truth_p, align: bool) -> dict:
    """auto against dvl on the same run, each evaluated up to the end of its submerged part."""
    out = {}
    for name, res in (("vision_aided", res_auto), ("inertial_through_gap", res_dvl)):
        ev = evaluate(res, truth_t, truth_p, align, submerged_end_s(res))
        out[name] = {**_figures(ev), "time_per_source_s": res.durations_s, "rejected": res.rejected,
                     "resets": res.resets, "realtime_factor_cpu": round(res.realtime_factor_cpu, 1)}
    v, b = out["vision_aided"], out["inertial_through_gap"]
    out["baseline_over_vision_final_error"] = b["final_horizontal_error_m"] / max(v["final_horizontal_error_m"], 1e-9)
    out["targets"] = {
        "final_error_percent_le_0.5": v["final_error_percent_of_distance"] <= TARGET_PERCENT,
        # the same without the error the run started from (a GPS fix at the surface is good to a metre or so)
        "drift_since_last_fix_percent_le_0.5": v["drift_percent_of_distance"] <= TARGET_PERCENT,
        "containment_ge_0.95": v["containment_3sigma"]["all_axes"] >= TARGET_CONTAINMENT,
        "switch_jumps_within_3sigma": all(j["within"] for j in v["switch_jumps"])}
    return out


def synthetic_transect(seed: int) -> dict:
    run = simulate(transect_motion(length_m=200.0), 20.0, SensorGrade(), seed=seed,
                   sensors=("dvl", "vision", "depth", "mag"))
    cfg = matched_config()
    res = {mode: navigate(run.streams, run.mounts, cfg, mode) for mode in ("auto", "dvl")}
    dvl = run.streams.dvl
    return {"seed": seed, "dvl_invalid_share": float(1 - dvl.valid.mean()),
            **_pair(res["auto"], res["dvl"], run.truth_t_s, run.truth_p_n, False)}


def gps_start_error_m(nav_input, truth) -> float | None:
    """Horizontal error of the mean of the GPS fixes before the first gap in them, against the true antenna."""
    gps = nav_input.streams.gps
    if gps is None or not gps.fix.any():
        return None
    k0 = int(np.argmax(gps.fix))
    k1 = k0 + (int(np.argmin(gps.fix[k0:])) if not gps.fix[k0:].all() else len(gps.fix) - k0)
    t = gps.t_s[k0:k1]
    pose = truth.at(t)
    arm = nav_input.mounts["gps"].l_b if "gps" in nav_input.mounts else np.zeros(3)
    antenna = pose.position_m + pose.rotations.apply(arm)
    return float(np.linalg.norm((gps.ne_m[k0:k1] - antenna[:, :2]).mean(axis=0)))


def dive_pair(folder: Path, nav_input, config: FilterConfig) -> dict:
    """auto and dvl modes on the streams of a simulated dive folder with truth."""
    from stereo_rig.core.trajectory import read_tum

    truth = read_tum(nav_input.truth_path)
    res = {m: navigate_input(nav_input, config, m) for m in ("auto", "dvl")}
    gps = nav_input.streams.gps
    qualities = [] if gps is None else sorted({gps.quality_at(k) for k in np.flatnonzero(gps.fix)})
    return {"dive": str(folder), "gps_fix_qualities": qualities, "vision_reports": 0 if nav_input.streams.vision is None
            else int(nav_input.streams.vision.valid.sum()), "gps_start_error_m": gps_start_error_m(nav_input, truth),
            **_pair(res["auto"], res["dvl"], truth.t_s, truth.position_m, gps is None)}


def consumer_gps_dive(dive: Path, scenario_path: Path, out: Path) -> Path:
    """`out`: the files of `dive` (linked, stereo pairs left out) but nav/gps.nmea, simulated anew for the
    scenario with its [gps] reset to the simulator's default consumer receiver (its antenna mount kept)."""
    from visnav.sim.nav_sensors import GpsConfig
    from visnav.sim.scenario import load_scenario
    from visnav.sim.simulate import Progress, rng_for, write_gps
    from visnav.sim.vehicle import plan_path
    from visnav.sim.world import make_world
    from stereo_rig.core.trajectory import read_tum

    s = load_scenario(scenario_path)
    s = dataclasses.replace(s, gps=GpsConfig(position_m=s.gps.position_m, rotation_rpy_deg=s.gps.rotation_rpy_deg))
    world = make_world(s.world)
    path = plan_path(s.trajectory, world.seabed_depth_m, rng_for(s.dive.seed, "trajectory"))
    truth = read_tum(dive / "truth/trajectory.tum")
    off = np.abs(path.state(truth.t_s[::50] - s.dive.start_time_s).position_m - truth.position_m[::50]).max()
    if off > 1e-3:
        raise SystemExit(f"{dive}: its truth is {off:.3f} m off {scenario_path}'s path: not a dive of that scenario")
    for src in dive.rglob("*"):
        rel = src.relative_to(dive)
        if src.is_file() and rel.parts[0] != "stereo" and rel != Path("nav/gps.nmea"):
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            os.symlink(src.resolve(), out / rel)
    write_gps(out, world, path, s, Progress(enabled=False))
    return out


def transect_dives(dive: Path, scenario: Path, config: FilterConfig, velocities, tmp: Path) -> dict:
    """The transect dive as simulated (RTK GPS) and with the consumer GPS, the same vision velocities."""
    from visnav.nav.run import load_input, vision_file, vision_stream
    from visnav.odometry.dive_odometry import dive_odometry

    vision = vision_file(velocities) if velocities is not None else vision_stream(dive_odometry(dive).result.rows)
    rtk = load_input(dive, config, vision)
    consumer_folder = consumer_gps_dive(dive, scenario, tmp / "consumer_gps")
    consumer = load_input(consumer_folder, config)
    consumer.streams.vision = rtk.streams.vision
    return {"transect_sim": dive_pair(dive, rtk, config),
            "transect_sim_consumer_gps": dive_pair(consumer_folder, consumer, config)}


def tank(folder: Path | None, config: FilterConfig) -> dict:
    """Mean +- std horizontal error of the tank run against the paper's EKF."""
    if folder is None:
        run = simulate(tank_motion(), 2.0, SensorGrade(), seed=4, sensors=("dvl", "depth"))
        res, truth_t, truth_p, source = navigate(run.streams, run.mounts, matched_config(), "auto"), \
            run.truth_t_s, run.truth_p_n, "synthetic tank (visnav.nav.synthetic.tank_motion)"
    else:
        from visnav.nav.run import load_input
        from stereo_rig.core.trajectory import read_tum
        nav_input = load_input(folder, config)
        res = navigate_input(nav_input, config, "auto")
        truth = read_tum(nav_input.truth_path)
        truth_t, truth_p, source = truth.t_s, truth.position_m, str(folder)
    ev = evaluate(res, truth_t, truth_p, align_start=True)
    mean, std = ev["horizontal_error_mean_m"], ev["horizontal_error_std_m"]
    return {"source": source, **_figures(ev), "paper_ekf_mean_std_m": PAPER_TANK_M,
            "mean_error_over_paper": mean / PAPER_TANK_M[0], "better_than_paper": mean < PAPER_TANK_M[0]}


def simulate_tank(scenario: str, out: Path) -> Path | None:
    """`visnav sim configs/scenarios/SCENARIO.toml --out out`; None when the simulator fails."""
    cmd = [sys.executable, "-m", "visnav.cli", "sim", str(ROOT / f"configs/scenarios/{scenario}.toml"), "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if not (out / "nav/imu.csv").exists():
        print(f"tank simulation failed ({done.stderr.strip()[-200:]}); using the synthetic tank", file=sys.stderr)
        return None
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "nav_sim.json"))
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--config", default=str(ROOT / "configs" / "nav_sim.toml"),
                        help="filter settings for the simulator's dives (default: %(default)s)")
    parser.add_argument("--transect-dive", type=Path, help="a dive of `visnav sim configs/scenarios/transect.toml`")
    parser.add_argument("--velocities", type=Path, help="its vision velocities (VEL.csv)")
    parser.add_argument("--transect-scenario", type=Path, default=ROOT / "configs" / "scenarios" / "transect.toml",
                        help="the scenario of --transect-dive (default: %(default)s)")
    parser.add_argument("--tank-dive", type=Path, help="a dive of `visnav sim configs/scenarios/tank.toml`")
    parser.add_argument("--tank-paper-dive", type=Path, help="a dive of `visnav sim configs/scenarios/tank_paper.toml`")
    parser.add_argument("--no-sim-tank", action="store_true", help="tank from the synthetic generator instead")
    args = parser.parse_args(argv)
    config = load_filter_config(args.config)
    doc = {"transect_synthetic": [synthetic_transect(seed) for seed in range(args.seeds)]}
    with tempfile.TemporaryDirectory() as tmp:
        if args.transect_dive:
            doc.update(transect_dives(args.transect_dive, args.transect_scenario, config, args.velocities, Path(tmp)))
        def dive(given, scenario):
            return given or (None if args.no_sim_tank else simulate_tank(scenario, Path(tmp) / scenario))
        doc["tank_paper"] = tank(dive(args.tank_paper_dive, "tank_paper"), config)
        degraded = dive(args.tank_dive, "tank")
        if degraded is not None:
            doc["tank_degraded"] = tank(degraded, config)
            declared = dataclasses.replace(config, dvl=dataclasses.replace(
                config.dvl, bias_sigma_m_s=DEGRADED_TANK_DVL_BIAS_M_S))
            doc["tank_degraded_declared_bias"] = tank(degraded, declared)
    write_json(doc, args.json, indent=1)
    sims = [(name, doc[name]) for name in ("transect_sim", "transect_sim_consumer_gps") if name in doc]
    for name, r in [(f"transect {r['seed']}", r) for r in doc["transect_synthetic"]] + sims:
        v, b = r["vision_aided"], r["inertial_through_gap"]
        print(f"{name}: vision-aided {v['final_horizontal_error_m']:.2f} m = "
              f"{v['final_error_percent_of_distance']:.3f} % of {v['distance_m']:.0f} m, drift "
              f"{v['drift_percent_of_distance']:.3f} % since the last fix (3-sigma containment "
              f"{v['containment_3sigma']['all_axes']:.3f}, NEES {v['nees_mean']:.2f}); inertial through the gap "
              f"{b['final_error_percent_of_distance']:.1f} % ({r['baseline_over_vision_final_error']:.0f}x the "
              f"vision-aided error); targets {r['targets']}")
    for name in ("tank_paper", "tank_degraded", "tank_degraded_declared_bias"):
        if name in doc:
            t = doc[name]
            print(f"{name}: {t['horizontal_error_mean_m']:.3f} +- {t['horizontal_error_std_m']:.3f} m "
                  f"(paper EKF {PAPER_TANK_M[0]} +- {PAPER_TANK_M[1]} m; ratio {t['mean_error_over_paper']:.2f}); "
                  f"3-sigma containment {t['containment_3sigma']['all_axes']:.3f}, NEES {t['nees_mean']:.2f}")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
