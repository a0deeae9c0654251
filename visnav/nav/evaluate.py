"""A navigation result against truth: errors, consistency (NEES, 3-sigma containment), switching jumps.

Pure maths, no I/O. Positions are compared at the result's times (truth interpolated linearly). With
`align_start`, both trajectories are shifted to start at the same horizontal position (for runs whose
start position is not known to the filter: no GPS and no surveyed start).
"""
from __future__ import annotations

import numpy as np

from stereo_rig.core.trajectory import associate
from visnav.nav.navigate import NavResult


def path_length_m(p_n: np.ndarray) -> float:
    """Horizontal length of a path (m)."""
    return float(np.sum(np.linalg.norm(np.diff(p_n[:, :2], axis=0), axis=1)))


def position_errors(t_s, p_n, truth_t_s, truth_p_n, align_start: bool = False) -> np.ndarray:
    """Estimate p_n (N,3) NED at times t_s (N,) minus truth, m, at the times inside the truth's span."""
    inside, truth_p = associate(t_s, truth_t_s, truth_p_n)
    err = p_n[inside] - truth_p
    if align_start:
        err[:, :2] -= err[0, :2]
    return err


def consistency(result: NavResult, err: np.ndarray) -> dict:
    """3-sigma containment per axis and the position NEES (mean; 3 degrees of freedom expected)."""
    n = len(err)
    sig = result.sigma[:n, :3]
    cov = result.cov_p[:n]
    nees = np.einsum("ni,ni->n", err, np.linalg.solve(cov, err[..., None])[..., 0])
    inside = np.abs(err) <= 3 * sig
    return {"containment_3sigma": {"north": float(inside[:, 0].mean()), "east": float(inside[:, 1].mean()),
                                   "down": float(inside[:, 2].mean()), "all_axes": float(inside.all(1).mean())},
            "nees_mean": float(nees.mean()), "nees_dof": 3,
            "nees_within_chi2_99": float((nees <= 11.345).mean())}


def switch_jumps(result: NavResult, window_s: float = 2.0) -> list[dict]:
    """At each change of the active source (after the first), the horizontal position correction applied by
    the updates of the following `window_s` against 3 x the prior horizontal sigma at the change."""
    out = []
    for (t0, source), prev in zip(result.timeline[1:], result.timeline[:-1]):
        recs = [r for r in result.records if t0 <= r.t_s < t0 + window_s and r.kind != "depth"]
        if not recs:
            continue
        dp = np.sum([r.dp_n[:2] for r in recs], axis=0)
        bound = 3.0 * float(np.linalg.norm(recs[0].prior_sigma_p[:2]))
        out.append({"t_s": float(t0), "from": prev[1], "to": source, "jump_m": float(np.linalg.norm(dp)),
                    "three_sigma_m": bound, "within": bool(np.linalg.norm(dp) <= bound)})
    return out


def submerged_end_s(result: NavResult) -> float:
    """The time the run ends, or, when it ends with GPS aiding (surfaced), when that GPS aiding began: the
    end of the part that navigated without position fixes."""
    t, source = result.timeline[-1]
    return float(t) if source == "gps" and len(result.timeline) > 1 else float(result.t_s[-1])


def last_fix_left_s(result: NavResult, t_end_s: float) -> float:
    """When GPS aiding last ended before t_end_s (the start of the run when it never aided)."""
    left = [t for (t, s), (t_prev, s_prev) in zip(result.timeline[1:], result.timeline[:-1])
            if s_prev == "gps" and t <= t_end_s]
    return float(left[-1]) if left else float(result.t_s[0])


def evaluate(result: NavResult, truth_t_s, truth_p_n, align_start: bool = False, t_end_s: float | None = None) -> dict:
    """Every figure of a run against truth up to t_end_s (default: the end of the run), JSON-ready;
    'final' means at t_end_s and the distance is the truth's path length up to it."""
    err = position_errors(result.t_s, result.p_n, truth_t_s, truth_p_n, align_start)
    if t_end_s is not None:          # samples strictly before t_end_s: one at t_end_s may hold its first fix
        err = err[:max(1, int(np.searchsorted(result.t_s, t_end_s, side="left")))]
    horiz = np.linalg.norm(err[:, :2], axis=1)
    t_last = result.t_s[len(err) - 1]
    inside = (truth_t_s >= result.t_s[0]) & (truth_t_s <= t_last)
    dist = path_length_m(truth_p_n[inside])
    t_fix = last_fix_left_s(result, float(t_last))
    k_fix = min(int(np.searchsorted(result.t_s, t_fix)), len(err) - 1)
    drift = float(np.linalg.norm(err[-1, :2] - err[k_fix, :2]))
    since = (truth_t_s >= t_fix) & (truth_t_s <= t_last)
    dist_since = path_length_m(truth_p_n[since])
    return {"t_end_s": float(t_last), "distance_m": dist, "final_horizontal_error_m": float(horiz[-1]),
            # the error's growth since the last position fix (or the start): the drift of the dead reckoning
            "drift_since_last_fix_m": drift, "distance_since_last_fix_m": dist_since,
            "drift_percent_of_distance": float(100 * drift / dist_since) if dist_since > 0 else None,
            "final_error_percent_of_distance": float(100 * horiz[-1] / dist) if dist > 0 else None,
            "horizontal_error_mean_m": float(horiz.mean()), "horizontal_error_std_m": float(horiz.std()),
            "horizontal_error_max_m": float(horiz.max()), "depth_error_rms_m": float(np.sqrt(np.mean(err[:, 2] ** 2))),
            **consistency(result, err), "switch_jumps": switch_jumps(result)}
