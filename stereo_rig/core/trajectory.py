"""Trajectories, their time association and their files: TUM (`t tx ty tz qx qy qz qw`) and KITTI (3x4
row-major pose per line).

A trajectory holds the pose of a moving frame (body or camera) in a world frame: position_m is its origin in
the world, quat_xyzw rotates its axes into the world's (T_world_frame). Comparing two time series (an
estimate with the truth, a sonar track with a map's) goes through `associate`: the times of one inside the
other's span, and the other's values interpolated there.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from stereo_rig.core.errors import VisnavError
from stereo_rig.core.files import atomic_path


TUM_COLUMNS = "t_s tx ty tz qx qy qz qw"
TUM_FORMAT = ["%.6f"] * 4 + ["%.9f"] * 4          # time and position: microsecond and micrometre; quaternion


class TrajectoryError(VisnavError):
    """A trajectory file that cannot be read: the message names the file and line."""


def interpolate_rows(t_s, values, t_query) -> np.ndarray:
    """Rows of `values` (N, k) sampled at increasing times `t_s` (N,), linearly interpolated at `t_query`
    (M,): (M, k); outside the span the end rows hold (np.interp)."""
    values = np.asarray(values, dtype=float)
    return np.stack([np.interp(t_query, t_s, values[:, k]) for k in range(values.shape[1])], axis=1)


def associate(t_s, ref_t_s, ref_values) -> tuple[np.ndarray, np.ndarray]:
    """(inside, rows): which of the times `t_s` (N,) fall inside the span of the reference times `ref_t_s`
    (bool, N), and the reference's `ref_values` (n, k) linearly interpolated at those times (inside.sum(), k)."""
    t_s, ref_t_s = np.asarray(t_s, dtype=float), np.asarray(ref_t_s, dtype=float)
    inside = _within(t_s, ref_t_s)
    return inside, interpolate_rows(ref_t_s, ref_values, t_s[inside])


def _within(t_s: np.ndarray, ref_t_s: np.ndarray) -> np.ndarray:
    return (t_s >= ref_t_s[0]) & (t_s <= ref_t_s[-1])


@dataclass
class Trajectory:
    """Poses at times t_s (N,), strictly increasing: positions (N,3) m and unit quaternions (N,4) x y z w."""

    t_s: np.ndarray
    position_m: np.ndarray
    quat_xyzw: np.ndarray

    def __post_init__(self):
        self.t_s = np.asarray(self.t_s, dtype=float)
        self.position_m = np.asarray(self.position_m, dtype=float).reshape(-1, 3)
        self.quat_xyzw = np.asarray(self.quat_xyzw, dtype=float).reshape(-1, 4)
        if not len(self.t_s) == len(self.position_m) == len(self.quat_xyzw):
            raise TrajectoryError("trajectory: times, positions and quaternions differ in length")

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def rotations(self) -> Rotation:
        return Rotation.from_quat(self.quat_xyzw)

    def poses(self) -> np.ndarray:
        """(N,4,4) homogeneous T_world_frame."""
        T = np.tile(np.eye(4), (len(self), 1, 1))
        T[:, :3, :3] = self.rotations.as_matrix()
        T[:, :3, 3] = self.position_m
        return T

    @classmethod
    def from_poses(cls, t_s, poses) -> "Trajectory":
        poses = np.asarray(poses, dtype=float)
        return cls(t_s, poses[:, :3, 3], Rotation.from_matrix(poses[:, :3, :3]).as_quat())

    def at(self, t_s) -> "Trajectory":
        """Poses at times `t_s` inside the trajectory's span: linear in position, slerp in attitude."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if len(self) < 2 or t.min() < self.t_s[0] or t.max() > self.t_s[-1]:
            raise TrajectoryError(f"times {t.min():.3f}..{t.max():.3f} s fall outside the trajectory "
                                  f"({self.t_s[0]:.3f}..{self.t_s[-1]:.3f} s)")
        return Trajectory(t, interpolate_rows(self.t_s, self.position_m, t), Slerp(self.t_s, self.rotations)(t).as_quat())

    def associate(self, t_s, what: str = "times") -> tuple[np.ndarray, "Trajectory"]:
        """(inside, poses): which of the times `t_s` (N,) fall inside this trajectory's span (bool, N), and
        the poses there (`at`). Fewer than 2 such times is a TrajectoryError naming `what`."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        inside = _within(t, self.t_s)
        if inside.sum() < 2:
            raise TrajectoryError(f"{what}: fewer than 2 poses inside the time span of the trajectory "
                                  f"({self.t_s[0]:.3f}..{self.t_s[-1]:.3f} s)")
        return inside, self.at(t[inside])


