"""Measurement models of the aiding sensors: innovation, Jacobian and noise for `ErrorStateKF.update`.

Each function takes the filter (nominal state, last bias-corrected body rate) and one measurement and
returns a `Measurement` (y = z - h(x), H against the N_STATES error states, R). Frames: body FRD, NED world;
a sensor's mount gives R_body_sensor and its lever arm (position in the body frame, m).
    - velocity of a sensor origin in its own frame (camera):       v_s = R_sb (R_bn v_n + w_b x l_b)
    - the DVL's, with its scale factor k, mounting correction C and velocity bias b_d:
                                                                   v_d = (1 + k) C^T v_s + b_d
    - depth of the pressure port:                                  d = p_d + (R_nb l_b)_d
    - horizontal position of the GPS antenna, with the fix's share a of the correlated GPS error e_g:
                                                                   p_ne = (p_n + R_nb l_b)_ne + a e_g
    - heading of the tilt-compensated magnetic field + declination: psi = atan2(R_nb[1,0], R_nb[0,0])
    - or, with a known field direction u_n (declination and inclination), the field's direction: u_b = R_bn u_n
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stereo_rig.core.rotations import skew
from visnav.nav.eskf import BD, BG, GE, MA, N_STATES, SF, TH, V, ErrorStateKF


@dataclass(frozen=True)
class Measurement:
    kind: str
    y: np.ndarray
    H: np.ndarray
    R: np.ndarray


@dataclass(frozen=True)
class Lever:
    """A sensor's mount: R_body_sensor (3x3) and lever arm l_b (m, body FRD)."""
    R_bs: np.ndarray
    l_b: np.ndarray

    @classmethod
    def from_mount(cls, mount) -> "Lever":
        """From a stereo_rig.dive.info.Mount (or None: identity at the body origin)."""
        if mount is None:
            return cls(np.eye(3), np.zeros(3))
        return cls(np.asarray(mount.R_body_sensor, float), np.asarray(mount.position_m, float))


IDENTITY = Lever(np.eye(3), np.zeros(3))


def predicted_sensor_velocity(kf: ErrorStateKF, lever: Lever, dvl: bool = False) -> np.ndarray:
    """Velocity of the sensor origin expressed in the sensor frame (m/s); for the DVL (`dvl`) with its
    estimated scale factor, mounting correction and bias."""
    v_s = lever.R_bs.T @ (kf.nav.R_nb.T @ kf.nav.v_n + np.cross(kf.omega_b, lever.l_b))
    return (1.0 + kf.dvl_scale) * (kf.dvl_C.T @ v_s) + kf.dvl_bias if dvl else v_s


def sensor_velocity(kf: ErrorStateKF, kind: str, v_s: np.ndarray, cov_s: np.ndarray, lever: Lever) -> Measurement:
    """A velocity measured in a sensor frame (kind "dvl": DVL bottom track, with its calibration states;
    otherwise the visual odometry's camera) with covariance cov_s."""
    dvl = kind == "dvl"
    A = lever.R_bs.T
    if dvl:
        A = (1.0 + kf.dvl_scale) * kf.dvl_C.T @ A
    R_bn = kf.nav.R_nb.T
    H = np.zeros((3, N_STATES))
    H[:, V] = A @ R_bn
    H[:, TH] = A @ R_bn @ skew(kf.nav.v_n)
    H[:, BG] = A @ skew(lever.l_b)
    if dvl:
        u = kf.dvl_C.T @ predicted_sensor_velocity(kf, lever)
        H[:, SF] = u[:, None]
        H[:, MA] = (1.0 + kf.dvl_scale) * skew(u)
        H[:, BD] = np.eye(3)
    y = np.asarray(v_s, float) - predicted_sensor_velocity(kf, lever, dvl)
    return Measurement(kind, y, H, np.asarray(cov_s, float))


