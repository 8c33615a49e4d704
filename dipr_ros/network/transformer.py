"""Geometric Transformer: geometric structure embedding, RPE self-attention, sequential
cross-attention, post-LayerNorm FFN blocks, and the node encoder built from them."""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F


def sinusoidal_embedding(x: torch.Tensor, dim: int) -> torch.Tensor:
    """Interleaved sin / cos of x at `dim` / 2 geometric frequencies: (...) -> (..., dim)."""
    freqs = torch.exp(torch.arange(0, dim, 2, device=x.device, dtype=x.dtype) * (-math.log(10000.0) / dim))
    angles = x[..., None] * freqs  # (..., dim / 2)
    return torch.stack([angles.sin(), angles.cos()], dim=-1).flatten(-2)


class GeometricStructureEmbedding(nn.Module):
    """r_ij = W_d sin(rho_ij / sigma_d) + max_k W_a sin(angle_ijk / sigma_a).

    rho_ij = ||p_i - p_j||; angle_ijk = angle at p_i between p_j - p_i and p_k - p_i for the
    k nearest other nodes p_k of p_i.
    """

    def __init__(self, hidden_dim: int, sigma_d: float, sigma_a_deg: float, angle_k: int):
        super().__init__()
        self.hidden_dim = hidden_dim
        self.sigma_d = float(sigma_d)
        self.sigma_a = math.radians(sigma_a_deg)
        self.angle_k = angle_k
        self.proj_d = nn.Linear(hidden_dim, hidden_dim)
        self.proj_a = nn.Linear(hidden_dim, hidden_dim)

    @torch.no_grad()
    def _geometry(self, points: torch.Tensor):
        """Pair distances (B, N, N), vectors p_j - p_i (B, N, N, 3), kNN vectors (B, N, k, 3)."""
        b, n, _ = points.shape
        diff = points[:, None, :, :] - points[:, :, None, :]  # (B, N, N, 3): [i, j] = p_j - p_i
        dist = diff.norm(dim=-1)  # (B, N, N)
        k = min(self.angle_k, n - 1)
        if k <= 0:
            return dist, diff, None
        knn = dist.topk(k + 1, dim=-1, largest=False).indices[..., 1:]  # (B, N, k), self dropped
        knn_vec = torch.gather(diff, 2, knn[..., None].expand(-1, -1, -1, 3))  # (B, N, k, 3)
        return dist, diff, knn_vec

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """points (B, N, 3) -> embedding (B, N, N, hidden)."""
        dist, diff, knn_vec = self._geometry(points)
        emb = self.proj_d(sinusoidal_embedding(dist / self.sigma_d, self.hidden_dim))  # (B, N, N, C)
        if knn_vec is None:
            return emb
        best = None
        for k in range(knn_vec.shape[2]):  # max-pool over k without a (B, N, N, k, C) tensor
            with torch.no_grad():
                ref = knn_vec[:, :, k, None, :].expand_as(diff)  # (B, N, N, 3)
                sin = torch.linalg.cross(ref, diff, dim=-1).norm(dim=-1)
                cos = (ref * diff).sum(-1)
                angle = torch.atan2(sin, cos)  # (B, N, N) in [0, pi]
            a = self.proj_a(sinusoidal_embedding(angle / self.sigma_a, self.hidden_dim))
            best = a if best is None else torch.maximum(best, a)
        return emb + best


