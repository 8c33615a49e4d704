"""Deeper Sampling KPConv backbone: encoder over the pyramid levels, decoder back to the fine level."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn

from ..core.pyramid import Pyramid
from .config import BackboneConfig
from .kpconv import ConvBlock, LastUnaryBlock, ResidualBlock, UnaryBlock, nearest_upsample


@dataclass
class BackboneInputs:
    """Tensors of one cloud's pyramid for the backbone; lists are indexed by absolute level.

    Levels below the encoder's first level, and index arrays the network never reads, are None.
    """

    points: list  # [(N_l, 3) float32], centred on the cloud's mean (translation does not matter)
    neighbors: list  # [(N_l, H_l) long] padded with N_l
    subsampling: list  # [(N_{l+1}, H_l) long] padded with N_l
    upsampling: list  # [(N_l, 1) long] into level l + 1
    offset: torch.Tensor  # (3,) float64 mean removed from the points

    def to(self, device) -> "BackboneInputs":
        mv = lambda xs: [None if x is None else x.to(device) for x in xs]
        return BackboneInputs(
            mv(self.points), mv(self.neighbors), mv(self.subsampling), mv(self.upsampling), self.offset
        )


def backbone_inputs(pyramid: Pyramid, cfg: BackboneConfig, device=None) -> BackboneInputs:
    """BackboneInputs of a core Pyramid (the pyramid's depth must be cfg.num_levels)."""
    if pyramid.num_levels != cfg.num_levels:
        raise ValueError(f"pyramid has {pyramid.num_levels} levels, the backbone expects {cfg.num_levels}")
    start, last, fine = cfg.start_level, cfg.num_levels - 1, cfg.fine_level
    offset = pyramid.points[start].mean(axis=0) if len(pyramid.points[start]) else np.zeros(3)
    as_t = lambda a, dt: torch.from_numpy(np.ascontiguousarray(a)).to(dt)
    pts, nbr, sub, up = [], [], [], []
    for lv in range(cfg.num_levels):
        used = lv >= start
        pts.append(as_t(pyramid.points[lv] - offset, torch.float32) if used else None)
        nbr.append(as_t(pyramid.neighbors(lv), torch.long) if used else None)
        sub.append(as_t(pyramid.subsampling(lv), torch.long) if start <= lv < last else None)
        up.append(as_t(pyramid.upsampling(lv), torch.long) if fine <= lv < last else None)
    out = BackboneInputs(pts, nbr, sub, up, torch.from_numpy(np.asarray(offset, dtype=np.float64)))
    return out.to(device) if device is not None else out


class KPConvBackbone(nn.Module):
    """Encoder stages on levels start..last (stage 0: KPConv + bottleneck; later stages: strided
    block + two bottlenecks, width x 2), decoder of nearest upsampling + unary blocks down to the
    fine level. Input features are ones."""

    def __init__(self, cfg: BackboneConfig):
        super().__init__()
        self.cfg = cfg
        g, dims, start = cfg.group_norm, cfg.stage_dims, cfg.start_level
        radius = lambda lv: cfg.base_radius * cfg.voxel_size * 2.0**lv
        sigma = lambda lv: cfg.base_sigma * cfg.voxel_size * 2.0**lv
        self.encoder = nn.ModuleList()
        for s in range(cfg.num_stages):
            lv = start + s
            if s == 0:
                blocks = [
                    ConvBlock(cfg.input_dim, cfg.init_dim, radius(lv), sigma(lv), g),
                    ResidualBlock(cfg.init_dim, dims[0], radius(lv), sigma(lv), g),
                ]
            else:
                blocks = [
                    ResidualBlock(dims[s - 1], dims[s - 1], radius(lv - 1), sigma(lv - 1), g, strided=True),
                    ResidualBlock(dims[s - 1], dims[s], radius(lv), sigma(lv), g),
                    ResidualBlock(dims[s], dims[s], radius(lv), sigma(lv), g),
                ]
            self.encoder.append(nn.ModuleList(blocks))
        self.decoder = nn.ModuleList()  # decoder[i] outputs stage num_stages - 2 - i
        prev = dims[-1]
        for s in range(cfg.num_stages - 2, cfg.fine_stage - 1, -1):
            if s == cfg.fine_stage:
                self.decoder.append(LastUnaryBlock(prev + dims[s], cfg.output_dim))
            else:
                self.decoder.append(UnaryBlock(prev + dims[s], dims[s], g))
            prev = dims[s]

    def forward(self, inputs: BackboneInputs) -> tuple[torch.Tensor, torch.Tensor]:
        """Fine features (N_fine, output_dim) and coarse node features (N_last, coarse_dim)."""
        cfg = self.cfg
        start = cfg.start_level
        pts = inputs.points
        feats = pts[start].new_ones(len(pts[start]), cfg.input_dim)  # (N_start, 1)
        skips = []
        for s, blocks in enumerate(self.encoder):
            lv = start + s
            for i, block in enumerate(blocks):
                if s > 0 and i == 0:  # strided: level lv - 1 -> lv
                    feats = block(pts[lv], pts[lv - 1], feats, inputs.subsampling[lv - 1])
                else:
                    feats = block(pts[lv], pts[lv], feats, inputs.neighbors[lv])
            skips.append(feats)  # (N_lv, dims[s])
        coarse = feats
        for i, block in enumerate(self.decoder):
            s = cfg.num_stages - 2 - i
            lv = start + s
            feats = torch.cat([nearest_upsample(feats, inputs.upsampling[lv]), skips[s]], dim=1)
            feats = block(feats)  # (N_lv, C)
        return feats, coarse
