"""Dense stereo on every Middlebury scene in ../shared/data/stereo/middlebury, against SGBM measured in the same run.

usage: python benchmarks/stereo_middlebury.py [--json FILE] [--repeats N]
Writes the `visnav stereo-bench` JSON document and prints, per scene and method, the time ratio,
bad-2 difference and density difference to SGBM (the targets: bad-2 <= SGBM's, density >= SGBM's - 0.02,
propagation time <= 10 x SGBM's).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from recon.dense import METHODS, load_stereo_config
from recon.evaluate import bench
from stereo_rig.core.jsonio import write_json

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT.parent / "shared" / "data" / "stereo" / "middlebury"


def against_sgbm(doc: dict) -> list[str]:
    """Lines comparing each method with SGBM on each scene: time ratio, bad-2 and density differences."""
    lines = [f"{'scene':12s} {'method':12s} {'time / SGBM':>12s} {'bad-2 - SGBM':>13s} {'density - SGBM':>15s}"]
    for scene in doc["scenes"]:
        sgbm = next(r for r in scene["results"] if r["method"] == "sgbm")
        for r in scene["results"]:
            if r is not sgbm:
                lines.append(f"{scene['scene']:12s} {r['method']:12s} {r['seconds'] / sgbm['seconds']:11.1f}x "
                             f"{r['bad2'] - sgbm['bad2']:+13.3f} {r['density'] - sgbm['density']:+15.3f}")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "stereo_middlebury.json"))
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    scenes = sorted(p for p in SCENES.glob("*") if (p / "scene.json").is_file())
    if not scenes:
        print(f"skipped: no Middlebury scenes in {SCENES}")
        return 0
    doc = bench(scenes, list(METHODS), load_stereo_config(), args.repeats)
    write_json(doc, args.json)
    print("\n".join(against_sgbm(doc)))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
