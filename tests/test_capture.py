"""The capture loop with simulated cameras and an emulated trigger board on a pseudo-terminal pair."""
from pathlib import Path

import numpy as np
import pytest

from stereo_rig.cameras import SimulatedCamera
from stereo_rig.capture import CaptureConfig, StereoCapture, max_frame_rate_hz
from stereo_rig.dive.pairs import PairReader
from stereo_rig.exposure import ExposureSetting, auto_exposure
from stereo_rig.trigger import SerialTrigger, SoftwareTrigger, TriggerBoardEmulator, TriggerError

FAST = CaptureConfig(rate_hz=200.0, grab_timeout_s=0.3, reopen_after_s=0.0)


def scene(t_s, exposure_s, gain_db):
    """A grey image whose level grows with exposure x gain, and a mark that moves with time."""
    level = min(255.0, 255 * 40 * exposure_s * 10 ** (gain_db / 20))
    image = np.full((24, 32), level, np.uint8)
    image[:, int(t_s * 1000) % 32] = 255
    return image


@pytest.fixture
def board():
    emulator = TriggerBoardEmulator()
    yield emulator
    emulator.close()


def cameras(**right):
    return SimulatedCamera(scene, "left"), SimulatedCamera(scene, "right", **right)


def test_board_triggered_capture_records_every_pair(tmp_path, board):
    left, right = cameras()
    stats = StereoCapture(left, right, SerialTrigger(board.port), tmp_path, FAST, log=lambda m: None).run(count=8)
    reader = PairReader(tmp_path / "stereo")
    assert stats.pairs == len(reader) == len(board.pulses) == 8
    for record, pulse in zip(reader.records, board.pulses):
        # board clock mapped back to host time: within the serial round trip of the real pulse
        assert abs(record.t_left_s - record.exposure_s / 2 - pulse) < 0.05
        assert record.t_left_s == record.t_right_s
    assert stats.max_frame_rate_hz > 0 and stats.timing_s["exposure"] > 0


def test_camera_unplugged_and_back_loses_only_its_pairs(tmp_path, board):
    left, right = cameras()
    capture = StereoCapture(left, right, SerialTrigger(board.port), tmp_path, FAST, log=lambda m: None)
    seen = []

    def flaky(t_s, exposure_s, gain_db):
        seen.append(t_s)
        right.plugged = not (3 <= len(seen) < 6)  # pulled after 2 frames, back 3 acquisitions later
        return scene(t_s, exposure_s, gain_db)

    left.render = flaky
    stats = capture.run(count=12)
    assert stats.lost["right"] >= 1 and stats.reopened["right"] == 1 and stats.lost["left"] == 0
    reader = PairReader(tmp_path / "stereo")
    assert stats.pairs == len(reader) == 12 - stats.lost["right"]
    for i in range(len(reader)):  # every recorded pair is complete and readable
        l_img, r_img = reader.load(i)
        assert l_img.shape == r_img.shape


def test_pairs_outside_the_tolerance_are_recorded_as_unsynchronised(tmp_path):
    left, right = cameras(delay_s=0.01)  # right fires 10 ms late, tolerance 2 ms
    stats = StereoCapture(left, right, SoftwareTrigger(), tmp_path, FAST, log=lambda m: None).run(count=4)
    assert stats.pairs == 0 and stats.unsynced == 4
    lines = (tmp_path / "stereo" / "unsynced.csv").read_text().splitlines()
    assert len(lines) == 5 and "10.000 ms > 2 ms" in lines[1]
    assert len(PairReader(tmp_path / "stereo")) == 0


def test_images_of_different_sizes_are_counted_not_recorded(tmp_path):
    left = SimulatedCamera(scene, "left")
    right = SimulatedCamera(lambda t, e, g: scene(t, e, g)[:, :16], "right")
    messages = []
    stats = StereoCapture(left, right, SoftwareTrigger(), tmp_path, FAST, log=messages.append).run(count=3)
    assert stats.size_mismatch == 3 and stats.pairs == 0 and "differ in size" in messages[0]
    assert len(PairReader(tmp_path / "stereo")) == 0


def test_restart_continues_the_dive_without_overwriting(tmp_path):
    for _ in range(2):
        left, right = cameras()
        StereoCapture(left, right, SoftwareTrigger(), tmp_path, FAST, log=lambda m: None).run(count=3)
    reader = PairReader(tmp_path / "stereo")
    assert [r.index for r in reader.records] == list(range(6))
    times = [r.t_left_s for r in reader.records]
    assert times == sorted(times)


