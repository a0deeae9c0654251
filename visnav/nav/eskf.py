"""Error-state Kalman filter (24 states) around the strapdown mechanisation.

Error state dx = [dp_n (3, m), dv_n (3, m/s), phi_n (3, rad), db_a (3, m/s^2), db_g (3, rad/s),
dk (1, DVL scale factor), dm (3, rad, DVL mounting misalignment), db_d (3, m/s, DVL velocity bias),
de_g (2, m, the GPS fixes' correlated north/east error)], with the
true attitude R_nb = Exp(phi_n) R_nb_est (attitude error in the NED frame), biases and scale true = estimate +
error, and the DVL's true mount R_body_dvl = R_nominal C_est Exp(dm). The DVL and GPS states put those sensors'
correlated errors into the covariance, so that it contains the true error (see DvlErrors for which are on).
Continuous error dynamics (earth-rate terms neglected, see strapdown.py):
    dp' = dv,  dv' = -[f_n x] phi - R_nb db_a + n_a,  phi' = -R_nb db_g + n_g,  db_a' = w_a,  db_g' = w_g,
    dk' = 0,  dm' = 0,  db_d' = -db_d / tau_d + w_d,  de_g' = -de_g / tau_g + w_g
(first-order Gauss-Markov processes, stationary std sigma_d and sigma_g). With the GPS error a state, every fix
can be fused: averaging fixes at the surface gains what their correlation allows, and no more.
filterpy's predict/update (Joseph form) carry the covariance; after each accepted update the error is
injected into the nominal state and reset to zero. The covariance is propagated every
`covariance_period_s` (and before every update) with the transition of the interval, which keeps the
per-IMU-sample cost to the mechanisation alone.
A run of `max_consecutive_rejections` rejected updates of one kind ends in a reset, not in a coast: the
variance of the states that kind measures directly (RESET_STATES: velocity for the DVL and vision, heading
for the magnetometer...) is raised just enough that the innovation passes the gate, and the update is fused.
Every change of the covariance other than an update (propagation, reset, re-initialised GPS error) goes
through `transition`, which an attached `recorder` (visnav.nav.smoother) sees, for the backward pass.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from filterpy.kalman import predict as kf_predict, update as kf_update
from scipy.special import chdtri

from stereo_rig.core.config import field, non_negative, positive
from stereo_rig.core.rotations import skew
from visnav.nav.strapdown import NavState, Strapdown, exp_so3

P, V, TH, BA, BG = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
SF, MA, BD, GE = slice(15, 16), slice(16, 19), slice(19, 22), slice(22, 24)
N_STATES = 24
# the states a run of rejected updates resets, by update kind (the ones its measurement sees directly)
RESET_STATES = {"dvl": np.r_[3:6], "vision": np.r_[3:6], "mag": np.r_[6:9], "gps": np.r_[0:2], "depth": np.r_[2:3]}


@dataclass(frozen=True)
class ImuNoise:
    """IMU noise model (the [imu] table of configs/nav.toml); densities per square-root hertz."""
    accel_noise: float = field(0.01, positive)          # m/s^2/sqrt(Hz) (velocity random walk)
    gyro_noise: float = field(0.001, positive)            # rad/s/sqrt(Hz) (angle random walk)
    accel_bias_walk: float = field(1e-4, positive)       # m/s^3/sqrt(Hz)
    gyro_bias_walk: float = field(2e-6, positive)        # rad/s^2/sqrt(Hz)
    initial_accel_bias: float = field(0.1, positive)    # m/s^2, 1 sigma
    initial_gyro_bias: float = field(0.01, positive)    # rad/s, 1 sigma
    initial_position_m: float = field(0.1, positive)     # 1 sigma per axis
    initial_velocity_m_s: float = field(0.05, positive)
    initial_tilt_rad: float = field(0.01, positive)      # roll, pitch
    initial_yaw_rad: float = field(0.05, positive)
    covariance_period_s: float = field(0.02, positive)   # covariance propagation step


@dataclass(frozen=True)
class DvlErrors:
    """Priors of the DVL's systematic errors (the [dvl] table of configs/nav.toml), one sigma each.

    The velocity bias (default 1 mm/s, 60 s correlation: the A50's long-term accuracy at survey speeds, and what
    the simulator draws) is always a state. The scale factor and the mount's misalignment are states with a zero
    prior by default, i.e. off: on the simulated dives estimating them (1 %, 1/1/2 deg) made the position worse
    (synthetic transect 0.07-0.12 % -> 0.5-0.7 % of the distance) and the bias state alone kept the covariance
    honest even on the degraded tank (docs/navigation.md). Set them for a DVL whose calibration is in doubt."""
    scale_sigma: float = field(0.0, non_negative)                        # relative
    misalignment_sigma_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)   # roll, pitch, yaw of the mount
    bias_sigma_m_s: float = field(0.001, positive)                 # stationary std per axis
    bias_correlation_s: float = field(60.0, positive)


@dataclass
class UpdateRecord:
    """One measurement update: time, source kind, accepted, normalised innovation squared and its degrees of
    freedom, position correction applied (m, NED) and the prior position sigma (m, per axis)."""
    t_s: float
    kind: str
    accepted: bool
    nis: float
    dof: int
    dp_n: np.ndarray
    prior_sigma_p: np.ndarray


class ErrorStateKF:
    """Nominal state + biases + DVL calibration + error covariance; `propagate` per IMU sample, `update` per aid."""

    def __init__(self, state: NavState, noise: ImuNoise, strapdown: Strapdown, gate_probability: float = 0.999,
                 accel_bias=None, gyro_bias=None, max_consecutive_rejections: int = 0,
                 dvl_errors: DvlErrors = DvlErrors(), gps_sigma_m: float = 1.0, gps_correlation_s: float = 30.0):
        self.nav = state
        self.noise = noise
        self.dvl_errors = dvl_errors
        self.strapdown = strapdown
        self.b_a = np.zeros(3) if accel_bias is None else np.asarray(accel_bias, float).copy()
        self.b_g = np.zeros(3) if gyro_bias is None else np.asarray(gyro_bias, float).copy()
        self.dvl_scale = 0.0            # estimated DVL scale factor error (measured = (1 + k) true)
        self.dvl_C = np.eye(3)          # estimated mounting correction: R_body_dvl = R_nominal C
        self.dvl_bias = np.zeros(3)     # estimated DVL velocity bias (m/s, DVL frame)
        self.gps_bias = np.zeros(2)     # estimated correlated error of the GPS fixes (m, north, east)
        self.gps_sigma_m, self.gps_correlation_s = gps_sigma_m, gps_correlation_s
        d = dvl_errors
        self.P = np.diag(np.concatenate([np.full(3, noise.initial_position_m ** 2),
                                         np.full(3, noise.initial_velocity_m_s ** 2),
                                         [noise.initial_tilt_rad ** 2] * 2 + [noise.initial_yaw_rad ** 2],
                                         np.full(3, noise.initial_accel_bias ** 2),
                                         np.full(3, noise.initial_gyro_bias ** 2),
                                         [d.scale_sigma ** 2], np.radians(d.misalignment_sigma_deg) ** 2,
                                         np.full(3, d.bias_sigma_m_s ** 2), np.full(2, gps_sigma_m ** 2)]))
        self.gate_probability = gate_probability
        # After this many rejections in a row of one kind, the filter's belief in what that kind measures is reset
        # and its next update fused: the filter, not the sensor, is then the likely culprit. 0: never.
        self.max_consecutive_rejections = max_consecutive_rejections
        self.resets: dict[str, int] = {}
        self.recorder = None            # sees every transition and correction (visnav.nav.smoother.RtsRecorder)
        self._in_a_row: dict[str, int] = {}
        self.omega_b = np.zeros(3)   # last bias-corrected angular rate (rad/s, body), for lever arms
        self.t_s: float | None = None
        self.records: list[UpdateRecord] = []
        # which updates `records` keeps, from (kind, accepted); None: all (a live run of hours keeps only some)
        self.keep_record: Callable[[str, bool], bool] | None = None
        self.rejected: dict[str, int] = {}
        self.accepted: dict[str, int] = {}
        self._acc_dt = 0.0
        self._acc_f_n = np.zeros(3)
        self._gates: dict[int, float] = {}
        self._F = np.zeros((N_STATES, N_STATES))
        self._F[P, V] = np.eye(3)
        self._F[BD, BD] = -np.eye(3) / dvl_errors.bias_correlation_s
        self._F[GE, GE] = -np.eye(2) / gps_correlation_s
        self._I = np.eye(N_STATES)
        self._zero = np.zeros(N_STATES)
        self._Q_terms: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    # -- prediction ---------------------------------------------------------------------------------------
    def propagate(self, f_m: np.ndarray, w_m: np.ndarray, dt_s: float) -> None:
        """Mechanise one IMU sample (raw specific force f_m, rate w_m, body) over dt_s and accumulate the
        covariance propagation."""
        self.omega_b = w_m - self.b_g
        f_n = self.strapdown.step(self.nav, f_m - self.b_a, self.omega_b, dt_s)
        self._acc_f_n += f_n * dt_s
        self._acc_dt += dt_s
        if self.t_s is not None:
            self.t_s += dt_s               # the caller may set the sample's own time afterwards
        if self._acc_dt >= self.noise.covariance_period_s:
            self.flush()

    def flush(self) -> None:
        """Propagate the covariance over the time accumulated since the last propagation."""
        dt = self._acc_dt
        if dt <= 0:
            return
        f_n = self._acc_f_n / dt
        R = self.nav.R_nb
        F = self._F
        F[V, TH] = -skew(f_n)
        F[V, BA] = -R
        F[TH, BG] = -R
        Fdt = F * dt
        Phi = self._I + Fdt + 0.5 * Fdt @ Fdt
        _, P = kf_predict(self._zero, self.P, F=Phi, Q=self._process_noise(dt))
        self.transition(Phi, P)
        self.dvl_bias *= math.exp(-dt / self.dvl_errors.bias_correlation_s)    # the Gauss-Markov means decay
        self.gps_bias *= math.exp(-dt / self.gps_correlation_s)
        self._acc_dt = 0.0
        self._acc_f_n[:] = 0.0

    def transition(self, Phi: np.ndarray | None, P_next: np.ndarray) -> None:
        """The error covariance becomes P_next through the error transition Phi (None: identity), with noise
        P_next - Phi P Phi^T; the recorder, if any, sees it."""
        if self.recorder is not None:
            self.recorder.transition(self.P, self._I if Phi is None else Phi, P_next)
        self.P = P_next

    def _process_noise(self, dt: float) -> np.ndarray:
        """Discrete process noise over dt: white densities times dt, and the position's share of the velocity
        noise (dt^3 / 3, cross terms dt^2 / 2)."""
        if self._Q_terms is None:
            n = self.noise
            d = self.dvl_errors
            q1 = np.diag(np.concatenate([np.zeros(3), np.full(3, n.accel_noise ** 2), np.full(3, n.gyro_noise ** 2),
                                         np.full(3, n.accel_bias_walk ** 2), np.full(3, n.gyro_bias_walk ** 2),
                                         np.zeros(4), np.full(3, 2 * d.bias_sigma_m_s ** 2 / d.bias_correlation_s),
                                         np.full(2, 2 * self.gps_sigma_m ** 2 / self.gps_correlation_s)]))
            q2, q3 = np.zeros((N_STATES, N_STATES)), np.zeros((N_STATES, N_STATES))
            q2[P, V] = q2[V, P] = np.eye(3) * n.accel_noise ** 2 / 2
            q3[P, P] = np.eye(3) * n.accel_noise ** 2 / 3
            self._Q_terms = (q1, q2, q3)
        q1, q2, q3 = self._Q_terms
        return q1 * dt + q2 * (dt * dt) + q3 * (dt * dt * dt)

    # -- measurement update -------------------------------------------------------------------------------
    def gate(self, dof: int) -> float:
        """Chi-square threshold of the innovation test for `dof` degrees of freedom."""
        if dof not in self._gates:
            self._gates[dof] = float(chdtri(dof, 1.0 - self.gate_probability))
        return self._gates[dof]

    def update(self, kind: str, y: np.ndarray, H: np.ndarray, R: np.ndarray, t_s: float | None = None) -> bool:
        """Fuse innovation y = z - h(x) with Jacobian H and noise R, after a chi-square test on the
        normalised innovation squared. Rejected updates are counted per `kind`; after
        `max_consecutive_rejections` in a row the states RESET_STATES[kind] are reset (`reset_for`) and the
        update is fused (counted in `resets`). Returns acceptance."""
        self.flush()
        y = np.atleast_1d(np.asarray(y, float))
        nis = self._nis(y, H, R)
        prior_sigma = np.sqrt(np.diag(self.P)[P])
        accepted = bool(np.isfinite(nis) and nis <= self.gate(len(y)))
        limit = self.max_consecutive_rejections
        if not accepted and np.isfinite(nis) and limit and self._in_a_row.get(kind, 0) >= limit \
                and kind in RESET_STATES:
            accepted = self.reset_for(RESET_STATES[kind], y, H, R)
            self.resets[kind] = self.resets.get(kind, 0) + int(accepted)
        self._in_a_row[kind] = 0 if accepted else self._in_a_row.get(kind, 0) + 1
        dp = np.zeros(3)
        if accepted:
            dx, P_post = kf_update(np.zeros(N_STATES), self.P, y, R, H)
            self.P = 0.5 * (P_post + P_post.T)
            dp = dx[P].copy()
            self.inject(dx)
            if self.recorder is not None:
                self.recorder.correction(dx)
            self.accepted[kind] = self.accepted.get(kind, 0) + 1
        else:
            self.rejected[kind] = self.rejected.get(kind, 0) + 1
        if self.keep_record is None or self.keep_record(kind, accepted):
            self.records.append(UpdateRecord(self.t_s if t_s is None else t_s, kind, accepted, nis, len(y), dp,
                                             prior_sigma))
        return accepted

    def _nis(self, y, H, R, P=None) -> float:
        S = H @ (self.P if P is None else P) @ H.T + R
        return float(y @ np.linalg.solve(S, y))

    def reset_for(self, states: np.ndarray, y, H, R) -> bool:
        """Raise the variance of `states` (adding a times the identity there, a the smallest power of 2 times
        1e-8 that does it) until innovation y passes half the gate: the filter stops believing what the
        rejected measurements contradict. False when no such a up to 1e8 exists."""
        D = np.zeros((N_STATES, N_STATES))
        D[states, states] = 1.0
        target = 0.5 * self.gate(len(y))
        a = 1e-8
        while a <= 1e8:
            if self._nis(y, H, R, self.P + a * D) <= target:
                self.transition(None, self.P + a * D)
                return True
            a *= 2.0
        return False

    def inject(self, dx: np.ndarray) -> None:
        """Add the estimated error to the nominal state (the error state is then zero)."""
        self.nav.p_n += dx[P]
        self.nav.v_n += dx[V]
        self.nav.R_nb = exp_so3(dx[TH]) @ self.nav.R_nb
        self.b_a += dx[BA]
        self.b_g += dx[BG]
        self.dvl_scale += float(dx[SF][0])
        self.dvl_C = self.dvl_C @ exp_so3(dx[MA])
        self.dvl_bias += dx[BD]
        self.gps_bias += dx[GE]

    @property
    def sigma(self) -> np.ndarray:
        """One-sigma of every error state (N_STATES,)."""
        return np.sqrt(np.maximum(np.diag(self.P), 0.0))
