"""`visnav sim SCENARIO.toml --out DIVE_DIR`: simulate a dive with ground truth into a dive folder."""
from __future__ import annotations

import argparse

from visnav.sim.scenario import load_scenario
from visnav.sim.simulate import Progress, simulate


def sim_command(args) -> int:
    """`visnav sim`: see the sub-command's help."""
    scenario = load_scenario(args.scenario)
    if args.seed is not None:
        scenario = scenario.with_seed(args.seed)
    if args.no_errors:
        scenario = scenario.without_errors()
    summary = simulate(scenario, args.out, overwrite=args.overwrite, progress=Progress())
    print(summary.line())
    return 0


def add_sim(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav sim`."""
    parser.epilog = ("example:\n  visnav sim configs/scenarios/demo.toml --out out/demo-dive\n"
                     "  visnav sim configs/scenarios/tank.toml --out out/tank --seed 3 --overwrite")
    parser.add_argument("scenario", metavar="SCENARIO.toml", help="scenario file (see configs/scenarios/)")
    parser.add_argument("--out", required=True, metavar="DIVE_DIR",
                        help="dive folder to write (must be new or empty, see --overwrite)")
    parser.add_argument("--seed", type=int, metavar="N", help="sensor-error seed instead of [dive].seed")
    parser.add_argument("--no-errors", action="store_true",
                        help="ideal sensors: every noise, bias, scale factor and misalignment set to zero")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dive folder at --out")
    parser.set_defaults(run=sim_command)


PARSERS = {"sim": add_sim}
