"""A point map as a file: .ply (plyfile) or .pcd (pypcd4), float32 x, y, z, written in one step
(a new file renamed over the old: a run stopped mid-write leaves the previous file or none)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.errors import DiprError
from .output_files import write_atomic_with

MAP_SUFFIXES = (".ply", ".pcd")


class MapFileError(DiprError, ValueError):
    """A map path that cannot be used (its suffix)."""


def check_map_path(path: str | Path) -> Path:
    """`path` if its suffix names a map format, else MapFileError saying which ones do."""
    path = Path(path)
    if path.suffix.lower() not in MAP_SUFFIXES:
        raise MapFileError(
            f"{path}: map format {path.suffix or '(none)'!r}; expected {' or '.join(MAP_SUFFIXES)}"
        )
    return path


def write_map(path: str | Path, points: np.ndarray) -> Path:
    """Write (M, 3) points to `path` (.ply or .pcd); OutputError when it cannot be written."""
    path = check_map_path(path)
    xyz = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
    if path.suffix.lower() == ".ply":
        from plyfile import PlyData, PlyElement

        vertex = np.zeros(len(xyz), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
        vertex["x"], vertex["y"], vertex["z"] = xyz.T
        ply = PlyData([PlyElement.describe(vertex, "vertex")])
        return write_atomic_with(path, ply.write)
    from pypcd4 import PointCloud

    cloud = PointCloud.from_points(xyz, ("x", "y", "z"), (np.float32,) * 3)
    return write_atomic_with(path, cloud.save)
