"""Pose refinement: each pair registered against the model built before it, the registrations fed to a pose graph.

Nodes are the camera poses T_world_cam of the fused pairs (GTSAM Pose3). The model a new pair meets is the
surface of the earlier pairs that overlap it, placed at their trajectory poses and pooled to one point per
model voxel (normals and colours averaged). Factors:
- between consecutive pairs, the trajectory's relative motion;
- the registration against the recent pairs that overlap (recon.register: coloured point-to-plane ICP, with
  its information matrix), as a relative pose from the one that overlaps most;
- where the pair also overlaps pairs of an earlier pass (a survey line flown again), a second registration
  against those alone: a loop closure, under a Huber kernel so that a wrong match cannot pull the graph far.

How far to trust the trajectory is not assumed but measured: each registration says how far the images
disagree with the trajectory locally. The trajectory's relative-motion error between two pairs is modelled in
the world frame as a shape that grows with the distance travelled (RefineSettings: a share of it, and degrees
per metre) in two parts with their own scales: s_h for heading, north and east (the drift of dead reckoning),
s_v for roll, pitch and depth (held by gravity and a pressure sensor). The scales are the maximum-likelihood
fit to the disagreements given the registrations' own uncertainty, refitted without those beyond the gate so
that a few bad registrations do not inflate them. A trajectory the images agree with (a good navigation
solution, or the truth) gets small scales and is left nearly as it is; a drifting one gets a large s_h and
follows the registrations where it drifts. Registrations beyond chi-square `gate_chi2` at the fitted scales
are dropped and counted. The refined poses come from one batch solve of the graph (Levenberg-Marquardt); the
first pose is held at the trajectory's pose, so the map stays in the trajectory's frame; `report()` says how
far the poses moved.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from recon.depth import DepthMap
from recon.register import FAILED, Registration, flatten_illumination, organized_normals, register_to_cloud
from recon.tsdf import TsdfConfig
from visnav.mapping.config import RefineSettings

PRIOR_SIGMAS = np.array([1e-5] * 3 + [1e-5] * 3)      # rad, m: the first pose is the trajectory's
BOX_PAD_M = 0.05
SCALE_RANGE = (1e-3, 1e2)                              # scales searched within these bounds
MIN_INNOVATIONS = 5                                    # registrations needed to fit the scales (else 1)


@dataclass
class _Surface:
    """A fused pair's surface in its camera frame: points, normals (towards the camera) and colours in [0, 1]."""
    points: np.ndarray
    normals: np.ndarray
    colours: np.ndarray

    @classmethod
    def of(cls, depth: DepthMap) -> "_Surface":
        points, normals = organized_normals(depth)
        keep = np.linalg.norm(normals, axis=-1) > 0
        return cls(points[keep], normals[keep], depth.colour[keep].astype(np.float64) / 255.0)

    def box(self, T: np.ndarray) -> np.ndarray:
        """(2, 3) world bounds at pose T, padded."""
        world = self.points @ T[:3, :3].T + T[:3, 3]
        return np.stack([world.min(0) - BOX_PAD_M, world.max(0) + BOX_PAD_M])


@dataclass(frozen=True)
class _Measurement:
    """A registration as a relative pose ref -> key with its information (6 x 6, in the measured pose's
    tangent space, GTSAM order: rotation, translation); `loop` for closures against an earlier pass."""
    ref: int
    key: int
    relative: np.ndarray
    information: np.ndarray
    loop: bool


def _overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Share of box a's volume inside box b."""
    inter = np.clip(np.minimum(a[1], b[1]) - np.maximum(a[0], b[0]), 0, None)
    return float(np.prod(inter) / max(np.prod(a[1] - a[0]), 1e-12))


def _registration_view(depth: DepthMap, stride: int) -> DepthMap:
    """Every `stride`-th sample of a depth map's grid (K scaled to match), its colours flattened (lamps)."""
    K = depth.K.copy()
    K[:2] /= stride
    return DepthMap(np.ascontiguousarray(depth.depth_m[::stride, ::stride]),
                    np.ascontiguousarray(flatten_illumination(depth.colour)[::stride, ::stride]), K)


