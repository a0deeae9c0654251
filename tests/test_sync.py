"""Synchronisation from content: simulated moving-rig videos of known offset, targets, the one-pixel rule,
pair extraction, and `visnav sync` with its bad inputs."""
import json
import math

import cv2
import numpy as np
import pytest

from stereo_rig.dive.pairs import read_frames
from stereo_rig.sync import (SyncError, estimate_offset, flash_offset, moving_target_offset, read_video,
                             stereo_residuals, sync_acceptance)
from stereo_rig.sync_pairs import extract_pairs
from stereo_rig.sync_sim import MovingRig, textured_scene
from visnav.cli import main

RIG = MovingRig(width_px=160, height_px=120, fps=30.0, peak_speed_px_s=200.0, baseline_px=10.0)
FRAMES = 100


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    """{offset_frames: (left, right)} simulated videos; the right camera fires offset / fps later."""
    folder, scene = tmp_path_factory.mktemp("videos"), textured_scene(400, 300, seed=3)
    out = {}
    for k, off in enumerate((0.0, 0.7, 1.6)):
        paths = folder / f"{k}_l.avi", folder / f"{k}_r.avi"
        RIG.write_videos(scene, off / RIG.fps, FRAMES, *paths, seed=k)
        out[off] = tuple(map(str, paths))
    return out


@pytest.mark.parametrize("off", [0.7, 1.6])
def test_offset_is_recovered_within_a_millisecond(videos, off):
    est = estimate_offset(*(read_video(p) for p in videos[off]))
    assert abs(est.offset_s - off / RIG.fps) < 1e-3
    assert est.offset_frames == pytest.approx(est.offset_s * RIG.fps)
    assert est.confidence > 0.9
    assert 0 < est.uncertainty_s < 1e-3


def test_synchronised_videos_give_zero(videos):
    est = estimate_offset(*(read_video(p) for p in videos[0.0]))
    assert abs(est.offset_s) < max(3 * est.uncertainty_s, 3e-4)


def test_swapped_videos_give_the_opposite_sign(videos):
    left, right = videos[0.7]
    est = estimate_offset(read_video(right), read_video(left))
    assert est.offset_s == pytest.approx(-0.7 / RIG.fps, abs=1e-3)


def test_epipolar_residual_is_smallest_at_the_true_offset(videos):
    left, right = (read_video(p) for p in videos[0.7])
    check = stereo_residuals(left, right, 0.7, samples=15)
    assert check.best_offset_frames == pytest.approx(0.7, abs=0.15)
    assert check.consistent
    # a wrong guess is found out: the residual's minimum stays at the true offset
    wrong = stereo_residuals(left, right, 1.3, span_frames=1.0, samples=15)
    assert not wrong.consistent and wrong.best_offset_frames == pytest.approx(0.7, abs=0.15)


def test_pairs_are_extracted_nearest_and_interpolated(videos, tmp_path):
    left, right = videos[0.7]
    offset_s = 0.7 / RIG.fps
    n = extract_pairs(left, right, offset_s, tmp_path / "near", 10.0, "nearest", start_time_s=100.0)
    m = extract_pairs(left, right, offset_s, tmp_path / "interp", 10.0, "interpolate", start_time_s=100.0)
    near, interp = read_frames(tmp_path / "near"), read_frames(tmp_path / "interp")
    assert n == len(near) > 20 and m == len(interp) > 20
    assert all(abs(r.t_right_s - r.t_left_s) <= 0.5 / RIG.fps + 1e-6 for r in near)
    assert all(r.t_right_s == pytest.approx(r.t_left_s) for r in interp)
    # the interpolated right image matches the view the right camera would have had at the left's time
    scene, rng = textured_scene(400, 300, seed=3), np.random.default_rng(0)
    i = 3
    t = interp[i].t_left_s - 100.0
    truth = RIG.frame(scene, t, RIG.baseline_px, rng).astype(float)
    got_i = cv2.imread(str(tmp_path / "interp" / "right" / f"{i:06d}.png"), 0).astype(float)
    got_n = cv2.imread(str(tmp_path / "near" / "right" / f"{i:06d}.png"), 0).astype(float)
    inner = (slice(15, -15), slice(15, -15))
    assert np.abs(got_i - truth)[inner].mean() < np.abs(got_n - truth)[inner].mean()


def _flash_series(t_on_s, n=20, fps=30.0, exposure_s=0.01, low=40.0, high=200.0):
    """Mean brightness of frames exposed over [i / fps, i / fps + exposure] with a light on from t_on_s."""
    start = np.arange(n) / fps
    lit = np.clip((start + exposure_s - t_on_s) / exposure_s, 0, 1)
    return low + (high - low) * lit


def test_flash_gives_the_offset():
    # the light comes on at 0.225 s; the right camera is 4 ms late, so it sees it 4 ms earlier in its frame time;
    # with 30 ms exposures both catch it mid-exposure
    res = flash_offset(_flash_series(0.225, exposure_s=0.03), _flash_series(0.221, exposure_s=0.03), 30.0, 0.03)
    assert res.offset_s == pytest.approx(0.004, abs=1e-4)
    assert res.uncertainty_s < 1e-3
    # with 10 ms exposures the right camera misses the moment (it falls between exposures): a wider uncertainty
    gap = flash_offset(_flash_series(0.2345), _flash_series(0.2305), 30.0, 0.01)
    assert abs(gap.offset_s - 0.004) < 2.5 * gap.uncertainty_s and gap.uncertainty_s > res.uncertainty_s
    with pytest.raises(SyncError, match="no flash"):
        flash_offset(np.full(20, 50.0), _flash_series(0.2), 30.0, 0.01)


