"""Scenario files: every shipped scenario loads; unknown keys and impossible values fail naming the key."""
from pathlib import Path

import numpy as np
import pytest

from stereo_rig.core.config import ConfigError
from visnav.sim.scenario import TurbidityConfig, load_scenario, scenario_from_dict

SCENARIOS = sorted((Path(__file__).parents[1] / "configs" / "scenarios").glob("*.toml"))


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_shipped_scenarios_load(path):
    s = load_scenario(path)
    assert s.dive.name == path.stem and s.imu is not None and s.dvl is not None and s.depth is not None


def test_the_tank_scans_with_a_ping360_and_the_transect_films_throughout():
    folder = Path(__file__).parents[1] / "configs" / "scenarios"
    tank, transect = load_scenario(folder / "tank.toml"), load_scenario(folder / "transect.toml")
    assert tank.world.kind == "tank" and tank.sonar is not None and tank.trajectory.stop_at_turns
    assert transect.stereo is not None and not transect.stereo.capture_window_s
    assert transect.trajectory.n_lines == 1 and transect.trajectory.line_length_m == 200.0


def test_demo_scenario_has_the_streams_the_demo_needs():
    s = load_scenario(Path(__file__).parents[1] / "configs" / "scenarios" / "demo.toml")
    assert {"stereo", "imu", "dvl", "depth", "sonar"} <= set(s.sensors())


@pytest.mark.parametrize("doc, key", [
    ({"dvl": {"max_altitude": 50}}, "max_altitude"),
    ({"trajectory": {"altitude_m": -1.0}}, "altitude_m"),
    ({"stereo": {"baseline_m": 0.0}}, "baseline_m"),
    ({"stereo": {"rate_hz": 0}}, "rate_hz"),
    ({"imu": {"rate_hz": 0}}, "rate_hz"),
    ({"depth": {"rate_hz": 0.0}}, "rate_hz"),
    ({"dvl": {"min_altitude_m": 5.0, "max_altitude_m": 2.0}}, "min_altitude_m"),
    ({"world": {"size_m": [0.0, 10.0]}}, "size_m"),
    ({"turbidity": {"segments": [[10.0, 5.0, 0.5]]}}, "segments"),
    ({"turbidity": {"segments": [[0.0, 10.0, 0.5], [5.0, 20.0, 0.9]]}}, "segments"),
    ({"sonar": {"number_of_samples": 0}}, "number_of_samples"),
    ({"gps": {}}, "origin_lat_lon_deg"),
    ({"trajectory": {"altitude_m": "high"}}, "altitude_m"),
])
def test_bad_keys_and_values_fail_naming_the_key(doc, key):
    with pytest.raises(ConfigError, match=key) as err:
        scenario_from_dict(doc, "bad.toml")
    assert "bad.toml" in str(err.value)


def test_unknown_section_is_named():
    with pytest.raises(ConfigError, match=r"\[camera\]"):
        scenario_from_dict({"camera": {}}, "bad.toml")


def test_a_path_outside_the_tank_is_refused():
    doc = {"world": {"kind": "tank", "size_m": [4.0, 2.0], "depth_m": 2.0},
           "trajectory": {"line_length_m": 5.0, "line_spacing_m": 0.5}}
    with pytest.raises(ConfigError, match="outside the tank"):
        scenario_from_dict(doc, "tank.toml")


def test_turbidity_segments_ramp_from_the_base():
    t = TurbidityConfig(base=0.1, segments=((10.0, 20.0, 0.9),), ramp_s=2.0)
    values = t.at(np.array([0.0, 9.0, 10.0, 11.0, 15.0, 21.0, 30.0]))
    assert values == pytest.approx([0.1, 0.1, 0.5, 0.9, 0.9, 0.1, 0.1])


def test_rig_calibration_puts_the_right_camera_a_baseline_to_the_right():
    s = scenario_from_dict({"stereo": {"baseline_m": 0.2, "right_rotation_rpy_deg": [0.0, 2.0, 0.0]}})
    calib = s.stereo.calibration()
    centre_right_in_left = -calib.R.T @ calib.T
    assert centre_right_in_left == pytest.approx([0.2, 0.0, 0.0])
    assert calib.baseline == pytest.approx(0.2) and not calib.roles_exchanged()
    assert calib.K1[0, 2] == pytest.approx((s.stereo.image_size_px[0] - 1) / 2)


def test_without_errors_zeroes_every_error_model_and_keeps_the_rest():
    s = scenario_from_dict({"imu": {"gyro_bias_rad_s": [0.01, 0.0, 0.0], "rate_hz": 200.0},
                            "dvl": {"scale_factor": 0.02, "misalignment_rpy_deg": [0.0, 0.0, 1.0]}})
    clean = s.without_errors()
    assert clean.imu.gyro_bias_rad_s == (0.0, 0.0, 0.0) and clean.imu.gyro_noise_density == 0.0
    assert clean.imu.rate_hz == 200.0
    assert clean.dvl.scale_factor == 0.0 and clean.dvl.misalignment_rpy_deg == (0.0, 0.0, 0.0)
    assert clean.dvl.velocity_bias_m_s == 0.0 and s.with_seed(9).dive.seed == 9 and s.dive.seed == 0
