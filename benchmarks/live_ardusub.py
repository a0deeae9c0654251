"""`visnav nav --live` against an emulated ArduSub playing a real dive at real rate: the latency from the
autopilot sending an IMU sample to it receiving the VISION_SPEED_ESTIMATE that follows it, and how close the
velocity sent is to the autopilot's own EKF3 velocity.

usage: python benchmarks/live_ardusub.py [--log BIN] [--start-s S] [--seconds S] [--json FILE]
A slice of a DataFlash log (default ../shared/data/ardusub/pier59_dvl_dive, a BlueROV2 sea dive with an A50:
IMU ~25 Hz, ATT 10 Hz, BARO 20 Hz, the DVL as VISO deltas) is replayed by visnav.devices.emulators: RAW_IMU,
SCALED_PRESSURE2, ATTITUDE over MAVLink/UDP to the navigation's udpin port, the DVL's reports over TCP like an
A50. The navigation runs as its own process (the CLI), as on a vehicle. Latency: for each VISION_SPEED_ESTIMATE,
its time stamp is the IMU sample's (host clock); the emulator's send time of that sample (the nearest) is
subtracted from the estimate's receipt time: transport both ways plus the filter step. The EKF3 comparison
takes the log's XKF1 (core 0) VN, VE at the same boot times: both use the autopilot's heading and the DVL, so
they should agree to a few cm/s, which checks frames and units end to end (not the filter's quality).
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stereo_rig.core.jsonio import write_json  # noqa: E402
from visnav.devices.emulators import AutopilotEmulator, TcpEmulator, a50_json_items, ardusub_log_items  # noqa: E402

LOG = ROOT.parent / "shared" / "data" / "ardusub" / "pier59_dvl_dive" / "00000029_filtered.BIN"


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _on_host(reports: list[dict], epoch_s: float) -> list[dict]:
    """The reports with their boot-clock times moved onto the host clock."""
    return [dict(r, time_of_validity=int(r["time_of_validity"] + epoch_s * 1e6),
                 time_of_transmission=int(r["time_of_transmission"] + epoch_s * 1e6)) for r in reports]


def ekf_velocity(log: Path) -> tuple[np.ndarray, np.ndarray]:
    """Boot times (s) and north, east velocity (m/s) of the log's EKF3 core 0 (XKF1)."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(log))
    rows = [(m.TimeUS * 1e-6, m.VN, m.VE) for m in iter(lambda: conn.recv_match(type="XKF1"), None) if m.C == 0]
    a = np.array(rows)
    return a[:, 0], a[:, 1:]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--log", type=Path, default=LOG)
    parser.add_argument("--start-s", type=float, default=65.0, help="where the slice starts in the log")
    parser.add_argument("--seconds", type=float, default=45.0)
    parser.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" / "live_ardusub.json")
    args = parser.parse_args(argv)
    if not args.log.is_file():
        print(f"{args.log}: missing (the shared data)", file=sys.stderr)
        return 1
    items, reports = ardusub_log_items(args.log, args.start_s, args.seconds)
    port = _free_udp_port()
    autopilot, dvl = AutopilotEmulator(("127.0.0.1", port)), TcpEmulator()
    out = Path(os.environ.get("TMPDIR", "/tmp")) / f"live_ardusub_{os.getpid()}.tum"
    nav = subprocess.Popen([sys.executable, "-m", "visnav.cli", "nav", "--live", "--mavlink", f"udpin:127.0.0.1:{port}",
                            "--dvl-tcp", f"127.0.0.1:{dvl.address[1]}", "--idle-s", "1.5", "--out", str(out)],
                           cwd=ROOT, stderr=subprocess.PIPE, text=True)
    first_report = reports[0]["time_of_validity"] * 1e-6 - items[0][0]

    def start_all():                     # the host has connected to the A50: everything starts together
        epoch = time.time() - items[0][0]                              # host time = boot time + epoch
        autopilot.start(items)
        return [(max(first_report, 0.0), b"")] + list(a50_json_items(_on_host(reports, epoch)))
    dvl.start(start_all)
    _, err = nav.communicate(timeout=args.seconds + 60)
    autopilot.close()
    speeds = autopilot.messages("VISION_SPEED_ESTIMATE")
    if nav.returncode != 0 or not speeds:
        print(err, file=sys.stderr)
        return 1
    imu_sent = np.array([(wall, boot) for boot, wall, kind in autopilot.sent if kind == "RAW_IMU"])
    latency_ms = autopilot.estimate_latency_s("RAW_IMU")[:, 1] * 1e3
    stamp = np.array([m.usec * 1e-6 for _, m in speeds])
    k = np.clip(np.searchsorted(imu_sent[:, 0], stamp), 1, len(imu_sent) - 1)
    k -= (stamp - imu_sent[k - 1, 0]) < (imu_sent[k, 0] - stamp)
    t_ekf, v_ekf = ekf_velocity(args.log)
    boot = imu_sent[k, 1]
    ours = np.array([[m.x, m.y] for _, m in speeds])
    ekf = np.column_stack([np.interp(boot, t_ekf, v_ekf[:, i]) for i in range(2)])
    late = boot > boot[0] + 5.0                              # after the start and the filter's settling
    diff = np.linalg.norm(ours[late] - ekf[late], axis=1)
    summary = json.loads(out.with_name(out.stem + ".nav.json").read_text())
    result = {"log": str(args.log.resolve()), "slice_s": [args.start_s, args.seconds],
              "played": {kind: sum(1 for *_, x in autopilot.sent if x == kind)
                         for kind in ("RAW_IMU", "SCALED_PRESSURE2", "ATTITUDE", "GPS_RAW_INT")},
              "dvl_reports": len(reports), "speed_estimates": len(speeds),
              "position_deltas": len(autopilot.messages("VISION_POSITION_DELTA")),
              "latency_imu_sent_to_estimate_received_ms": {
                  "p50": round(float(np.percentile(latency_ms, 50)), 2),
                  "p95": round(float(np.percentile(latency_ms, 95)), 2),
                  "max": round(float(latency_ms.max()), 2)},
              "in_process_latency_note": [n for n in summary["notes"] if "latency" in n],
              "velocity_vs_ekf3_m_s": {"rms": round(float(np.sqrt(np.mean(diff ** 2))), 4),
                                       "p95": round(float(np.percentile(diff, 95)), 4), "samples": int(late.sum())},
              "ekf3_speed_mean_m_s": round(float(np.linalg.norm(ekf[late], axis=1).mean()), 4),
              "timeline": summary["timeline"], "accepted_updates": summary["accepted_updates"],
              "rejected_updates": summary["rejected_updates"],
              "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]}}
    write_json(result, args.json)
    print(json.dumps({k: result[k] for k in ("latency_imu_sent_to_estimate_received_ms", "velocity_vs_ekf3_m_s",
                                             "speed_estimates")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
