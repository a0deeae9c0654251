"""Faults in the middle of a command: SIGINT and SIGKILL at random points (a random delay, or the K-th write
into its outputs) and a disk that fills up (ENOSPC at the K-th write), for `visnav sim`, `capture`, `nav`,
`sonar export`, `stereo` and `process` (subprocesses, seeded). After each fault every output present is
complete (byte for byte the uninterrupted run's, and read by the reader of its kind) or absent, a full disk is
one line naming the file, and a rerun into the same place finishes the job (`process` resumes from its
cache) and leaves no temporary file behind. VISNAV_FAULT_POINTS=N (default 3) faults per command."""
from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from fault_checks import check_readable, debris, digest, outputs, visnav
from stereo_rig.dive.pairs import PairReader
from visnav.sim.scenario import scenario_from_dict
from visnav.sim.simulate import Progress, simulate

SCENARIO = """
[dive]
name = "faults"
start_time_s = 1767225600.0
seed = 3
origin_lat_lon_deg = [43.69, 7.29]
[world]
size_m = [8.0, 6.0]
depth_m = 3.0
grid_spacing_m = 0.05
wreck = false
[trajectory]
start_ne_m = [-2.0, 0.0]
survey_start_ne_m = [-2.0, 0.0]
line_length_m = 3.0
n_lines = 1
surface_s = 1.0
altitude_m = 1.5
return_home = false
[stereo]
image_size_px = [160, 120]
focal_px = 120.0
rate_hz = 1.0
capture_window_s = [5.0, 9.0]
[imu]
[dvl]
[depth]
[sonar]
range_m = 10.0
step_grad = 10
"""
PROCESS = """
[stereo]
example_pairs = 1
method = "sgbm"
[map]
method = "sgbm"
refine = "none"
"""
POINTS = int(os.environ.get("VISNAV_FAULT_POINTS", "3"))
# the faults, in turn: a signal after a random share of the reference run's time, or at a random write
FAULTS = [("INT", "time"), ("KILL", "write"), ("ENOSPC", "write"), ("KILL", "time"), ("INT", "write")]
SIGNALS = {"INT": signal.SIGINT, "KILL": signal.SIGKILL}


@dataclass(frozen=True)
class Command:
    """A command under test: its arguments for (inputs, output folder), the outputs that hold timings (read,
    not compared), whether a finished job may be run again into the same place, and what a complete job has."""
    args: Callable[[dict, Path], list[str]]
    volatile: tuple[str, ...] = ()
    repeatable: bool = True
    done: Callable[[Path], bool] = lambda out: True
    compared: bool = True
    exit_on_int: tuple[int, ...] = (130, -signal.SIGINT)     # -SIGINT: it came as the interpreter shut down
    extra: dict = field(default_factory=dict)


def _sim_done(out: Path) -> bool:
    return (out / "dive" / "manifest.json").is_file() and not (out / "dive" / ".partial").exists()


COMMANDS = {
    "sim": Command(lambda i, out: ["sim", str(i["scenario"]), "--out", str(out / "dive")], repeatable=False,
                   done=_sim_done),
    "capture": Command(lambda i, out: ["capture", "--out", str(out / "dive"), "--sim", str(i["scenario"]),
                                       "--count", "6", "--rate", "10"], compared=False,
                       exit_on_int=(0, 130, -signal.SIGINT)),
    "nav": Command(lambda i, out: ["nav", str(i["nav_dive"]), "--out", str(out / "traj.tum")],
                   volatile=("traj.nav.json",)),
    "sonar-export": Command(lambda i, out: ["sonar", "export", str(i["dive"] / "sonar" / "ping360.bin"),
                                            "--csv", str(out / "scan.csv"), "--png", str(out / "fan.png")]),
    "stereo": Command(lambda i, out: ["stereo", str(i["dive"] / "stereo/left/000002.png"),
                                      str(i["dive"] / "stereo/right/000002.png"), "--method", "sgbm",
                                      "--out", str(out)]),
    "process": Command(lambda i, out: ["process", str(i["nav_dive"]), "--out", str(out), "--workers", "1",
                                       "--no-progress", "--config", str(i["process"])], compared=False),
}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict:
    folder = tmp_path_factory.mktemp("fault-inputs")
    (folder / "scenario.toml").write_text(SCENARIO)
    (folder / "process.toml").write_text(PROCESS)
    simulate(scenario_from_dict(tomllib.loads(SCENARIO), "faults"), folder / "dive", progress=Progress(False))
    # without its pairs and sonar log for `nav` and `process` (no odometry, map, sonar mapping: seconds instead of
    # tens of seconds; tests/test_process.py kills a full `process` run)
    shutil.copytree(folder / "dive", folder / "nav-dive", ignore=shutil.ignore_patterns("stereo", "sonar",
                                                                                         "calibration.yaml"))
    return {"scenario": folder / "scenario.toml", "process": folder / "process.toml", "dive": folder / "dive",
            "nav_dive": folder / "nav-dive"}