def test_exposure_follows_the_scene_and_is_shared_by_both_cameras(tmp_path):
    left, right = cameras()
    config = CaptureConfig(rate_hz=200.0, exposure_s=0.001, exposure_every=2, grab_timeout_s=0.3)
    stats = StereoCapture(left, right, SoftwareTrigger(), tmp_path, config, log=lambda m: None).run(count=30)
    assert stats.exposure_changes >= 3
    assert left.exposure_s == right.exposure_s and left.gain_db == right.gain_db
    records = PairReader(tmp_path / "stereo").records
    assert records[-1].exposure_s > 5 * records[0].exposure_s
    last = PairReader(tmp_path / "stereo").load(len(records) - 1)[0]
    assert abs(np.median(last) / 255 - config.target_brightness) < 0.1


def test_auto_exposure_moves_gain_only_past_the_exposure_limit():
    dark = [np.full((8, 8), 10, np.uint8)] * 2
    step = auto_exposure(dark, ExposureSetting(0.001), damping=1.0, max_exposure_s=0.02)
    assert step.gain_db == 0 and step.exposure_s == pytest.approx(0.001 * 0.45 / (10 / 255))
    step = auto_exposure(dark, ExposureSetting(0.01), damping=1.0, max_exposure_s=0.02)
    assert step.exposure_s == 0.02 and step.gain_db == pytest.approx(20 * np.log10(0.01 * 0.45 / (10 / 255) / 0.02))


def test_trigger_board_garbage_is_skipped_and_silence_is_an_error(board):
    board.garbage = 3
    trigger = SerialTrigger(board.port, timeout_s=0.3)
    trigger.arm(0.005)
    assert trigger.fire().seq == 1 and trigger.garbage_lines >= 6
    board.silent = True
    with pytest.raises(TriggerError, match="no answer to 'FIRE 2'"):
        trigger.fire()
    trigger.close()


def test_frame_rate_model():
    assert max_frame_rate_hz(0.010, 0.005, 0.035) == pytest.approx(20.0)


def write_video(path, frames):
    import cv2
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (32, 24))
    for i in range(frames):
        writer.write(np.full((24, 32, 3), 20 * i, np.uint8))
    writer.release()


def test_capture_command_from_video_files_stops_at_their_end(tmp_path, capsys):
    from visnav.cli import main
    write_video(tmp_path / "l.avi", 6)
    write_video(tmp_path / "r.avi", 6)
    code = main(["capture", "--out", str(tmp_path / "dive"), "--left-video", str(tmp_path / "l.avi"),
                 "--right-video", str(tmp_path / "r.avi"), "--rate", "200", "--json", str(tmp_path / "s.json")])
    assert code == 0 and "6 pairs" in capsys.readouterr().out
    records = PairReader(tmp_path / "dive" / "stereo").records
    assert len(records) == 6 and records[1].t_left_s - records[0].t_left_s == pytest.approx(1 / 30, abs=1e-4)


def test_capture_command_bad_inputs_are_one_line_errors(tmp_path, capsys):
    from visnav.cli import main
    assert main(["capture", "--out", str(tmp_path / "d"), "--left-video", str(tmp_path / "none.avi"),
                 "--right-video", str(tmp_path / "none.avi")]) == 1
    assert "none.avi: cannot open the video" in capsys.readouterr().err
    (tmp_path / "c.toml").write_text("[capture]\nrate_hz = 0\n")
    assert main(["capture", "--out", str(tmp_path / "d"), "--config", str(tmp_path / "c.toml")]) == 1
    assert "rate_hz" in capsys.readouterr().err


def test_capture_with_the_simulators_cameras(tmp_path, capsys):
    from stereo_rig.calibration import load_calibration
    from visnav.cli import main
    out = tmp_path / "dive"
    assert main(["capture", "--out", str(out), "--sim", str(Path(__file__).parents[1] / "configs" / "scenarios" / "demo.toml"), "--count", "2", "--rate", "50"]) == 0
    reader = PairReader(out / "stereo")
    calib = load_calibration(out / "calibration.yaml")
    left, right = reader.load(1)
    assert len(reader) == 2 and left.shape[1::-1] == tuple(calib.image_size) == right.shape[1::-1]
    assert left.std() > 5 and not np.array_equal(left, right)  # a textured seabed seen from two places
