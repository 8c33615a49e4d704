"""Rigid KPConv and the blocks of the KPConv backbone (pure PyTorch, CPU and CUDA).

Neighbour indices follow the padding convention of dipr_ros.core.pyramid: index == N (the
support size) marks a missing neighbour, the "shadow" point, whose features are zero.
"""

from __future__ import annotations

import hashlib

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

# The fixed kernel disposition: 15 points in the unit ball (scaled by the layer's radius). One
# centre point and 14 points at 0.66 of the radius along the 8 cube diagonals and the 6 axes (the
# vertices of a rhombic dodecahedron projected onto that sphere). Never generated at run time,
# never rotated: weights trained with this disposition stay valid.
KERNEL_SHELL = 0.66
_D = 0.38105117766515306  # 0.66 / sqrt(3)
KERNEL_POINTS = np.array(
    [
        [0.0, 0.0, 0.0],
        [+_D, +_D, +_D],
        [+_D, +_D, -_D],
        [+_D, -_D, +_D],
        [+_D, -_D, -_D],
        [-_D, +_D, +_D],
        [-_D, +_D, -_D],
        [-_D, -_D, +_D],
        [-_D, -_D, -_D],
        [+0.66, 0.0, 0.0],
        [-0.66, 0.0, 0.0],
        [0.0, +0.66, 0.0],
        [0.0, -0.66, 0.0],
        [0.0, 0.0, +0.66],
        [0.0, 0.0, -0.66],
    ],
    dtype=np.float64,
)
KERNEL_POINTS.setflags(write=False)
NUM_KERNEL_POINTS = len(KERNEL_POINTS)


def kernel_points_checksum() -> str:
    """SHA-256 of the float64 bytes of KERNEL_POINTS (identifies the disposition)."""
    return hashlib.sha256(np.ascontiguousarray(KERNEL_POINTS, dtype="<f8").tobytes()).hexdigest()


def pad_rows(x: torch.Tensor) -> torch.Tensor:
    """x with one zero row appended: (N, C) -> (N + 1, C) (the shadow point)."""
    return torch.cat([x, x.new_zeros(1, x.shape[1])], dim=0)


