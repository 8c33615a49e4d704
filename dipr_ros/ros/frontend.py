"""Moved to dipr_ros.app.frontend (ROS-free); this name is kept for existing imports."""

import sys

from ..app import frontend as _moved

sys.modules[__name__] = _moved
