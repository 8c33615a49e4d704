"""Matchers behind one interface, found by name in a registry.

The core's own matcher is `fpfh` (training-free). Packages above the core add theirs with
`register_matcher`: the learned matcher registers itself when `dipr_ros.network` is imported, which
`make_matcher` / `adapt_config` do on the first request for 'learned' (PLUGINS), so that the core
never imports the network unless it is asked for.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable

import torch

from ..config import DiprConfig
from .base import CloudFeatures, Matcher, Nodes

# matcher name -> the module that registers it when imported
PLUGINS = {"learned": "dipr_ros.network"}


@dataclass(frozen=True)
class MatcherEntry:
    """How to build a matcher, and how a config must change for it (None: it need not)."""

    factory: Callable[[DiprConfig, torch.device], Matcher]
    adapt_config: Callable[[DiprConfig, dict | None], DiprConfig] | None = None


_REGISTRY: dict[str, MatcherEntry] = {}


def register_matcher(
    name: str,
    factory: Callable[[DiprConfig, torch.device], Matcher],
    adapt_config: Callable[[DiprConfig, dict | None], DiprConfig] | None = None,
) -> None:
    """Make matcher `name` available: `factory(cfg, device)` builds it; `adapt_config(cfg,
    overrides)`, when given, returns the config the matcher needs (e.g. a checkpoint's pyramid)."""
    _REGISTRY[name] = MatcherEntry(factory, adapt_config)


def matcher_entry(name: str) -> MatcherEntry:
    """The registered entry of matcher `name` (its plug-in imported first when needed)."""
    if name not in _REGISTRY and name in PLUGINS:
        importlib.import_module(PLUGINS[name])
    if name not in _REGISTRY:
        raise ValueError(f"unknown matcher '{name}'")
    return _REGISTRY[name]


def adapt_config(cfg: DiprConfig, overrides: dict | None = None) -> DiprConfig:
    """The config as the matcher it names needs it (`overrides` keep the caller's settings)."""
    adapt = matcher_entry(cfg.matcher.name).adapt_config
    return cfg if adapt is None else adapt(cfg, overrides)


def make_matcher(cfg: DiprConfig, device: torch.device) -> Matcher:
    """The matcher named by cfg.matcher.name."""
    return matcher_entry(cfg.matcher.name).factory(cfg, device)


def _fpfh(cfg: DiprConfig, device: torch.device) -> Matcher:
    from .fpfh_matcher import FPFHMatcher

    return FPFHMatcher(cfg, device)


register_matcher("fpfh", _fpfh)

__all__ = [
    "PLUGINS",
    "CloudFeatures",
    "Matcher",
    "MatcherEntry",
    "Nodes",
    "adapt_config",
    "make_matcher",
    "matcher_entry",
    "register_matcher",
]
