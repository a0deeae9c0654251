"""The mesh and cloud files of `visnav map`, written atomically (stereo_rig.core.files), and map.json's
low-visibility spans. World frame: the dive's local NED, metres."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from recon.cloud import check_ply
from stereo_rig.core.errors import VisnavError
from stereo_rig.core.files import atomic_path


class MapOutputError(VisnavError, OSError):
    """An output file that could not be written."""


def write_mesh(mesh, path: Path) -> Path:
    """Binary PLY with vertex colours and normals."""
    import open3d as o3d

    with atomic_path(path) as temp:
        if not o3d.io.write_triangle_mesh(str(temp), mesh, write_ascii=False, write_vertex_normals=True,
                                          write_vertex_colors=True):
            raise MapOutputError(f"{path}: Open3D could not write the mesh")
        check_ply(temp, path)
    return path


def write_cloud(cloud, path: Path) -> Path:
    """Binary PLY of points with colours and normals."""
    import open3d as o3d

    with atomic_path(path) as temp:
        if not o3d.io.write_point_cloud(str(temp), cloud, write_ascii=False):
            raise MapOutputError(f"{path}: Open3D could not write the cloud")
        check_ply(temp, path)
    return path


def low_visibility_spans(t_s: np.ndarray, unusable: np.ndarray) -> list[list[float]]:
    """[t_start_s, t_end_s] of each run of consecutive unusable pairs, from the first to the last unusable
    pair's time (pairs in time order)."""
    spans, start = [], None
    for k, bad in enumerate(unusable):
        if bad and start is None:
            start = k
        if start is not None and (not bad or k == len(unusable) - 1):
            end = k if bad else k - 1
            spans.append([float(t_s[start]), float(t_s[end])])
            start = None
    return spans
