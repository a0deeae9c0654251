"""`visnav process DIVE_DIR... --out OUT_DIR`: every stage the dives' data allows, one explicit chain
(visnav/pipeline/stages.py), with a manifest, a report and a cache that makes a rerun resume."""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

from stereo_rig.core.config import count

log = logging.getLogger(__name__)


def summary_lines(doc: dict, out: Path) -> list[str]:
    """One screen: each stage's status, time and what it made or why not, then the warnings and the folder."""
    lines = [f"dive {doc['dive']['name']} ({doc['dive']['path']})"]
    for s in doc["stages"]:
        said = s["reason"] if s["reason"] else ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                                          for k, v in (s.get("summary") or {}).items())
        lines.append(f"  {s['name']:9s} {s['status']:8s} {s['seconds']:7.1f} s  {said}")
    warnings = [f"  {w}" for s in doc["stages"] for w in s["warnings"]]
    if warnings:
        lines += [f"{len(warnings)} warning(s):"] + warnings
    lines.append(f"outputs in {out} (report.html, outputs.json, process.log), {doc['seconds']:.0f} s")
    return lines


def process_command(args) -> int:
    """`visnav process`: see the sub-command's help."""
    from visnav.pipeline.run import ProcessOptions, process_dives
    from visnav.pipeline.settings import load_process_settings

    options = ProcessOptions(load_process_settings(args.config), args.workers, args.scheduler, args.overwrite,
                             progress=not args.no_progress)
    docs = process_dives(args.dives, args.out, options)
    outs = [Path(args.out)] if len(docs) == 1 else [Path(args.out) / Path(d).resolve().name for d in args.dives]
    for doc, out in zip(docs, outs):
        for line in summary_lines(doc, out):
            log.info(line)
    return 1 if any(s["status"] == "failed" for doc in docs for s in doc["stages"]) else 0


def add_process(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav process`."""
    parser.epilog = ("example:\n  visnav process out/demo/dive --out out/demo/process\n"
                     "  visnav process dives/2026-06-01_* --out out/season --workers 2\n"
                     "  visnav process DIVE --out OUT --scheduler tcp://10.0.0.5:8786")
    parser.add_argument("dives", nargs="+", metavar="DIVE_DIR", help="dive folders (dive.toml, stereo/, nav/, sonar/)")
    parser.add_argument("--out", required=True, metavar="OUT_DIR",
                        help="output folder (one sub-folder per dive when several are given)")
    parser.add_argument("--config", metavar="FILE", help="pipeline settings TOML (default: configs/process.toml)")
    parser.add_argument("--workers", type=count.arg_type(int), default=2, metavar="N",
                        help="worker processes for the per-pair work (default: %(default)s)")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="a Dask distributed scheduler to run the per-pair "
                        "work on (e.g. tcp://host:8786) instead of local worker processes")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace what OUT_DIR holds when it is another dive's output or other files")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(run=process_command)


PARSERS = {"process": add_process}
