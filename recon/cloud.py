"""Disparity to a metric, coloured point cloud, the PLY writer and the check of a written PLY's length.

Points are in the units of Q (those of the calibration's baseline). The camera frame is
x right, y down, z forward.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stereo_rig.core.files import WriteError, atomic_path

PLY_TYPE_BYTES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
                  "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


@dataclass(frozen=True)
class Cloud:
    """N points (float64, N x 3) with RGB colours (float64 in [0, 1], N x 3).

    `behind` counts the reprojected points dropped because they lay at Z <= 0.
    """
    points: np.ndarray
    colours: np.ndarray
    behind: int = 0

    def __len__(self) -> int:
        return len(self.points)


def reproject(disparity: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """H x W x 3 points (float64, rectified camera-1 frame) of a disparity map (px), NaN where it is NaN."""
    return cv2.reprojectImageTo3D(np.asarray(disparity, np.float32), np.asarray(Q, np.float64)).astype(np.float64)


def disparity_cloud(disparity: np.ndarray, Q: np.ndarray, image: np.ndarray,
                    R_out_rect: np.ndarray = np.eye(3), t_out: np.ndarray = np.zeros(3)) -> Cloud:
    """The cloud of the finite pixels of `disparity`, coloured from `image` (BGR or grey, same grid).

    Points are moved from the rectified camera-1 frame to an output frame: X_out = R_out_rect X_rect + t_out
    (for the unrectified camera 1, R_out_rect = R1.T). Points at Z_out <= 0 are dropped and counted.
    """
    xyz = reproject(disparity, Q)
    valid = np.isfinite(disparity) & np.isfinite(xyz).all(axis=2)
    points = xyz[valid] @ np.asarray(R_out_rect, np.float64).T + np.asarray(t_out, np.float64).reshape(1, 3)
    rgb = image[valid][:, ::-1] if image.ndim == 3 else np.repeat(image[valid][:, None], 3, axis=1)
    front = points[:, 2] > 0
    return Cloud(points[front], rgb[front].astype(np.float64) / 255.0, int((~front).sum()))


def write_ply(cloud: Cloud, path: str | Path) -> None:
    """Write `cloud` (at least one point) as a binary PLY with colours (open3d), atomically, and check that it is
    whole (`check_ply`)."""
    import open3d as o3d

    if len(cloud) == 0:
        raise ValueError(f"{path}: an empty cloud has no PLY file")
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(cloud.points)
    pcd.colors = o3d.utility.Vector3dVector(cloud.colours)
    with atomic_path(path) as temp:
        if not o3d.io.write_point_cloud(str(temp), pcd):
            raise WriteError(f"{path}: Open3D could not write the point cloud")
        check_ply(temp, path)


def check_ply(path: str | Path, name: str | Path | None = None) -> None:
    """WriteError (naming `name`, default `path`) when the PLY file at `path` is shorter than its header says: what
    a writer that ran out of space leaves, Open3D's reporting success all the same. Binary bodies are checked by
    their length (list properties as triangles, as Open3D writes meshes), ascii ones by their line count."""
    data = Path(path).read_bytes()
    end = data.find(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii", errors="replace").splitlines()
    if end < len(b"end_header\n") or len(header) < 2 or header[0] != "ply":
        raise WriteError(f"{name or path}: not a whole PLY file (no header)")
    elements = []                                  # [count, bytes per element]
    for words in (line.split() for line in header):
        if words[0] == "element":
            elements.append([int(words[2]), 0])
        elif words[0] == "property" and elements:
            types = [words[2], words[3], words[3], words[3]] if words[1] == "list" else [words[1]]
            elements[-1][1] += sum(PLY_TYPE_BYTES[t] for t in types)
    if header[1].split()[1] == "ascii":
        short = len(data[end:].splitlines()) < sum(n for n, _ in elements)
    else:
        short = len(data) - end < sum(n * size for n, size in elements)
    if short:
        full = os.statvfs(Path(path).parent).f_bavail == 0
        raise WriteError(f"{name or path}: not written: " + ("No space left on device" if full else "PLY file cut short"))


def read_ply(path: str | Path) -> Cloud:
    """The points and colours of a PLY cloud (as `write_ply` writes it)."""
    import open3d as o3d

    pcd = o3d.io.read_point_cloud(str(path))
    if not pcd.has_points():
        raise OSError(f"{path}: not a readable PLY point cloud")
    return Cloud(np.asarray(pcd.points), np.asarray(pcd.colors))
