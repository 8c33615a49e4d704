"""Optional final refinement: point-to-plane ICP seeded by the pipeline's transform."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from . import threads
from .config import ICPConfig
from .geometry import apply_transform, make_transform
from .ops import estimate_normals, voxel_grid


def _so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the axis-angle vector w (3,)."""
    theta = float(np.linalg.norm(w))
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if theta < 1e-12:
        return np.eye(3) + K
    K /= theta
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K


@dataclass
class IcpTarget:
    """What ICP needs of its target, built once per target cloud and reusable."""

    points: np.ndarray  # (M, 3) voxelised target
    tree: cKDTree
    normals: np.ndarray  # (M, 3)
    valid: np.ndarray  # (M,) bool, normal estimated from >= 3 neighbours


def anchored_voxel_grid(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """voxel_grid (M, 3) of points (N, 3) on a grid whose corner is the points' mean: the same
    voxels wherever a frame puts the cloud."""
    if len(points) == 0:
        return voxel_grid(points, voxel_size)
    anchor = points.mean(axis=0)  # (3,)
    return voxel_grid(points - anchor, voxel_size) + anchor


def icp_target(target: np.ndarray, cfg: ICPConfig, voxelised: bool = False) -> IcpTarget:
    """The voxelised target (unless `voxelised` already) with its KD-tree and normals."""
    tgt = target if voxelised else voxel_grid(target, cfg.voxel_size)
    tree = cKDTree(tgt)
    normals, valid = estimate_normals(tgt, tree, tgt, cfg.normal_radius)
    return IcpTarget(tgt, tree, normals, valid)


def point_to_plane_icp(
    source: np.ndarray,
    target: np.ndarray | IcpTarget,
    T_init: np.ndarray,
    cfg: ICPConfig,
    source_voxelised: bool = False,
) -> np.ndarray:
    """T_target_source refined by Gauss-Newton point-to-plane ICP (Huber-weighted).

    source (N, 3), target (M, 3) or its cached `IcpTarget`, T_init (4, 4). Returns T_init when too
    few pairs are found.
    """
    src = source if source_voxelised else voxel_grid(source, cfg.voxel_size)
    tgt = target if isinstance(target, IcpTarget) else icp_target(target, cfg)
    tree, normals, valid = tgt.tree, tgt.normals, tgt.valid
    T = T_init.copy()
    huber = cfg.max_correspondence_distance / 3.0
    for _ in range(cfg.max_iterations):
        moved = apply_transform(src, T)  # (N, 3)
        dist, idx = tree.query(
            moved, k=1, distance_upper_bound=cfg.max_correspondence_distance, workers=threads.workers()
        )
        ok = np.isfinite(dist)
        ok[ok] &= valid[idx[ok]]
        if ok.sum() < 6:
            return T_init
        p, q, n = moved[ok], tgt.points[idx[ok]], normals[idx[ok]]
        r = ((p - q) * n).sum(1)  # (L,)
        J = np.concatenate([np.cross(p, n), n], axis=1)  # (L, 6)
        w = np.where(np.abs(r) <= huber, 1.0, huber / np.maximum(np.abs(r), 1e-12))
        H = J.T @ (J * w[:, None])
        g = J.T @ (w * r)
        try:
            delta = -np.linalg.solve(H + 1e-9 * np.eye(6), g)
        except np.linalg.LinAlgError:
            return T
        dT = make_transform(_so3_exp(delta[:3]), delta[3:])
        T = dT @ T
        if np.linalg.norm(delta) < cfg.convergence:
            break
    return T