def _snapshot(out: Path) -> dict[str, str]:
    """{relative path: sha256} of the outputs present, each read by the reader of its kind first."""
    found = outputs(out)
    for path in found.values():
        check_readable(path)
    return {rel: digest(path) for rel, path in found.items()}


def _check_fault(kind: str, run, out: Path, command: Command) -> None:
    """The exit a fault must give: killed, interrupted (130: the CLI's Ctrl-C) or one line naming the file; or
    a normal end when the fault never came or came too late to matter (the signal after the end or while the
    interpreter was already exiting; a write beyond a resumed run's last): the outputs are checked after."""
    assert "Traceback" not in run.stderr, run.stderr
    if run.hit is False or run.code == 0:
        assert run.code == 0, run.stderr
    elif kind == "ENOSPC":
        assert run.code == 1, run.stderr
        error = [line for line in run.stderr.splitlines() if ": error: " in line]
        assert len(error) == 1 and str(out) in error[0] and "No space left on device" in error[0], run.stderr
    else:
        assert run.code in ((-signal.SIGKILL,) if kind == "KILL" else command.exit_on_int), (run.code, run.stderr)


def _pairs(out: Path) -> int:
    """The pairs a capture listed (frames.csv read, and every listed pair loaded, by _snapshot); their indices
    increase."""
    stereo = out / "dive" / "stereo"
    indices = [r.index for r in PairReader(stereo).records] if (stereo / "frames.csv").is_file() else []
    assert indices == sorted(set(indices))
    return len(indices)


def _check_process(out: Path) -> None:
    """A process folder's manifest, when there, lists files that are there, unchanged."""
    from visnav.pipeline import cache
    manifest = out / "outputs.json"
    if manifest.is_file():
        for f in json.loads(manifest.read_text())["files"]:
            assert cache.file_checksum(out / f["path"]) == f["checksum"], f["path"]


