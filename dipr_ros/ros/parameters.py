"""register_node's parameters declared from the one table (dipr_ros.app.settings): type, range,
choices and read-only flag of each become its ParameterDescriptor."""

from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.parameter import Parameter


def descriptor(p) -> ParameterDescriptor:
    """The ParameterDescriptor of a settings.Param."""
    d = ParameterDescriptor(name=p.name, description=p.description, read_only=p.read_only)
    if p.choices:
        d.additional_constraints = f"one of {list(p.choices)}"
    if p.lo is not None and isinstance(p.default, float):
        d.floating_point_range = [FloatingPointRange(from_value=float(p.lo), to_value=float(p.hi), step=0.0)]
    elif p.lo is not None and isinstance(p.default, int) and not isinstance(p.default, bool):
        d.integer_range = [IntegerRange(from_value=int(p.lo), to_value=int(p.hi), step=1)]
    return d


def declare_parameters(node, params) -> dict:
    """Declare every parameter on `node`; name -> value as given (lists as Python lists)."""
    values = {}
    for p in params:
        default = p.default
        if p.default == []:
            default = Parameter.Type.STRING_ARRAY if p.item_type is str else Parameter.Type.DOUBLE_ARRAY
        values[p.name] = node.declare_parameter(p.name, default, descriptor(p)).value
    for p in params:
        if isinstance(p.default, list):
            values[p.name] = list(values[p.name] or [])
    return values
