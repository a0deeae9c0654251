"""`visnav nav --report DIR`: report.json (the run's summary, and figures against truth when the dive has
truth: the smoother's when smoothed, the forward filter's as against_truth_filter) and plots: trajectory.png (plan view coloured by the active source), sigma.png (position one-sigma
over time, with the true error when known) and aiding.png (the active source over time).

The figures are built from arrays (`trajectory_figure`, `depth_figure`, `sigma_figure`, `aiding_figure`), so
the dive report (visnav.report) draws the same ones from the output files. matplotlib is imported here only,
through its object API (no pyplot, no backend).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from stereo_rig.core.jsonio import write_json
from visnav.nav.evaluate import evaluate, position_errors
from visnav.nav.navigate import NavResult

COLOURS = {"gps": "tab:green", "dvl": "tab:blue", "vision": "tab:orange", "inertial": "tab:red"}
ORDER = ("inertial", "vision", "dvl", "gps")


def source_at(t_s: np.ndarray, timeline) -> np.ndarray:
    """The active source at each time of `t_s` (s), from the timeline [(t_s, source)] of its changes."""
    t_changes = np.array([t for t, _ in timeline])
    names = np.array([s for _, s in timeline])
    return names[np.clip(np.searchsorted(t_changes, t_s, side="right") - 1, 0, len(names) - 1)]


def write_report(folder, result: NavResult, nav_input, align_start: bool | None = None) -> dict:
    """Write report.json and the plots into `folder`; returns the report."""
    from visnav.nav.run import summary

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    report = summary(result, nav_input)
    main = result.smoothed_result()          # what TRAJ.tum holds: the smoother's when smoothed
    truth = None
    if nav_input.truth_path is not None:
        from stereo_rig.core.trajectory import read_tum
        traj = read_tum(nav_input.truth_path)
        truth = (traj.t_s, traj.position_m)
        align = nav_input.streams.gps is None if align_start is None else align_start
        report["against_truth"] = {"start_aligned": bool(align), **evaluate(main, *truth, align_start=align)}
        if result.smoothed is not None:
            report["against_truth_filter"] = {"start_aligned": bool(align),
                                              **evaluate(result, *truth, align_start=align)}
    write_json(report, folder / "report.json", indent=1)
    _plots(folder, main, truth, report.get("against_truth", {}).get("start_aligned", False))
    return report


def _plots(folder: Path, result: NavResult, truth, align: bool) -> None:
    source = source_at(result.t_s, result.timeline)
    error = None if truth is None else position_errors(result.t_s, result.p_n, *truth, align_start=align)
    figures = {"trajectory.png": trajectory_figure(result.p_n, source, None if truth is None else truth[1],
                                                   f"trajectory, aiding {result.mode}"),
               "sigma.png": sigma_figure(result.t_s, result.sigma[:, :3], error),
               "aiding.png": aiding_figure(result.t_s, source)}
    for name, fig in figures.items():
        fig.savefig(folder / name, dpi=110)


def _by_source(ax, x: np.ndarray, y: np.ndarray, source: np.ndarray) -> None:
    """The line (x, y) drawn in the colour of each sample's source, each run joined to the next one's start."""
    for name in ORDER:
        sel = source == name
        if sel.any():
            keep = sel | np.r_[sel[1:], False]
            ax.plot(np.where(keep, x, np.nan), np.where(keep, y, np.nan), color=COLOURS[name], lw=1.5, label=name)


def trajectory_figure(p_n: np.ndarray, source: np.ndarray, truth_p_n: np.ndarray | None = None,
                      title: str = "trajectory"):
    """Plan view (east right, north up, m) of positions (N,3) NED coloured by the active source (N,), the
    truth's positions (M,3) NED in grey."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 6), layout="constrained")
    ax = fig.add_subplot()
    if truth_p_n is not None:
        ax.plot(truth_p_n[:, 1], truth_p_n[:, 0], color="0.6", lw=1, label="truth")
    _by_source(ax, p_n[:, 1], p_n[:, 0], source)
    ax.set_xlabel("east (m)"), ax.set_ylabel("north (m)"), ax.set_aspect("equal", adjustable="datalim")
    ax.legend(), ax.set_title(title)
    return fig


def depth_figure(t_s: np.ndarray, p_n: np.ndarray, source: np.ndarray, truth=None):
    """Depth (m, down) over time (s from t_s[0]) coloured by the active source; `truth` (t_s (M,),
    p_n (M,3) NED) in grey."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3), layout="constrained")
    ax = fig.add_subplot()
    if truth is not None:
        ax.plot(truth[0] - t_s[0], truth[1][:, 2], color="0.6", lw=1, label="truth")
    _by_source(ax, t_s - t_s[0], p_n[:, 2], source)
    ax.invert_yaxis()
    ax.set_xlabel("time (s)"), ax.set_ylabel("depth (m)"), ax.legend(fontsize=7), ax.set_title("depth profile")
    return fig


def sigma_figure(t_s: np.ndarray, sigma_m: np.ndarray, error_m: np.ndarray | None = None):
    """3 sigma (m) of north, east, down (sigma_m (N,3)) over time (s from t_s[0]), log scale; with `error_m`
    (K,3), K <= N, the absolute error against the truth over the first K times."""
    from matplotlib.figure import Figure

    t = t_s - t_s[0]
    fig = Figure(figsize=(9, 4), layout="constrained")
    ax = fig.add_subplot()
    for k, axis in enumerate(("north", "east", "down")):
        line, = ax.plot(t, 3 * sigma_m[:, k], lw=1, label=f"3 sigma {axis}")
        if error_m is not None:
            ax.plot(t[:len(error_m)], np.abs(error_m[:, k]), lw=0.8, ls=":", color=line.get_color(),
                    label=f"|error| {axis}")
    ax.set_xlabel("time (s)"), ax.set_ylabel("m"), ax.set_yscale("log"), ax.legend(fontsize=7, ncol=2)
    return fig


def aiding_figure(t_s: np.ndarray, source: np.ndarray):
    """The active source (N,) over time (s from t_s[0])."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 2.2), layout="constrained")
    ax = fig.add_subplot()
    ax.step(t_s - t_s[0], [ORDER.index(s) for s in source], where="post", color="k", lw=1)
    ax.set_yticks(range(len(ORDER)), ORDER), ax.set_xlabel("time (s)"), ax.set_title("active aiding source")
    return fig
