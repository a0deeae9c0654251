"""The whole filter on short simulated runs: consistency (NEES, 3-sigma containment), switching without
jumps, and an over-confident filter caught by the same measures."""
from dataclasses import replace

import numpy as np
import pytest

from visnav.nav.evaluate import evaluate
from visnav.nav.filter_config import FilterConfig
from visnav.nav.navigate import NavInputError, navigate
from visnav.nav.streams import ImuStream, Streams
from visnav.nav.synthetic import matched_config, simulate, transect_motion


@pytest.fixture(scope="module")
def run():
    return simulate(transect_motion(length_m=20.0), 20.0, seed=1, sensors=("dvl", "vision", "depth", "mag"))


def test_consistent_on_a_simulated_run(run):
    res = navigate(run.streams, run.mounts, matched_config(), "auto")
    ev = evaluate(res, run.truth_t_s, run.truth_p_n)
    assert [s for _, s in res.timeline] == ["dvl", "vision", "dvl"]       # the DVL from its first report
    assert ev["containment_3sigma"]["all_axes"] >= 0.95
    assert 0.3 < ev["nees_mean"] < 6.0
    assert ev["final_error_percent_of_distance"] < 0.5
    assert ev["switch_jumps"] and all(j["within"] for j in ev["switch_jumps"])


def test_overconfident_filter_fails_the_same_checks(run):
    """IMU noise 100 times under the truth: without resets the 3-sigma bound stops containing the error; with
    them, the runs of rejected updates that overconfidence causes end in resets."""
    cfg = matched_config()
    cfg = replace(cfg, imu=replace(cfg.imu, accel_noise=cfg.imu.accel_noise / 100, gyro_noise=cfg.imu.gyro_noise / 100,
                                   accel_bias_walk=1e-7, gyro_bias_walk=1e-9))
    ev = evaluate(navigate(run.streams, run.mounts, replace(cfg, max_consecutive_rejections=0), "dvl"),
                  run.truth_t_s, run.truth_p_n)
    assert ev["containment_3sigma"]["all_axes"] < 0.95 or ev["nees_mean"] > 6.0
    assert sum(navigate(run.streams, run.mounts, cfg, "dvl").resets.values()) > 0


def test_vision_bridges_the_dvl_gap_better_than_inertial(run):
    cfg = matched_config()
    with_vision = evaluate(navigate(run.streams, run.mounts, cfg, "auto"), run.truth_t_s, run.truth_p_n)
    inertial_gap = evaluate(navigate(run.streams, run.mounts, cfg, "dvl"), run.truth_t_s, run.truth_p_n)
    assert with_vision["final_horizontal_error_m"] < 0.5 * inertial_gap["final_horizontal_error_m"]


def test_bad_imu_input_is_a_clear_error():
    with pytest.raises(NavInputError, match="fewer than two IMU samples"):
        navigate(Streams(ImuStream(np.zeros(1), np.zeros((1, 3)), np.zeros((1, 3)))), {})
    t = np.array([0.0, 0.01, 0.01, 0.02])
    with pytest.raises(NavInputError, match="do not increase"):
        navigate(Streams(ImuStream(t, np.zeros((4, 3)), np.zeros((4, 3)))), {})


def _imu(seconds, rate_hz, bias, rng, turn_rad_s=0.0, accel_step=0.0):
    t = 1.7e9 + np.arange(0, seconds, 1 / rate_hz)
    f = np.tile([0.0, 0.0, -9.80665], (len(t), 1)) + rng.normal(0, 0.01, (len(t), 3))
    f[int(0.4 * rate_hz):, 0] += accel_step         # starts moving after 0.4 s
    w = bias + np.array([0.0, 0.0, turn_rad_s]) + rng.normal(0, 0.003, (len(t), 3))
    return ImuStream(t, f, w)


def test_still_start_gives_the_gyro_bias_and_motion_does_not():
    from visnav.nav.navigate import _initial_state
    from visnav.nav.streams import VelocityStream
    rng = np.random.default_rng(0)
    bias = np.array([0.002, -0.001, 0.0035])
    cfg = FilterConfig()                          # gyro bias prior 0.01 rad/s
    still = _initial_state(Streams(_imu(6, 100, bias, rng)), {}, cfg, [])
    assert np.all(np.abs(still.gyro_bias - bias) < 4 * still.gyro_bias_sigma)
    assert np.isnan(_initial_state(Streams(_imu(6, 100, bias, rng, accel_step=0.5)), {}, cfg, []).gyro_bias).all()
    moving = Streams(_imu(6, 100, bias, rng, turn_rad_s=0.01))
    moving.dvl = VelocityStream(moving.imu.t_s[::20], np.tile([0.3, 0.0, 0.0], (30, 1)),
                                np.tile(np.eye(3) * 1e-4, (30, 1, 1)), np.ones(30, bool), np.full(30, 3.0))
    assert np.isnan(_initial_state(moving, {}, cfg, []).gyro_bias).all()
    rocking = Streams(_imu(6, 100, bias, rng))
    rocking.imu.w_b[:, 0] += 0.02 * np.sin(2 * np.pi * 0.3 * (rocking.imu.t_s - rocking.imu.t_s[0]))
    rocked = _initial_state(rocking, {}, cfg, []).gyro_bias            # rolling on the waves: x unknown
    assert np.isnan(rocked[0]) and np.all(np.abs(rocked[1:] - bias[1:]) < 5e-4)
