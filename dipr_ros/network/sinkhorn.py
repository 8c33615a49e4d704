"""Learnable Sinkhorn with a dustbin row and column (optimal transport point matching).

Training runs the iterations in the log domain (stable gradients). Inference runs them in the exp
domain (two batched matrix-vector products per iteration instead of two log-sum-exps over every
entry) and falls back to the log domain when the scores span more than float32's exp can hold or
the result is not finite.
"""

from __future__ import annotations

import torch
import torch.nn as nn

_BIG = 1e12  # finite stand-in for infinity inside the iterations (no NaN on empty rows)
_EXP_RANGE = 60.0  # largest score spread per matrix the exp domain runs with (exp(-60) ~ 1e-26)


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

    def forward(
        self,
        scores: torch.Tensor,
        row_masks: torch.Tensor | None = None,
        col_masks: torch.Tensor | None = None,
    ) -> torch.Tensor:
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

        if not torch.is_grad_enabled():
            out = self._exp_domain(z, valid, log_mu, log_nu)
            if out is not None:
                return (out - norm[:, None, None]).masked_fill(~valid, float("-inf"))
        u, v = self._log_domain(z, log_mu, log_nu)
        out = z + u[:, :, None] + v[:, None, :] - norm[:, None, None]
        return out.masked_fill(~valid, float("-inf"))

    def _log_domain(self, z, log_mu, log_nu):
        """Scaling vectors (C, K+1), (C, L+1) in the log domain."""
        u = torch.zeros_like(log_mu)
        v = torch.zeros_like(log_nu)
        for _ in range(self.num_iterations):
            u = log_mu - torch.logsumexp(z + v[:, None, :], dim=2)  # (C, K+1)
            v = log_nu - torch.logsumexp(z + u[:, :, None], dim=1)  # (C, L+1)
        return u, v

    def _exp_domain(self, z, valid, log_mu, log_nu):
        """z + log u + log v (C, K+1, L+1) from exp-domain iterations, or None when unsafe."""
        zv = z.masked_fill(~valid, float("-inf"))
        top = zv.amax(dim=(1, 2), keepdim=True)  # (C, 1, 1)
        low = z.masked_fill(~valid, float("inf")).amin(dim=(1, 2), keepdim=True)
        if bool(((top - low) > _EXP_RANGE).any()):
            return None
        K = torch.exp(zv - top)  # (C, K+1, L+1), 0 where invalid
        mu, nu = log_mu.exp(), log_nu.exp()  # 0 where invalid
        v = torch.ones_like(nu)
        for _ in range(self.num_iterations):
            u = mu / (K @ v[:, :, None])[:, :, 0].clamp(min=1e-30)  # (C, K+1)
            v = nu / (K.transpose(1, 2) @ u[:, :, None])[:, :, 0].clamp(min=1e-30)  # (C, L+1)
        out = (zv - top) + torch.log(u)[:, :, None] + torch.log(v)[:, None, :]  # u carries exp(top)
        if not bool(torch.isfinite(out[valid]).all()):
            return None
        return out
