"""Training losses: overlap-aware circle loss on node descriptors and the point matching NLL on
Sinkhorn assignments; `stage_loss` combines them for one stage of the network."""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from .config import LossConfig
from .targets import NodeTargets, node_correspondences, patch_point_matches, patch_points, sample_node_pairs


class OverlapAwareCircleLoss(nn.Module):
    """Circle loss on feature distances d_ij = ||f_i - f_j||.

    Positives: patch overlap > positive_overlap, weighted by sqrt(overlap); negatives: no overlap.
    Per anchor (row of ref, and column of src, averaged):
      (1 / s) log(1 + sum_p exp(s w_p (d_p - m_p)) * sum_n exp(s w_n (m_n - d_n))),
      w_p = sqrt(o_p) [d_p - o*_p]_+, w_n = [o*_n - d_n]_+ (weights carry no gradient).
    Anchors without both a positive and a negative are skipped.
    """

    def __init__(self, cfg: LossConfig):
        super().__init__()
        self.cfg = cfg

    def forward(self, ref_feats: torch.Tensor, src_feats: torch.Tensor, targets: NodeTargets) -> torch.Tensor:
        """ref_feats (M, D), src_feats (N, D) unit node descriptors -> scalar loss."""
        c = self.cfg
        overlaps = ref_feats.new_zeros(len(ref_feats), len(src_feats))  # (M, N)
        overlaps[targets.ref_indices, targets.src_indices] = targets.overlaps.to(overlaps.dtype)
        pos = overlaps > c.positive_overlap
        neg = overlaps == 0
        sq = (2.0 - 2.0 * ref_feats @ src_feats.T).clamp(min=1e-12)  # (M, N) squared distances (unit feats)
        d = sq.sqrt()
        with torch.no_grad():
            w_pos = F.relu(d - c.pos_optimal) * overlaps.clamp(min=0).sqrt()
            w_neg = F.relu(c.neg_optimal - d)
        s = c.log_scale
        pos_logits = (s * w_pos * (d - c.pos_margin)).masked_fill(~pos, float("-inf"))  # (M, N)
        neg_logits = (s * w_neg * (c.neg_margin - d)).masked_fill(~neg, float("-inf"))
        losses = []
        for pl, nl, p, n in (
            (pos_logits, neg_logits, pos, neg),  # anchors in ref (rows)
            (pos_logits.T, neg_logits.T, pos.T, neg.T),
        ):  # anchors in src
            anchors = p.any(1) & n.any(1)
            if not bool(anchors.any()):
                continue
            lp = pl[anchors].logsumexp(1)  # rows with at least one finite entry: finite gradients
            ln = nl[anchors].logsumexp(1)
            losses.append((F.softplus(lp + ln) / s).mean())
        if not losses:
            return ref_feats.sum() * 0.0
        return sum(losses) / len(losses)


class PointMatchingLoss(nn.Module):
    """Negative log-likelihood of the GT assignment: matched pairs, and unmatched valid points to
    the dustbin; mean over all labelled entries."""

    def forward(
        self,
        log_assignment: torch.Tensor,
        gt_matches: torch.Tensor,
        ref_masks: torch.Tensor,
        src_masks: torch.Tensor,
    ) -> torch.Tensor:
        """log_assignment (C, K+1, L+1), gt_matches (C, K, L) bool, masks (C, K), (C, L) -> scalar."""
        c, k, l = gt_matches.shape
        labels = torch.zeros(c, k + 1, l + 1, dtype=torch.bool, device=gt_matches.device)
        labels[:, :k, :l] = gt_matches
        labels[:, :k, l] = ~gt_matches.any(2) & ref_masks
        labels[:, k, :l] = ~gt_matches.any(1) & src_masks
        if not bool(labels.any()):
            return log_assignment.sum() * 0.0
        return -log_assignment[labels].mean()


def stage_loss(
    network,
    stage: int,
    ref,
    src,
    ref_nodes,
    src_nodes,
    transform: torch.Tensor,
    cfg: LossConfig | None = None,
    generator: torch.Generator | None = None,
) -> dict:
    """Losses of one stage: coarse circle loss over all nodes, point NLL over sampled GT pairs.

    network: DIPRNetwork; ref / src: core CloudFeatures (from network.cloud_features, with
    gradients); ref_nodes / src_nodes: core Nodes (fine_index set for local stages);
    transform (4, 4) T_ref_src. Returns {"loss", "coarse", "fine", "num_node_pairs"}.
    """
    cfg = cfg or network.cfg.loss
    ref_f, src_f = network.encode_nodes(stage, ref, src, ref_nodes, src_nodes)  # (M, D), (N, D) unit
    targets = node_correspondences(
        ref.fine_points,
        src.fine_points,
        ref_nodes.points,
        src_nodes.points,
        ref_nodes.knn_indices,
        ref_nodes.knn_masks,
        src_nodes.knn_indices,
        src_nodes.knn_masks,
        transform,
        cfg.positive_radius,
    )
    coarse = OverlapAwareCircleLoss(cfg)(ref_f, src_f, targets)
    sampled = sample_node_pairs(targets, cfg.num_node_samples, generator)
    if len(sampled.overlaps):
        ri, si = sampled.ref_indices, sampled.src_indices
        ref_knn, src_knn = ref_nodes.knn_indices[ri], src_nodes.knn_indices[si]  # (C, K)
        rm, sm = ref_nodes.knn_masks[ri], src_nodes.knn_masks[si]
        log_assign = network.match_patches(
            patch_points(ref.fine_feats, ref_knn), patch_points(src.fine_feats, src_knn), rm, sm
        )
        ref_pts = patch_points(ref.fine_points, ref_knn)  # (C, K, 3)
        src_pts = patch_points(src.fine_points, src_knn)
        gt = patch_point_matches(ref_pts, src_pts, rm, sm, transform, cfg.positive_radius)  # (C, K, K)
        fine = PointMatchingLoss()(log_assign, gt, rm, sm)
    else:
        fine = ref.fine_feats.sum() * 0.0
    return {
        "loss": coarse + cfg.fine_weight * fine,
        "coarse": coarse,
        "fine": fine,
        "num_node_pairs": len(targets.overlaps),
    }
