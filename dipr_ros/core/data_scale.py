"""Lengths from the data: the median point spacing of a cloud, the scale it asks of the
configuration's resolution lengths (voxels, radii, match distances: the settings marked
`resolution`), and the configuration scaled by it.

A cloud whose points are farther apart than the level-0 voxel allows (pyramid.spacing_voxels) has
no neighbours within the fixed radii; every resolution length grows by the same factor, so the
pyramid, the descriptors and the checks keep their proportions (the way KISS-ICP derives its voxel
from the data rather than from the sensor's name)."""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

SPACING_SAMPLES = 2000  # points whose nearest neighbour is measured (evenly strided: deterministic)


def point_spacing(points: np.ndarray, samples: int = SPACING_SAMPLES) -> float:
    """Median distance (m) from a point to its nearest other point; 0 for fewer than 2 points.

    points: (N, 3); the median is over an evenly strided subset of at most `samples` points."""
    pts = np.asarray(points, dtype=np.float64)
    pts = pts[np.isfinite(pts).all(axis=1)]  # (N', 3)
    if len(pts) < 2:
        return 0.0
    probe = pts[:: max(1, len(pts) // samples)]  # (M, 3)
    dist, _ = cKDTree(pts).query(probe, k=2)  # (M, 2): itself, its nearest neighbour
    return float(np.median(dist[:, 1]))


def length_scale(points: np.ndarray, voxel_size: float, spacing_voxels: float) -> float:
    """The factor (>= 1) by which the resolution lengths grow for this cloud: spacing_voxels x its
    point spacing / voxel_size, when that exceeds 1 (spacing_voxels 0: always 1)."""
    if spacing_voxels <= 0:
        return 1.0
    return max(1.0, spacing_voxels * point_spacing(points) / voxel_size)


def scaled(section, factor: float):
    """A copy of config dataclass `section` (DiprConfig or any of its sections) with every
    `resolution` length multiplied by `factor` (lists elementwise); the section itself for 1."""
    if factor == 1.0:
        return section
    changes = {}
    for f in dataclasses.fields(section):
        value = getattr(section, f.name)
        if dataclasses.is_dataclass(value):
            changes[f.name] = scaled(value, factor)
        elif f.metadata.get("resolution"):
            changes[f.name] = [v * factor for v in value] if isinstance(value, list) else value * factor
    return dataclasses.replace(section, **changes)
