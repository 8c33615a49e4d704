"""SE(3) helpers, weighted Procrustes and the paper's error metrics (RRE, RTE, RMSE)."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from . import threads


def make_transform(rotation, translation) -> np.ndarray:
    """4x4 float64 transform from a (3, 3) rotation and a (3,) translation."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(rotation, dtype=np.float64)
    T[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return T


def inverse_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    R, t = T[:3, :3], T[:3, 3]
    return make_transform(R.T, -R.T @ t)


def apply_transform(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """p' = R p + t for (N, 3) points."""
    return points @ T[:3, :3].T + T[:3, 3]


def rotation_about_z(angle_rad: float) -> np.ndarray:
    """(3, 3) rotation by `angle_rad` about +z."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of a (3, 3) rotation matrix."""
    R = np.asarray(R, dtype=np.float64)
    m = (
        np.array(
            [
                [R[0, 0] - R[1, 1] - R[2, 2], R[1, 0] + R[0, 1], R[2, 0] + R[0, 2], R[2, 1] - R[1, 2]],
                [R[1, 0] + R[0, 1], R[1, 1] - R[0, 0] - R[2, 2], R[2, 1] + R[1, 2], R[0, 2] - R[2, 0]],
                [R[2, 0] + R[0, 2], R[2, 1] + R[1, 2], R[2, 2] - R[0, 0] - R[1, 1], R[1, 0] - R[0, 1]],
                [R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1], R[0, 0] + R[1, 1] + R[2, 2]],
            ]
        )
        / 3.0
    )  # Bar-Itzhack: the eigenvector of the largest eigenvalue is the quaternion
    vals, vecs = np.linalg.eigh(m)
    q = vecs[:, np.argmax(vals)]
    return q if q[3] >= 0 else -q


def quaternion_to_rotation(q) -> np.ndarray:
    """(3, 3) rotation of a quaternion (x, y, z, w) (normalised first)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def is_rigid(T: np.ndarray, tol: float = 1e-6) -> bool:
    """True when T is a finite 4x4 proper rigid transform (R^T R = I, det R = +1)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        return False
    R = T[:3, :3]
    return (
        np.allclose(R.T @ R, np.eye(3), atol=tol)
        and abs(np.linalg.det(R) - 1.0) < tol
        and np.allclose(T[3], [0, 0, 0, 1], atol=tol)
    )


def weighted_procrustes(
    src: torch.Tensor, ref: torch.Tensor, weights: torch.Tensor | None = None, eps: float = 1e-8
) -> torch.Tensor:
    """Batched weighted rigid fit: the T (B, 4, 4) minimising sum_i w_i ||R src_i + t - ref_i||^2.

    src, ref: (B, N, 3) or (N, 3); weights: (B, N) or (N,) (zero weight = ignored).
    The SVD solution is corrected so that det R = +1 (no reflections).
    """
    squeeze = src.dim() == 2
    if squeeze:
        src, ref = src[None], ref[None]
        weights = None if weights is None else weights[None]
    if weights is None:
        weights = torch.ones(src.shape[:2], dtype=src.dtype, device=src.device)
    w = weights.clamp(min=0)
    w = w / (w.sum(dim=1, keepdim=True) + eps)  # (B, N)
    src_c = (src * w[..., None]).sum(dim=1, keepdim=True)  # (B, 1, 3)
    ref_c = (ref * w[..., None]).sum(dim=1, keepdim=True)  # (B, 1, 3)
    H = ((src - src_c) * w[..., None]).transpose(1, 2) @ (ref - ref_c)  # (B, 3, 3)
    U, _, Vh = torch.linalg.svd(H)
    V = Vh.transpose(1, 2)
    d = torch.sign(torch.linalg.det(V @ U.transpose(1, 2)))
    d = torch.where(d == 0, torch.ones_like(d), d)
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], dim=1))  # (B, 3, 3)
    R = V @ D @ U.transpose(1, 2)  # (B, 3, 3)
    t = ref_c.squeeze(1) - (R @ src_c.transpose(1, 2)).squeeze(2)  # (B, 3)
    T = torch.eye(4, dtype=src.dtype, device=src.device).repeat(src.shape[0], 1, 1)
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    return T[0] if squeeze else T


def transform_torch(points: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
    """Apply (4, 4) or (B, 4, 4) transforms to (N, 3) or (B, N, 3) points."""
    if T.dim() == 2:
        return points @ T[:3, :3].T + T[:3, 3]
    return points @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]


def relative_rotation_error(T_est: np.ndarray, T_gt: np.ndarray) -> float:
    """RRE in degrees: the angle of R_est^T R_gt, arccos((trace - 1) / 2), computed as
    atan2(sin, cos) so that small angles stay exact (arccos near 1 turns a 1e-7 non-orthonormality
    into ~0.03 deg)."""
    R = np.asarray(T_est, dtype=np.float64)[:3, :3].T @ np.asarray(T_gt, dtype=np.float64)[:3, :3]
    cos = (np.trace(R) - 1.0) / 2.0
    sin = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return float(np.degrees(np.arctan2(sin, cos)))


def relative_translation_error(T_est: np.ndarray, T_gt: np.ndarray) -> float:
    """RTE in metres: ||t_est - t_gt||."""
    return float(np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3]))


def overlap_mask(
    source: np.ndarray, target: np.ndarray, T_gt: np.ndarray, radius: float = 0.0375
) -> np.ndarray:
    """Source points whose nearest target point after GT alignment is within `radius`: (N,) bool."""
    dist, _ = cKDTree(target).query(
        apply_transform(source, T_gt), k=1, distance_upper_bound=radius, workers=threads.workers()
    )
    return np.isfinite(dist)


def registration_rmse(
    source: np.ndarray, T_est: np.ndarray, T_gt: np.ndarray, mask: np.ndarray | None = None
) -> float:
    """RMSE of ||T_est p - T_gt p|| over the (masked) source points."""
    pts = source if mask is None else source[mask]
    if len(pts) == 0:
        return float("nan")
    diff = apply_transform(pts, T_est) - apply_transform(pts, T_gt)
    return float(np.sqrt((diff**2).sum(axis=1).mean()))