def _light(x, y, size=(200, 120)):
    img = np.full(size[::-1], 20, np.uint8)
    cv2.circle(img, (int(round(x * 16)), int(round(y * 16))), 6 * 16, 230, -1, cv2.LINE_AA, shift=4)
    return img


def test_moving_target_gives_the_offset_per_pair():
    # a light crossing at 1000 px/s; the right image sees it 3 px further on beyond a 10 px disparity
    res = moving_target_offset(_light(80.0, 60.0), _light(93.0, 60.0), (1000.0, 0.0), disparity_px=(10.0, 0.0))
    assert res.offset_s == pytest.approx(0.003, abs=2e-4)
    with pytest.raises(SyncError, match="velocity"):
        moving_target_offset(_light(80, 60), _light(80, 60), (0.0, 0.0))


def test_one_pixel_rule_by_hand():
    # 2 m away with f = 1000 px: 2 mm per pixel; 0.5 m/s for 2 ms is 1 mm, half a pixel
    ok = sync_acceptance(0.002, 0.5, 2.0, 1000.0)
    assert ok.shift_px == pytest.approx(0.5) and ok.meets
    assert ok.max_speed_m_s == pytest.approx(1.0)
    # a 10 deg/s turn adds radians(10) * 1000 px/s * 2 ms = 0.35 px
    turn = sync_acceptance(0.002, 0.5, 2.0, 1000.0, rotation_deg_s=10.0)
    assert turn.shift_px == pytest.approx(0.5 + math.radians(10) * 2.0)
    assert not sync_acceptance(0.01, 0.5, 2.0, 1000.0).meets


def test_sync_video_command_writes_the_contract(videos, tmp_path, capsys):
    out = tmp_path / "sync.json"
    assert main(["sync", "video", *videos[1.6], "--json", str(out), "--geometry",
                 "--extract", str(tmp_path / "stereo"), "--rate-hz", "5", "--mode", "nearest"]) == 0
    doc = json.loads(out.read_text())
    assert {"offset_s", "offset_frames", "uncertainty_s", "confidence"} <= set(doc)
    assert doc["offset_s"] == pytest.approx(1.6 / RIG.fps, abs=1e-3) and doc["offset_s"] > 0
    assert doc["geometry"]["consistent"] and doc["extracted_pairs"] == len(read_frames(tmp_path / "stereo")) > 10
    check = tmp_path / "check.json"
    assert main(["sync", "check", "--measured", str(out), "--speed-m-s", "0.5", "--distance-m", "2",
                 "--focal-px", "1000", "--json", str(check)]) == 0
    verdict = json.loads(check.read_text())
    assert verdict["meets"] is False and verdict["max_speed_m_s"] < 0.5   # 53 ms late is far too much
    assert "FAILS" in capsys.readouterr().out


def test_bad_videos_are_clear_errors(tmp_path, capsys):
    empty = tmp_path / "empty.avi"
    cv2.VideoWriter(str(empty), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48)).release()
    static = [tmp_path / "still_l.avi", tmp_path / "still_r.avi"]
    for p in static:
        w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48))
        for _ in range(20):
            w.write(np.full((48, 64, 3), 90, np.uint8))
        w.release()
    cases = [([str(empty), str(static[0])], "no readable frame"),
             ([str(tmp_path / "missing.avi"), str(static[0])], "no such video"),
             ([str(p) for p in static], "neither motion nor brightness")]
    for paths, message in cases:
        assert main(["sync", "video", *paths, "--json", str(tmp_path / "o.json")]) == 1
        assert message in capsys.readouterr().err
    assert not (tmp_path / "o.json").exists()


def test_sync_images_command_counts_pairs_without_a_target(tmp_path, capsys):
    for i, (xl, xr) in enumerate([(60.0, 73.0), (90.0, 103.0)]):
        cv2.imwrite(str(tmp_path / f"l_{i}.png"), _light(xl, 60.0))
        cv2.imwrite(str(tmp_path / f"r_{i}.png"), _light(xr, 60.0))
    cv2.imwrite(str(tmp_path / "l_2.png"), np.full((120, 200), 30, np.uint8))     # the light is off
    cv2.imwrite(str(tmp_path / "r_2.png"), np.full((120, 200), 30, np.uint8))
    out = tmp_path / "pairs.json"
    assert main(["sync", "images", "--left", str(tmp_path / "l_*.png"), "--right", str(tmp_path / "r_*.png"),
                 "--target", "moving", "--velocity-px-s", "1000", "0", "--disparity-px", "10", "0",
                 "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert len(doc["pairs"]) == 2 and len(doc["failed"]) == 1
    assert doc["offset_s"] == pytest.approx(0.003, abs=2e-4)
    assert "1 without a target" in capsys.readouterr().out
    assert main(["sync", "images", "--left", str(tmp_path / "l_*.png"), "--right", str(tmp_path / "r_[01].png"),
                 "--target", "moving", "--velocity-px-s", "1000", "0"]) == 1


def test_sync_check_refuses_an_offset_the_videos_did_not_fix(tmp_path, capsys):
    measured = tmp_path / "sync.json"
    measured.write_text(json.dumps({"offset_s": 0.09, "offset_frames": 2.7, "uncertainty_s": 0.0, "confidence": 0.0}))
    assert main(["sync", "check", "--measured", str(measured), "--speed-m-s", "0.5", "--distance-m", "2",
                 "--focal-px", "1000"]) == 1
    assert "confidence 0.00 (< 0.5): the measured offset is not a measurement" in capsys.readouterr().err
