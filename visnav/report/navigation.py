"""The navigation sections: the aided INS trajectory (OUT/nav) coloured by aiding source, and its position
3-sigma against the error when the truth is known. The figures are those of `visnav nav --report`."""
from __future__ import annotations

from stereo_rig.core.trajectory import read_tum
from visnav.nav.evaluate import position_errors
from visnav.nav.report import aiding_figure, depth_figure, sigma_figure, source_at, trajectory_figure
from visnav.nav.run import read_sigma_csv
from visnav.report.inputs import ReportError, Run, read_json, require
from visnav.report.page import Section, esc, figure_img, table

TRAJECTORY, TIMELINE, SIGMA, NAV_REPORT = ("nav/trajectory.tum", "nav/trajectory.nav.json",
                                           "nav/trajectory.cov.csv", "nav/report.json")


def _timeline(run: Run) -> tuple[dict, list[tuple[float, str]]]:
    path = run.path(TIMELINE)
    doc = read_json(path)
    require(doc, path, "mode", "timeline")
    try:
        return doc, [(float(e["t_s"]), str(e["source"])) for e in doc["timeline"]]
    except (KeyError, TypeError, ValueError):
        raise ReportError(f"{path}: key 'timeline' must be a list of {{t_s, source}}") from None


def trajectory_section(run: Run) -> Section:
    """Top view and depth profile coloured by the active aiding source, the truth in grey, the aiding timeline."""
    title = "Trajectory"
    reason = run.absent("nav", TRAJECTORY) or run.absent("nav", TIMELINE)
    if reason:
        return Section(title, skipped=reason)
    traj = read_tum(run.path(TRAJECTORY))
    doc, timeline = _timeline(run)
    source = source_at(traj.t_s, timeline)
    truth = run.truth
    figures = [figure_img(trajectory_figure(traj.position_m, source, None if truth is None else truth.position_m,
                                            f"top view, aiding {doc['mode']}"), "trajectory top view"),
               figure_img(depth_figure(traj.t_s, traj.position_m, source,
                                       None if truth is None else (truth.t_s, truth.position_m)), "depth profile"),
               figure_img(aiding_figure(traj.t_s, source), "active aiding source")]
    shares = doc.get("time_per_source_s", {})
    rows = [[name, seconds] for name, seconds in shares.items() if seconds]
    notes = "".join(f"<li>{esc(n)}</li>" for n in doc.get("notes", []))
    return Section(title, f"<p>{len(traj)} poses over {traj.t_s[-1] - traj.t_s[0]:.1f} s, "
                          f"{'with' if truth is not None else 'without'} the truth (grey).</p>"
                   + figures[0] + figures[1] + figures[2] + table(["aiding source", "time (s)"], rows)
                   + (f"<p>Notes of the filter:</p><ul>{notes}</ul>" if notes else ""))


def uncertainty_section(run: Run) -> Section:
    """The position 3-sigma (north, east, down) over time with |error| against the truth when known, and the
    figures against the truth of nav/report.json."""
    title = "Position error and 3 sigma"
    reason = run.absent("nav", TRAJECTORY) or run.absent("nav", SIGMA) or run.absent("nav", TIMELINE)
    if reason:
        return Section(title, skipped=reason)
    traj = read_tum(run.path(TRAJECTORY))
    t_s, sigma = read_sigma_csv(run.path(SIGMA))
    if len(t_s) != len(traj):
        raise ReportError(f"{run.path(SIGMA)}: {len(t_s)} rows for the {len(traj)} poses of {run.path(TRAJECTORY)}")
    _, timeline = _timeline(run)
    error = None
    if run.truth is not None:   # without GPS the filter does not know its start: errors from the start
        align = "gps" not in {source for _, source in timeline}
        error = position_errors(traj.t_s, traj.position_m, run.truth.t_s, run.truth.position_m, align_start=align)
    body = figure_img(sigma_figure(t_s, sigma[:, :3], error), "position 3 sigma and error")
    against = read_json(run.path(NAV_REPORT)).get("against_truth") if run.path(NAV_REPORT).exists() else None
    if against:
        keys = ("horizontal_error_mean_m", "horizontal_error_max_m", "final_horizontal_error_m",
                "depth_error_rms_m", "drift_percent_of_distance", "nees_mean")
        rows = [[k, against[k]] for k in keys if against.get(k) is not None]
        rows += [[f"inside 3 sigma, {axis}", share] for axis, share in against.get("containment_3sigma", {}).items()]
        body += table(["against the truth", "value"], rows)
    return Section(title, body)
