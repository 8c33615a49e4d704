"""Ground-truth training targets from a GT transform: patch overlaps, node correspondences and
point matches inside patch pairs."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..core.geometry import transform_torch
from .kpconv import gather_rows


@dataclass
class NodeTargets:
    """GT node correspondences: node pairs whose patches overlap."""

    ref_indices: torch.Tensor  # (P,) long into the ref nodes
    src_indices: torch.Tensor  # (P,) long into the src nodes
    overlaps: torch.Tensor  # (P,) in (0, 1]


def patch_points(fine_points: torch.Tensor, knn_indices: torch.Tensor) -> torch.Tensor:
    """Points of each patch: (N_f, 3), (M, K) padded with N_f -> (M, K, 3) (padding at 0)."""
    return gather_rows(fine_points, knn_indices)


def patch_point_matches(
    ref_patch_points: torch.Tensor,
    src_patch_points: torch.Tensor,
    ref_masks: torch.Tensor,
    src_masks: torch.Tensor,
    transform: torch.Tensor,
    radius: float,
) -> torch.Tensor:
    """GT point matches per patch pair: ||p_i - T q_j|| < radius between valid points.

    ref_patch_points (C, K, 3), src_patch_points (C, L, 3) in their own frames, masks (C, K), (C, L),
    transform (4, 4) T_ref_src -> (C, K, L) bool.
    """
    src = transform_torch(src_patch_points, transform.to(src_patch_points.dtype))  # (C, L, 3)
    dist = torch.cdist(ref_patch_points, src)  # (C, K, L)
    return (dist < radius) & ref_masks[:, :, None] & src_masks[:, None, :]


@torch.no_grad()
def node_correspondences(
    ref_fine: torch.Tensor,
    src_fine: torch.Tensor,
    ref_nodes: torch.Tensor,
    src_nodes: torch.Tensor,
    ref_knn: torch.Tensor,
    ref_knn_masks: torch.Tensor,
    src_knn: torch.Tensor,
    src_knn_masks: torch.Tensor,
    transform: torch.Tensor,
    radius: float,
    chunk: int = 4096,
) -> NodeTargets:
    """Node pairs with overlapping patches and their overlap ratio.

    Overlap of patches (i, j) = mean of (fraction of i's points with a point of j within `radius`)
    and (fraction of j's points with a point of i within `radius`), after T_ref_src is applied.
    ref_fine (N_f, 3), ref_nodes (M, 3), ref_knn / ref_knn_masks (M, K); same for src (N nodes);
    transform (4, 4).
    """
    dev = ref_fine.device
    T = transform.to(ref_fine.dtype)
    ref_pp = patch_points(ref_fine, ref_knn)  # (M, K, 3)
    src_pp = transform_torch(patch_points(src_fine, src_knn), T)  # (N, L, 3) in the ref frame
    src_nodes_t = transform_torch(src_nodes, T)  # (N, 3)
    zero = ref_pp.new_zeros(())
    ref_r = torch.where(ref_knn_masks, (ref_pp - ref_nodes[:, None]).norm(dim=-1), zero).amax(1)  # (M,)
    src_r = torch.where(src_knn_masks, (src_pp - src_nodes_t[:, None]).norm(dim=-1), zero).amax(1)  # (N,)
    near = torch.cdist(ref_nodes, src_nodes_t) < (ref_r[:, None] + src_r[None, :] + radius)  # (M, N)
    near &= ref_knn_masks.any(1)[:, None] & src_knn_masks.any(1)[None, :]
    ri, si = torch.nonzero(near, as_tuple=True)
    overlaps = []
    for s in range(0, len(ri), chunk):
        a, b = ri[s : s + chunk], si[s : s + chunk]
        rm, sm = ref_knn_masks[a], src_knn_masks[b]  # (P, K), (P, L)
        hit = (torch.cdist(ref_pp[a], src_pp[b]) < radius) & rm[:, :, None] & sm[:, None, :]  # (P, K, L)
        ref_frac = hit.any(2).sum(1) / rm.sum(1).clamp(min=1)
        src_frac = hit.any(1).sum(1) / sm.sum(1).clamp(min=1)
        overlaps.append(0.5 * (ref_frac + src_frac))
    ov = torch.cat(overlaps) if overlaps else torch.zeros(0, device=dev)
    keep = ov > 0
    return NodeTargets(ri[keep], si[keep], ov[keep].to(ref_fine.dtype))


def sample_node_pairs(
    targets: NodeTargets, num: int, generator: torch.Generator | None = None
) -> NodeTargets:
    """At most `num` GT node pairs drawn uniformly without replacement."""
    p = len(targets.overlaps)
    if p <= num:
        return targets
    idx = torch.randperm(p, generator=generator)[:num].to(targets.overlaps.device)
    return NodeTargets(targets.ref_indices[idx], targets.src_indices[idx], targets.overlaps[idx])
