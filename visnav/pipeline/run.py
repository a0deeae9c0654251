"""Run a dive through the stages of visnav.pipeline.stages, in their order, into one output folder.

Each stage runs when the dive has its inputs (else it is skipped, with the reason) and is taken from the
cache when its folder holds a stamp with the same key (visnav.pipeline.cache): rerun after a kill, only
what is missing or changed runs again. A stage that fails is recorded with its error and the later
stages that do not need it still run. The folder gets a log file (process.log), the report
(report.html) and, written last, the manifest (outputs.json: every file with its stage and checksum, every
stage's inputs with checksums, the versions and the configuration used), which marks the folder complete.
An output folder belongs to one dive (.dive.json) and is locked while it is written (stereo_rig.core.files).
"""
from __future__ import annotations

import dataclasses
import json
import logging
import platform
import shutil
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Iterator

from stereo_rig.core.files import LOCK_NAME, FolderLock
from stereo_rig.dive.info import Dive
from stereo_rig.core.jsonio import write_json
from visnav.pipeline import cache
from visnav.pipeline.settings import ProcessSettings
from visnav.pipeline.stages import STAGES, DiveRun, Stage, StageConfigs
from stereo_rig.core.errors import VisnavError

log = logging.getLogger(__name__)
MANIFEST = "outputs.json"
OWNER = ".dive.json"
LOG_FILE = "process.log"
MAX_DIVES_AT_ONCE = 4
PACKAGES = ("underwater-visnav", "numpy", "scipy", "opencv-contrib-python-headless", "open3d", "gtsam",
            "pycolmap", "filterpy", "laspy", "rasterio")
PROJECT_PACKAGES = ("stereo_rig", "recon", "visnav")


class ProcessError(VisnavError):
    """An output folder that cannot be used for this dive (another dive's, locked, not ours)."""


@dataclass(frozen=True)
class ProcessOptions:
    """How `visnav process` runs: settings, worker processes or a Dask scheduler, overwrite, progress bars."""
    settings: ProcessSettings = dataclasses.field(default_factory=ProcessSettings)
    workers: int = 2
    scheduler: str | None = None
    overwrite: bool = False
    progress: bool = True


class Bars:
    """Progress bars (tqdm, on stderr; off when stderr is not a terminal or when disabled) of the running stage."""

    def __init__(self, enabled: bool):
        self.enabled, self.open = enabled, []

    def __call__(self, label: str, total: int | None):
        from tqdm import tqdm

        bar = tqdm(total=total, desc=label, unit="", leave=False, file=sys.stderr, mininterval=0.5,
                   disable=None if self.enabled else True)
        self.open.append(bar)

        def update(done: int) -> None:
            bar.update(done - bar.n)
        return update

    def close(self) -> None:
        for bar in self.open:
            bar.close()
        self.open.clear()