@pytest.mark.parametrize("name", list(COMMANDS))
def test_a_fault_leaves_every_output_complete_or_absent_and_a_rerun_finishes(name, inputs, tmp_path):
    command, rng = COMMANDS[name], random.Random(f"faults-{name}")
    ref, out, counts = tmp_path / "ref", tmp_path / "out", tmp_path / "writes.txt"
    clean = visnav(command.args(inputs, ref), root=ref, count_writes=counts)
    assert clean.code == 0, clean.stderr
    reference, writes = {rel: digest(p) for rel, p in outputs(ref).items()}, int(counts.read_text())
    assert reference and writes > 0
    snapshots, hits = [], 0
    for kind, when in FAULTS[:POINTS]:
        if not command.repeatable and command.done(out):
            shutil.rmtree(out)                   # the last fault came too late: start again from nothing
        if when == "time":
            run = visnav(command.args(inputs, out), signal_after_s=rng.uniform(0.3, 1.0) * clean.seconds,
                         sig=SIGNALS[kind])
            hits += bool(run.hit)
        else:
            run = visnav(command.args(inputs, out), root=out, fault=kind, at_write=rng.randint(1, writes))
            hits += run.code != 0                # the chosen write came (a command that ran again may write less)
        _check_fault(kind, run, out, command)
        snapshots.append(_snapshot(out))
        if name == "capture":
            _pairs(out)
        if name == "process":
            _check_process(out)
    assert hits, "no fault reached the command while it ran"
    if not command.repeatable and command.done(out):
        shutil.rmtree(out)
    stamped = (out / "nav" / ".stage.json").is_file()
    rerun = visnav(command.args(inputs, out))
    assert rerun.code == 0, rerun.stderr
    final = _snapshot(out)
    assert not debris(out), debris(out)
    if command.compared:
        for snapshot in snapshots:
            for rel, sha in snapshot.items():
                assert rel in command.volatile or sha == reference.get(rel), f"{rel}: not the complete file"
        assert set(final) == set(reference)
        assert {k: v for k, v in final.items() if k not in command.volatile} == \
            {k: v for k, v in reference.items() if k not in command.volatile}
    if name == "capture":
        assert _pairs(out) >= 6
    if name == "process":                        # stages a fault left complete are taken from the cache
        _check_process(out)
        status = {s["name"]: s["status"] for s in json.loads((out / "outputs.json").read_text())["stages"]}
        assert status["nav"] == ("cached" if stamped else "done")


@pytest.fixture
def small_disk(tmp_path):
    """A 100 KiB tmpfs mounted for the test (root only; skipped elsewhere: the write faults above inject ENOSPC)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=100k", "tmpfs", str(mount)],
                                           capture_output=True).returncode != 0:
        pytest.skip("mounting a small tmpfs needs root")
    yield mount
    subprocess.run(["umount", str(mount)], check=True)


@pytest.mark.parametrize("name", ["nav", "stereo", "sonar-export"])
def test_a_real_full_disk_is_one_line_naming_the_file_and_leaves_whole_files(name, inputs, small_disk):
    """The kernel's ENOSPC on a full tmpfs, for Python and C writers (OpenCV, Open3D) alike."""
    run = visnav(COMMANDS[name].args(inputs, small_disk / "out"))
    assert run.code == 1, run.stderr
    _check_fault("ENOSPC", run, small_disk / "out", COMMANDS[name])
    _snapshot(small_disk / "out")
    assert not debris(small_disk)


class _Pairs:
    """A log's stereo pairs; `stop_after`: Ctrl-C comes while the next one is read."""

    def __init__(self, n: int, stop_after: int | None = None):
        self.n, self.stop_after = n, stop_after

    def __len__(self) -> int:
        return self.n

    @property
    def start_time_s(self) -> float:
        return 1767225600.0

    def __iter__(self):
        for k in range(self.n):
            if k == self.stop_after:
                raise KeyboardInterrupt
            image = np.full((24, 32), 10 * k, np.uint8)
            yield image, image, self.start_time_s + k, self.start_time_s + k


def test_an_interrupted_import_written_again_lists_each_pair_once(tmp_path):
    """An import stopped half way through its pairs (the dive stays marked `.partial`) and run again: the second
    run starts from an emptied folder, so the pair writer does not go on after the first run's pairs."""
    from stereo_rig.dive.info import Dive
    from stereo_rig.dive.manifest import IncompleteDiveError
    from visnav.importers.dive_writer import ImportedStreams, write_dive

    def streams(pairs):
        s = ImportedStreams(tmp_path / "log.bag", "rosbag", "test", 1025.0, pairs=pairs)
        for k in range(200):
            s.imu.add(1767225600.0 + 0.01 * k, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0)
        return s
    with pytest.raises(KeyboardInterrupt):
        write_dive(tmp_path / "dive", streams(_Pairs(5, stop_after=3)))
    with pytest.raises(IncompleteDiveError):
        Dive(tmp_path / "dive")
    manifest = write_dive(tmp_path / "dive", streams(_Pairs(5)))
    records = PairReader(Dive(tmp_path / "dive").path("stereo")).records
    assert [r.index for r in records] == [0, 1, 2, 3, 4] and manifest["samples"]["pairs"] == 5
