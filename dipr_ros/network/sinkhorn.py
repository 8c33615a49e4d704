"""Learnable log-domain Sinkhorn with a dustbin row and column (optimal transport point matching)."""

from __future__ import annotations

import torch
import torch.nn as nn

_BIG = 1e12  # finite stand-in for infinity inside the iterations (no NaN on empty rows)


class LearnableSinkhorn(nn.Module):
    """Log-assignment of C score matrices augmented with a dustbin of learnable score alpha.

    Marginals: every valid point of either patch has mass 1 (shared between real points and the
    dustbin); the dustbin row / column absorbs the other side's valid count. The result is
    normalised so that exp(log-assignment) rows / columns of valid points sum to 1.
    """

    def __init__(self, num_iterations: int = 100, alpha_init: float = 1.0):
        super().__init__()
        self.num_iterations = int(num_iterations)
        self.alpha = nn.Parameter(torch.tensor(float(alpha_init)))

    def forward(self, scores: torch.Tensor, row_masks: torch.Tensor | None = None,
                col_masks: torch.Tensor | None = None) -> torch.Tensor:
        """scores (C, K, L), row_masks (C, K), col_masks (C, L) bool -> log-assignment (C, K+1, L+1).

        Entries of masked rows / columns are -inf.
        """
        c, k, l = scores.shape
        dev = scores.device
        if row_masks is None:
            row_masks = torch.ones(c, k, dtype=torch.bool, device=dev)
        if col_masks is None:
            col_masks = torch.ones(c, l, dtype=torch.bool, device=dev)
        one = torch.ones(c, 1, dtype=torch.bool, device=dev)
        rows = torch.cat([row_masks, one], dim=1)  # (C, K+1) dustbin row always valid
        cols = torch.cat([col_masks, one], dim=1)  # (C, L+1)
        valid = rows[:, :, None] & cols[:, None, :]  # (C, K+1, L+1)

        z = torch.cat([scores, self.alpha.to(scores.dtype).expand(c, k, 1)], dim=2)
        z = torch.cat([z, self.alpha.to(scores.dtype).expand(c, 1, l + 1)], dim=1)  # (C, K+1, L+1)
        z = z.masked_fill(~valid, -_BIG)

        n_rows = row_masks.sum(1).to(scores.dtype)  # (C,)
        n_cols = col_masks.sum(1).to(scores.dtype)
        norm = -torch.log((n_rows + n_cols).clamp(min=1.0))  # (C,) log of 1 / (K' + L')
        bin_rows = torch.log(n_cols.clamp(min=1e-12)) + norm  # (C,) dustbin row mass L' / (K' + L')
        bin_cols = torch.log(n_rows.clamp(min=1e-12)) + norm  # (C,) dustbin column mass K' / (K' + L')
        log_mu = torch.cat([norm[:, None].expand(c, k), bin_rows[:, None]], 1)  # (C, K+1)
        log_nu = torch.cat([norm[:, None].expand(c, l), bin_cols[:, None]], 1)  # (C, L+1)
        log_mu = log_mu.masked_fill(~rows, -_BIG)  # (C, K+1)
        log_nu = log_nu.masked_fill(~cols, -_BIG)  # (C, L+1)

        u = torch.zeros_like(log_mu)
        v = torch.zeros_like(log_nu)
        for _ in range(self.num_iterations):
            u = log_mu - torch.logsumexp(z + v[:, None, :], dim=2)  # (C, K+1)
            v = log_nu - torch.logsumexp(z + u[:, :, None], dim=1)  # (C, L+1)
        out = z + u[:, :, None] + v[:, None, :] - norm[:, None, None]
        return out.masked_fill(~valid, float("-inf"))
