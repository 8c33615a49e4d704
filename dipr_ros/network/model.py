"""The learned DIPR network: KPConv backbone, global and local Geometric Transformer encoders, and
the Sinkhorn point matching head, with entry points shaped like the core Matcher interface."""

from __future__ import annotations

import math

import torch
import torch.nn as nn

from ..core.matchers.base import CloudFeatures, Nodes
from ..core.pyramid import Pyramid
from .backbone import KPConvBackbone, backbone_inputs
from .config import NetworkConfig
from .sinkhorn import LearnableSinkhorn
from .transformer import GeometricTransformerEncoder, unit


class DIPRNetwork(nn.Module):
    """Backbone + global encoder (coarse nodes) + local encoder (refined nodes) + matching head."""

    def __init__(self, cfg: NetworkConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        b, e = cfg.backbone, cfg.encoder
        self.backbone = KPConvBackbone(b)
        enc = lambda in_dim, sigma_d: GeometricTransformerEncoder(
            in_dim,
            e.hidden_dim,
            e.output_dim,
            e.num_heads,
            e.blocks,
            sigma_d,
            e.sigma_a,
            e.angle_k,
            e.dropout,
        )
        self.global_encoder = enc(b.coarse_dim, e.sigma_d)
        self.local_encoder = None
        self.local_in_proj = None
        if e.local_stages:
            if e.shared_encoder:  # ablation: own input projection (256 -> hidden), shared transformer
                self.local_in_proj = nn.Linear(b.output_dim, e.hidden_dim)
            else:
                self.local_encoder = enc(b.output_dim, e.local_sigma_d)
        self.sinkhorn = LearnableSinkhorn(cfg.head.sinkhorn_iterations)

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    # -- backbone --------------------------------------------------------------------------------
    def cloud_features(self, pyramid: Pyramid) -> CloudFeatures:
        """Backbone on one cloud's pyramid: fine points / features and coarse nodes with their
        features in extra["node_feats"]. Points are in the cloud's own frame."""
        inputs = backbone_inputs(pyramid, self.cfg.backbone, self.device)
        fine_feats, coarse_feats = self.backbone(inputs)  # (N_f, 256), (N_c, C_c)
        off = inputs.offset
        fine = torch.from_numpy(pyramid.points[self.cfg.backbone.fine_level]).float().to(self.device)
        nodes = torch.from_numpy(pyramid.points[-1]).float().to(self.device)
        return CloudFeatures(
            pyramid=pyramid,
            fine_points=fine,
            fine_feats=fine_feats,
            node_points=nodes,
            extra={"node_feats": coarse_feats, "offset": off},
        )

    # -- encoders --------------------------------------------------------------------------------
    def encode(
        self,
        stage: int,
        ref_points: torch.Tensor,
        src_points: torch.Tensor,
        ref_feats: torch.Tensor,
        src_feats: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Unit node descriptors (M, D), (N, D) from node points (M, 3), (N, 3) and input features:
        coarse backbone features at stage 0, fine (level-2) features at local stages."""
        rp, sp = ref_points[None], src_points[None]  # (1, M, 3), (1, N, 3)
        rf, sf = ref_feats[None], src_feats[None]  # (1, M, C), (1, N, C)
        if stage == 0:
            r, s = self.global_encoder(rp, sp, rf, sf)
        elif self.local_encoder is not None:
            r, s = self.local_encoder(rp, sp, rf, sf)
        elif self.local_in_proj is not None:
            r, s = self.global_encoder.encode_hidden(rp, sp, self.local_in_proj(rf), self.local_in_proj(sf))
        else:
            raise RuntimeError(
                f"stage {stage}: this network (preset '{self.cfg.name}') has no local encoder "
                f"(encoder.local_stages = false); run the pipeline with "
                f"pipeline.max_local_iterations = 0"
            )
        return unit(r[0]), unit(s[0])

    def encode_nodes(
        self, stage: int, ref: CloudFeatures, src: CloudFeatures, ref_nodes: Nodes, src_nodes: Nodes
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Matcher.encode_nodes: global encoder on the coarse nodes (stage 0), local encoder on the
        refined nodes' fine features (stages >= 1, nodes carry fine_index)."""
        if stage == 0:
            return self.encode(
                0, ref_nodes.points, src_nodes.points, ref.extra["node_feats"], src.extra["node_feats"]
            )
        if ref_nodes.fine_index is None or src_nodes.fine_index is None:
            raise ValueError(
                f"stage {stage}: local-stage nodes need fine_index (indices into the fine level)"
            )
        return self.encode(
            stage,
            ref_nodes.points,
            src_nodes.points,
            ref.fine_feats[ref_nodes.fine_index],
            src.fine_feats[src_nodes.fine_index],
        )

    # -- matching head ---------------------------------------------------------------------------
    def match_patches(
        self,
        ref_patch_feats: torch.Tensor,
        src_patch_feats: torch.Tensor,
        ref_masks: torch.Tensor,
        src_masks: torch.Tensor,
    ) -> torch.Tensor:
        """Sinkhorn log-assignment (C, K+1, L+1) of patch pairs (C, K, D), (C, L, D) with masks."""
        scores = ref_patch_feats @ src_patch_feats.transpose(1, 2) / math.sqrt(ref_patch_feats.shape[-1])
        return self.sinkhorn(scores, ref_masks, src_masks)  # (C, K+1, L+1)


def parameter_count(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
