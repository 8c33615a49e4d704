"""Keyframe clouds as another SLAM system publishes them (FAST-LIO2 and its loop closers): a few
motion-compensated scans integrated in the newest scan's frame and voxel-downsampled to a target
number of points (3-5k), the voxel found by bisection on the count."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.ops import voxel_grid

TARGET_POINTS = (3000, 5000)  # what FAST-LIO2-style keyframes hold (the HKU campus bag: ~5k)


@dataclass(frozen=True)
class KeyframeSpec:
    """How a keyframe cloud is made: ``scans`` consecutive de-skewed scans integrated, then
    downsampled to between ``target[0]`` and ``target[1]`` points."""

    scans: int = 2
    target: tuple = TARGET_POINTS

    def __post_init__(self):
        lo, hi = self.target
        if self.scans < 1 or not (0 < lo <= hi):
            raise ValueError(
                f"keyframe: scans ({self.scans}) >= 1 and 0 < target[0] <= target[1] ({self.target})"
            )


def voxel_to_count(points, target=TARGET_POINTS, max_iter: int = 40) -> tuple[np.ndarray, float]:
    """Points ``(N, 3)`` voxel-downsampled (centroids, :func:`dipr_ros.core.ops.voxel_grid`) to a
    count within ``target = (lo, hi)``: the voxel bisected (geometrically) between 1 mm and the
    cloud's extent until the count falls in the band. Returns ``(points (M, 3) float32, voxel)``;
    a cloud of at most ``hi`` points comes back as it is (voxel 0). Raises ValueError when no
    voxel within ``max_iter`` bisections gives a count in the band (a count that jumps over it)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    lo, hi = int(target[0]), int(target[1])
    if not (0 < lo <= hi):
        raise ValueError(f"target: expected 0 < lo <= hi points, got {target}")
    if len(p) <= hi:
        return p.astype(np.float32), 0.0
    small, large = 1e-3, max(float(np.ptp(p, axis=0).max()), 2e-3)
    for _ in range(max_iter):
        voxel = float(np.sqrt(small * large))
        out = voxel_grid(p, voxel)
        if len(out) > hi:
            small = voxel
        elif len(out) < lo:
            large = voxel
        else:
            return out.astype(np.float32), voxel
    raise ValueError(f"no voxel between {small:.4g} and {large:.4g} m gives {lo}-{hi} of {len(p)} points")


def keyframe_cloud(clouds, poses, target=TARGET_POINTS) -> tuple[np.ndarray, float]:
    """Clouds ``[(N_k, 3)]`` (de-skewed, each in its sensor frame) with ``poses [(4, 4)]``
    ``world_T_sensor``, integrated in the LAST cloud's frame and downsampled by
    :func:`voxel_to_count`. Returns ``(points (M, 3) float32, voxel)``."""
    if len(clouds) == 0 or len(clouds) != len(poses):
        raise ValueError(
            f"keyframe_cloud: {len(clouds)} clouds for {len(poses)} poses; expected as many, >= 1"
        )
    last_T_world = np.linalg.inv(np.asarray(poses[-1], dtype=np.float64))
    merged = []
    for pts, T in zip(clouds, poses):
        M = last_T_world @ np.asarray(T, dtype=np.float64)  # last_T_k
        merged.append(np.asarray(pts, dtype=np.float64) @ M[:3, :3].T + M[:3, 3])
    return voxel_to_count(np.concatenate(merged), target)
