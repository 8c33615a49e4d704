"""Optional final refinement: point-to-plane ICP seeded by the pipeline's transform."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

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


def point_to_plane_icp(source: np.ndarray, target: np.ndarray, T_init: np.ndarray,
                       cfg: ICPConfig) -> np.ndarray:
    """T_target_source refined by Gauss-Newton point-to-plane ICP (Huber-weighted).

    source (N, 3), target (M, 3), T_init (4, 4). Returns T_init when too few pairs are found.
    """
    src = voxel_grid(source, cfg.voxel_size)
    tgt = voxel_grid(target, cfg.voxel_size)
    tree = cKDTree(tgt)
    normals, valid = estimate_normals(tgt, tree, tgt, cfg.normal_radius)
    T = T_init.copy()
    huber = cfg.max_correspondence_distance / 3.0
    for _ in range(cfg.max_iterations):
        moved = apply_transform(src, T)  # (N, 3)
        dist, idx = tree.query(moved, k=1, distance_upper_bound=cfg.max_correspondence_distance,
                               workers=-1)
        ok = np.isfinite(dist)
        ok[ok] &= valid[idx[ok]]
        if ok.sum() < 6:
            return T_init
        p, q, n = moved[ok], tgt[idx[ok]], normals[idx[ok]]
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
