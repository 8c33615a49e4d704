"""Moved to dipr_ros.app.jobs (ROS-free); this name is kept for existing imports."""

import sys

from ..app import jobs as _moved

sys.modules[__name__] = _moved
