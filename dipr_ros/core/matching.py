"""Basic matching: point-to-node patches, coarse matching (dual normalisation, top-k, optionally
restricted by a motion prior), patch pairs grouped by size, and training-free patch point scores."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from . import threads

PATCH_BUCKETS = (8, 16, 32, 64)  # patch sizes are padded up to one of these (or to K)


def point_to_node_partition(points: torch.Tensor, nodes: torch.Tensor, points_per_patch: int):
    """Assign each fine point to its nearest node; a node's patch = its K nearest assigned points.

    points: (N, 3), nodes: (M, 3) ->
      node_masks (M,) bool (patch not empty), knn_indices (M, K) long into points (padded with N,
      nearest first), knn_masks (M, K) bool (a prefix of each row).
    """
    dev = points.device
    n, m, k = points.shape[0], nodes.shape[0], points_per_patch
    pts = points.detach().double().cpu().numpy()
    nds = nodes.detach().double().cpu().numpy()
    knn_indices = np.full((m, k), n, dtype=np.int64)
    if n and m:
        dist, owner = cKDTree(nds).query(pts, k=1, workers=threads.workers())  # (N,), (N,)
        order = np.lexsort((np.arange(n), dist, owner))  # by node, then distance, then index
        owner_sorted = owner[order]
        first = np.searchsorted(owner_sorted, np.arange(m))  # (M,) start of each node's run
        rank = np.arange(n) - first[owner_sorted]  # position of each point inside its patch
        keep = rank < k
        knn_indices[owner_sorted[keep], rank[keep]] = order[keep]
    knn_masks = knn_indices < n
    as_t = lambda a: torch.from_numpy(a).to(dev)
    return as_t(knn_masks.any(axis=1)), as_t(knn_indices), as_t(knn_masks)


def prior_pair_mask(
    ref_nodes: torch.Tensor, src_nodes: torch.Tensor, prior: torch.Tensor, radius: float
) -> torch.Tensor:
    """(M, N) bool: node pairs within `radius` of each other when the source is moved by `prior`.

    ref_nodes (M, 3), src_nodes (N, 3), prior (4, 4) T_ref_src.
    """
    T = prior.to(ref_nodes.dtype)
    moved = src_nodes @ T[:3, :3].T + T[:3, 3]  # (N, 3)
    return torch.cdist(ref_nodes, moved) < radius


DENSE_ENTRIES = 1 << 22  # node-pair matrices larger than this are scored in blocks of rows


def _log_scores(rf: torch.Tensor, sf: torch.Tensor, temperature: float) -> torch.Tensor:
    return -(2.0 - 2.0 * rf @ sf.T).clamp(min=0.0) / temperature  # log s_ij


def coarse_matching(
    ref_feats: torch.Tensor,
    src_feats: torch.Tensor,
    ref_masks: torch.Tensor,
    src_masks: torch.Tensor,
    num_correspondences: int,
    temperature: float = 1.0,
    dual_normalization: bool = True,
    allowed=None,
):
    """Top-k node correspondences from unit node descriptors.

    ref_feats (M, D), src_feats (N, D) L2-normalised; masks drop nodes with empty patches;
    `allowed` keeps only some pairs after the normalisation: an (M, N) bool tensor, or a function
    of (ref rows (R,), src columns (N',)) giving their (R, N') bool block (e.g. from a prior).
    s_ij = exp(-||f_i - f_j||^2 / T), dual-normalised s_ij^2 / (sum_k s_ik * sum_k s_kj) (in the log
    domain, so small temperatures do not underflow). Matrices beyond DENSE_ENTRIES entries are
    scored in blocks of rows (memory linear in the node counts).
    Returns ref_idx (C,), src_idx (C,), scores (C,) with C = min(k, valid pairs).
    """
    ref_valid = torch.nonzero(ref_masks, as_tuple=True)[0]
    src_valid = torch.nonzero(src_masks, as_tuple=True)[0]
    empty = torch.zeros(0, dtype=torch.long, device=ref_feats.device)
    none = (empty, empty, torch.zeros(0, dtype=ref_feats.dtype, device=ref_feats.device))
    if len(ref_valid) == 0 or len(src_valid) == 0:
        return none
    if allowed is not None and not callable(allowed):
        dense = allowed
        allowed = lambda rows, cols: dense[rows][:, cols]
    rf, sf = ref_feats[ref_valid], src_feats[src_valid]
    rows = max(1, DENSE_ENTRIES // len(src_valid))
    blocks = [slice(a, a + rows) for a in range(0, len(ref_valid), rows)]
    # 1. row and column log-sum-exps (the dual normalisation), block by block
    row_lse, col_lse = [], None
    if dual_normalization:
        for b in blocks:
            log_s = _log_scores(rf[b], sf, temperature)  # (R, N')
            row_lse.append(log_s.logsumexp(dim=1, keepdim=True))
            col = log_s.logsumexp(dim=0, keepdim=True)
            col_lse = col if col_lse is None else torch.logaddexp(col_lse, col)
    # 2. the best k of each block, then of all
    tops, idx = [], []
    for n, b in enumerate(blocks):
        log_s = _log_scores(rf[b], sf, temperature)
        if dual_normalization:  # log of s_ij^2 / (sum_k s_ik * sum_k s_kj), stable for any T
            log_s = 2.0 * log_s - row_lse[n] - col_lse
        if allowed is not None:
            log_s = log_s.masked_fill(~allowed(ref_valid[b], src_valid), float("-inf"))
        k = min(num_correspondences, log_s.numel())
        top, flat = log_s.flatten().topk(k)  # ranked in the log domain: no ties from underflow
        keep = torch.isfinite(top)
        tops.append(top[keep])
        idx.append(flat[keep] + b.start * len(src_valid))
    top, flat = torch.cat(tops), torch.cat(idx)
    if len(blocks) > 1:
        best = top.topk(min(num_correspondences, len(top)))
        top, flat = best.values, flat[best.indices]
    if len(top) == 0:
        return none
    ncol = len(src_valid)
    return ref_valid[flat // ncol], src_valid[flat % ncol], top.exp()


@dataclass
class PatchGroup:
    """Patch pairs whose patches fit `ref_size` x `src_size` slots."""

    pairs: torch.Tensor  # (G,) positions in the coarse correspondence list
    ref_size: int
    src_size: int


def group_patch_pairs(ref_sizes: torch.Tensor, src_sizes: torch.Tensor, max_size: int) -> list[PatchGroup]:
    """Patch pairs grouped by the padded size of each side (PATCH_BUCKETS, capped at max_size).

    ref_sizes, src_sizes (C,) valid points of each pair's patches. Padding to 64 x 64 for patches
    of ~17 points wastes ~90 % of the work; the buckets keep it to under 4x per side.
    """
    buckets = torch.tensor([b for b in PATCH_BUCKETS if b < max_size] + [max_size], device=ref_sizes.device)
    ref_b = torch.bucketize(ref_sizes.clamp(max=max_size), buckets)  # (C,) bucket index
    src_b = torch.bucketize(src_sizes.clamp(max=max_size), buckets)
    key = ref_b * len(buckets) + src_b
    groups = []
    for value in torch.unique(key).tolist():
        pairs = torch.nonzero(key == value, as_tuple=True)[0]
        groups.append(
            PatchGroup(pairs, int(buckets[value // len(buckets)]), int(buckets[value % len(buckets)]))
        )
    return groups


def dual_softmax_scores(
    ref_patch_feats: torch.Tensor,
    src_patch_feats: torch.Tensor,
    ref_masks: torch.Tensor,
    src_masks: torch.Tensor,
    temperature: float,
) -> torch.Tensor:
    """Training-free point scores inside patch pairs: row-softmax x column-softmax of similarity.

    ref_patch_feats (C, K, D), src_patch_feats (C, L, D) unit descriptors; masks (C, K) / (C, L).
    Returns (C, K, L) scores in [0, 1], zero where either point is padding.
    """
    sim = ref_patch_feats @ src_patch_feats.transpose(1, 2) / temperature  # (C, K, L)
    valid = ref_masks[:, :, None] & src_masks[:, None, :]
    sim = sim.masked_fill(~valid, float("-inf"))
    rows = torch.softmax(sim, dim=2).nan_to_num(0.0)
    cols = torch.softmax(sim, dim=1).nan_to_num(0.0)
    return rows * cols
