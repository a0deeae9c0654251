"""Pose refinement: each pair registered against the model built so far, the corrections fed to a pose graph.

Nodes are the camera poses T_world_cam of the fused pairs (GTSAM Pose3, iSAM2). The model a new pair meets is
the surface of the earlier pairs that overlap it, placed at their current estimates and pooled to one point a
voxel (normals and colours averaged). Factors:
- between consecutive pairs, the trajectory's relative motion, with an uncertainty that grows with the
  distance travelled (RefineSettings: a share of it, and degrees per metre);
- the registration against the recent pairs that overlap (recon.register: coloured point-to-plane ICP, with
  its information matrix), as a relative pose from the one that overlaps most;
- where the pair also overlaps pairs of an earlier pass (a survey line flown again), a second registration
  against those alone: a loop closure, under a Huber kernel so that a wrong match cannot pull the graph far.
The first pose is held at the trajectory's pose, so the refined map stays in the trajectory's frame. Nothing
is moved silently: every correction comes out of the graph and `report()` says how far each pose moved.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from recon.depth import DepthMap
from recon.register import organized_normals, register_to_cloud
from recon.tsdf import TsdfConfig
from visnav.mapping.config import RefineSettings

PRIOR_SIGMAS = np.array([1e-5] * 3 + [1e-5] * 3)      # rad, m: the first pose is the trajectory's
BOX_PAD_M = 0.05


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


def _overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Share of box a's volume inside box b."""
    inter = np.clip(np.minimum(a[1], b[1]) - np.maximum(a[0], b[0]), 0, None)
    return float(np.prod(inter) / max(np.prod(a[1] - a[0]), 1e-12))


