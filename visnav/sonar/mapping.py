"""The mapping loop: scan lines in, pose graph with type A and type B loop closures, trajectory and map out.

Two methods share everything but the scans (../shared/papers/sonar-synthetic-scan-formation-ping360.txt):
- "ssf" (synthetic scan formation): every scan line is a node (or `lines_per_node` lines share one); each
  time a closure is attempted the scans involved are rendered again from the current graph estimates;
- "conventional" (scan SLAM, the baseline): each scan is formed once, from dead reckoning, when its last
  line arrives, and kept as it is.

A type A closure registers the newest full turn of the beam (the beam's own rotation plus the vehicle's,
2 pi of it) against the one formed one period earlier, `type_a_per_turn` times per turn. With each, a type
B closure is attempted: if the newest scan's node lies within r_lc of an earlier scan's node (one sharing
no scan line with it), the scan there -- half a turn of lines before and after that node -- is registered
against the newest one.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field as dc_field
from typing import Literal

import numpy as np

from stereo_rig.core.config import field, non_negative, positive
from visnav.sonar.pose_graph import GraphConfig, PoseGraph, relative
from visnav.sonar.registration import RegistrationConfig, register_scans
from visnav.sonar.scan_formation import ScanConfig, ScanLines, SonarMap, render_map

TWO_PI = 2 * math.pi


@dataclass(frozen=True)
class MappingConfig:
    """The [map] section of configs/sonar.toml, with sub-tables [map.scan], [map.registration], [map.graph]."""
    method: Literal["ssf", "conventional"] = "ssf"
    lines_per_node: int = field(1, lambda v: 1 <= v <= 100, "1 to 100")
    type_a_per_turn: int = field(1, lambda v: 1 <= v <= 8, "1 to 8 closures per full turn")
    type_b: bool = True
    r_lc_m: float = field(0.5, positive)
    # A registration whose translation peak z-score is lower than this is not offered to the graph.
    min_peak: float = field(25.0, non_negative)
    map_cell_m: float = field(0.02, positive)
    scan: ScanConfig = dc_field(default_factory=ScanConfig)
    registration: RegistrationConfig = dc_field(default_factory=RegistrationConfig)
    graph: GraphConfig = dc_field(default_factory=GraphConfig)


@dataclass
class _Scan:
    """A scan's lines [lo, hi), its reference node, the beam travel at its end, and (conventional) its image."""
    lo: int
    hi: int
    node: int
    s_rad: float
    image: np.ndarray | None = None


@dataclass
class MappingResult:
    """Node times and poses (x, y, yaw; optimised and dead reckoning), per-registration diagnostics, timings."""
    t_s: np.ndarray
    poses: np.ndarray
    dr_poses: np.ndarray
    diagnostics: list[dict]
    lines: int
    seconds_total: float
    seconds_registration: list[float]
    store: ScanLines

    def sonar_map(self, cell_m: float) -> SonarMap:
        """The map of every scan line placed with the optimised poses."""
        return render_map(self.store, self.poses, cell_m)


