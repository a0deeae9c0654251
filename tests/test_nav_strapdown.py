"""Strapdown mechanisation: rest stays put, a known trajectory's IMU integrates back to it."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from visnav.nav.strapdown import (NavState, Strapdown, earth_rate_ned, level_attitude, normal_gravity_m_s2,
                                  yaw_of)
from visnav.nav.synthetic import Motion, SensorGrade, simulate

NOISE_FREE = SensorGrade(accel_noise=0.0, gyro_noise=0.0, accel_bias_sigma=0.0, gyro_bias_sigma=0.0,
                         accel_bias_walk=0.0, gyro_bias_walk=0.0)


def _rest(strap: Strapdown, R_nb: np.ndarray, seconds: float = 60.0, rate_hz: float = 100.0) -> NavState:
    state = NavState(np.zeros(3), np.zeros(3), R_nb.copy())
    f_b = R_nb.T @ -strap.g_n
    w_b = R_nb.T @ strap.w_ie_n
    for _ in range(int(seconds * rate_hz)):
        strap.step(state, f_b, w_b, 1.0 / rate_hz)
    return state


@pytest.mark.parametrize("latitude", [None, 45.0, -70.0])
def test_rest_stays_put(latitude):
    R = Rotation.from_euler("ZYX", [130, 4, -7], degrees=True).as_matrix()
    state = _rest(Strapdown(latitude), R)
    assert np.linalg.norm(state.p_n) < 1e-6
    assert np.linalg.norm(state.v_n) < 1e-7
    assert np.degrees(np.linalg.norm(Rotation.from_matrix(state.R_nb.T @ R).as_rotvec())) < 1e-6


def test_earth_rate_ignored_would_drift():
    """Without Earth-rate compensation a gyro sensing it turns the attitude by 15 deg/h: the model matters."""
    strap = Strapdown(45.0)
    R = np.eye(3)
    state = NavState(np.zeros(3), np.zeros(3), R.copy())
    naive = Strapdown(45.0, earth_rate=False)
    for _ in range(3600):
        naive.step(state, R.T @ -naive.g_n, R.T @ strap.w_ie_n, 1.0)
    turned = np.degrees(np.linalg.norm(Rotation.from_matrix(state.R_nb).as_rotvec()))
    assert turned == pytest.approx(np.degrees(np.linalg.norm(earth_rate_ned(45.0))) * 3600, rel=1e-3)


def test_normal_gravity():
    assert normal_gravity_m_s2(0.0) == pytest.approx(9.7803, abs=1e-4)
    assert normal_gravity_m_s2(90.0) == pytest.approx(9.8322, abs=1e-4)


def test_level_attitude_recovers_roll_pitch_yaw():
    R = Rotation.from_euler("ZYX", [-60, 8, 12], degrees=True).as_matrix()
    f = R.T @ np.array([0, 0, -9.81])
    R_est = level_attitude(f, np.radians(-60))
    assert np.allclose(R_est, R, atol=1e-9)
    assert np.degrees(yaw_of(R_est)) == pytest.approx(-60)


def _integrate(motion: Motion, rate_hz: float) -> float:
    run = simulate(motion, 30.0, NOISE_FREE.__class__(**{**NOISE_FREE.__dict__, "imu_rate_hz": rate_hz}),
                   sensors=())
    imu = run.streams.imu
    strap = Strapdown(None, 9.80665)
    _, v0, _, _, _ = motion.sample(np.array([motion.t0]))
    state = NavState(run.truth_p_n[0].copy(), v0[0].copy(), run.truth_R_nb[0].copy())
    for i in range(1, len(imu.t_s)):
        strap.step(state, 0.5 * (imu.f_b[i - 1] + imu.f_b[i]), 0.5 * (imu.w_b[i - 1] + imu.w_b[i]),
                   imu.t_s[i] - imu.t_s[i - 1])
    return float(np.linalg.norm(state.p_n - run.truth_p_n[-1]))


def test_known_trajectory_integrates_back():
    t = np.linspace(0, 60, 13)
    ned = np.stack([0.4 * t, 3 * np.sin(t / 10), 10 + np.sin(t / 7)], 1)
    rpy = np.stack([0.05 * np.sin(t / 5), 0.03 * np.cos(t / 6), 0.5 * np.sin(t / 15)], 1)
    motion = Motion(t, ned, rpy)
    coarse, fine = _integrate(motion, 50.0), _integrate(motion, 400.0)
    assert fine < 1e-4                       # 24 m travelled, turning, heaving and rolling
    assert coarse > 20 * fine                # second order in the step: integration error only
