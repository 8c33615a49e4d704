"""Moved to dipr_ros.app.settings (ROS-free); this name is kept for existing imports."""

import sys

from ..app import settings as _moved

sys.modules[__name__] = _moved
