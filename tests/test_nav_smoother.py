"""The RTS smoother over the forward filter: the future corrects the past, its covariance stays honest, and
`visnav nav --smooth` writes both trajectories."""
import json

import numpy as np
import pytest

from stereo_rig.core.trajectory import read_tum
from visnav.cli import main
from visnav.nav.evaluate import position_errors
from visnav.nav.navigate import navigate
from visnav.nav.synthetic import SensorGrade, matched_config, simulate, transect_motion, write_dive


@pytest.fixture(scope="module")
def gap_run():
    """A 60 m transect whose DVL is out of range in its middle third, navigated without vision (inertial through
    the gap): the case where the DVL after the gap tells the most about the gap."""
    run = simulate(transect_motion(length_m=60.0), 20.0, SensorGrade(), seed=1, sensors=("dvl", "vision", "depth", "mag"))
    return run, navigate(run.streams, run.mounts, matched_config(), "dvl", smooth=True)


def _horizontal(res_t, p, run):
    return np.linalg.norm(position_errors(res_t, p, run.truth_t_s, run.truth_p_n)[:, :2], axis=1)


def test_the_smoother_bridges_an_inertial_gap_with_what_came_after(gap_run):
    run, res = gap_run
    f = _horizontal(res.t_s, res.p_n, run)
    s = _horizontal(res.t_s, res.smoothed.p_n, run)
    assert f.max() > 2.0                                # the forward filter drifts through the gap...
    assert s.max() < f.max() / 3                        # ...the smoother uses the DVL after it
    assert s[-1] == pytest.approx(f[-1])                # at the end both know the same
    assert np.allclose(res.smoothed.p_n[-1], res.p_n[-1])


def test_the_smoothed_covariance_is_smaller_and_contains_the_error(gap_run):
    run, res = gap_run
    sm = res.smoothed
    assert np.all(sm.sigma[:, :3] <= res.sigma[:, :3] * (1 + 1e-6) + 1e-9)
    assert sm.sigma[len(sm.sigma) // 2, 0] < 0.5 * res.sigma[len(sm.sigma) // 2, 0]
    err = position_errors(res.t_s, sm.p_n, run.truth_t_s, run.truth_p_n)
    assert (np.abs(err) <= 3 * sm.sigma[:len(err), :3]).all(axis=1).mean() >= 0.95
    assert np.allclose(sm.cov_p[:, [0, 1, 2], [0, 1, 2]], sm.sigma[:, :3] ** 2)


def test_smoothing_leaves_the_forward_filter_as_it_is(gap_run):
    run, res = gap_run
    plain = navigate(run.streams, run.mounts, matched_config(), "dvl")
    assert plain.smoothed is None and np.array_equal(plain.p_n, res.p_n)


def test_cli_smooth_writes_the_smoothers_and_the_filters_trajectories(tmp_path):
    run = simulate(transect_motion(length_m=20.0), 20.0, seed=5, sensors=("dvl", "vision", "depth", "mag"))
    dive = write_dive(run, tmp_path / "dive", vision_csv=None)
    out = tmp_path / "nav.tum"
    assert main(["nav", str(dive), "--out", str(out), "--aiding", "dvl", "--smooth", "--report", str(tmp_path / "r")]) == 0
    smoothed, forward = read_tum(out), read_tum(tmp_path / "nav.filter.tum")
    assert len(smoothed) == len(forward) and not np.allclose(smoothed.position_m, forward.position_m)
    assert (tmp_path / "nav.filter.cov.csv").exists()
    summary = json.loads((tmp_path / "nav.nav.json").read_text())
    assert summary["smoothed"] and summary["smoothed_max_sigma_m"][0] < summary["filter_max_sigma_m"][0]
    report = json.loads((tmp_path / "r/report.json").read_text())
    assert report["against_truth"]["horizontal_error_max_m"] < report["against_truth_filter"]["horizontal_error_max_m"]
