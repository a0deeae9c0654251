"""Vision velocities, `VEL.csv`: one row per consecutive frame pair, written by `visnav odometry --velocities`
and read by `visnav nav --velocities`.

Header COLUMNS: t_s (Unix s, midpoint of the pair), vx, vy, vz (m/s) and wx, wy, wz (rad/s) in the camera
frame of the earlier frame (x right, y down, z forward), their variances var_vx .. var_wz ((m/s)^2, (rad/s)^2),
inliers, valid (1/0), quality in [0, 1], pose_source ('measured' or 'constant_velocity') and a note (why a row
is invalid). Invalid rows carry NaN velocities and variances ('nan'), never zeros.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stereo_rig.core.files import atomic_path
from stereo_rig.core.errors import VisnavError

COLUMNS = ("t_s", "vx", "vy", "vz", "wx", "wy", "wz",
           "var_vx", "var_vy", "var_vz", "var_wx", "var_wy", "var_wz",
           "inliers", "valid", "quality", "pose_source", "note")


@dataclass(frozen=True)
class VelocityRow:
    """One frame pair: time (s, midpoint of the pair), velocity (6,: v m/s then w rad/s, camera frame),
    variances (6,), inlier count, validity, quality in [0, 1], how the later pose was obtained
    ('measured' or 'constant_velocity') and a note (why a row is invalid)."""
    t_s: float
    velocity: np.ndarray
    variance: np.ndarray
    inliers: int
    valid: bool
    quality: float
    pose_source: str
    note: str = ""


@dataclass(frozen=True, eq=False)
class VisionVelocities:
    """What the navigation uses of VEL.csv: t_s (N,), velocity_m_s (N, 3) camera frame (NaN where unknown),
    covariance (N, 3, 3) (m/s)^2, valid (N,) and inliers (N,)."""
    t_s: np.ndarray
    velocity_m_s: np.ndarray
    covariance: np.ndarray
    valid: np.ndarray
    inliers: np.ndarray


class VelocityFileError(VisnavError):
    """A vision-velocity CSV that cannot be used (missing columns, no rows)."""


def write_velocities(path, rows: list[VelocityRow]) -> None:
    """Write `rows` as CSV with the header COLUMNS (NaN written as 'nan')."""
    with atomic_path(path) as temp, open(temp, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(COLUMNS)
        for r in rows:
            values = [f"{r.t_s:.6f}"] + [_num(v) for v in r.velocity] + [_num(v) for v in r.variance]
            out.writerow(values + [r.inliers, int(r.valid), f"{r.quality:.3f}", r.pose_source, r.note])


def _num(v: float) -> str:
    return "nan" if not math.isfinite(v) else f"{v:.6g}"


def read_velocities_csv(path: str | Path) -> VisionVelocities:
    """Vision velocities of the camera in its own frame, from a VEL.csv.

    Needed columns t_s, vx, vy, vz (m/s); optional var_vx, var_vy, var_vz ((m/s)^2, else 1e-4), inliers,
    valid (1/0) and pose_source (only 'measured' rows are usable). A row with a non-finite velocity or
    variance is an invalid report; a row that is not numbers where numbers are needed is an error naming its
    line.
    """
    path = Path(path)
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise VelocityFileError(f"{path}: empty file")
    col = {h.strip(): i for i, h in enumerate(rows[0])}
    missing = [c for c in ("t_s", "vx", "vy", "vz") if c not in col]
    if missing:
        raise VelocityFileError(f"{path}: line 1: missing column {missing[0]!r} (header {','.join(rows[0])})")
    numeric = [c for c in ("t_s", "vx", "vy", "vz", "var_vx", "var_vy", "var_vz", "inliers", "valid") if c in col]
    values = np.full((len(rows) - 1, len(numeric)), np.nan)
    measured = np.ones(len(rows) - 1, bool)
    for n, r in enumerate(rows[1:]):
        try:
            values[n] = [float(r[col[c]]) for c in numeric]
        except (ValueError, IndexError):
            raise VelocityFileError(f"{path}: line {n + 2}: not a number in {','.join(numeric)}") from None
        if "pose_source" in col and len(r) > col["pose_source"]:
            measured[n] = r[col["pose_source"]].strip() == "measured"
    if not len(values):
        raise VelocityFileError(f"{path}: no data rows")
    get = {c: values[:, i] for i, c in enumerate(numeric)}
    v = np.stack([get["vx"], get["vy"], get["vz"]], 1)
    var = np.stack([get.get(f"var_v{a}", np.full(len(v), 1e-4)) for a in "xyz"], 1)
    valid = measured & (get.get("valid", np.ones(len(v))) > 0) & np.isfinite(v).all(1) & np.isfinite(var).all(1)
    cov = np.einsum("ni,ij->nij", np.where(np.isfinite(var), var, 1.0), np.eye(3))
    inliers = np.nan_to_num(get.get("inliers", np.full(len(v), 1e6)), nan=0).astype(int)
    return VisionVelocities(get["t_s"], v, cov, valid, inliers)
