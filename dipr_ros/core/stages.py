"""The Basic Matching Module (one stage: node encoding, coarse matching, point matching inside patch
pairs, LGR), the record of what a stage did, and why the dynamic iteration stopped."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import Enum

import torch

from .config import DiprConfig, LGRConfig
from .lgr import Correspondences, LGRResult, patch_correspondences, register_correspondences
from .matchers import CloudFeatures, Matcher, Nodes
from .matching import coarse_matching, group_patch_pairs


class StopReason(str, Enum):
    """Why `register` returned the stage it returned."""

    GLOBAL_THRESHOLD = "global_threshold"  # the global stage scored >= N_g
    LOCAL_THRESHOLD = "local_threshold"  # a local stage dropped by more than N_l^i: previous kept
    MAX_ITERATIONS = "max_iterations"  # every local stage ran
    NO_HYPOTHESIS = "no_hypothesis"  # a stage found no patch pair with enough matches
    TOO_FEW_CORRESPONDENCES = "too_few_correspondences"  # too few inliers to refine nodes from
    TOO_FEW_REFINED_NODES = "too_few_refined_nodes"
    PRIOR_ACCEPTED = "prior_accepted"  # the stage restricted by the motion prior passed its check
    DEGENERATE_INPUT = "degenerate_input"


@dataclass
class StageRecord:
    """What one stage did."""

    name: str  # "prior", "global", "local_1", ...
    score: float  # exit metric (SC by default)
    num_nodes: tuple  # (target, source) coarse nodes
    num_node_correspondences: int
    num_correspondences: int
    num_inliers: int
    num_hypotheses: int
    time_s: float
    valid: bool
    accepted: bool = False  # its transform is the one returned
    info: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


@dataclass
class Stage:
    """One stage's nodes, LGR result and record."""

    ref_nodes: Nodes
    src_nodes: Nodes
    lgr: LGRResult
    record: StageRecord
    verdict: tuple | None = None  # (success, failure reason, Acceptance) of its transform, once judged

    @property
    def score(self) -> float:
        return self.record.score


def stage_record(
    name: str,
    lgr: LGRResult,
    score: float,
    ref_nodes: Nodes,
    src_nodes: Nodes,
    t0: float,
    info: dict | None = None,
) -> StageRecord:
    """The record of a stage that started at perf_counter() `t0`."""
    return StageRecord(
        name=name,
        score=float(score),
        num_nodes=(int(ref_nodes.points.shape[0]), int(src_nodes.points.shape[0])),
        num_node_correspondences=lgr.num_node_correspondences,
        num_correspondences=int(len(lgr.corr_scores)),
        num_inliers=lgr.num_inliers,
        num_hypotheses=lgr.num_hypotheses,
        time_s=time.perf_counter() - t0,
        valid=lgr.valid,
        info=info or {},
    )


def _padded(x: torch.Tensor) -> torch.Tensor:
    """x (N, D) with a zero row N appended (the target of padded patch indices)."""
    return torch.cat([x, x.new_zeros(1, x.shape[1])])


class BasicMatchingModule:
    """One pass of the paper's Basic Matching Module with a given matcher."""

    def __init__(self, cfg: DiprConfig, matcher: Matcher):
        self.cfg, self.matcher = cfg, matcher

    def __call__(
        self,
        stage: int,
        ref: CloudFeatures,
        src: CloudFeatures,
        ref_nodes: Nodes,
        src_nodes: Nodes,
        num_correspondences: int | None = None,
        allowed: torch.Tensor | None = None,
        lgr: LGRConfig | None = None,
    ) -> LGRResult:
        """LGR result of stage `stage` (0 = global) on these nodes; `allowed` (M, N) restricts
        the node pairs (a motion prior), `lgr` replaces the config's LGR settings."""
        m = self.cfg.matching
        # 1. node descriptors
        ref_f, src_f = self.matcher.encode_nodes(stage, ref, src, ref_nodes, src_nodes)
        # 2. top-k node correspondences
        ref_idx, src_idx, _ = coarse_matching(
            ref_f,
            src_f,
            ref_nodes.node_masks,
            src_nodes.node_masks,
            num_correspondences or m.num_correspondences,
            self.matcher.coarse_temperature(stage),
            m.dual_normalization,
            allowed,
        )  # (C,), (C,)
        # 3. point correspondences inside the C patch pairs
        corr = self.patch_correspondences(stage, ref, src, ref_nodes, src_nodes, ref_idx, src_idx)
        # 4. local-to-global registration
        result = register_correspondences(corr, lgr or self.cfg.lgr)
        result.num_node_correspondences = len(ref_idx)
        return result

    def patch_correspondences(
        self,
        stage: int,
        ref: CloudFeatures,
        src: CloudFeatures,
        ref_nodes: Nodes,
        src_nodes: Nodes,
        ref_idx: torch.Tensor,
        src_idx: torch.Tensor,
    ) -> Correspondences:
        """Mutual top-k point matches of the patch pairs (ref_idx[c], src_idx[c]), computed per group
        of similar patch sizes, returned in (patch pair, target point, source point) order."""
        ref_pts, src_pts = _padded(ref.fine_points), _padded(src.fine_points)  # (N_f + 1, 3)
        ref_feats, src_feats = _padded(ref.fine_feats), _padded(src.fine_feats)  # (N_f + 1, D)
        ref_sizes = ref_nodes.knn_masks.sum(1)[ref_idx]  # (C,)
        src_sizes = src_nodes.knn_masks.sum(1)[src_idx]
        parts = []
        for group in group_patch_pairs(ref_sizes, src_sizes, ref_nodes.knn_indices.shape[1]):
            ri, si = ref_idx[group.pairs], src_idx[group.pairs]  # (G,)
            ref_knn = ref_nodes.knn_indices[ri, : group.ref_size]  # (G, K)
            src_knn = src_nodes.knn_indices[si, : group.src_size]  # (G, L)
            ref_masks = ref_nodes.knn_masks[ri, : group.ref_size]
            src_masks = src_nodes.knn_masks[si, : group.src_size]
            scores = self.matcher.patch_scores(
                stage, ref_feats[ref_knn], src_feats[src_knn], ref_masks, src_masks
            )  # (G, K, L)
            parts.append(
                patch_correspondences(
                    ref_pts[ref_knn],
                    src_pts[src_knn],
                    ref_masks,
                    src_masks,
                    scores,
                    self.cfg.lgr,
                    group.pairs,
                )
            )
        corr = Correspondences.cat(parts, ref.fine_points, len(ref_idx))
        return corr.take(torch.argsort(corr.patch, stable=True))
