"""Basic matching: coarse node matching (dual normalisation, top-k), point-to-node patches,
and patch point scores."""

from __future__ import annotations

import torch


def point_to_node_partition(points: torch.Tensor, nodes: torch.Tensor, points_per_patch: int):
    """Assign each fine point to its nearest node; a node's patch = its K nearest assigned points.

    points: (N, 3), nodes: (M, 3) ->
      node_masks (M,) bool (patch not empty), knn_indices (M, K) long into points (padded with N),
      knn_masks (M, K) bool.
    """
    n = points.shape[0]
    k = min(points_per_patch, n)
    sq = torch.cdist(nodes, points) ** 2  # (M, N)
    assign = sq.argmin(dim=0)  # (N,)
    owned = torch.zeros_like(sq, dtype=torch.bool)
    owned[assign, torch.arange(n, device=points.device)] = True
    sq = sq.masked_fill(~owned, float("inf"))
    dist, idx = sq.topk(k, dim=1, largest=False)  # (M, K)
    knn_masks = torch.isfinite(dist)
    knn_indices = torch.where(knn_masks, idx, torch.full_like(idx, n))
    if k < points_per_patch:
        pad = points_per_patch - k
        knn_indices = torch.cat([knn_indices, knn_indices.new_full((len(nodes), pad), n)], dim=1)
        knn_masks = torch.cat([knn_masks, knn_masks.new_zeros((len(nodes), pad))], dim=1)
    node_masks = knn_masks.any(dim=1)
    return node_masks, knn_indices, knn_masks


def coarse_matching(ref_feats: torch.Tensor, src_feats: torch.Tensor, ref_masks: torch.Tensor,
                    src_masks: torch.Tensor, num_correspondences: int, temperature: float = 1.0,
                    dual_normalization: bool = True):
    """Top-k node correspondences from unit node descriptors.

    ref_feats (M, D), src_feats (N, D) L2-normalised; masks drop nodes with empty patches.
    s_ij = exp(-||f_i - f_j||^2 / T), dual-normalised s_ij^2 / (sum_k s_ik * sum_k s_kj) (in the log
    domain, so small temperatures do not underflow).
    Returns ref_idx (C,), src_idx (C,), scores (C,) with C = min(k, valid pairs).
    """
    ref_valid = torch.nonzero(ref_masks, as_tuple=True)[0]
    src_valid = torch.nonzero(src_masks, as_tuple=True)[0]
    if len(ref_valid) == 0 or len(src_valid) == 0:
        empty = torch.zeros(0, dtype=torch.long, device=ref_feats.device)
        return empty, empty, torch.zeros(0, dtype=ref_feats.dtype, device=ref_feats.device)
    rf, sf = ref_feats[ref_valid], src_feats[src_valid]
    log_s = -(2.0 - 2.0 * rf @ sf.T).clamp(min=0.0) / temperature  # (M', N') log s_ij
    if dual_normalization:  # log of s_ij^2 / (sum_k s_ik * sum_k s_kj), stable for any T
        log_s = 2.0 * log_s - log_s.logsumexp(dim=1, keepdim=True) - log_s.logsumexp(dim=0, keepdim=True)
    k = min(num_correspondences, log_s.numel())
    top, flat = log_s.flatten().topk(k)  # ranked in the log domain: no ties from underflow
    ncol = log_s.shape[1]
    return ref_valid[flat // ncol], src_valid[flat % ncol], top.exp()


def dual_softmax_scores(ref_patch_feats: torch.Tensor, src_patch_feats: torch.Tensor,
                        ref_masks: torch.Tensor, src_masks: torch.Tensor,
                        temperature: float) -> torch.Tensor:
    """Training-free point scores inside patch pairs: row-softmax x column-softmax of similarity.

    ref_patch_feats (C, K, D), src_patch_feats (C, K, D) unit descriptors; masks (C, K).
    Returns (C, K, K) scores in [0, 1], zero where either point is padding.
    """
    sim = ref_patch_feats @ src_patch_feats.transpose(1, 2) / temperature  # (C, K, K)
    valid = ref_masks[:, :, None] & src_masks[:, None, :]
    sim = sim.masked_fill(~valid, float("-inf"))
    rows = torch.softmax(sim, dim=2).nan_to_num(0.0)
    cols = torch.softmax(sim, dim=1).nan_to_num(0.0)
    return rows * cols
