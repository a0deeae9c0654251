"""Measurement models: Jacobians against finite differences (every error state, the DVL's calibration states
included), each update reduces the error of a perturbed state, the chi-square gate rejects an outlier and
counts it."""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from visnav.nav import updates
from visnav.nav.eskf import GE, N_STATES, DvlErrors, ErrorStateKF, ImuNoise
from visnav.nav.strapdown import NavState, Strapdown, exp_so3
from visnav.nav.updates import Lever

R_TRUE = Rotation.from_euler("ZYX", [40, 5, -3], degrees=True).as_matrix()
P_TRUE, V_TRUE, W_TRUE = np.array([3.0, -2.0, 12.0]), np.array([0.4, 0.2, -0.05]), np.array([0.02, -0.01, 0.2])
DVL = Lever(Rotation.from_euler("z", 45, degrees=True).as_matrix(), np.array([-0.1, 0.05, 0.15]))
CAMERA = Lever(Rotation.from_euler("z", 90, degrees=True).as_matrix(), np.array([0.3, 0.0, 0.2]))
ARM = Lever(np.eye(3), np.array([0.1, -0.1, -0.3]))
M_N = np.array([0.5, 0.02, 0.86])   # magnetic field, NED, unit-ish


def _filter(p=P_TRUE, v=V_TRUE, R=R_TRUE, b_g=None, dvl_errors=DvlErrors()) -> ErrorStateKF:
    kf = ErrorStateKF(NavState(p.copy(), v.copy(), R.copy()), ImuNoise(), Strapdown(), gyro_bias=b_g,
                      dvl_errors=dvl_errors)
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
        "mag_field": lambda kf: updates.magnetic_field(kf, 40.0 * R_TRUE.T @ U_N + 3.0, U_N, 0.01, (3.0, 3.0, 3.0)),
    }


U_N = updates.field_direction(1.9, 58.4)
CALIBRATION = np.array([0.02, 0.01, -0.02, 0.04, 0.003, -0.002, 0.001])   # DVL scale, mount rotvec, bias


def _perturbed(dx: np.ndarray, calibration=np.zeros(7)) -> ErrorStateKF:
    kf = _filter(P_TRUE + dx[0:3], V_TRUE + dx[3:6], exp_so3(dx[6:9]) @ R_TRUE, b_g=dx[12:15])
    kf.dvl_scale = calibration[0] + dx[15]
    kf.dvl_C = exp_so3(calibration[1:4]) @ exp_so3(dx[16:19])
    kf.dvl_bias = calibration[4:7] + dx[19:22]
    kf.gps_bias = dx[GE].copy()
    return kf


@pytest.mark.parametrize("name", ["dvl", "vision", "depth", "gps", "mag", "mag_field"])
@pytest.mark.parametrize("calibration", [np.zeros(7), CALIBRATION])
def test_jacobian_matches_finite_differences(name, calibration):
    model = _models()[name]
    base = _perturbed(np.zeros(N_STATES), calibration)
    y0, H = model(base).y, model(base).H
    eps = 1e-6
    for k in [k for k in range(N_STATES) if not 9 <= k < 12]:     # the accelerometer bias enters no aid
        dx = np.zeros(N_STATES)
        dx[k] = eps
        numeric = -(model(_perturbed(dx, calibration)).y - y0) / eps      # y = z - h(x): dh = -dy
        assert np.allclose(numeric, H[:, k], atol=1e-5), f"state {k}"


@pytest.mark.parametrize("name, dx_slice, size", [("dvl", slice(3, 6), 0.2), ("vision", slice(3, 6), 0.2),
                                                  ("depth", slice(2, 3), 0.3), ("gps", slice(0, 2), 1.0),
                                                  ("mag", slice(8, 9), 0.1)])
def test_update_reduces_error(name, dx_slice, size):
    dx = np.zeros(N_STATES)
    dx[dx_slice] = size
    kf = _perturbed(dx)
    kf.P[dx_slice, dx_slice] += np.eye(dx_slice.stop - dx_slice.start) * size ** 2
    kf.P[GE, GE] = np.eye(2) * 0.1 ** 2       # a GPS whose correlated error is small: the fix corrects the position
    before = size * math.sqrt(dx_slice.stop - dx_slice.start)
    m = _models()[name](kf)
    assert kf.update(m.kind, m.y, m.H, m.R)
    err = np.concatenate([kf.nav.p_n - P_TRUE, kf.nav.v_n - V_TRUE,
                          Rotation.from_matrix(kf.nav.R_nb @ R_TRUE.T).as_rotvec()])
    assert np.linalg.norm(err[dx_slice]) < 0.5 * before
    assert kf.accepted == {m.kind: 1} and kf.rejected == {}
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
    from stereo_rig.core.geodesy import geodetic_to_ned
    north = geodetic_to_ned(43.70, 7.29, (43.69, 7.29))
    east = geodetic_to_ned(43.69, 7.30, (43.69, 7.29))
    assert north[0] == pytest.approx(1111.0, rel=2e-3) and abs(north[1]) < 1e-9
    assert east[1] == pytest.approx(1111.95 * math.cos(math.radians(43.69)) * 1.0, rel=3e-3)