def depth(kf: ErrorStateKF, depth_m: float, sigma_m: float, lever: Lever = IDENTITY) -> Measurement:
    """Pressure depth (m, positive down) of the sensor at the lever arm."""
    arm_n = kf.nav.R_nb @ lever.l_b
    H = np.zeros((1, N_STATES))
    H[0, 2] = 1.0
    H[0, TH] = -skew(arm_n)[2]
    y = np.array([depth_m - (kf.nav.p_n[2] + arm_n[2])])
    return Measurement("depth", y, H, np.array([[sigma_m ** 2]]))


def gps_position(kf: ErrorStateKF, ne_m: np.ndarray, sigma_m: float, lever: Lever = IDENTITY,
                 correlated: float = 1.0) -> Measurement:
    """Horizontal position (north, east; m in the local frame) of the GPS antenna; `sigma_m` is the white part
    of the fix's error, `correlated` the factor a of the filter's GPS error state in it (the fix's correlated
    sigma over the state's; 0: none, as for an RTK fixed solution)."""
    arm_n = kf.nav.R_nb @ lever.l_b
    H = np.zeros((2, N_STATES))
    H[0, 0] = H[1, 1] = 1.0
    H[:, TH] = -skew(arm_n)[:2]
    H[:, GE] = np.eye(2) * correlated
    y = np.asarray(ne_m, float) - (kf.nav.p_n + arm_n)[:2] - correlated * kf.gps_bias
    return Measurement("gps", y, H, np.eye(2) * sigma_m ** 2)


def wrap_angle(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def heading(kf: ErrorStateKF, heading_rad: float, sigma_rad: float, kind: str = "mag") -> Measurement:
    """Heading measurement (rad from north towards east); exact linearisation in the NED attitude error. `kind`
    names the source in the update counts."""
    R = kf.nav.R_nb
    c = R[0, 0] ** 2 + R[1, 0] ** 2
    H = np.zeros((1, N_STATES))
    H[0, TH] = np.array([-R[0, 0] * R[2, 0], -R[1, 0] * R[2, 0], c]) / c
    y = np.array([wrap_angle(heading_rad - math.atan2(R[1, 0], R[0, 0]))])
    return Measurement(kind, y, H, np.array([[sigma_rad ** 2]]))


def field_direction(declination_deg: float, inclination_deg: float) -> np.ndarray:
    """Unit vector of the Earth's magnetic field in NED (inclination positive down)."""
    d, i = math.radians(declination_deg), math.radians(inclination_deg)
    return np.array([math.cos(i) * math.cos(d), math.cos(i) * math.sin(d), math.sin(i)])


def magnetic_field(kf: ErrorStateKF, m_b: np.ndarray, u_n: np.ndarray, sigma: float,
                   offset_b=(0.0, 0.0, 0.0)) -> Measurement:
    """Direction of a body-frame field sample (hard-iron offset removed, normalised) against the known field
    direction u_n: it sees roll and pitch as well as heading, so a tilt error (an accelerometer bias) cannot
    pass into the heading as it does through a tilt-compensated heading. `sigma` per component (unit vector)."""
    m = np.asarray(m_b, float) - np.asarray(offset_b, float)
    R_bn = kf.nav.R_nb.T
    H = np.zeros((3, N_STATES))
    H[:, TH] = R_bn @ skew(u_n)
    y = m / np.linalg.norm(m) - R_bn @ u_n
    return Measurement("mag", y, H, np.eye(3) * sigma ** 2)


def magnetic_heading(R_nb: np.ndarray, m_b: np.ndarray, declination_rad: float = 0.0,
                     offset_b=(0.0, 0.0, 0.0)) -> float:
    """Heading (rad) from a body-frame magnetic field sample (any unit, hard-iron offset removed), levelled
    with the roll and pitch of R_nb (the filter's attitude), plus the magnetic declination."""
    R = R_nb
    yaw = math.atan2(R[1, 0], R[0, 0])
    c, s = math.cos(yaw), math.sin(yaw)
    R_level = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) @ R   # Ry(pitch) Rx(roll)
    m_h = R_level @ (np.asarray(m_b, float) - np.asarray(offset_b, float))
    return wrap_angle(math.atan2(-m_h[1], m_h[0]) + declination_rad)