def gather_rows(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """Rows of x at index, index == N giving a zero row: (N, C), (...) -> (..., C)."""
    # index_select: its backward (index_add) is several times faster on CPU than advanced indexing's
    return pad_rows(x).index_select(0, index.reshape(-1)).view(*index.shape, x.shape[1])


class KPConv(nn.Module):
    """Rigid kernel point convolution with linear influence, averaged over valid neighbours."""

    def __init__(self, in_dim: int, out_dim: int, radius: float, sigma: float, bias: bool = False):
        super().__init__()
        self.in_dim, self.out_dim = in_dim, out_dim
        self.radius, self.sigma = float(radius), float(sigma)
        kp = torch.tensor(KERNEL_POINTS * self.radius, dtype=torch.float32)
        self.register_buffer("kernel_points", kp, persistent=False)  # (K, 3)
        self.weights = nn.Parameter(torch.empty(NUM_KERNEL_POINTS, in_dim, out_dim))  # (K, C_in, C_out)
        self.bias = nn.Parameter(torch.zeros(out_dim)) if bias else None
        nn.init.kaiming_uniform_(self.weights.view(NUM_KERNEL_POINTS * in_dim, out_dim).T, a=5**0.5)

    def forward(
        self, q_points: torch.Tensor, s_points: torch.Tensor, s_feats: torch.Tensor, neighbors: torch.Tensor
    ) -> torch.Tensor:
        """Features (M, C_out) at the M query points from N support points.

        q_points (M, 3), s_points (N, 3), s_feats (N, C_in), neighbors (M, H) padded with N.
        """
        n = s_points.shape[0]
        nb_points = gather_rows(s_points, neighbors) - q_points[:, None, :]  # (M, H, 3)
        kp = self.kernel_points.to(nb_points.dtype)  # (K, 3)
        sq = (
            (nb_points**2).sum(-1, keepdim=True) - 2.0 * nb_points @ kp.T + (kp**2).sum(-1)[None, None, :]
        )  # (M, H, K)
        influence = F.relu(1.0 - sq.clamp(min=0.0).sqrt() / self.sigma)  # (M, H, K)
        nb_feats = gather_rows(s_feats, neighbors)  # (M, H, C_in), shadow rows are zero
        weighted = influence.transpose(1, 2) @ nb_feats  # (M, K, C_in)
        out = weighted.reshape(len(q_points), -1) @ self.weights.reshape(-1, self.out_dim)  # (M, C_out)
        count = (neighbors < n).sum(dim=1, keepdim=True).clamp(min=1).to(out.dtype)  # (M, 1)
        out = out / count
        if self.bias is not None:
            out = out + self.bias
        return out

    def extra_repr(self) -> str:
        return f"{self.in_dim}, {self.out_dim}, radius={self.radius:.4g}, sigma={self.sigma:.4g}"


class GroupNorm(nn.Module):
    """GroupNorm over the points of one cloud: (N, C) -> (N, C)."""

    def __init__(self, num_groups: int, num_channels: int):
        super().__init__()
        if num_channels % num_groups:
            raise ValueError(f"GroupNorm: {num_groups} groups do not divide {num_channels} channels")
        self.norm = nn.GroupNorm(num_groups, num_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(x.T.unsqueeze(0)).squeeze(0).T  # (1, C, N) inside


def leaky_relu(x: torch.Tensor) -> torch.Tensor:
    return F.leaky_relu(x, negative_slope=0.1)


class UnaryBlock(nn.Module):
    """Linear + GroupNorm (+ LeakyReLU 0.1): (N, C_in) -> (N, C_out)."""

    def __init__(self, in_dim: int, out_dim: int, groups: int, relu: bool = True):
        super().__init__()
        self.linear = nn.Linear(in_dim, out_dim)
        self.norm = GroupNorm(groups, out_dim)
        self.relu = relu

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.norm(self.linear(x))
        return leaky_relu(x) if self.relu else x


class LastUnaryBlock(nn.Module):
    """Linear output layer without normalisation: (N, C_in) -> (N, C_out)."""

    def __init__(self, in_dim: int, out_dim: int):
        super().__init__()
        self.linear = nn.Linear(in_dim, out_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear(x)


class ConvBlock(nn.Module):
    """KPConv + GroupNorm + LeakyReLU 0.1 on one level."""

    def __init__(self, in_dim: int, out_dim: int, radius: float, sigma: float, groups: int):
        super().__init__()
        self.conv = KPConv(in_dim, out_dim, radius, sigma)
        self.norm = GroupNorm(groups, out_dim)

    def forward(self, q_points, s_points, s_feats, neighbors) -> torch.Tensor:
        return leaky_relu(self.norm(self.conv(q_points, s_points, s_feats, neighbors)))


def max_pool(feats: torch.Tensor, neighbors: torch.Tensor) -> torch.Tensor:
    """Max over each query's neighbours (shadow rows = 0): (N, C), (M, H) -> (M, C)."""
    return gather_rows(feats, neighbors).max(dim=1).values


def nearest_upsample(feats: torch.Tensor, upsampling: torch.Tensor) -> torch.Tensor:
    """Features of the nearest coarser point: (N_coarse, C), (N_fine, >=1) -> (N_fine, C)."""
    return gather_rows(feats, upsampling[:, 0])


class ResidualBlock(nn.Module):
    """Bottleneck: unary -> KPConv -> unary, plus shortcut, then LeakyReLU.

    Strided (first block of a stage): queries are the next level's points, neighbours are the
    subsampling indices, and the shortcut is a max-pool over them.
    """

    def __init__(
        self, in_dim: int, out_dim: int, radius: float, sigma: float, groups: int, strided: bool = False
    ):
        super().__init__()
        mid = out_dim // 4
        self.strided = strided
        self.unary1 = UnaryBlock(in_dim, mid, groups) if in_dim != mid else nn.Identity()
        self.conv = KPConv(mid, mid, radius, sigma)
        self.norm = GroupNorm(groups, mid)
        self.unary2 = UnaryBlock(mid, out_dim, groups, relu=False)
        self.shortcut = (
            UnaryBlock(in_dim, out_dim, groups, relu=False) if in_dim != out_dim else nn.Identity()
        )

    def forward(self, q_points, s_points, s_feats, neighbors) -> torch.Tensor:
        """(M, C_out) at q_points from (N, C_in) s_feats; neighbors (M, H) padded with N."""
        x = self.unary1(s_feats)  # (N, mid)
        x = leaky_relu(self.norm(self.conv(q_points, s_points, x, neighbors)))  # (M, mid)
        x = self.unary2(x)  # (M, C_out)
        short = max_pool(s_feats, neighbors) if self.strided else s_feats  # (M, C_in)
        return leaky_relu(x + self.shortcut(short))