def test_dvl_calibration_states_are_estimated_with_heading_changes():
    """A DVL reading 3 % long on a mount turned 2 deg: fused against a known velocity at several headings, the
    filter finds the scale factor and the mounting yaw, and its sigma covers what remains."""
    def known_motion(kf):                      # velocity and attitude are given: only the DVL's calibration is free
        kf.P[3:9, :] = kf.P[:, 3:9] = 0.0
        kf.P[3:9, 3:9] = np.eye(6) * 1e-10

    kf = _filter(dvl_errors=DvlErrors(scale_sigma=0.01, misalignment_sigma_deg=(1.0, 1.0, 2.0)))
    known_motion(kf)
    true_C = exp_so3(np.radians([0.0, 0.0, 2.0]))
    for yaw in np.radians(np.arange(0, 360, 30)):
        kf.nav.R_nb = Rotation.from_euler("z", yaw).as_matrix()
        kf.nav.v_n = kf.nav.R_nb @ np.array([0.5, 0.1, 0.0])
        v_dvl = 1.03 * true_C.T @ updates.predicted_sensor_velocity(kf, DVL)
        m = updates.sensor_velocity(kf, "dvl", v_dvl, np.eye(3) * 1e-6, DVL)
        kf.update(m.kind, m.y, m.H, m.R)
        known_motion(kf)
    yaw_mis = Rotation.from_matrix(kf.dvl_C).as_rotvec()[2]
    assert kf.dvl_scale == pytest.approx(0.03, abs=3 * kf.sigma[15] + 1e-3)
    assert math.degrees(yaw_mis) == pytest.approx(2.0, abs=0.2)
    assert kf.sigma[15] < 0.005 and kf.rejected == {}


def test_correlated_gps_error_is_not_averaged_away():
    """A minute of fixes at a still surface, all 1.5 m off (a fully correlated error): the GPS error state keeps
    the position sigma near the fixes' correlated sigma instead of shrinking it by sqrt(60), so the 3-sigma
    bound still holds the 1.5 m (a white model would claim a few centimetres)."""
    kf = ErrorStateKF(NavState(P_TRUE.copy(), np.zeros(3), np.eye(3)), ImuNoise(), Strapdown(),
                      gps_sigma_m=1.0, gps_correlation_s=30.0)
    f_still = -kf.strapdown.g_n
    offset = np.array([1.5, 0.0])
    for _ in range(60):
        for _ in range(10):
            kf.propagate(f_still, np.zeros(3), 0.1)
        m = updates.gps_position(kf, P_TRUE[:2] + offset, 0.1)
        assert kf.update(m.kind, m.y, m.H, m.R)
    err = kf.nav.p_n[:2] - P_TRUE[:2]
    assert kf.sigma[0] > 0.5 and np.all(np.abs(err) <= 3 * kf.sigma[:2])
    assert np.linalg.norm(kf.gps_bias + err - offset) < 0.05     # position + GPS error still explain the fixes


def test_field_direction_update_corrects_tilt_and_heading():
    """An attitude error across the field direction (tilt and heading mixed) shrinks with one field sample."""
    phi = np.cross(U_N, [0.0, 1.0, 0.0])
    phi *= 0.05 / np.linalg.norm(phi)
    dx = np.zeros(N_STATES)
    dx[6:9] = phi
    kf = _perturbed(dx)
    kf.P[6:9, 6:9] += np.eye(3) * 0.05 ** 2
    m = _models()["mag_field"](kf)
    assert kf.update(m.kind, m.y, m.H, m.R)
    assert np.linalg.norm(Rotation.from_matrix(kf.nav.R_nb @ R_TRUE.T).as_rotvec()) < 0.4 * 0.05


def test_magnetic_heading_is_tilt_compensated():
    for yaw, roll, pitch in [(10, 0, 0), (-120, 15, -10), (170, -20, 25)]:
        R = Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True).as_matrix()
        field_b = R.T @ np.array([0.5, 0.0, 0.86])
        assert math.degrees(updates.magnetic_heading(R, field_b)) == pytest.approx(yaw, abs=1e-6)
