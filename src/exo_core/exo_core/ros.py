"""The ROS side of :mod:`exo_core.params` and :mod:`exo_core.topics`: descriptors,
declaration, parameter results and QoS profiles (rclpy and rcl_interfaces here only)."""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .params import Param, Table, constraints
from .topics import Qos


def descriptor(param: Param) -> ParameterDescriptor:
    """The ROS 2 descriptor of a parameter: description, read-only, the bounds as a
    floating-point or integer range (rclpy enforces it on a scalar; on an array it
    documents the elements'), and the other constraints in words."""
    d = ParameterDescriptor(description=param.description, read_only=param.read_only,
                            additional_constraints=constraints(param))
    if param.bounds is not None:
        low, high = param.bounds
        element = param.kind.removesuffix("_array")
        if element == "double":
            d.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                         to_value=float(high))]
        elif element == "integer":
            d.integer_range = [IntegerRange(from_value=int(low), to_value=int(high))]
    return d


def declare_table(node: Node, table: Table) -> dict[str, Any]:
    """Declare every parameter of ``table`` on ``node``, in the table's order.

    :returns: the values in force (parameter files and overrides applied), by name.
    :raises rclpy.exceptions.ParameterException: for a value the node's
        callbacks or the descriptor refuse (``InvalidParameterValueException``
        names the parameter and the reason).
    """
    for name, param in table.items():
        node.declare_parameter(name, param.default, descriptor(param))
    return {name: node.get_parameter(name).value for name in table}


def parameter_result(reason: str | None) -> SetParametersResult:
    """A parameter callback's answer: accepted (``reason`` None), or refused with it."""
    if reason is None:
        return SetParametersResult(successful=True)
    return SetParametersResult(successful=False, reason=reason)


def qos(spec: Qos) -> QoSProfile:
    """rclpy's profile of ``spec``, a new object each time: rclpy writes a publisher's
    parameter overrides (``qos_overrides.<topic>...``) into the profile it is given,
    which must not reach the next publisher or subscription."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local
                    else DurabilityPolicy.VOLATILE))
