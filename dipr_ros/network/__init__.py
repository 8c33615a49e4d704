"""The learned DIPR network (PyTorch): KPConv backbone with Deeper Sampling, Geometric Transformer
encoders, Sinkhorn point matching, losses, GT targets and checkpoints. No compiled extension."""

from .config import NetworkConfig, network_preset
from .model import DIPRNetwork, parameter_count

__all__ = ["DIPRNetwork", "NetworkConfig", "network_preset", "parameter_count"]