class RPEMultiHeadAttention(nn.Module):
    """Multi-head attention with logits (q.k + q.r_ij) / sqrt(d_head); r = W_p emb."""

    def __init__(self, d_model: int, num_heads: int, dropout: float = 0.0, rpe: bool = True):
        super().__init__()
        self.h, self.dh = num_heads, d_model // num_heads
        self.proj_q = nn.Linear(d_model, d_model)
        self.proj_k = nn.Linear(d_model, d_model)
        self.proj_v = nn.Linear(d_model, d_model)
        self.proj_p = nn.Linear(d_model, d_model) if rpe else None
        self.dropout = nn.Dropout(dropout) if dropout > 0 else nn.Identity()

    def _heads(self, x: torch.Tensor) -> torch.Tensor:
        b, n, _ = x.shape
        return x.view(b, n, self.h, self.dh).transpose(1, 2)  # (B, H, N, dh)

    def forward(
        self,
        x_q: torch.Tensor,
        x_kv: torch.Tensor,
        emb: torch.Tensor | None = None,
        key_masks: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """x_q (B, N, C), x_kv (B, M, C), emb (B, N, M, C) or None, key_masks (B, M) -> (B, N, C)."""
        b, n, c = x_q.shape
        q = self._heads(self.proj_q(x_q))  # (B, H, N, dh)
        k, v = self._heads(self.proj_k(x_kv)), self._heads(self.proj_v(x_kv))  # (B, H, M, dh)
        logits = q @ k.transpose(-1, -2)  # (B, H, N, M)
        if emb is not None and self.proj_p is not None:
            p = self.proj_p(emb).view(b, n, emb.shape[2], self.h, self.dh)  # (B, N, M, H, dh)
            logits = logits + torch.einsum("bhnc,bnmhc->bhnm", q, p)
        logits = logits / math.sqrt(self.dh)
        if key_masks is not None:
            logits = logits.masked_fill(~key_masks[:, None, None, :], float("-inf"))
        attn = self.dropout(torch.softmax(logits, dim=-1))  # (B, H, N, M)
        return (attn @ v).transpose(1, 2).reshape(b, n, c)  # (B, N, C)


class TransformerLayer(nn.Module):
    """Attention + linear + residual + LayerNorm, then FFN (x2) + residual + LayerNorm."""

    def __init__(self, d_model: int, num_heads: int, dropout: float = 0.0, rpe: bool = True):
        super().__init__()
        self.attention = RPEMultiHeadAttention(d_model, num_heads, dropout, rpe)
        self.linear = nn.Linear(d_model, d_model)
        self.norm1 = nn.LayerNorm(d_model)
        self.ffn = nn.Sequential(nn.Linear(d_model, 2 * d_model), nn.ReLU(), nn.Linear(2 * d_model, d_model))
        self.norm2 = nn.LayerNorm(d_model)
        self.dropout = nn.Dropout(dropout) if dropout > 0 else nn.Identity()

    def forward(
        self,
        x: torch.Tensor,
        memory: torch.Tensor,
        emb: torch.Tensor | None = None,
        memory_masks: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """x (B, N, C) attends to memory (B, M, C) -> (B, N, C)."""
        h = self.dropout(self.linear(self.attention(x, memory, emb, memory_masks)))
        x = self.norm1(x + h)
        return self.norm2(x + self.dropout(self.ffn(x)))


class GeometricTransformer(nn.Module):
    """Blocks of RPE self-attention (each cloud) and sequential cross-attention (ref attends to
    src, then src attends to the updated ref); one set of weights per block for both clouds."""

    def __init__(self, d_model: int, num_heads: int, blocks: list, dropout: float = 0.0):
        super().__init__()
        self.blocks = list(blocks)
        self.layers = nn.ModuleList(
            [TransformerLayer(d_model, num_heads, dropout, rpe=(b == "self")) for b in self.blocks]
        )

    def forward(
        self,
        ref: torch.Tensor,
        src: torch.Tensor,
        ref_emb: torch.Tensor,
        src_emb: torch.Tensor,
        ref_masks: torch.Tensor | None = None,
        src_masks: torch.Tensor | None = None,
    ):
        """ref (B, N, C), src (B, M, C), embeddings (B, N, N, C), (B, M, M, C) -> updated ref, src."""
        for block, layer in zip(self.blocks, self.layers):
            if block == "self":
                ref = layer(ref, ref, ref_emb, ref_masks)
                src = layer(src, src, src_emb, src_masks)
            else:
                ref = layer(ref, src, None, src_masks)
                src = layer(src, ref, None, ref_masks)
        return ref, src


class GeometricTransformerEncoder(nn.Module):
    """Node encoder: in-projection to hidden, geometric transformer, out-projection."""

    def __init__(
        self,
        input_dim: int,
        hidden_dim: int,
        output_dim: int,
        num_heads: int,
        blocks: list,
        sigma_d: float,
        sigma_a_deg: float,
        angle_k: int,
        dropout: float = 0.0,
    ):
        super().__init__()
        self.in_proj = nn.Linear(input_dim, hidden_dim)
        self.embedding = GeometricStructureEmbedding(hidden_dim, sigma_d, sigma_a_deg, angle_k)
        self.transformer = GeometricTransformer(hidden_dim, num_heads, blocks, dropout)
        self.out_proj = nn.Linear(hidden_dim, output_dim)

    def encode_hidden(
        self,
        ref_points: torch.Tensor,
        src_points: torch.Tensor,
        ref_hidden: torch.Tensor,
        src_hidden: torch.Tensor,
        ref_masks=None,
        src_masks=None,
    ):
        """Transformer and out-projection on already projected features (B, N, hidden)."""
        ref_emb = self.embedding(ref_points - ref_points.mean(dim=1, keepdim=True))  # (B, N, N, hidden)
        src_emb = self.embedding(src_points - src_points.mean(dim=1, keepdim=True))  # (B, M, M, hidden)
        ref, src = self.transformer(ref_hidden, src_hidden, ref_emb, src_emb, ref_masks, src_masks)
        return self.out_proj(ref), self.out_proj(src)

    def forward(
        self,
        ref_points: torch.Tensor,
        src_points: torch.Tensor,
        ref_feats: torch.Tensor,
        src_feats: torch.Tensor,
        ref_masks=None,
        src_masks=None,
    ):
        """ref_points (B, N, 3), src_points (B, M, 3), feats (B, N, C_in), (B, M, C_in)
        -> node features (B, N, C_out), (B, M, C_out) (not normalised)."""
        return self.encode_hidden(
            ref_points, src_points, self.in_proj(ref_feats), self.in_proj(src_feats), ref_masks, src_masks
        )


def unit(x: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """L2-normalised along `dim`."""
    return F.normalize(x, p=2, dim=dim)
