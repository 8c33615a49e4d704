"""Local-to-Global Registration: patch hypotheses by weighted Procrustes, the one with the most
global inliers, then re-weighted global Procrustes steps. No RANSAC."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .config import LGRConfig
from .geometry import transform_torch, weighted_procrustes


@dataclass
class LGRResult:
    """Output of one LGR run (tensors on the pipeline device)."""
    transform: torch.Tensor  # (4, 4) T_ref_src
    ref_corr_points: torch.Tensor  # (L, 3)
    src_corr_points: torch.Tensor  # (L, 3)
    corr_scores: torch.Tensor  # (L,)
    inlier_masks: torch.Tensor  # (L,) bool under the acceptance radius
    num_hypotheses: int
    valid: bool  # False when no patch pair gave a hypothesis
    num_node_correspondences: int = 0  # coarse correspondences that fed the patches (set by caller)

    @property
    def num_inliers(self) -> int:
        return int(self.inlier_masks.sum())


def mutual_topk_correspondences(score_mat: torch.Tensor, ref_masks: torch.Tensor,
                                src_masks: torch.Tensor, topk: int, threshold: float) -> torch.Tensor:
    """Mutual top-k entries above `threshold` of each patch-pair score matrix.

    score_mat (C, K, K), ref_masks / src_masks (C, K) -> corr mask (C, K, K) bool.
    """
    c, kr, ks = score_mat.shape
    k_row, k_col = min(topk, ks), min(topk, kr)
    row_top = torch.zeros_like(score_mat, dtype=torch.bool)
    row_top.scatter_(2, score_mat.topk(k_row, dim=2).indices, True)
    col_top = torch.zeros_like(score_mat, dtype=torch.bool)
    col_top.scatter_(1, score_mat.topk(k_col, dim=1).indices, True)
    valid = ref_masks[:, :, None] & src_masks[:, None, :]
    return row_top & col_top & valid & (score_mat > threshold)


def _patch_procrustes(ref_pts, src_pts, weights, eps=1e-8):
    """Weighted rigid fit per patch pair from a dense weight matrix.

    ref_pts (C, K, 3), src_pts (C, K, 3), weights (C, K, K) over (ref i, src j) -> (C, 4, 4).
    """
    w_sum = weights.sum(dim=(1, 2)).clamp(min=eps)  # (C,)
    w_ref = weights.sum(dim=2) / w_sum[:, None]  # (C, K)
    w_src = weights.sum(dim=1) / w_sum[:, None]  # (C, K)
    ref_c = (ref_pts * w_ref[..., None]).sum(1)  # (C, 3)
    src_c = (src_pts * w_src[..., None]).sum(1)  # (C, 3)
    # H = sum_ij w_ij (src_j - src_c)(ref_i - ref_c)^T
    H = src_pts.transpose(1, 2) @ (weights.transpose(1, 2) / w_sum[:, None, None]) @ ref_pts
    H = H - src_c[:, :, None] * ref_c[:, None, :]
    U, _, Vh = torch.linalg.svd(H)
    V = Vh.transpose(1, 2)
    d = torch.sign(torch.linalg.det(V @ U.transpose(1, 2)))
    d = torch.where(d == 0, torch.ones_like(d), d)
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], dim=1))
    R = V @ D @ U.transpose(1, 2)
    T = torch.eye(4, dtype=ref_pts.dtype, device=ref_pts.device).repeat(len(ref_pts), 1, 1)
    T[:, :3, :3] = R
    T[:, :3, 3] = ref_c - (R @ src_c[:, :, None])[:, :, 0]
    return T


def _inlier_counts(hyps, src, ref, r2, chunk):
    """Correspondences within sqrt(r2) under each of H transforms: (H,)."""
    counts = []
    for start in range(0, len(hyps), chunk):
        h = hyps[start:start + chunk]
        res = transform_torch(src[None].expand(len(h), -1, -1), h) - ref[None]
        counts.append(((res ** 2).sum(-1) < r2).sum(dim=1))
    return torch.cat(counts)


def local_to_global_registration(ref_knn_points: torch.Tensor, src_knn_points: torch.Tensor,
                                 ref_knn_masks: torch.Tensor, src_knn_masks: torch.Tensor,
                                 score_mat: torch.Tensor, cfg: LGRConfig,
                                 max_hypotheses_chunk: int = 64, prescore_correspondences: int = 2048,
                                 rescore_hypotheses: int = 16) -> LGRResult:
    """LGR over C patch pairs.

    ref_knn_points / src_knn_points (C, K, 3), masks (C, K), score_mat (C, K, K) in [0, 1].
    """
    device, dtype = ref_knn_points.device, ref_knn_points.dtype
    corr = mutual_topk_correspondences(score_mat, ref_knn_masks, src_knn_masks, cfg.topk,
                                       cfg.score_threshold)  # (C, K, K)
    b, i, j = torch.nonzero(corr, as_tuple=True)
    ref_corr = ref_knn_points[b, i]  # (L, 3)
    src_corr = src_knn_points[b, j]  # (L, 3)
    scores = score_mat[b, i, j]  # (L,)
    per_patch = corr.sum(dim=(1, 2))  # (C,)
    good = per_patch >= cfg.min_local_correspondences
    eye = torch.eye(4, dtype=dtype, device=device)
    if not bool(good.any()):
        return LGRResult(eye, ref_corr, src_corr, scores,
                         torch.zeros(len(scores), dtype=torch.bool, device=device), 0, False)
    weights = (score_mat * corr)[good]
    hyps = _patch_procrustes(ref_knn_points[good], src_knn_points[good], weights)  # (H, 4, 4)
    r2 = cfg.acceptance_radius ** 2
    # preemptive scoring: all hypotheses on an evenly strided subset, the best few on everything
    stride = max(1, len(scores) // prescore_correspondences)
    counts = _inlier_counts(hyps, src_corr[::stride], ref_corr[::stride], r2, max_hypotheses_chunk)
    if stride > 1:
        top = counts.topk(min(rescore_hypotheses, len(hyps))).indices
        full = _inlier_counts(hyps[top], src_corr, ref_corr, r2, max_hypotheses_chunk)
        best = hyps[top[int(full.argmax())]]
    else:
        best = hyps[int(counts.argmax())]
    T = best
    inliers = ((transform_torch(src_corr, T) - ref_corr) ** 2).sum(-1) < r2
    for _ in range(cfg.num_refinement_steps):
        if int(inliers.sum()) < 3:
            break
        T = weighted_procrustes(src_corr, ref_corr, scores * inliers)
        inliers = ((transform_torch(src_corr, T) - ref_corr) ** 2).sum(-1) < r2
    return LGRResult(T, ref_corr, src_corr, scores, inliers, len(hyps), True)
