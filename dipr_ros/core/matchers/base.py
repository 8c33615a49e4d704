"""The matcher interface: descriptors for fine points, node encoding, and patch point scores."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from ..pyramid import Pyramid


@dataclass
class CloudFeatures:
    """One cloud after Deeper Sampling and description (tensors on the pipeline device)."""

    pyramid: Pyramid
    fine_points: torch.Tensor  # (N_f, 3) points of the fine level
    fine_feats: torch.Tensor  # (N_f, D) descriptors of the fine points (unit-length for fpfh)
    node_points: torch.Tensor  # (M, 3) global coarse nodes (last pyramid level)
    extra: dict = field(default_factory=dict)  # matcher-specific tensors


@dataclass
class Nodes:
    """Coarse nodes of one stage with their patches of fine points."""

    points: torch.Tensor  # (M, 3)
    fine_index: torch.Tensor | None  # (M,) index into the fine level (local stages), else None
    node_masks: torch.Tensor  # (M,) bool, patch not empty
    knn_indices: torch.Tensor  # (M, K) into the fine level, padded with N_f
    knn_masks: torch.Tensor  # (M, K) bool


class Matcher:
    """Base class: subclasses describe clouds, encode nodes and score patch pairs."""

    name = "base"

    def describe(self, pyramid: Pyramid) -> CloudFeatures:
        """Features of one cloud's pyramid."""
        raise NotImplementedError

    def encode_nodes(
        self, stage: int, ref: CloudFeatures, src: CloudFeatures, ref_nodes: Nodes, src_nodes: Nodes
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Unit node descriptors (M, D), (N, D) for coarse matching at `stage` (0 = global)."""
        raise NotImplementedError

    def coarse_temperature(self, stage: int) -> float:
        """Temperature T of the node similarity exp(-||f_i - f_j||^2 / T)."""
        return 1.0

    def patch_scores(
        self,
        stage: int,
        ref_patch_feats: torch.Tensor,
        src_patch_feats: torch.Tensor,
        ref_masks: torch.Tensor,
        src_masks: torch.Tensor,
    ) -> torch.Tensor:
        """(C, K, K) point-match scores in [0, 1] of C patch pairs (features (C, K, D))."""
        raise NotImplementedError
