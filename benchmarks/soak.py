"""Soak: `visnav nav --live` on emulated devices at their real rates for minutes; its memory and latency over time.

usage: python benchmarks/soak.py [--minutes M] [--json FILE]      (`make soak`: 10 minutes)
An emulated ArduSub (visnav.devices.emulators) sends SCALED_IMU at 50 Hz and SCALED_PRESSURE2 and ATTITUDE at
10 Hz over MAVLink/UDP, an emulated A50 its JSON velocity reports at 5 Hz over TCP, for a vehicle cruising east
at 0.4 m/s; the navigation runs as its own process (the CLI), as on a vehicle, and sends VISION_SPEED_ESTIMATE
and VISION_POSITION_DELTA back at 10 Hz. Every second the navigation's resident memory (RSS, /proc) and CPU time
are read; each VISION_SPEED_ESTIMATE's latency is its receipt by the autopilot minus the sending of the IMU
sample it follows (AutopilotEmulator.estimate_latency_s). Per window of `--window-s`: RSS, CPU share, estimates
per second and latency percentiles; then the RSS slope over the second half of the windows (MB/min, a
least-squares line; the final write of the outputs left out) and the latency p95 of the first and last windows:
flat means the slope is near zero and the p95 stays.
Writes benchmarks/results/soak.json (the default).
"""
from __future__ import annotations

import argparse
import math
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stereo_rig.core.jsonio import write_json  # noqa: E402
from stereo_rig.dive.dvl import velocity_message  # noqa: E402
from visnav.devices.emulators import AutopilotEmulator, TcpEmulator, a50_json_items, autopilot_items  # noqa: E402

IMU_HZ, DVL_HZ, SPEED_M_S = 50.0, 5.0, 0.4


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _proc(pid: int) -> tuple[float, float]:
    """(RSS MB, CPU seconds) of process `pid`."""
    with open(f"/proc/{pid}/status") as f:
        rss_kb = next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return rss_kb / 1024.0, (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _watch(pid: int, samples: list, stop: threading.Event) -> None:
    start = time.monotonic()
    while not stop.wait(1.0):
        try:
            samples.append((time.monotonic() - start, *_proc(pid)))
        except (OSError, StopIteration):
            return


def soak(seconds: float, window_s: float = 10.0) -> dict:
    """Run the soak for `seconds`; its figures."""
    n = int(seconds * IMU_HZ)
    t_boot = 100.0 + np.arange(n) / IMU_HZ
    accel = np.tile([0.0, 0.0, -9.80665], (n, 1))
    items = autopilot_items(t_boot, accel, np.zeros((n, 3)), np.full(n, 5.0), np.tile([0.0, 0.0, math.pi / 2], (n, 1)))
    port, dvl = _free_udp_port(), TcpEmulator()
    autopilot = AutopilotEmulator(("127.0.0.1", port))
    out = Path(tempfile.mkdtemp(prefix="soak-")) / "soak.tum"
    nav = subprocess.Popen([sys.executable, "-m", "visnav.cli", "-q", "nav", "--live", "--mavlink",
                            f"udpin:127.0.0.1:{port}", "--dvl-tcp", f"127.0.0.1:{dvl.address[1]}", "--idle-s", "2",
                            "--out", str(out)], cwd=ROOT, stderr=subprocess.PIPE, text=True,
                           env={**os.environ, "PYTHONPATH": str(ROOT)})
    samples, stop = [], threading.Event()
    watcher = threading.Thread(target=_watch, args=(nav.pid, samples, stop), daemon=True)
    watcher.start()

    def start_all():                     # the navigation has connected to the A50: everything starts together
        now = time.time()
        autopilot.start(items)
        return a50_json_items([velocity_message(now + k / DVL_HZ, [SPEED_M_S, 0.0, 0.0], True, 3.0, 0.002,
                                                np.eye(3) * 1e-5, since_last_s=1 / DVL_HZ)
                               for k in range(int(seconds * DVL_HZ))])
    dvl.start(start_all)
    _, err = nav.communicate(timeout=seconds + 120)
    stop.set()
    autopilot.close()
    if nav.returncode != 0:
        raise RuntimeError(f"visnav nav --live failed ({nav.returncode}): {err}")
    latency = autopilot.estimate_latency_s()
    return summarise(np.array(samples), latency, seconds, window_s)


def summarise(samples: np.ndarray, latency: np.ndarray, seconds: float, window_s: float) -> dict:
    """Per-window figures and the flatness measures from (t_s, rss_mb, cpu_s) samples and (receipt time s,
    latency s) pairs of the estimates."""
    t0 = latency[0, 0] if len(latency) else 0.0
    windows = []
    for start in np.arange(0.0, seconds, window_s):
        s = samples[(samples[:, 0] >= start) & (samples[:, 0] < start + window_s)]
        lat = latency[(latency[:, 0] - t0 >= start) & (latency[:, 0] - t0 < start + window_s), 1] * 1e3
        if len(s) < 2 or not len(lat):
            continue
        windows.append({"t_s": round(float(start), 1), "rss_mb": round(float(s[-1, 1]), 2),
                        "cpu_percent": round(100.0 * float((s[-1, 2] - s[0, 2]) / (s[-1, 0] - s[0, 0])), 1),
                        "estimates_per_s": round(len(lat) / window_s, 2),
                        "latency_p50_ms": round(float(np.percentile(lat, 50)), 2),
                        "latency_p95_ms": round(float(np.percentile(lat, 95)), 2),
                        "latency_max_ms": round(float(lat.max()), 2)})
    half = [(w["t_s"], w["rss_mb"]) for w in windows[len(windows) // 2:]]       # the final write left out
    slope = float(np.polyfit(*np.array(half).T, 1)[0] * 60.0) if len(half) >= 3 else math.nan
    return {"seconds": seconds, "rates_hz": {"imu": IMU_HZ, "dvl": DVL_HZ, "pressure": IMU_HZ / 5,
                                            "attitude": IMU_HZ / 5, "estimates": 10.0},
            "estimates": int(len(latency)), "rss_mb": {"start": round(float(samples[0, 1]), 2),
                                                      "end": round(float(samples[-1, 1]), 2),
                                                      "max": round(float(samples[:, 1].max()), 2)},
            "rss_slope_second_half_mb_per_min": round(slope, 3),
            "latency_p95_ms_first_last": [windows[0]["latency_p95_ms"], windows[-1]["latency_p95_ms"]] if windows else [],
            "windows": windows, "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--window-s", type=float, default=30.0)
    parser.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" / "soak.json")
    args = parser.parse_args(argv)
    result = soak(args.minutes * 60.0, args.window_s)
    write_json(result, args.json)
    print({k: result[k] for k in ("estimates", "rss_mb", "rss_slope_second_half_mb_per_min",
                                  "latency_p95_ms_first_last")})
    return 0


if __name__ == "__main__":
    sys.exit(main())
