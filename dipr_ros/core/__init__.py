"""ROS-free DIPR core: `DiprPipeline(preset).register(source, target) -> Result`."""

from .config import PRESETS, DiprConfig, load_config
from .errors import ConfigError, DiprError, InputError
from .pipeline import DiprPipeline, Result, StageRecord, register

__all__ = ["PRESETS", "ConfigError", "DiprConfig", "DiprError", "DiprPipeline", "InputError", "Result",
           "StageRecord", "load_config", "register"]
