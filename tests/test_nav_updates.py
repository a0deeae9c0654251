"""Measurement models: Jacobians against finite differences, each update reduces the error of a perturbed
state, the chi-square gate rejects an outlier and counts it."""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from visnav.nav import updates
from visnav.nav.eskf import ErrorStateKF, ImuNoise
from visnav.nav.strapdown import NavState, Strapdown, exp_so3
from visnav.nav.updates import Lever

R_TRUE = Rotation.from_euler("ZYX", [40, 5, -3], degrees=True).as_matrix()
P_TRUE, V_TRUE, W_TRUE = np.array([3.0, -2.0, 12.0]), np.array([0.4, 0.2, -0.05]), np.array([0.02, -0.01, 0.2])
DVL = Lever(Rotation.from_euler("z", 45, degrees=True).as_matrix(), np.array([-0.1, 0.05, 0.15]))
CAMERA = Lever(Rotation.from_euler("z", 90, degrees=True).as_matrix(), np.array([0.3, 0.0, 0.2]))
ARM = Lever(np.eye(3), np.array([0.1, -0.1, -0.3]))
M_N = np.array([0.5, 0.02, 0.86])   # magnetic field, NED, unit-ish


def _filter(p=P_TRUE, v=V_TRUE, R=R_TRUE, b_g=None) -> ErrorStateKF:
    kf = ErrorStateKF(NavState(p.copy(), v.copy(), R.copy()), ImuNoise(), Strapdown(), gyro_bias=b_g)
    kf.omega_b = W_TRUE - kf.b_g
    kf.t_s = 0.0
    return kf


def _models():
    """name -> function(kf) giving a Measurement of the TRUE state's value."""
    truth = _filter()
    return {
        "dvl": lambda kf: updates.sensor_velocity(kf, "dvl", updates.predicted_sensor_velocity(truth, DVL),
                                                  np.eye(3) * 1e-4, DVL),
        "vision": lambda kf: updates.sensor_velocity(kf, "vision", updates.predicted_sensor_velocity(truth, CAMERA),
                                                     np.eye(3) * 1e-4, CAMERA),
        "depth": lambda kf: updates.depth(kf, P_TRUE[2] + (R_TRUE @ ARM.l_b)[2], 0.01, ARM),
        "gps": lambda kf: updates.gps_position(kf, (P_TRUE + R_TRUE @ ARM.l_b)[:2], 0.5, ARM),
        "mag": lambda kf: updates.heading(kf, updates.magnetic_heading(R_TRUE, R_TRUE.T @ M_N), 0.01),
    }


def _perturbed(dx: np.ndarray) -> ErrorStateKF:
    kf = _filter(P_TRUE + dx[0:3], V_TRUE + dx[3:6], exp_so3(dx[6:9]) @ R_TRUE, b_g=dx[12:15])
    return kf


@pytest.mark.parametrize("name", ["dvl", "vision", "depth", "gps", "mag"])
def test_jacobian_matches_finite_differences(name):
    model = _models()[name]
    y0 = model(_filter()).y
    H = model(_filter()).H
    eps = 1e-6
    for k in list(range(9)) + [12, 13, 14]:
        dx = np.zeros(15)
        dx[k] = eps
        numeric = -(model(_perturbed(dx)).y - y0) / eps      # y = z - h(x): dh = -dy
        assert np.allclose(numeric, H[:, k], atol=1e-5), f"state {k}"


@pytest.mark.parametrize("name, dx_slice, size", [("dvl", slice(3, 6), 0.2), ("vision", slice(3, 6), 0.2),
                                                  ("depth", slice(2, 3), 0.3), ("gps", slice(0, 2), 1.0),
                                                  ("mag", slice(8, 9), 0.1)])
def test_update_reduces_error(name, dx_slice, size):
    dx = np.zeros(15)
    dx[dx_slice] = size
    kf = _perturbed(dx)
    kf.P[dx_slice, dx_slice] += np.eye(dx_slice.stop - dx_slice.start) * size ** 2
    before = size * math.sqrt(dx_slice.stop - dx_slice.start)
    m = _models()[name](kf)
    assert kf.update(m.kind, m.y, m.H, m.R)
    err = np.concatenate([kf.nav.p_n - P_TRUE, kf.nav.v_n - V_TRUE,
                          Rotation.from_matrix(kf.nav.R_nb @ R_TRUE.T).as_rotvec()])
    assert np.linalg.norm(err[dx_slice]) < 0.5 * before
    assert kf.accepted == {name: 1} and kf.rejected == {}
    sd_before = math.sqrt(kf.noise.initial_position_m ** 2 + size ** 2) if name in ("depth", "gps") else None
    if sd_before is not None:
        assert kf.sigma[dx_slice].max() < sd_before   # the covariance shrinks too


def test_gate_rejects_outlier_and_counts_it():
    kf = _filter()
    truth_state = kf.nav.copy()
    P_before = kf.P.copy()
    m = _models()["dvl"](kf)
    assert not kf.update("dvl", m.y + np.array([2.0, 0.0, 0.0]), m.H, m.R)   # 2 m/s off: far outside the gate
    assert kf.rejected == {"dvl": 1}
    assert np.array_equal(kf.nav.v_n, truth_state.v_n) and np.array_equal(kf.P, P_before)
    assert kf.update("dvl", m.y, m.H, m.R)                                   # the good one still passes
    assert kf.records[0].accepted is False and kf.records[0].nis > kf.gate(3)


def test_geodetic_to_ned_scale():
    north = updates.geodetic_to_ned(43.70, 7.29, (43.69, 7.29))
    east = updates.geodetic_to_ned(43.69, 7.30, (43.69, 7.29))
    assert north[0] == pytest.approx(1111.0, rel=2e-3) and abs(north[1]) < 1e-9
    assert east[1] == pytest.approx(1111.95 * math.cos(math.radians(43.69)) * 1.0, rel=3e-3)


def test_magnetic_heading_is_tilt_compensated():
    for yaw, roll, pitch in [(10, 0, 0), (-120, 15, -10), (170, -20, 25)]:
        R = Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True).as_matrix()
        field_b = R.T @ np.array([0.5, 0.0, 0.86])
        assert math.degrees(updates.magnetic_heading(R, field_b)) == pytest.approx(yaw, abs=1e-6)
