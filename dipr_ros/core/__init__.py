"""ROS-free DIPR core: `DiprPipeline(preset).register(source, target) -> Result`.

The pipeline names load on first use (PEP 562), so that importing a torch-free submodule such as
`dipr_ros.core.config` does not import torch.
"""

from .config import PRESETS, DiprConfig, load_config
from .errors import ConfigError, DiprError, InputError

_FROM_PIPELINE = ("DiprPipeline", "Result", "StageRecord", "register")


def __getattr__(name: str):
    if name in _FROM_PIPELINE:
        from . import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "PRESETS",
    "ConfigError",
    "DiprConfig",
    "DiprError",
    "DiprPipeline",
    "InputError",
    "Result",
    "StageRecord",
    "load_config",
    "register",
]
