"""Typed errors raised by the ROS-free core."""


class DiprError(Exception):
    """Base class of every error the core raises on purpose."""


class ConfigError(DiprError, ValueError):
    """A configuration key is unknown, missing, of the wrong type or out of range."""


class InputError(DiprError, ValueError):
    """A point cloud given to the core is unusable (empty, non-finite, wrong shape, too small)."""


class Cancelled(DiprError):
    """`register` was asked to stop (its `cancel` event was set) and abandoned the job."""
