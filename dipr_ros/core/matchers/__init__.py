"""Matchers behind one interface; `make_matcher` picks one from the config."""

from __future__ import annotations

import torch

from ..config import DiprConfig
from .base import CloudFeatures, Matcher, Nodes


def make_matcher(cfg: DiprConfig, device: torch.device) -> Matcher:
    """The matcher named by cfg.matcher.name."""
    if cfg.matcher.name == "fpfh":
        from .fpfh_matcher import FPFHMatcher
        return FPFHMatcher(cfg, device)
    if cfg.matcher.name == "learned":
        from .learned import LearnedMatcher
        return LearnedMatcher(cfg, device, cfg.matcher.weights)
    raise ValueError(f"unknown matcher '{cfg.matcher.name}'")


__all__ = ["CloudFeatures", "Matcher", "Nodes", "make_matcher"]
