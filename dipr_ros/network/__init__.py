"""The learned DIPR network (PyTorch): KPConv backbone with Deeper Sampling, Geometric Transformer
encoders, Sinkhorn point matching, losses, GT targets and checkpoints. No compiled extension.

Importing it registers the learned matcher with the core (matcher name 'learned', .matcher)."""

from .config import NetworkConfig, network_preset
from .matcher import LearnedMatcher
from .model import DIPRNetwork, parameter_count

__all__ = ["DIPRNetwork", "LearnedMatcher", "NetworkConfig", "network_preset", "parameter_count"]
