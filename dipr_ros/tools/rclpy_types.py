"""The rclpy message classes dipr_play may publish: a recorded type name is mapped to a class only
for the ROS 2 Jazzy message packages listed here, imported by their known names, never by a
module name that a bag spells."""

from __future__ import annotations

import importlib

from ..core.errors import DiprError
from ..io.ros_types import BagError, split_type_name

# ROS 2 Jazzy's message packages: common_interfaces, rcl_interfaces, unique_identifier_msgs and
# geometry2's tf2_msgs (those not installed are reported as such)
PUBLISHABLE_PACKAGES = (
    "action_msgs",
    "actionlib_msgs",
    "builtin_interfaces",
    "diagnostic_msgs",
    "geometry_msgs",
    "lifecycle_msgs",
    "nav_msgs",
    "rcl_interfaces",
    "rosgraph_msgs",
    "sensor_msgs",
    "service_msgs",
    "shape_msgs",
    "statistics_msgs",
    "std_msgs",
    "stereo_msgs",
    "tf2_msgs",
    "trajectory_msgs",
    "type_description_interfaces",
    "unique_identifier_msgs",
    "visualization_msgs",
)


def message_class(msgtype: str):
    """The rclpy message class of 'pkg/msg/Name' for a package of PUBLISHABLE_PACKAGES;
    DiprError saying what is wrong or missing otherwise."""
    try:
        pkg, _, name = split_type_name(msgtype, kinds=("msg",))
    except BagError as exc:
        raise DiprError(str(exc)) from None
    known = next((p for p in PUBLISHABLE_PACKAGES if p == pkg), None)  # imported: the list's name
    if known is None:
        raise DiprError(
            f"message type {msgtype}: {pkg} is not one of the ROS 2 Jazzy message "
            f"packages dipr_play publishes ({', '.join(PUBLISHABLE_PACKAGES)})"
        )
    try:
        module = importlib.import_module(f"{known}.msg")
    except ImportError:
        raise DiprError(
            f"message type {msgtype} is not installed for rclpy (no Python module "
            f"{known}.msg); install its interface package to publish it"
        ) from None
    cls = getattr(module, name, None)
    if cls is None or not hasattr(type(cls), "__import_type_support__"):
        raise DiprError(f"message type {msgtype}: module {known}.msg has no {name}")
    return cls