class IcpRefiner:
    """Registration of each pair to the model of the earlier ones; refined poses from a batch solve."""

    def __init__(self, config: RefineSettings, fusion: TsdfConfig):
        import gtsam

        self.gtsam, self.config = gtsam, config
        self.model_voxel_m = config.model_voxels * fusion.voxel_m
        self.keys: list[int] = []
        self.inputs: dict[int, np.ndarray] = {}
        self.surfaces: dict[int, _Surface] = {}
        self.boxes: dict[int, np.ndarray] = {}
        self.measurements: list[_Measurement] = []
        self.refined: dict[int, np.ndarray] = {}
        self.scales = (1.0, 1.0)
        self.log: list[dict] = []

    def _pose(self, T: np.ndarray):
        return self.gtsam.Pose3(np.asarray(T, float))

    def _step_covariances(self, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        """Unit-scale world-frame covariances (6 x 6: rotation about north, east, down, then translation north,
        east, down) of the trajectory's relative motion from pair a to b: the horizontal part (heading,
        north, east: the drift of dead reckoning) and the vertical part (roll, pitch, depth: held by gravity
        and the pressure sensor)."""
        c = self.config
        distance = float(np.linalg.norm(self.inputs[b][:3, 3] - self.inputs[a][:3, 3]))
        s_t = max(c.trajectory_sigma_floor_m, c.trajectory_sigma_share * distance) ** 2
        s_r = math.radians(max(c.trajectory_sigma_floor_deg, c.trajectory_sigma_deg_per_m * distance)) ** 2
        return np.diag([0, 0, s_r, s_t, s_t, 0]), np.diag([s_r, s_r, 0, 0, 0, s_t])

    def _trajectory_parts(self, keys: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """The unit-scale horizontal and vertical covariances (6 x 6) of the trajectory's relative motion along
        `keys`, in the tangent space of the last pose (its camera frame)."""
        H = sum(self._step_covariances(a, b)[0] for a, b in zip(keys[:-1], keys[1:]))
        V = sum(self._step_covariances(a, b)[1] for a, b in zip(keys[:-1], keys[1:]))
        A = np.kron(np.eye(2), self.inputs[keys[-1]][:3, :3].T)
        return A @ H @ A.T, A @ V @ A.T

    def _relative(self, a: int, b: int) -> np.ndarray:
        return np.linalg.inv(self.inputs[a]) @ self.inputs[b]

    def add(self, key: int, T_input: np.ndarray, depth: DepthMap) -> None:
        """Register pair `key` (trajectory pose T_input) against the earlier pairs (call in time order)."""
        entry = {"index": key}
        source = _registration_view(depth, self.config.stride)
        surface = _Surface.of(source)
        box = surface.box(T_input)
        recent, earlier = self._overlapping(box)
        if len(self.keys) % self.config.loop_every:
            earlier = []                  # closures with an earlier pass: every loop_every-th pair suffices
        for name, group in (("recent", recent), ("loop", earlier)):
            m = self._register(name, group, key, source, T_input, entry)
            if m is not None:
                self.measurements.append(m)
        self.keys.append(key)
        self.inputs[key], self.surfaces[key], self.boxes[key] = T_input, surface, box
        self.log.append(entry)

    def _overlapping(self, box: np.ndarray) -> tuple[list[tuple[float, int]], list[tuple[float, int]]]:
        """(overlap, key) of the earlier pairs that overlap `box`: those of the current pass (the run of
        overlapping pairs back from the last one) and those of earlier passes, each sorted by overlap."""
        c, recent, earlier, in_run = self.config, [], [], True
        for k in reversed(self.keys):
            share = _overlap(box, self.boxes[k])
            if share < c.min_overlap:
                in_run = False
                continue
            (recent if in_run else earlier).append((share, k))
        return sorted(recent, reverse=True), sorted(earlier, reverse=True)

    def _target(self, keys: list[int], voxel_m: float):
        """The model of `keys`: their surfaces at their trajectory poses, one point per voxel_m."""
        import open3d as o3d

        pts, nrm, col = [], [], []
        for k in keys:
            T, s = self.inputs[k], self.surfaces[k]
            pts.append(s.points @ T[:3, :3].T + T[:3, 3])
            nrm.append(s.normals @ T[:3, :3].T)
            col.append(s.colours)
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.vstack(pts)))
        cloud.normals = o3d.utility.Vector3dVector(np.vstack(nrm))
        cloud.colors = o3d.utility.Vector3dVector(np.vstack(col))
        cloud = cloud.voxel_down_sample(voxel_m)
        cloud.normalize_normals()
        return cloud

    def _register(self, name: str, group, key: int, source: DepthMap, T_input: np.ndarray,
                  entry: dict) -> _Measurement | None:
        """The registration of `key` against `group` as a measurement from its most overlapping pair, or None."""
        c = self.config
        if not group:
            return None
        group = group[:c.max_model_pairs]
        reg = self._coarse_to_fine([k for _, k in group], source, T_input, c.loop_levels if name == "loop" else 1)
        ok = reg.ok and reg.fitness >= (c.loop_min_fitness if name == "loop" else c.min_fitness) \
            and reg.matches >= c.min_overlap_points
        entry[name] = {"pairs": [k for _, k in group], "fitness": round(reg.fitness, 3), "matches": reg.matches,
                       "rmse_mm": round(1000 * reg.rmse_m, 2) if reg.ok else None, "registered": ok,
                       "correction_mm": round(1000 * float(np.linalg.norm(reg.correction[:3, 3])), 2)}
        if not ok:
            return None
        measured = reg.correction @ T_input
        # world-frame information -> the tangent space of the measured pose (GTSAM's right perturbation)
        Ad = self._pose(measured).AdjointMap()
        information = Ad.T @ reg.information @ Ad
        ref = group[0][1]
        return _Measurement(ref, key, np.linalg.inv(self.inputs[ref]) @ measured,
                            0.5 * (information + information.T) + np.eye(6) * 1e-9, name == "loop")

    def _coarse_to_fine(self, keys: list[int], source: DepthMap, T_input: np.ndarray, levels: int) -> Registration:
        """The registration against the model of `keys`, from a model 2^(levels-1) times coarser (and as many
        times the reach) down to the model voxel; the correction is the product of the levels'."""
        c, total, reg = self.config, np.eye(4), FAILED
        for level in reversed(range(levels)):
            voxel_m = self.model_voxel_m * 2 ** level
            reg = register_to_cloud(source, total @ T_input, self._target(keys, voxel_m),
                                    c.icp_max_distance_voxels * voxel_m, c.icp_iterations, c.sigma_floor_m,
                                    c.max_independent_samples)
            if not reg.ok:
                return FAILED
            total = reg.correction @ total
        return dataclasses.replace(reg, correction=total)

    def _innovation(self, m: _Measurement) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(innovation, registration covariance, unit horizontal and vertical trajectory covariances) of a
        measurement: its relative pose against the trajectory's, in the measured pose's tangent space."""
        keys = self.keys[self.keys.index(m.ref):self.keys.index(m.key) + 1]
        e = self.gtsam.Pose3.Logmap(self._pose(np.linalg.inv(m.relative) @ self._relative(m.ref, m.key)))
        return (e, np.linalg.inv(m.information), *self._trajectory_parts(keys))

    @staticmethod
    def _covariance(term, scales) -> np.ndarray:
        _, S, H, V = term
        return S + scales[0] ** 2 * H + scales[1] ** 2 * V

    def _chi2(self, term, scales) -> float:
        return float(term[0] @ np.linalg.solve(self._covariance(term, scales), term[0]))

    def _fit_scales(self, terms) -> tuple[float, float]:
        """(s_h, s_v) by maximum likelihood over the innovation terms, refitted without the terms beyond
        gate_chi2 at the last fit until the kept set settles (a few bad registrations must not inflate them)."""
        from scipy.optimize import minimize

        lo, hi = (math.log(v) for v in SCALE_RANGE)
        kept, scales = list(terms), (1.0, 1.0)
        for _ in range(10):
            def nll(log_s, rows=kept) -> float:
                sc = np.exp(np.clip(log_s, lo, hi))
                return sum(np.linalg.slogdet(self._covariance(t, sc))[1] + self._chi2(t, sc) for t in rows)
            fit = minimize(nll, np.log(scales), method="Nelder-Mead", options={"xatol": 1e-3, "fatol": 1e-3})
            scales = tuple(float(v) for v in np.exp(np.clip(fit.x, lo, hi)))
            inside = [t for t in terms if self._chi2(t, scales) <= self.config.gate_chi2]
            if len(inside) == len(kept) or len(inside) < MIN_INNOVATIONS:
                break
            kept = inside
        return scales

    def _gated(self, scales) -> list[_Measurement]:
        kept = []
        for m in self.measurements:
            chi2 = self._chi2(self._innovation(m), scales)
            entry = next(x for x in self.log if x["index"] == m.key)["loop" if m.loop else "recent"]
            entry["chi2"], entry["used"] = round(chi2, 2), chi2 <= self.config.gate_chi2
            if entry["used"]:
                kept.append(m)
        return kept

    def poses(self) -> dict[int, np.ndarray]:
        """The refined poses: the trajectory scale fitted, the registrations gated, one batch solve."""
        g = self.gtsam
        recent = [self._innovation(m) for m in self.measurements if not m.loop]
        self.scales = self._fit_scales(recent) if len(recent) >= MIN_INNOVATIONS else (1.0, 1.0)
        graph, initial = g.NonlinearFactorGraph(), g.Values()
        graph.add(g.PriorFactorPose3(self.keys[0], self._pose(self.inputs[self.keys[0]]),
                                     g.noiseModel.Diagonal.Sigmas(PRIOR_SIGMAS)))
        for a, b in zip(self.keys[:-1], self.keys[1:]):
            H, V = self._trajectory_parts([a, b])
            cov = self.scales[0] ** 2 * H + self.scales[1] ** 2 * V + np.eye(6) * 1e-12
            graph.add(g.BetweenFactorPose3(a, b, self._pose(self._relative(a, b)), g.noiseModel.Gaussian.Covariance(cov)))
        for m in self._gated(self.scales):
            noise = g.noiseModel.Gaussian.Information(m.information)
            if m.loop:
                noise = g.noiseModel.Robust.Create(g.noiseModel.mEstimator.Huber.Create(self.config.loop_huber_k),
                                                   noise)
            graph.add(g.BetweenFactorPose3(m.ref, m.key, self._pose(m.relative), noise))
        for k in self.keys:
            initial.insert(k, self._pose(self.inputs[k]))
        result = g.LevenbergMarquardtOptimizer(graph, initial).optimize()
        self.refined = {k: result.atPose3(k).matrix() for k in self.keys}
        return dict(self.refined)

    def report(self) -> dict:
        moved = [float(np.linalg.norm(self.refined[k][:3, 3] - self.inputs[k][:3, 3])) for k in self.refined]
        count = lambda name, flag: sum(1 for e in self.log if e.get(name, {}).get(flag))
        return {"method": "icp", "pairs": len(self.log), "trajectory_scales": {"horizontal": self.scales[0], "vertical": self.scales[1]},
                "registered": count("recent", "registered"), "used": count("recent", "used"),
                "loop_registered": count("loop", "registered"), "loop_closures": count("loop", "used"),
                "max_moved_m": max(moved, default=0.0), "median_moved_m": float(np.median(moved)) if moved else 0.0,
                "pairs_log": self.log}
