"""Field-ready INS aiding (issue 18): filter and RTS smoother in the same run, on simulated dives with truth,
with the default configuration (configs/nav.toml).

usage: python benchmarks/nav_field.py [--json FILE] [--seeds N]
The dive (visnav.nav.synthetic, written as a dive folder and read back through the real readers): 20 s at the
surface with a consumer GPS (1 m white noise, 1 Hz; the first fix is the origin, off Nice), a descent to
1.5 m over a flat seabed at 10 m, a 100 m zig-zag (five 20 m legs at +-35 deg), the DVL out of lock for 60 s
in its middle, vision velocities at 1 Hz (1 cm/s noise) while within 4 m of the seabed, a MEMS IMU at
100 Hz, a magnetometer seeing the World Magnetic Model's field at the origin on 2026-01-01 (declination
3.15 deg, inclination 59.8 deg). Two endings: "submerged" (the run ends at depth) and
"surfacing" (an ascent and 20 s of GPS fixes at the surface).
Figures per run, for the forward filter and the smoother: drift since the last GPS fix (the error's growth
from the end of the surface GPS aiding to the end of the submerged part, over the distance travelled in
between), largest horizontal error up to the end of the submerged part, 3-sigma containment and NEES, the
aiding timeline's inertial time and the switches' blind times, rates (CPU seconds of data per CPU second).
Targets (issue 18): filter drift <= 0.5 %, smoother <= 0.2 %, containment >= 0.95 for both; surfacing: the
smoother's largest error at most a third of the filter's; filter >= 50x real time, smoother >= 20x.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from stereo_rig.core.geodesy import geodetic_to_ned
from stereo_rig.core.jsonio import write_json
from stereo_rig.core.trajectory import read_tum
from visnav.nav.aiding import switch_delays
from visnav.nav.evaluate import evaluate, submerged_end_s
from visnav.nav.filter_config import load_filter_config
from visnav.nav.run import load_input, navigate_input, vision_file
from visnav.nav.site_field import model_field
from visnav.nav.synthetic import Motion, SensorGrade, simulate, write_dive

ROOT = Path(__file__).resolve().parents[1]
ORIGIN, START_S = (43.69, 7.29), 1767225600.0          # off Nice, 2026-01-01
SEABED_M, ALTITUDE_M, SPEED_M_S = 10.0, 1.5, 0.5
HARD_IRON = (0.0, 0.0, 0.0)     # a zig-zag turns too little (70 deg) for the calibration: none simulated
GRADE = SensorGrade(gps_sigma_m=1.0, vision_rate_hz=1.0, vision_sigma_m_s=0.01, mag_rate_hz=20.0)
TARGETS = {"filter_drift_percent": 0.5, "smoother_drift_percent": 0.2, "containment": 0.95,
           "smoother_max_over_filter_max_surfacing": 1 / 3, "filter_rate": 50.0, "smoother_rate": 20.0}


def dive_motion(surfacing: bool) -> tuple[Motion, tuple[float, float]]:
    """The dive's keyframes (every 2 s along a polyline with rounded corners) and the DVL outage (s)."""
    depth = SEABED_M - ALTITUDE_M
    legs = [np.array([np.cos(np.radians(a)), np.sin(np.radians(a))]) for a in (35, -35, 35, -35, 35)]
    corners = [np.zeros(2), np.array([4.0, 0.0])]              # 20 s at the surface drifting north at 0.2 m/s
    for d in legs:
        corners.append(corners[-1] + 20.0 * d)
    pts = [corners[0]]
    for a, b in zip(corners[:-1], corners[1:]):                # dense polyline
        n = int(np.linalg.norm(b - a) / 0.05)
        pts += [a + (b - a) * k / n for k in range(1, n + 1)]
    pts = np.array(pts)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    kernel = np.ones(81) / 81                                  # rounded corners: a 4 m running mean
    smooth = np.stack([np.convolve(np.pad(pts[:, k], 40, mode="edge"), kernel, "valid") for k in range(2)], 1)
    surface_s, descent_s = 20.0, 30.0
    t_path = np.where(s <= 4.0, s / 0.2, surface_s + (s - 4.0) / SPEED_M_S)
    t_end = t_path[-1] + (surface_s + descent_s if surfacing else 0.0)
    t = np.arange(0.0, t_end + 1e-9, 2.0)
    ne = np.stack([np.interp(np.minimum(t, t_path[-1]), t_path, smooth[:, k]) for k in range(2)], 1)
    down = np.clip((t - surface_s) / descent_s, 0, 1) * depth
    if surfacing:
        down = np.where(t > t_path[-1], depth * np.clip(1 - (t - t_path[-1]) / descent_s, 0, 1), down)
    tangent = np.gradient(ne, axis=0)
    yaw = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    yaw = np.where(np.hypot(*tangent.T) < 1e-6, yaw[np.argmax(np.hypot(*tangent.T) > 1e-6)], yaw)
    roll, pitch = np.radians(2.0) * np.sin(t / 7.0), np.radians(1.5) * np.sin(t / 11.0)
    gap_start = surface_s + descent_s + 0.4 * (t_path[-1] - surface_s - descent_s)
    return Motion(t, np.column_stack([ne, down]), np.stack([roll, pitch, yaw], 1)), (gap_start, gap_start + 60.0)


