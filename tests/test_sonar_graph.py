"""The iSAM2 pose graph of the sonar mapping: closures reduce a dead-reckoning drift, gross registrations
are refused, robust noise limits a bad one, configuration errors name the key."""
import math

import numpy as np
import pytest

from stereo_rig.core.config import ConfigError, load_section
from visnav.sonar.pose_graph import GraphConfig, OdometryCalibration, PoseGraph, relative
from visnav.sonar.synthetic import DeadReckoningErrors, dead_reckoning, zigzag_path

CLOSURE_COV = np.diag([0.01 ** 2, 0.01 ** 2, math.radians(0.3) ** 2])


def drifting_run(seed=0, laps=2):
    rng = np.random.default_rng(seed)
    t, truth = zigzag_path(laps=laps, rate_hz=2.0)
    dr = dead_reckoning(t, truth, DeadReckoningErrors(gyro_bias_deg_s=0.1), rng)
    return t, truth, dr


def mean_error(est, truth):
    return float(np.mean(np.hypot(*(est[:, :2] - truth[:, :2]).T)))


def build(t, dr, cfg=GraphConfig()):
    g = PoseGraph(cfg)
    for ti, p in zip(t, dr):
        g.add_node(ti, p)
    return g


def test_closures_reduce_a_dead_reckoning_drift():
    t, truth, dr = drifting_run()
    g = build(t, dr, GraphConfig(max_translation_disagreement_m=2.0, max_yaw_disagreement_deg=30.0))
    rng = np.random.default_rng(1)
    # Proximity closures: pairs of nodes far apart in time but close in space, measured with noise.
    for i in range(0, len(t), 5):
        near = np.flatnonzero((np.hypot(*(truth[:, :2] - truth[i, :2]).T) < 0.3) & (np.arange(len(t)) < i - 40))
        if len(near):
            j = int(near[0])
            z = relative(truth[j], truth[i]) + rng.normal(0, [0.01, 0.01, math.radians(0.3)])
            assert g.add_closure(j, i, z, CLOSURE_COV, "B").accepted
            g.update()
    before, after = mean_error(dr, truth), mean_error(g.estimates, truth)
    assert before > 0.1
    assert after < 0.3 * before
    assert len(g) == len(t)


def test_update_without_closures_keeps_the_dead_reckoning():
    t, truth, dr = drifting_run(laps=1)
    g = build(t, dr)
    g.update()
    assert np.allclose(g.estimates[:, :2], dr[:, :2], atol=1e-6)


def test_grossly_disagreeing_yaw_is_refused():
    t, truth, dr = drifting_run(laps=1)
    g = build(t, dr)
    good = relative(dr[10], dr[40])
    bad = good + np.array([0, 0, math.radians(45)])
    c = g.add_closure(10, 40, bad, CLOSURE_COV, "A")
    assert not c.accepted and "yaw" in c.reason
    far = good + np.array([2.0, 0, 0])
    assert "translation" in g.add_closure(10, 40, far, CLOSURE_COV, "A").reason
    assert "covariance" in g.add_closure(10, 40, good, -CLOSURE_COV, "A").reason
    assert g.add_closure(10, 40, good, CLOSURE_COV, "A").accepted
    assert [c.accepted for c in g.closures] == [False, False, False, True]


def test_robust_noise_limits_a_wrong_closure():
    """A closure 0.3 m off (inside the gate) among correct ones pulls a Huber graph less than a Gaussian one."""
    t, truth, dr = drifting_run(laps=1)
    errors = {}
    for robust in ("none", "huber"):
        g = build(t, dr, GraphConfig(robust=robust, max_translation_disagreement_m=1.0))
        for i in range(20, len(t), 20):
            g.add_closure(i - 20, i, relative(truth[i - 20], truth[i]), CLOSURE_COV, "A")
        wrong = relative(truth[100], truth[140]) + np.array([0.3, 0.0, 0.0])
        g.add_closure(100, 140, wrong, CLOSURE_COV, "B")
        g.update()
        errors[robust] = mean_error(g.estimates, truth)
    assert errors["huber"] < 0.8 * errors["none"]


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="robust"):
        load_section(GraphConfig, {"robust": "tukey"}, "[map.graph]")
    with pytest.raises(ConfigError, match="no_such_key"):
        load_section(GraphConfig, {"no_such_key": 1}, "[map.graph]")
    with pytest.raises(ConfigError, match="max_yaw_disagreement_deg"):
        load_section(GraphConfig, {"max_yaw_disagreement_deg": 0}, "[map.graph]")


def test_odometry_calibration_recovers_scale_misalignment_and_gyro_bias():
    rng = np.random.default_rng(4)
    k = complex(math.cos(math.radians(-3)), math.sin(math.radians(-3))) / 1.04   # registered = k x dead reckoning
    bias = math.radians(0.2)
    cal = OdometryCalibration(GraphConfig(calibration_forgetting=1.0))
    assert cal.velocity_factor == 1 and cal.yaw_rate_bias_rad_s == 0     # nothing before calibration_min
    for _ in range(8):
        z = complex(*rng.uniform(-0.5, 0.5, 2))
        dt, yaw = 9.0, rng.uniform(-0.3, 0.3)
        cal.add(np.array([z.real, z.imag, yaw + bias * dt]), np.array([(k * z).real, (k * z).imag, yaw]), dt)
    assert abs(cal.velocity_factor - k) < 1e-9
    assert abs(cal.yaw_rate_bias_rad_s - bias) < 1e-9
    step = cal.correct(np.array([0.1, 0.0, 0.01]), 0.5)
    assert np.allclose(step, [(k * 0.1).real, (k * 0.1).imag, 0.01 - 0.5 * bias])


def test_calibrated_graph_beats_the_plain_one_on_systematic_errors():
    rng = np.random.default_rng(2)
    t, truth = zigzag_path(laps=2, rate_hz=2.0)
    dr = dead_reckoning(t, truth, DeadReckoningErrors(scale=1.06, misalignment_deg=3, gyro_bias_deg_s=0.2), rng)
    errors = {}
    for calibrate in (False, True):
        g = build(t[:1], dr[:1], GraphConfig(calibrate_odometry=calibrate))
        for i in range(1, len(t)):
            g.add_node(t[i], dr[i])
            if i % 20 == 0:                    # type A: the relative pose over the last 20 nodes, measured
                g.add_closure(i - 20, i, relative(truth[i - 20], truth[i]), CLOSURE_COV, "A")
                g.update()
        g.update()
        errors[calibrate] = mean_error(g.estimates, truth)
    assert errors[True] < 0.7 * errors[False]
