"""The pose graph of synthetic scan formation: GTSAM iSAM2 over 2D vehicle poses (gtsam.Pose2).

Node i is the vehicle pose (x north, y east, yaw from north towards east; world NED seen from above) at the
time of one scan line (or of a group of consecutive lines, `mapping.lines_per_node`). Consecutive nodes are
tied by odometry factors from the dead reckoning; loop closures come from scan registrations, with robust
(Huber or Cauchy) noise, and are refused when their yaw disagrees grossly with the current estimate, which
is the dead reckoning corrected by the closures already accepted. The dead reckoning itself is calibrated
online from the type A closures (yaw-rate bias, velocity scale and misalignment; `calibrate_odometry`).
Factors are buffered and handed to iSAM2 in batches (`update`), so a scan line costs a few microseconds
and the solver runs once per closure event.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import gtsam
import numpy as np

from stereo_rig.core.config import field, positive


@dataclass(frozen=True)
class GraphConfig:
    """Noise of the odometry factors, robust kernel of the closures, gating, solver ([map.graph])."""
    # Odometry standard deviations: a random walk in time (per square root of the factor's duration, so
    # independent of how many nodes there are) plus a share of the motion of that factor.
    odometry_xy_m_per_sqrt_s: float = field(0.02, positive)
    odometry_xy_per_m: float = field(0.02, lambda v: v >= 0, "non-negative (m per m travelled)")
    odometry_yaw_deg_per_sqrt_s: float = field(0.5, positive)
    odometry_yaw_per_deg: float = field(0.01, lambda v: v >= 0, "non-negative (deg per deg turned)")
    prior_xy_m: float = field(0.01, positive)
    prior_yaw_deg: float = field(0.5, positive)
    robust: Literal["huber", "cauchy", "none"] = "huber"
    robust_k: float = field(1.345, lambda v: v > 0, "positive (whitened residual units)")
    # Scale applied to each registration's peak-shape covariance before it enters the graph.
    closure_cov_scale: float = field(0.2, positive)
    max_yaw_disagreement_deg: float = field(10.0, lambda v: 0 < v <= 180, "in (0, 180]")
    max_translation_disagreement_m: float = field(0.5, positive)
    # Online calibration of the dead reckoning from the accepted type A closures: a yaw-rate bias (gyro)
    # and a complex velocity factor (DVL scale and yaw misalignment), applied to the odometry factors of
    # the nodes that follow. Forgetting factor per closure; calibration starts after `calibration_min` closures.
    calibrate_odometry: bool = True
    calibration_forgetting: float = field(0.98, lambda v: 0 < v <= 1, "in (0, 1]")
    calibration_min: int = field(4, lambda v: v >= 1, "at least 1")
    # Replace the odometry factors already solved when the calibration has been refined (at 1, 2, 4 ...
    # times calibration_min closures), so the errors found later also leave the nodes laid before.
    recalibrate_past: bool = True
    max_scale_error: float = field(0.2, lambda v: 0 < v < 1, "in (0, 1)")
    max_misalignment_deg: float = field(10.0, lambda v: 0 < v <= 45, "in (0, 45]")
    max_yaw_rate_bias_deg_s: float = field(1.0, positive)
    relinearize_threshold: float = field(0.001, positive)
    extra_iterations: int = field(2, lambda v: 0 <= v <= 20, "0 to 20 solver passes after a closure")


def pose2(p) -> gtsam.Pose2:
    """A gtsam.Pose2 from (x, y, yaw)."""
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def relative(a, b) -> np.ndarray:
    """(x, y, yaw) of pose b in the frame of pose a (a^-1 b)."""
    r = pose2(a).between(pose2(b))
    return np.array([r.x(), r.y(), r.theta()])


def compose(a, b) -> np.ndarray:
    """(x, y, yaw) of a composed with b."""
    r = pose2(a).compose(pose2(b))
    return np.array([r.x(), r.y(), r.theta()])


@dataclass
class Closure:
    """One registration offered to the graph: T_i_j with covariance over (x, y, yaw), and what became of it."""
    i: int
    j: int
    kind: str
    T_i_j: np.ndarray
    cov: np.ndarray
    accepted: bool = False
    reason: str = ""


class OdometryCalibration:
    """Least-squares fit, with forgetting, of the dead reckoning's errors to registrations over short spans:
    registered displacement = k x dead-reckoning displacement (complex numbers x + iy in the first node's
    frame: |k| the velocity scale, arg k the misalignment) and dead-reckoning yaw change - registered yaw
    change = bias x duration."""

    def __init__(self, cfg: GraphConfig):
        self.cfg = cfg
        self._zd, self._dd, self._ry, self._tt, self.count = 0j, 0.0, 0.0, 0.0, 0

    def add(self, dr_rel: np.ndarray, reg_rel: np.ndarray, dt_s: float) -> None:
        f = self.cfg.calibration_forgetting
        z_dr, z_reg = complex(dr_rel[0], dr_rel[1]), complex(reg_rel[0], reg_rel[1])
        self._zd = f * self._zd + z_reg * z_dr.conjugate()
        self._dd = f * self._dd + abs(z_dr) ** 2
        self._ry = f * self._ry + math.remainder(dr_rel[2] - reg_rel[2], 2 * math.pi) * dt_s
        self._tt = f * self._tt + dt_s ** 2
        self.count += 1

    @property
    def velocity_factor(self) -> complex:
        """k, limited to the configured scale and misalignment (1 until enough closures)."""
        if self.count < self.cfg.calibration_min or self._dd < 1e-4:
            return 1 + 0j
        k = self._zd / self._dd
        mag = min(max(abs(k), 1 - self.cfg.max_scale_error), 1 + self.cfg.max_scale_error)
        lim = math.radians(self.cfg.max_misalignment_deg)
        return mag * complex(math.cos(a := max(-lim, min(lim, math.atan2(k.imag, k.real)))), math.sin(a))

    @property
    def yaw_rate_bias_rad_s(self) -> float:
        if self.count < self.cfg.calibration_min or self._tt <= 0:
            return 0.0
        lim = math.radians(self.cfg.max_yaw_rate_bias_deg_s)
        return max(-lim, min(lim, self._ry / self._tt))

    def correct(self, d: np.ndarray, dt_s: float) -> np.ndarray:
        """A dead-reckoning step (x, y, yaw in the previous node's frame) with the calibrated errors removed."""
        z = self.velocity_factor * complex(d[0], d[1])
        return np.array([z.real, z.imag, d[2] - self.yaw_rate_bias_rad_s * dt_s])


class PoseGraph:
    """Odometry chain plus loop closures, solved incrementally by iSAM2."""

    def __init__(self, cfg: GraphConfig = GraphConfig()):
        self.cfg = cfg
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(cfg.relinearize_threshold)
        params.relinearizeSkip = 1
        self._isam = gtsam.ISAM2(params)
        self._factors = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._est = np.zeros((0, 3))
        self._dr: list[np.ndarray] = []
        self._t: list[float] = []
        self.calibration = OdometryCalibration(cfg)
        self._buffered_odometry: list[tuple[int, int]] = []   # (slot in the buffer, node) of odometry factors
        self._odometry_index: dict[int, int] = {}      # node -> iSAM2 index of its odometry factor
        self._next_recalibration = cfg.calibration_min
        self._solved = 0
        self.closures: list[Closure] = []

    def __len__(self) -> int:
        return len(self._est)

    @property
    def estimates(self) -> np.ndarray:
        """(N, 3) current (x, y, yaw) of every node: the solver's, dead reckoning after the last solve."""
        return self._est

    def add_node(self, t_s: float, dr_pose) -> int:
        """A new node at time `t_s` and dead-reckoning pose `dr_pose` (x, y, yaw), tied to the previous one;
        returns its index."""
        dr_pose = np.asarray(dr_pose, dtype=float)
        i, cfg = len(self._est), self.cfg
        if i == 0:
            sig = [cfg.prior_xy_m, cfg.prior_xy_m, math.radians(cfg.prior_yaw_deg)]
            self._factors.add(gtsam.PriorFactorPose2(0, pose2(dr_pose), gtsam.noiseModel.Diagonal.Sigmas(np.array(sig))))
            guess = dr_pose
        self._dr.append(dr_pose)
        self._t.append(float(t_s))
        if i > 0:
            factor = self._odometry(i)
            self._buffered_odometry.append((self._factors.size(), i))
            self._factors.add(factor)
            guess = compose(self._est[i - 1], np.array([*factor.measured().translation(), factor.measured().theta()]))
        self._values.insert(i, pose2(guess))
        self._est = np.vstack([self._est, guess])
        return i

    def _odometry(self, i: int) -> gtsam.BetweenFactorPose2:
        """The odometry factor from node i - 1 to node i, with the current calibration of the dead reckoning."""
        cfg = self.cfg
        dt = max(self._t[i] - self._t[i - 1], 1e-6)
        d = relative(self._dr[i - 1], self._dr[i])
        if cfg.calibrate_odometry:
            d = self.calibration.correct(d, dt)
        root_dt = math.sqrt(dt)
        s_xy = cfg.odometry_xy_m_per_sqrt_s * root_dt + cfg.odometry_xy_per_m * math.hypot(d[0], d[1])
        s_yaw = math.radians(cfg.odometry_yaw_deg_per_sqrt_s) * root_dt + cfg.odometry_yaw_per_deg * abs(d[2])
        return gtsam.BetweenFactorPose2(i - 1, i, pose2(d), gtsam.noiseModel.Diagonal.Sigmas(np.array([s_xy, s_xy, s_yaw])))

    def _closure_noise(self, cov: np.ndarray):
        base = gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov, dtype=float) * self.cfg.closure_cov_scale)
        if self.cfg.robust == "none":
            return base
        kernel = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy}[self.cfg.robust]
        return gtsam.noiseModel.Robust.Create(kernel.Create(self.cfg.robust_k), base)

    def add_closure(self, i: int, j: int, T_i_j, cov, kind: str) -> Closure:
        """Offer the registration T_i_j (x, y, yaw of node j in node i's frame); refused when it disagrees
        with the current estimate by more than the configured yaw or translation. Takes effect at `update`."""
        c = Closure(i, j, kind, np.asarray(T_i_j, dtype=float), np.asarray(cov, dtype=float))
        guess = relative(self._est[i], self._est[j])
        yaw_off = abs(math.degrees(math.remainder(c.T_i_j[2] - guess[2], 2 * math.pi)))
        xy_off = float(np.hypot(*(c.T_i_j[:2] - guess[:2])))
        if yaw_off > self.cfg.max_yaw_disagreement_deg:
            c.reason = f"yaw off by {yaw_off:.1f} deg"
        elif xy_off > self.cfg.max_translation_disagreement_m:
            c.reason = f"translation off by {xy_off:.2f} m"
        elif not np.all(np.isfinite(c.cov)) or np.linalg.eigvalsh(c.cov).min() <= 0:
            c.reason = "covariance not positive definite"
        else:
            c.accepted = True
            if kind == "A":
                self.calibration.add(relative(self._dr[i], self._dr[j]), c.T_i_j, self._t[j] - self._t[i])
            self._factors.add(gtsam.BetweenFactorPose2(i, j, pose2(c.T_i_j), self._closure_noise(c.cov)))
        self.closures.append(c)
        return c

    def update(self) -> None:
        """Hand the buffered factors and nodes to iSAM2 and refresh every node's estimate."""
        if self._factors.size() == 0 and self._values.size() == 0:
            return
        closure = any(c.accepted for c in self.closures[self._solved:])
        indices = list(self._isam.update(self._factors, self._values).getNewFactorsIndices())
        self._odometry_index.update((node, indices[slot]) for slot, node in self._buffered_odometry)
        if self.cfg.calibrate_odometry and self.cfg.recalibrate_past and self.calibration.count >= self._next_recalibration:
            self._recalibrate()
        for _ in range(self.cfg.extra_iterations if closure else 0):
            self._isam.update()
        self._factors, self._values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        self._buffered_odometry = []
        self._solved = len(self.closures)
        self._est = gtsam.utilities.extractPose2(self._isam.calculateEstimate())

    def _recalibrate(self) -> None:
        """Replace every solved odometry factor by one with the current calibration."""
        nodes = sorted(self._odometry_index)
        graph = gtsam.NonlinearFactorGraph()
        for i in nodes:
            graph.add(self._odometry(i))
        result = self._isam.update(graph, gtsam.Values(), [self._odometry_index[i] for i in nodes])
        self._odometry_index = dict(zip(nodes, result.getNewFactorsIndices()))
        self._next_recalibration *= 2