def _load_rows(path: Path, columns: int) -> np.ndarray:
    rows = []
    with open(path, "rb") as f:
        for number, line in enumerate(f, start=1):
            text = line.decode("ascii", "replace").strip()
            if not text or text.startswith("#"):
                continue
            fields = text.replace(",", " ").split()
            if len(fields) != columns:
                raise TrajectoryError(f"{path}:{number}: expected {columns} numbers, found {len(fields)}")
            try:
                rows.append([float(v) for v in fields])
            except ValueError as exc:
                raise TrajectoryError(f"{path}:{number}: {exc}") from None
    if not rows:
        raise TrajectoryError(f"{path}: no poses")
    return np.array(rows)


def read_tum(path: str | os.PathLike) -> Trajectory:
    """A TUM trajectory file (`#` comments allowed): finite values, unit quaternions (to 1 %), increasing times."""
    path = Path(path)
    rows = _load_rows(path, 8)
    bad = np.flatnonzero(~np.isfinite(rows).all(axis=1))
    if len(bad):
        raise TrajectoryError(f"{path}: pose {bad[0] + 1} has a value that is not a finite number")
    norm = np.linalg.norm(rows[:, 4:8], axis=1)
    bad = np.flatnonzero(np.abs(norm - 1) > 0.01)
    if len(bad):
        raise TrajectoryError(f"{path}: pose {bad[0] + 1}: quaternion of norm {norm[bad[0]]:.4g} is not a rotation")
    bad = np.flatnonzero(np.diff(rows[:, 0]) <= 0)
    if len(bad):
        raise TrajectoryError(f"{path}: time does not increase after pose {bad[0] + 1}")
    return Trajectory(rows[:, 0], rows[:, 1:4], rows[:, 4:8] / norm[:, None])


def write_tum(path: str | os.PathLike, traj: Trajectory, *, source: str) -> None:
    """Write `traj` as TUM text (times with microsecond precision), atomically. The file starts with two
    comment lines: `# SOURCE` (what wrote it and which frame's pose in which world, e.g. "visnav nav: body FRD
    pose in the dive's local NED (m)"; the files of several commands share a name) and the column names.
    `read_tum`, numpy's loadtxt and evo skip them."""
    with atomic_path(path) as temp:
        np.savetxt(temp, np.column_stack([traj.t_s, traj.position_m, traj.quat_xyzw]), fmt=TUM_FORMAT,
                   header=_tum_header(path, source))


def _tum_header(path, source: str) -> str:
    if not source.strip() or "\n" in source or "\r" in source:
        raise TrajectoryError(f"{path}: the TUM source line must be one non-empty line, got {source!r}")
    return f"{source.strip()}\n{TUM_COLUMNS}"


class TumRecorder:
    """A TUM file written as the poses come, for a run that may be killed outright (a live navigation's power
    cut): the comment lines of `write_tum` at once, then `add` buffers poses and `flush` appends them as whole
    lines and syncs, so that every pose flushed stays readable by `read_tum`. Not atomic: a record, like a
    recorder's frames.csv."""

    def __init__(self, path: str | os.PathLike, *, source: str):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        header = "".join(f"# {line}\n" for line in _tum_header(path, source).splitlines())
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644)
        self._rows: list[str] = [header]

    def add(self, t_s: float, position_m, quat_xyzw) -> None:
        self._rows.append(" ".join(f % v for f, v in zip(TUM_FORMAT, (t_s, *position_m, *quat_xyzw))) + "\n")

    def flush(self) -> None:
        data = "".join(self._rows).encode()
        self._rows.clear()
        while data:
            data = data[os.write(self._fd, data):]
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            self.flush()
            os.close(self._fd)
            self._fd = -1


def read_kitti_poses(path: str | os.PathLike) -> np.ndarray:
    """(N,4,4) poses of a KITTI pose file (12 numbers per line, the 3x4 [R|t] row by row): finite values, each R a
    rotation (orthonormal to 1 %, determinant +1)."""
    rows = _load_rows(Path(path), 12)
    bad = np.flatnonzero(~np.isfinite(rows).all(axis=1))
    if len(bad):
        raise TrajectoryError(f"{path}: pose {bad[0] + 1} has a value that is not a finite number")
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :] = rows.reshape(-1, 3, 4)
    R = T[:, :3, :3]
    error = np.abs(R @ np.transpose(R, (0, 2, 1)) - np.eye(3)).max(axis=(1, 2))
    bad = np.flatnonzero((error > 0.01) | (np.linalg.det(R) < 0))
    if len(bad):
        raise TrajectoryError(f"{path}: pose {bad[0] + 1}: its 3x3 part is not a rotation matrix")
    return T


def write_kitti_poses(path: str | os.PathLike, poses) -> None:
    """Write (N,4,4) or (N,3,4) poses as KITTI text, atomically."""
    poses = np.asarray(poses, dtype=float)
    with atomic_path(path) as temp:
        np.savetxt(temp, poses[:, :3, :].reshape(len(poses), 12), fmt="%.9e")
