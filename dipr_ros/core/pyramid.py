"""Deeper Sampling: the voxel pyramid with per-level neighbour, subsampling and upsampling indices."""

from __future__ import annotations

from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from .config import PyramidConfig
from .ops import knn, radius_neighbors, voxel_grid


class Pyramid:
    """Grid-subsampled levels of one cloud: level 0 uses the preset voxel, each next level doubles it.

    Neighbour indices follow the padding convention of KPConv / GeoTransformer: up to
    `neighbor_limits[l]` indices per point, nearest first, missing ones = len(points[l]).
    Index arrays are computed on first use.
    """

    def __init__(self, points: np.ndarray, cfg: PyramidConfig, origin: np.ndarray | None = None):
        """`points` (N, 3) in a frame whose origin is at `origin` (3,) of the cloud's own frame."""
        self.cfg = cfg
        self.origin = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
        self.points: list[np.ndarray] = []  # [(N_l, 3)] float64
        cur = points
        for level in range(cfg.num_levels):
            cur = voxel_grid(cur, self.voxel_size(level))
            self.points.append(cur)
        self._trees: dict[int, cKDTree] = {}

    @property
    def num_levels(self) -> int:
        return self.cfg.num_levels

    @property
    def viewpoint(self) -> np.ndarray:
        """The sensor (the cloud frame's origin) in the pyramid's coordinates: normals face it."""
        return -self.origin

    def voxel_size(self, level: int) -> float:
        """Voxel edge (m) of `level`."""
        return self.cfg.voxel_size * (2.0**level)

    def radius(self, level: int) -> float:
        """Neighbour search radius (m) of `level`."""
        return self.cfg.base_radius * self.voxel_size(level)

    def tree(self, level: int) -> cKDTree:
        """KD-tree over the points of `level` (cached)."""
        if level not in self._trees:
            self._trees[level] = cKDTree(self.points[level])
        return self._trees[level]

    def sizes(self) -> list[int]:
        return [len(p) for p in self.points]

    def neighbors(self, level: int) -> np.ndarray:
        """Radius neighbours within `level`: (N_l, limit_l) int64, padded with N_l."""
        return self._neighbors[level]

    def subsampling(self, level: int) -> np.ndarray:
        """Neighbours in `level` of each point of `level + 1` (level's radius): (N_{l+1}, limit_l)."""
        return self._subsampling[level]

    def upsampling(self, level: int) -> np.ndarray:
        """Nearest point of `level + 1` for each point of `level`: (N_l, 1)."""
        return self._upsampling[level]

    @cached_property
    def _neighbors(self) -> list[np.ndarray]:
        return [
            radius_neighbors(self.tree(l), self.points[l], self.radius(l), self.cfg.neighbor_limits[l])
            for l in range(self.num_levels)
        ]

    @cached_property
    def _subsampling(self) -> list[np.ndarray]:
        return [
            radius_neighbors(self.tree(l), self.points[l + 1], self.radius(l), self.cfg.neighbor_limits[l])
            for l in range(self.num_levels - 1)
        ]

    @cached_property
    def _upsampling(self) -> list[np.ndarray]:
        return [knn(self.tree(l + 1), self.points[l], 1)[1] for l in range(self.num_levels - 1)]