class _Warnings(logging.Handler):
    """Collects the warnings logged while a stage runs."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages: list[str] = []
        self.addFilter(_this_thread())

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def run_stage(stage: Stage, run: DiveRun, stamps: dict[str, dict]) -> dict:
    """Run, reuse or skip one stage; returns its record for the manifest (and fills run.done and stamps)."""
    reason = stage.skip(run)
    if reason is not None:
        log.info(f"{stage.name}: skipped: {reason}")
        shutil.rmtree(run.out / stage.name, ignore_errors=True)         # an earlier run's products, now stale
        return {"name": stage.name, "status": "skipped", "reason": reason, "seconds": 0.0, "warnings": []}
    folder = run.out / stage.name
    inputs = {f"dive/{k}": v for k, v in cache.tree_checksums(run.dive.folder, stage.reads).items()}
    for used in stage.uses:
        inputs |= {f"{used}/{k}": v for k, v in stamps.get(used, {}).get("files", {}).items()}
    inputs |= {f"given/{s}/{n}": cache.file_checksum(p) for (s, n), p in run.given.items() if s in stage.uses}
    key = cache.stage_key(stage.name, stage.settings(run), inputs)
    stamp = cache.read_stamp(folder, key)
    if stamp is None:
        stamp = _execute(stage, run, folder, key, inputs)
        if stamp is None:
            return {"name": stage.name, "status": "failed", "reason": run.failures[stage.name], "seconds": 0.0,
                    "warnings": []}
        status = "done"
    else:
        log.info(f"{stage.name}: unchanged since the last run (cached)")
        status = "cached"
    run.done[stage.name], stamps[stage.name] = folder, stamp
    return {"name": stage.name, "status": status, "reason": None, "seconds": stamp["seconds"],
            "warnings": stamp["warnings"], "summary": stamp["summary"], "inputs": inputs}


def _execute(stage: Stage, run: DiveRun, folder: Path, key: str, inputs: dict) -> dict | None:
    """Run the stage into an emptied folder; its stamp, or None when it failed (the reason in run.failures)."""
    cache.clear(folder)
    log.info(f"{stage.name}: running")
    warnings, started = _Warnings(), time.perf_counter()
    logging.getLogger().addHandler(warnings)
    try:
        summary = stage.run(run, folder)
    except (VisnavError, OSError) as exc:
        log.error(f"{stage.name}: failed: {exc}")
        run.failures[stage.name] = str(exc)
        return None
    finally:
        logging.getLogger().removeHandler(warnings)
        run.progress.close()
    record = {"stage": stage.name, "seconds": round(time.perf_counter() - started, 2), "summary": summary,
              "warnings": warnings.messages, "inputs": inputs}
    return cache.write_stamp(folder, key, record)


def run_chain(run: DiveRun, names: tuple[str, ...] | None = None) -> tuple[list[dict], dict[str, dict]]:
    """The stages `names` (default: all) of STAGES in their order on `run`, each into run.out/STAGE; returns
    their records and stamps."""
    stamps: dict[str, dict] = {}
    return [run_stage(s, run, stamps) for s in STAGES if names is None or s.name in names], stamps


def _report(run: DiveRun, records: list[dict]) -> dict:
    """Write OUT/report.html (visnav.report) of the stages' records; returns the report's own record."""
    from stereo_rig.dive.info import TRUTH
    from visnav.report import write_report

    started = time.perf_counter()
    try:
        write_report(run.out, records, run.dive.path(TRUTH) if run.dive.has(TRUTH) else None, run.dive.info.name)
    except (VisnavError, OSError) as exc:
        log.error(f"report: failed: {exc}")
        return {"name": "report", "status": "failed", "reason": str(exc), "seconds": 0.0, "warnings": []}
    return {"name": "report", "status": "done", "reason": None, "seconds": round(time.perf_counter() - started, 2),
            "warnings": []}


def versions() -> dict:
    """Python and the versions of the packages the results depend on."""
    found = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return found


def manifest(run: DiveRun, records: list[dict], stamps: dict[str, dict], seconds: float) -> dict:
    """outputs.json: the dive, every stage's record, every file with its stage and checksum, the versions and
    the configuration used."""
    files = [{"path": f"{name}/{rel}", "stage": name, "checksum": checksum}
             for name, stamp in stamps.items() for rel, checksum in stamp["files"].items()]
    for extra, stage in (("report.html", "report"), (LOG_FILE, "process")):
        if (run.out / extra).is_file():
            files.append({"path": extra, "stage": stage, "checksum": cache.file_checksum(run.out / extra)})
    configuration = {"process": dataclasses.asdict(run.settings)}
    configuration |= {name: dataclasses.asdict(getattr(run.configs, name)) for name in ("stereo", "nav", "sonar", "map")}
    return {"format": "visnav-process/1", "complete": True,
            "dive": {"name": run.dive.info.name, "path": str(run.dive.folder.resolve())},
            "stages": records, "files": files, "versions": versions(), "configuration": configuration,
            "workers": run.workers, "scheduler": run.scheduler, "seconds": round(seconds, 2)}


def _claim(out: Path, dive: Dive, overwrite: bool) -> None:
    """Make `out` this dive's output folder: refused when it holds another dive's outputs or other files,
    unless `overwrite` (which empties it; the dive folder itself is kept when it lies inside)."""
    owner = {"dive": str(dive.folder.resolve()), "name": dive.info.name}
    keep = {dive.folder.resolve()}
    present = [p for p in out.iterdir() if p.resolve() not in keep and p.name != LOCK_NAME] if out.is_dir() else []
    try:
        previous = json.loads((out / OWNER).read_text())
    except (OSError, ValueError):
        previous = None
    if present and previous != owner:
        if not overwrite:
            whose = f"the outputs of dive {previous.get('dive')}" if isinstance(previous, dict) else "other files"
            raise ProcessError(f"{out}: holds {whose}; choose another --out or pass --overwrite to replace them")
        for p in present:
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    if previous != owner:
        write_json(owner, out / OWNER)


@contextmanager
def _debug_records() -> Iterator[None]:
    """The three packages' loggers pass debug records (to the log files); stderr keeps its handler's level."""
    loggers = [logging.getLogger(name) for name in PROJECT_PACKAGES]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.DEBUG)
    try:
        yield
    finally:
        for logger, level in zip(loggers, levels):
            logger.setLevel(level)


def _this_thread() -> logging.Filter:
    """A filter passing the records of the calling thread only (dives processed side by side each log their own)."""
    ident = threading.get_ident()
    record_filter = logging.Filter()
    record_filter.filter = lambda record: record.thread == ident
    return record_filter


@contextmanager
def _log_file(path: Path) -> Iterator[None]:
    """What the three packages log in this thread, debug messages included, also goes to `path`, with times."""
    handler = logging.FileHandler(path, mode="a", encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    handler.addFilter(_this_thread())
    loggers = [logging.getLogger(name) for name in PROJECT_PACKAGES]
    for logger in loggers:
        logger.addHandler(handler)
    try:
        with _debug_records():
            yield
    finally:
        for logger in loggers:
            logger.removeHandler(handler)
        handler.close()


def process_dive(dive_dir: str | Path, out: str | Path, options: ProcessOptions = ProcessOptions(),
                 configs: StageConfigs | None = None, pool=None) -> dict:
    """Every stage the dive's data allows, into `out`; returns the manifest (also written to out/outputs.json).
    `pool`: visnav.parallel.Workers to run the per-pair work on (default: the map stage opens its own)."""
    dive, out = Dive(dive_dir), Path(out)
    started = time.perf_counter()
    with FolderLock(out):
        _claim(out, dive, options.overwrite)
        (out / MANIFEST).unlink(missing_ok=True)
        with _log_file(out / LOG_FILE):
            run = DiveRun(dive, out, options.settings, configs or StageConfigs.defaults(), Bars(options.progress),
                          options.workers, options.scheduler, pool)
            records, stamps = run_chain(run)
            records.append(_report(run, records))
            doc = manifest(run, records, stamps, time.perf_counter() - started)
        write_json(doc, out / MANIFEST)
    return doc


def process_dives(dive_dirs: list[str | Path], out: str | Path, options: ProcessOptions = ProcessOptions()) -> list[dict]:
    """Each dive into out/<its folder name> (with its own manifest and report); one dive goes into `out` itself.
    Several dives run side by side (as many as the workers have slots, up to MAX_DIVES_AT_ONCE, for the memory
    each holds here), their per-pair work and their tiles
    on one set of workers, so that one dive's tiles fuse while another's pairs are matched."""
    dive_dirs = [Path(d) for d in dive_dirs]
    if len(dive_dirs) == 1:
        return [process_dive(dive_dirs[0], out, options)]
    names = [d.resolve().name for d in dive_dirs]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ProcessError(f"two dive folders are named {twice[0]!r}: their outputs would share {Path(out) / twice[0]}")
    from visnav.parallel import open_workers

    configs = StageConfigs.defaults()
    with open_workers(options.workers, options.scheduler) as pool, _debug_records(), \
            ThreadPoolExecutor(min(len(dive_dirs), pool.slots, MAX_DIVES_AT_ONCE)) as dives:
        runs = [dives.submit(process_dive, d, Path(out) / n, options, configs, pool) for d, n in zip(dive_dirs, names)]
        return [r.result() for r in runs]
