"""Rig design against hand calculations, and `visnav rig-design`."""
import json

import pytest

from stereo_rig.rig_design import (Camera, RigDesignError, blur_px, depth_resolution_mm, design_rig,
                                   max_baseline_mm, max_height_mm)
from visnav.cli import main

# A hand-worked case: 1000 px across a 5 mm sensor behind a 5 mm lens -> focal 1000 px.
CAM = Camera(resolution_px=1000, focal_mm=5.0, sensor_width_mm=5.0)


def test_height_baseline_depth_by_hand():
    # 2 mm per pixel at 1000 px focal: 2000 mm away (R F G / L = 1000 * 5 * 2 / 5); footprint 2000 mm,
    # 60 % overlap -> baseline 800 mm.
    assert max_height_mm(2.0, CAM) == pytest.approx(2000.0)
    assert max_baseline_mm(2.0, 1000, 0.6) == pytest.approx(800.0)
    # one pixel of disparity at 2 m with B = 0.8 m, f = 1000 px: 2000^2 / (1000 * 800) = 5 mm
    assert depth_resolution_mm(2000.0, 800.0, 1000.0) == pytest.approx(5.0)
    # 0.5 m/s for 4 ms is 2 mm of travel, one pixel at 2 mm GSD
    assert blur_px(0.5, 0.004, 2.0) == pytest.approx(1.0)


def test_design_is_self_consistent():
    d = design_rig(1.5, Camera(1280, 3.6, 3.68), 0.6, speed_m_s=0.5, exposure_s=0.002, fps=2.0)
    # at max_height_mm the camera's GSD is the one asked for
    assert Camera(1280, 3.6, 3.68).gsd_mm(d.max_height_mm) == pytest.approx(1.5)
    assert d.max_height_mm == pytest.approx(1280 * 3.6 * 1.5 / 3.68)
    assert d.max_baseline_mm == pytest.approx(1280 * 1.5 * 0.4)
    assert d.blur_px == pytest.approx(0.5 * 1000 * 0.002 / 1.5)
    # 0.5 m/s at 2 pairs/s: 250 mm between pairs over a 1920 mm footprint
    assert d.overlap_between_frames == pytest.approx(1 - 250 / 1920)
    # at the speed limits the blur is one pixel and the overlap is the one asked for
    assert blur_px(d.max_speed_for_blur_m_s, 0.002, 1.5) == pytest.approx(1.0)
    assert design_rig(1.5, Camera(1280, 3.6, 3.68), 0.6, d.max_speed_for_overlap_m_s, fps=2.0
                      ).overlap_between_frames == pytest.approx(0.6)


def test_flat_port_in_water_lowers_the_height():
    air, water = design_rig(1.0, CAM), design_rig(1.0, CAM, refractive_index=1.34)
    assert water.max_height_mm == pytest.approx(air.max_height_mm * 1.34)
    assert water.max_baseline_mm == pytest.approx(air.max_baseline_mm)


@pytest.mark.parametrize("kwargs", [dict(gsd_mm=0.0), dict(overlap=1.0), dict(overlap=-0.1)])
def test_bad_values_are_named(kwargs):
    args = dict(gsd_mm=1.0, camera=CAM) | kwargs
    with pytest.raises(RigDesignError, match=next(iter(kwargs))):
        design_rig(**args)
    with pytest.raises(RigDesignError, match="focal_mm"):
        Camera(1000, 0.0, 5.0)


def test_command_writes_the_contract_keys(tmp_path, capsys):
    out = tmp_path / "rig.json"
    assert main(["rig-design", "--gsd-mm", "2", "--resolution-px", "1000", "--focal-mm", "5", "--sensor-width-mm", "5",
                 "--speed-m-s", "0.5", "--exposure-s", "0.004", "--fps", "1", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    # every output against a hand calculation (R = 1000 px, F = L = 5 mm, G = 2 mm, o = 0.6, V = 0.5 m/s,
    # E = 4 ms, N = 1 pair/s): units follow from each formula
    hand = {"gsd_mm": 2.0, "focal_px": 1000.0, "max_height_mm": 2000.0, "footprint_mm": 2000.0,
            "max_baseline_mm": 800.0,
            "depth_resolution_mm": 2000.0 ** 2 / (1000 * 800),      # mm per px of disparity at the max height
            "blur_px": 500 * 0.004 / 2.0,                         # mm travelled during the exposure / GSD
            "max_speed_for_blur_m_s": 2.0 / (1000 * 0.004),       # m/s: one GSD per exposure
            "overlap_between_frames": 1 - 500 / 2000,             # 500 mm between pairs over a 2000 mm footprint
            "max_speed_for_overlap_m_s": 0.4 * 1 * 2000 / 1000,   # m/s: 40 % of the footprint a second
            "overlap": 0.6, "refractive_index": 1.0}
    assert set(doc) == set(hand)
    for key, value in hand.items():
        assert doc[key] == pytest.approx(value), key
    assert "max_height_mm" in capsys.readouterr().out


def test_command_without_timing_and_with_bad_input(tmp_path, capsys):
    out = tmp_path / "rig.json"
    assert main(["rig-design", "--gsd-mm", "2", "--resolution-px", "1000", "--focal-mm", "5", "--sensor-width-mm", "5",
                 "--json", str(out)]) == 0
    assert "blur_px" not in json.loads(out.read_text())
    with pytest.raises(SystemExit) as exit_:
        main(["rig-design", "--gsd-mm", "-1", "--resolution-px", "1000", "--focal-mm", "5", "--sensor-width-mm", "5"])
    assert exit_.value.code == 1 and "argument --gsd-mm: '-1' is not positive" in capsys.readouterr().err
