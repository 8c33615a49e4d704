"""Moved to dipr_ros.app.worker (ROS-free); this name is kept for existing imports."""

import sys

from ..app import worker as _moved

sys.modules[__name__] = _moved