def figures(res, truth_t, truth_p) -> dict:
    """Drift since the last fix, largest error, containment for the forward filter and the smoother."""
    t_end = submerged_end_s(res)
    out = {}
    for name, r in (("filter", res), ("smoother", res.smoothed_result())):
        ev = evaluate(r, truth_t, truth_p, t_end_s=t_end)
        out[name] = {k: ev[k] for k in ("drift_percent_of_distance", "drift_since_last_fix_m",
                                         "distance_since_last_fix_m", "horizontal_error_max_m",
                                         "horizontal_error_mean_m", "final_horizontal_error_m", "containment_3sigma",
                                         "nees_mean")}
    return out


def one_dive(seed: int, surfacing: bool, tmp: Path) -> dict:
    motion, gap = dive_motion(surfacing)
    field = np.asarray(model_field(*ORIGIN, START_S).ned_nT) / 1000.0
    run = simulate(motion, SEABED_M, GRADE, seed=seed, t_start_s=START_S, field_ned=field, dvl_outages=[gap],
                   mag_hard_iron=HARD_IRON)
    folder = write_dive(run, tmp / f"dive_{seed}_{int(surfacing)}", origin_lat_lon=ORIGIN)
    config = load_filter_config(None)
    rates = {}
    for smooth in (False, True):
        nav_input = load_input(folder, config, vision_file(folder / "VEL.csv"))
        cpu = time.process_time()
        res = navigate_input(nav_input, config, "auto", smooth)
        rates["smoother" if smooth else "filter"] = (res.t_s[-1] - res.t_s[0]) / (time.process_time() - cpu)
    truth = read_tum(folder / "truth/trajectory.tum")
    # the truth's frame has its origin at ORIGIN, the filter's at the dive's first GPS fix
    offset = np.zeros(3)
    offset[:2] = geodetic_to_ned(*nav_input.origin_lat_lon, ORIGIN)
    out = {"seed": seed, "surfacing": surfacing, "dvl_gap_s": [round(gap[0], 1), round(gap[1], 1)],
           **figures(res, truth.t_s, truth.position_m - offset),
           "time_per_source_s": {k: round(v, 2) for k, v in res.durations_s.items()},
           "switches": switch_delays(res.timeline, res.records),
           "magnetic": {k: nav_input.magnetic.get(k) for k in ("mag_declination_deg", "mag_inclination_deg")},
           "mag_calibration_applied": nav_input.magnetic.get("calibration", {}).get("applied"),
           "rejected": res.rejected, "resets": res.resets,
           "rate_cpu": {k: round(v, 1) for k, v in rates.items()}}
    return out


def targets(runs: list[dict]) -> dict:
    t = TARGETS
    sub = [r for r in runs if not r["surfacing"]]
    srf = [r for r in runs if r["surfacing"]]
    worst = {name: max(r[name]["drift_percent_of_distance"] for r in runs) for name in ("filter", "smoother")}
    return {"filter_drift_le_0.5_percent": worst["filter"] <= t["filter_drift_percent"],
            "smoother_drift_le_0.2_percent": worst["smoother"] <= t["smoother_drift_percent"],
            "containment_ge_0.95": all(r[n]["containment_3sigma"]["all_axes"] >= t["containment"]
                                       for r in runs for n in ("filter", "smoother")),
            "surfacing_smoother_max_le_third_of_filter": all(
                r["smoother"]["horizontal_error_max_m"] <= t["smoother_max_over_filter_max_surfacing"] *
                r["filter"]["horizontal_error_max_m"] for r in srf),
            "filter_ge_50x": all(r["rate_cpu"]["filter"] >= t["filter_rate"] for r in runs),
            "smoother_ge_20x": all(r["rate_cpu"]["smoother"] >= t["smoother_rate"] for r in runs),
            "worst_drift_percent": worst, "submerged_runs": len(sub), "surfacing_runs": len(srf)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "nav_field.json"))
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        runs = [one_dive(seed, surfacing, Path(tmp)) for surfacing in (False, True) for seed in range(args.seeds)]
    doc = {"config": "configs/nav.toml (defaults)", "grade": GRADE.__dict__, "runs": runs, "targets": targets(runs),
           "machine_note": "rates are CPU seconds of data per CPU second on a shared 2-core machine"}
    write_json(doc, args.json, indent=1)
    for r in runs:
        f, s = r["filter"], r["smoother"]
        print(f"seed {r['seed']} {'surfacing' if r['surfacing'] else 'submerged'}: drift since the last fix "
              f"filter {f['drift_percent_of_distance']:.3f} % / smoother {s['drift_percent_of_distance']:.3f} % of "
              f"{f['distance_since_last_fix_m']:.0f} m; max error {f['horizontal_error_max_m']:.2f} / "
              f"{s['horizontal_error_max_m']:.2f} m; containment {f['containment_3sigma']['all_axes']:.3f} / "
              f"{s['containment_3sigma']['all_axes']:.3f}; inertial {r['time_per_source_s']['inertial']:.1f} s; "
              f"rate {r['rate_cpu']['filter']:.0f}x / {r['rate_cpu']['smoother']:.0f}x")
    print(f"targets {doc['targets']}")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