class SonarMapper:
    """Feed scan lines in time order with `add_line`; `finish` solves and returns the result."""

    def __init__(self, cfg: MappingConfig, max_range_m: float, sonar_xy_body_m=(0.0, 0.0)):
        self.cfg = cfg
        self.range_m = cfg.scan.range_m or max_range_m
        self.cell_m = 2 * self.range_m / cfg.scan.size_px
        step = min(self.cell_m, cfg.map_cell_m)
        self.store = ScanLines(step, max_range_m, cfg.scan)
        self.graph = PoseGraph(cfg.graph)
        self.sonar_xy = np.asarray(sonar_xy_body_m, dtype=float)
        self._t: list[float] = []
        self._dr: list[np.ndarray] = []
        self._s: list[float] = []
        self._last_world_beam: float | None = None
        self._next_event = TWO_PI
        self._scans: list[_Scan] = []
        self.diagnostics: list[dict] = []
        self._reg_seconds: list[float] = []
        self._busy_s = 0.0

    def add_line(self, t_s: float, dr_pose, beam_yaw_body_rad: float, samples: np.ndarray, range_m: float) -> None:
        """One scan line: dead-reckoning vehicle pose (x, y, yaw) at its time, the beam's yaw in the body frame,
        echo strengths 0..1 over [0, range_m]."""
        t0 = time.perf_counter()
        dr_pose = np.asarray(dr_pose, dtype=float)
        k = len(self.store)
        if k % self.cfg.lines_per_node == 0:
            self.graph.add_node(t_s, dr_pose)
            self._t.append(float(t_s))
            self._dr.append(dr_pose)
        node = len(self.graph) - 1
        motion = relative(self._dr[node], dr_pose)
        c, s = math.cos(motion[2]), math.sin(motion[2])
        beam = np.array([motion[0] + c * self.sonar_xy[0] - s * self.sonar_xy[1],
                         motion[1] + s * self.sonar_xy[0] + c * self.sonar_xy[1], motion[2] + beam_yaw_body_rad])
        self.store.add(node, beam, samples, range_m)
        world_beam = dr_pose[2] + beam_yaw_body_rad
        step = 0.0 if self._last_world_beam is None else abs(math.remainder(world_beam - self._last_world_beam, TWO_PI))
        self._last_world_beam = world_beam
        self._s.append((self._s[-1] if self._s else 0.0) + step)
        if self._s[-1] >= self._next_event:
            self._next_event += TWO_PI / self.cfg.type_a_per_turn
            self._closures()
        self._busy_s += time.perf_counter() - t0

    def _lines_between(self, s_lo: float, s_hi: float) -> tuple[int, int]:
        s = np.asarray(self._s)
        return int(np.searchsorted(s, s_lo, side="right")), int(np.searchsorted(s, s_hi, side="right"))

    def _image(self, scan: _Scan, lines: tuple[int, int] | None = None) -> np.ndarray:
        """A scan image: formed once from dead reckoning (conventional), or now from the graph (ssf)."""
        n = self.cfg.scan.size_px
        if self.cfg.method == "conventional":
            if scan.image is None:
                scan.image = self.store.render(np.arange(scan.lo, scan.hi), np.asarray(self._dr), scan.node, n, self.cell_m)
            return scan.image
        lo, hi = lines or (scan.lo, scan.hi)
        return self.store.render(np.arange(lo, hi), self.graph.estimates, scan.node, n, self.cell_m)

    def _closures(self) -> None:
        hi = len(self.store)
        lo, _ = self._lines_between(self._s[-1] - TWO_PI, self._s[-1])
        now = _Scan(lo, hi, int(self.store.node[hi - 1]), self._s[-1])
        cur = self._image(now)
        if self._scans:
            self._register(self._scans[-1], now, self._image(self._scans[-1]), cur, "A")
        if self.cfg.type_b:
            past = self._proximate(now)
            if past is not None:
                half = self._lines_between(past.s_rad - math.pi, past.s_rad + math.pi)
                self._register(past, now, self._image(past, half), cur, "B")
        self._scans.append(now)
        self.graph.update()

    def _proximate(self, now: _Scan) -> _Scan | None:
        """The earlier scan nearest `now` within r_lc whose lines (half a turn either side) it does not share."""
        est = self.graph.estimates
        best, best_d = None, self.cfg.r_lc_m
        for sc in self._scans:
            if sc.s_rad + math.pi > now.s_rad - TWO_PI:
                break
            d = float(np.hypot(*(est[sc.node, :2] - est[now.node, :2])))
            if d <= best_d:
                best, best_d = sc, d
        return best

    def _register(self, ref: _Scan, mov: _Scan, img_ref: np.ndarray, img_mov: np.ndarray, kind: str) -> None:
        t0 = time.perf_counter()
        prior = relative(self.graph.estimates[ref.node], self.graph.estimates[mov.node])
        reg = register_scans(img_ref, img_mov, self.cell_m, self.cfg.registration, yaw_prior_rad=prior[2])
        self._reg_seconds.append(time.perf_counter() - t0)
        T = np.array([*reg.t_m, reg.yaw_rad])
        diag = {"kind": kind, "t_s": self._t[mov.node], "node_ref": ref.node, "node_mov": mov.node,
                "x_m": float(T[0]), "y_m": float(T[1]), "yaw_deg": math.degrees(T[2]),
                "prior_x_m": float(prior[0]), "prior_y_m": float(prior[1]), "prior_yaw_deg": math.degrees(prior[2]),
                "sd_x_m": math.sqrt(reg.cov[0, 0]), "sd_y_m": math.sqrt(reg.cov[1, 1]),
                "sd_yaw_deg": math.degrees(math.sqrt(reg.cov[2, 2])), "peak": reg.peak,
                "distinctness": reg.distinctness, "yaw_peak": reg.yaw_peak, "seconds": self._reg_seconds[-1]}
        if reg.peak < self.cfg.min_peak:
            diag.update(accepted=False, reason=f"weak peak {reg.peak:.1f} < {self.cfg.min_peak}")
        else:
            c = self.graph.add_closure(ref.node, mov.node, T, reg.cov, kind)
            diag.update(accepted=c.accepted, reason=c.reason)
        self.diagnostics.append(diag)

    def finish(self) -> MappingResult:
        """Solve what is pending and return trajectory, diagnostics and timings."""
        t0 = time.perf_counter()
        self.graph.update()
        self._busy_s += time.perf_counter() - t0
        return MappingResult(np.asarray(self._t), self.graph.estimates.copy(), np.asarray(self._dr),
                             self.diagnostics, len(self.store), self._busy_s, self._reg_seconds, self.store)
