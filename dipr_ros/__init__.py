"""DIPR point cloud registration ("Efficient Point Cloud Registration via Dynamic Iteration",
AAAI 2025) as a ROS 2 Jazzy package with a ROS-free core (`dipr_ros.core`)."""

import os as _os

__version__ = "0.2.0"  # also in package.xml and setup.py (test_package_layout checks)

# Before anything imports torch: OpenMP threads that wait passively instead of spinning (see
# dipr_ros.core.threads). A value the user has set is kept.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
