"""`visnav map` on worker processes: pairs per second against the number of workers, memory per worker.

Dive: configs/scenarios/survey.toml cut to one line at 320x240 px (focal 250 px), 2 Hz, 2 m over the wreck and
rocks, no silt cloud and no sonar, at two line lengths (a short and a 3 x longer dive). Each map runs with the
true trajectory, `--refine none` (the refinement is sequential, in the parent: what is measured here is the
part that runs on the workers) and the default tiles, on N local worker processes (visnav/parallel.py).
Measured per run: pairs per second from images to the written map, the pair stage's wall time (depth of every
pair; `fusion.register_s` of map.json) and the tiles' fusion; the resident memory (RSS) of each worker
process and of the parent, sampled every 0.2 s over the run (psutil), its peak reported per worker; the
workers' CPU seconds and their share of a core each over the run (`worker_cpu_share`: 1.0 when every worker
had a core of its own), and the machine's 1-minute load average before and after: on a shared machine the
rates are only as good as the CPU the workers got.
Writes benchmarks/results/map_workers.json.
usage: python benchmarks/map_workers.py [--workers 1 2] [--lengths 4 12] [--work DIR] [--json PATH]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from visnav.mapping.config import load_map_config                     # noqa: E402
from visnav.mapping.run import MapRequest, map_dive                   # noqa: E402
from visnav.sim.scenario import scenario_from_dict                    # noqa: E402
from visnav.sim.simulate import Progress, simulate                    # noqa: E402
from stereo_rig.core.files import write_text_atomic                   # noqa: E402

SURVEY = ROOT / "configs" / "scenarios" / "survey.toml"
CAPTURE_START_S = 16.0            # survey.toml: the first line starts after the descent and the transit


def line_survey(length_m: float) -> dict:
    """survey.toml as one line of `length_m` at 320x240 px, without the silt cloud and the sonar."""
    doc = tomllib.loads(SURVEY.read_text())
    doc["dive"]["name"] = f"line-{length_m:g}m"
    doc["trajectory"].update(n_lines=1, line_length_m=length_m)
    speed = doc["trajectory"]["speed_m_s"]
    doc["stereo"].update(image_size_px=[320, 240], focal_px=250.0,
                         capture_window_s=[CAPTURE_START_S, CAPTURE_START_S + length_m / speed])
    doc["turbidity"]["segments"] = []
    for sensor in ("sonar", "gps"):
        doc.pop(sensor, None)
    return doc


def dive_folder(work: Path, length_m: float) -> Path:
    doc = line_survey(length_m)
    folder = work / doc["dive"]["name"]
    if not (folder / "stereo" / "frames.csv").is_file():
        simulate(scenario_from_dict(doc, doc["dive"]["name"]), folder, overwrite=True, progress=Progress(enabled=False))
    return folder


class MemorySampler:
    """Peak RSS (bytes) of this process and of each worker process (its children but multiprocessing's
    resource tracker), and each worker's CPU seconds (user + system), sampled every `period_s` in a thread
    while the block runs."""

    def __init__(self, period_s: float = 0.2):
        import psutil

        self.psutil, self.period_s = psutil, period_s
        self.me = psutil.Process()
        self.workers: dict[int, int] = {}
        self.cpu_s: dict[int, float] = {}
        self.parent = 0
        self._stop = threading.Event()

    def _sample(self) -> None:
        while not self._stop.is_set():
            self.parent = max(self.parent, self.me.memory_info().rss)
            for child in self.me.children(recursive=True):
                try:
                    if "resource_tracker" in " ".join(child.cmdline()):
                        continue
                    self.workers[child.pid] = max(self.workers.get(child.pid, 0), child.memory_info().rss)
                    times = child.cpu_times()
                    self.cpu_s[child.pid] = times.user + times.system
                except self.psutil.Error:
                    continue
            self._stop.wait(self.period_s)

    def __enter__(self) -> "MemorySampler":
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


def run(dive: Path, out: Path, workers: int, config) -> dict:
    request = MapRequest(dive, out, dive / "truth" / "trajectory.tum", refine="none", workers=workers)
    t0, load_before = time.perf_counter(), os.getloadavg()[0]
    with MemorySampler() as memory:
        doc = map_dive(request, config)
    seconds = time.perf_counter() - t0
    mib = lambda b: round(b / 2 ** 20, 1)
    fusion = doc["fusion"]
    return {"workers": workers, "pairs": doc["pairs"], "pairs_fused": doc["pairs_fused"], "tiles": fusion["tiles"],
            "seconds": round(seconds, 2), "pairs_per_s": round(doc["pairs"] / seconds, 3),
            "pair_stage_s": round(fusion["register_s"], 2), "pair_stage_pairs_per_s": round(doc["pairs"] / fusion["register_s"], 3),
            "fusion_s": round(fusion["fusion_s"], 2), "max_tile_memory_mib": mib(fusion["max_tile_memory_bytes"]),
            "worker_peak_rss_mib": sorted(mib(b) for b in memory.workers.values()),
            "parent_peak_rss_mib": mib(memory.parent),
            "worker_cpu_s": round(sum(memory.cpu_s.values()), 2),
            "worker_cpu_share": round(sum(memory.cpu_s.values()) / (workers * seconds), 2),   # of a core each
            "load_average": [round(load_before, 2), round(os.getloadavg()[0], 2)]}   # the machine's, before and after


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts to time (default: 1 2)")
    parser.add_argument("--lengths", type=float, nargs=2, default=[4.0, 12.0], metavar=("SHORT", "LONG"),
                        help="line lengths of the short and the long dive, m (default: 4 12)")
    parser.add_argument("--work", default=str(ROOT / "out" / "bench" / "map_workers"), help="dives and maps go here")
    parser.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "map_workers.json"))
    args = parser.parse_args()
    work, config = Path(args.work), load_map_config()
    short, long = (dive_folder(work, length) for length in args.lengths)
    result = {"machine": {"cpu_count": os.cpu_count()}, "scenario": "survey.toml, one line, 320x240 px at 2 Hz",
              "throughput": [], "memory": []}
    for n in args.workers:                       # the long dive on 1, 2, ... workers
        row = {"line_length_m": args.lengths[1], **run(long, work / f"long_{n}w", n, config)}
        result["throughput"].append(row)
        print(f"{n} workers: {row}")
    n = max(args.workers)
    result["memory"] = [{"line_length_m": args.lengths[0], **run(short, work / f"short_{n}w", n, config)},
                        next(r for r in result["throughput"] if r["workers"] == n)]
    print(f"memory, short dive: {result['memory'][0]}")
    write_text_atomic(args.json, json.dumps(result, indent=1, allow_nan=False) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