class IcpRefiner:
    """Sequential registration of pairs to the model, in an iSAM2 pose graph."""

    def __init__(self, config: RefineSettings, fusion: TsdfConfig):
        import gtsam

        self.gtsam, self.config, self.voxel_m = gtsam, config, fusion.voxel_m
        self.isam = gtsam.ISAM2(gtsam.ISAM2Params())
        self.keys: list[int] = []
        self.inputs: dict[int, np.ndarray] = {}
        self.surfaces: dict[int, _Surface] = {}
        self.estimate: dict[int, np.ndarray] = {}
        self.log: list[dict] = []

    def _pose(self, T: np.ndarray):
        return self.gtsam.Pose3(np.asarray(T, float))

    def _trajectory_noise(self, step: np.ndarray):
        c = self.config
        distance = float(np.linalg.norm(step[:3, 3]))
        s_t = max(c.trajectory_sigma_floor_m, c.trajectory_sigma_share * distance)
        s_r = math.radians(max(c.trajectory_sigma_floor_deg, c.trajectory_sigma_deg_per_m * distance))
        return self.gtsam.noiseModel.Diagonal.Sigmas(np.array([s_r] * 3 + [s_t] * 3))

    def add(self, key: int, T_input: np.ndarray, depth: DepthMap) -> np.ndarray:
        """The refined T_world_cam of pair `key`, whose trajectory pose is T_input (call in time order)."""
        g = self.gtsam
        graph, values = g.NonlinearFactorGraph(), g.Values()
        entry, surface = {"index": key}, _Surface.of(depth)
        if not self.keys:
            graph.add(g.PriorFactorPose3(key, self._pose(T_input), g.noiseModel.Diagonal.Sigmas(PRIOR_SIGMAS)))
            predicted = T_input
        else:
            prev = self.keys[-1]
            step = np.linalg.inv(self.inputs[prev]) @ T_input
            predicted = self.estimate[prev] @ step
            graph.add(g.BetweenFactorPose3(prev, key, self._pose(step), self._trajectory_noise(step)))
            recent, earlier = self._overlapping(surface.box(predicted))
            for name, group in (("recent", recent), ("loop", earlier)):
                factor = self._registration_factor(name, group, key, depth, predicted, entry)
                if factor is not None:
                    graph.add(factor)
        values.insert(key, self._pose(predicted))
        self.isam.update(graph, values)
        self.keys.append(key)
        self.inputs[key], self.surfaces[key] = T_input, surface
        self._read_estimate()
        self.log.append(entry)
        return self.estimate[key]

    def _overlapping(self, box: np.ndarray) -> tuple[list[tuple[float, int]], list[tuple[float, int]]]:
        """(overlap, key) of the earlier pairs that overlap `box`: those of the current pass (the recent run of
        overlapping pairs back from the last one) and those of earlier passes, each sorted by overlap."""
        c, recent, earlier, in_run = self.config, [], [], True
        for k in reversed(self.keys):
            share = _overlap(box, self.surfaces[k].box(self.estimate[k]))
            if share < c.min_overlap:
                in_run = False
                continue
            (recent if in_run else earlier).append((share, k))
        return sorted(recent, reverse=True), sorted(earlier, reverse=True)

    def _target(self, keys: list[int]):
        """The model of `keys`: their surfaces at the current estimates, one point a voxel."""
        import open3d as o3d

        pts, nrm, col = [], [], []
        for k in keys:
            T, s = self.estimate[k], self.surfaces[k]
            pts.append(s.points @ T[:3, :3].T + T[:3, 3])
            nrm.append(s.normals @ T[:3, :3].T)
            col.append(s.colours)
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.vstack(pts)))
        cloud.normals = o3d.utility.Vector3dVector(np.vstack(nrm))
        cloud.colors = o3d.utility.Vector3dVector(np.vstack(col))
        cloud = cloud.voxel_down_sample(self.voxel_m)
        cloud.normalize_normals()
        return cloud

    def _registration_factor(self, name: str, group, key: int, depth: DepthMap, predicted: np.ndarray, entry: dict):
        """A BetweenFactor from the most overlapping pair of `group` to `key`, or None when there is no group or
        the registration fails."""
        c, g = self.config, self.gtsam
        if not group:
            return None
        group = group[:c.max_model_pairs]
        reg = register_to_cloud(depth, predicted, self._target([k for _, k in group]),
                                c.icp_max_distance_voxels * self.voxel_m, c.icp_iterations, c.sigma_floor_m,
                                c.max_independent_samples)
        ok = reg.ok and reg.fitness >= c.min_fitness and reg.matches >= c.min_overlap_points
        entry[name] = {"pairs": [k for _, k in group], "fitness": round(reg.fitness, 3), "matches": reg.matches,
                       "rmse_mm": round(1000 * reg.rmse_m, 2) if reg.ok else None, "used": ok,
                       "correction_mm": round(1000 * float(np.linalg.norm(reg.correction[:3, 3])), 2)}
        if not ok:
            return None
        measured = reg.correction @ predicted
        # world-frame information -> the tangent space of the measured pose (GTSAM's right perturbation)
        Ad = self._pose(measured).AdjointMap()
        information = Ad.T @ reg.information @ Ad
        noise = g.noiseModel.Gaussian.Information(0.5 * (information + information.T) + np.eye(6) * 1e-9)
        if name == "loop":
            noise = g.noiseModel.Robust.Create(g.noiseModel.mEstimator.Huber.Create(c.loop_huber_k), noise)
        ref = group[0][1]
        return g.BetweenFactorPose3(ref, key, self._pose(np.linalg.inv(self.estimate[ref]) @ measured), noise)

    def _read_estimate(self) -> None:
        result = self.isam.calculateEstimate()
        self.estimate = {k: result.atPose3(k).matrix() for k in self.keys}

    def poses(self) -> dict[int, np.ndarray]:
        """The refined poses of every pair added, as the whole graph now has them."""
        return dict(self.estimate)

    def report(self) -> dict:
        moved = {k: float(np.linalg.norm(self.estimate[k][:3, 3] - self.inputs[k][:3, 3])) for k in self.keys}
        used = lambda name: sum(1 for e in self.log if e.get(name, {}).get("used"))
        return {"method": "icp", "pairs": len(self.log), "registered": used("recent"), "loop_closures": used("loop"),
                "max_moved_m": max(moved.values(), default=0.0), "pairs_log": self.log}
