"""`visnav nav --report DIR`: report.json (the run's summary, and figures against truth when the dive has
truth) and plots: trajectory.png (plan view coloured by the active source), sigma.png (position one-sigma
over time, with the true error when known) and aiding.png (the active source over time).
matplotlib is imported here only."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from stereo_rig.core.jsonio import write_json
from visnav.nav.evaluate import evaluate, position_errors
from visnav.nav.navigate import NavResult

COLOURS = {"gps": "tab:green", "dvl": "tab:blue", "vision": "tab:orange", "inertial": "tab:red"}
ORDER = ("inertial", "vision", "dvl", "gps")


def active_source(result: NavResult) -> np.ndarray:
    """The active source at each output time."""
    t_changes = np.array([t for t, _ in result.timeline])
    names = np.array([s for _, s in result.timeline])
    return names[np.clip(np.searchsorted(t_changes, result.t_s, side="right") - 1, 0, len(names) - 1)]


def write_report(folder, result: NavResult, nav_input, align_start: bool | None = None) -> dict:
    """Write report.json and the plots into `folder`; returns the report."""
    from visnav.nav.run import summary

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    report = summary(result, nav_input)
    truth = None
    if nav_input.truth_path is not None:
        from stereo_rig.core.trajectory import read_tum
        traj = read_tum(nav_input.truth_path)
        truth = (traj.t_s, traj.position_m)
        align = nav_input.streams.gps is None if align_start is None else align_start
        report["against_truth"] = {"start_aligned": bool(align), **evaluate(result, *truth, align_start=align)}
    write_json(report, folder / "report.json", indent=1)
    _plots(folder, result, truth, report.get("against_truth", {}).get("start_aligned", False))
    return report


def _plots(folder: Path, result: NavResult, truth, align: bool) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    src = active_source(result)
    t = result.t_s - result.t_s[0]
    fig, ax = plt.subplots(figsize=(7, 6))
    if truth is not None:
        ax.plot(truth[1][:, 1], truth[1][:, 0], color="0.6", lw=1, label="truth")
    for name in ORDER:
        sel = src == name
        if sel.any():
            keep = sel | np.r_[sel[1:], False]          # join each run of a source to the next one's start
            ax.plot(np.where(keep, result.p_n[:, 1], np.nan), np.where(keep, result.p_n[:, 0], np.nan),
                    color=COLOURS[name], lw=1.5, label=name)
    ax.set_xlabel("east (m)"), ax.set_ylabel("north (m)"), ax.set_aspect("equal", adjustable="datalim")
    ax.legend(), ax.set_title(f"trajectory, aiding {result.mode}")
    fig.savefig(folder / "trajectory.png", dpi=110), plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 4))
    for k, axis in enumerate(("north", "east", "down")):
        line, = ax.plot(t, 3 * result.sigma[:, k], lw=1, label=f"3 sigma {axis}")
        if truth is not None:
            err = position_errors(result, *truth, align_start=align)
            ax.plot(t[:len(err)], np.abs(err[:, k]), lw=0.8, ls=":", color=line.get_color(), label=f"|error| {axis}")
    ax.set_xlabel("time (s)"), ax.set_ylabel("m"), ax.set_yscale("log"), ax.legend(fontsize=7, ncol=2)
    fig.savefig(folder / "sigma.png", dpi=110), plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 2.2))
    level = np.array([ORDER.index(s) for s in src])
    ax.step(t, level, where="post", color="k", lw=1)
    ax.set_yticks(range(len(ORDER)), ORDER), ax.set_xlabel("time (s)"), ax.set_title("active aiding source")
    fig.tight_layout(), fig.savefig(folder / "aiding.png", dpi=110), plt.close(fig)
