"""The pose chain: constant-velocity prediction over invalid motions, skipped frames, bad times."""
import numpy as np
import pytest

from stereo_rig.dive.velocities import write_velocities
from visnav.odometry.pipeline import run_odometry
from visnav.odometry.sequences import FrameError, SequenceError
from visnav.odometry.stereo import Motion, invalid_motion


def _step(dz):
    T = np.eye(4)
    T[2, 3] = dz
    return T


def _measure(bad_pairs=()):
    def measure(prev, curr):
        if curr in bad_pairs:
            return invalid_motion(5, 0, "5 matches")
        return Motion(_step(0.5 * (curr - prev)), np.eye(6) * 1e-4, 100, 120, 0.3, True, 0.8)
    return measure


def test_invalid_motion_is_predicted_at_constant_velocity(tmp_path):
    t = np.arange(5) * 0.5
    r = run_odometry(5, t, lambda i: i, _measure(bad_pairs=(2,)))
    assert np.allclose(r.poses[:, 2, 3], [0, 0.5, 1.0, 1.5, 2.0])      # frame 2 predicted at 1 m/s
    assert r.predicted == [2]
    row = r.rows[1]
    assert not row.valid and np.all(np.isnan(row.velocity)) and row.pose_source == "constant_velocity"
    assert r.rows[0].velocity[2] == pytest.approx(1.0) and r.rows[0].variance[2] == pytest.approx(4e-4)
    write_velocities(tmp_path / "v.csv", r.rows)
    lines = (tmp_path / "v.csv").read_text().splitlines()
    assert len(lines) == 5 and ",nan," in lines[2] and ",0,0.000,constant_velocity," in lines[2]


def test_skipped_frame_is_spanned_and_reported():
    notes = []

    def prepare(i):
        if i == 2:
            raise FrameError("frame 2: corrupt")
        return i
    r = run_odometry(5, np.arange(5) * 0.5, prepare, _measure(), report=notes.append)
    assert r.skipped == [(2, "frame 2: corrupt")] and any("skipped" in n for n in notes)
    assert np.allclose(r.poses[:, 2, 3], [0, 0.5, 1.0, 1.5, 2.0])
    assert len(r.rows) == 4 and r.rows[2].valid and "spans frames 1-3" in r.rows[2].note


def test_repeated_time_holds_the_pose_and_one_frame_is_an_error():
    r = run_odometry(3, np.array([0.0, 0.5, 0.5]), lambda i: i, _measure())
    assert not r.rows[1].valid and "does not follow" in r.rows[1].note and r.poses[2, 2, 3] == r.poses[1, 2, 3]
    with pytest.raises(SequenceError, match="at least 2"):
        run_odometry(1, np.zeros(1), lambda i: i, _measure())
    with pytest.raises(SequenceError, match="could be read"):
        run_odometry(3, np.arange(3.0), lambda i: (_ for _ in ()).throw(FrameError("x")), _measure())


@pytest.mark.parametrize("shift_s", [-8.0, 8.0])
def test_a_timestamp_moved_by_a_clock_glitch_is_skipped_and_never_divides_a_motion(shift_s):
    t = np.arange(8) * 0.5
    t[4] += shift_s
    notes = []
    r = run_odometry(8, t, lambda i: i, _measure(), report=notes.append)
    assert r.skipped[0][0] == 4 and "out of line with frames 3 and 5" in r.skipped[0][1]
    valid = [row for row in r.rows if row.valid]
    assert all(row.velocity[2] == pytest.approx(1.0) for row in valid)          # 0.5 m per 0.5 s, every one
    assert any("spans frames 3-5" in row.note for row in valid)


def test_an_interval_far_from_the_median_chains_the_pose_but_gives_no_velocity():
    t = np.r_[np.arange(5) * 0.5, 2.0 + 10.0 + np.arange(5) * 0.5]        # a 10 s pause between frames 4 and 5
    r = run_odometry(10, t, lambda i: i, _measure())
    paused = r.rows[4]
    assert not paused.valid and "is not within 4x of the median" in paused.note and np.all(np.isnan(paused.velocity))
    assert r.poses[9, 2, 3] == pytest.approx(4.5)                              # the motion itself still chains
    assert sum(row.valid for row in r.rows) == 8


def test_a_gap_in_kitti_numbering_is_a_gap_in_time(tmp_path):
    from visnav.odometry.sequences import _kitti_times
    names = ["000000.png", "000001.png", "000004.png"]
    assert _kitti_times(tmp_path, names) == pytest.approx([0.0, 0.1, 0.4])
    (tmp_path / "times.txt").write_text("\n".join(f"{0.1037 * i:.4f}" for i in range(6)) + "\n")
    assert _kitti_times(tmp_path, names) == pytest.approx([0.0, 0.1037, 0.4148])
    (tmp_path / "times.txt").write_text("0.0\n0.1\n")
    with pytest.raises(SequenceError, match="2 times for 3 frames"):
        _kitti_times(tmp_path, names)


def test_live_pairs_recover_from_a_clock_glitch_forward():
    from collections import deque

    from visnav.odometry.live import _pair

    class Vo:
        def frame(self, left, right):
            return left

        def motion(self, a, b, right):
            return Motion(_step(0.5 * (b - a)), np.eye(6) * 1e-4, 100, 120, 0.3, True, 0.8)

    class Seq:
        t_s = np.arange(10) * 0.5
        t_s[4] += 8.0

        def load(self, i):
            return i, i
    prev, intervals, rows = None, deque(maxlen=20), []
    for i in range(10):
        row, prev = _pair(Vo(), Seq(), i, prev, intervals)
        rows.append(row)
    assert "not within 4x of the median" in rows[4].note and "does not follow" in rows[5].note
    assert all(r.valid and r.velocity[2] == pytest.approx(1.0) for r in rows[6:])   # back on the good clock
