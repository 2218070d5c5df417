"""ROS parameters declared from the core's config dataclasses (defaults, ranges,
descriptions), validated as a batch; a bad value at start-up stops the node with one line
(``StartupError``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from tlearn_core.validation import check_value

from .spinning import EXECUTORS


class StartupError(Exception):
    """A parameter or setting that stops a node from starting (message says which)."""

    def __init__(self, node: str, message: str):
        super().__init__(message)
        self.node = node


def descriptor(doc: str, bounds=None, read_only: bool = False, kind=float,
               dynamic: bool = False) -> ParameterDescriptor:
    """A parameter descriptor with a description and, for numbers, an inclusive range.
    ``dynamic``: rclpy does not check the type (our validator does, naming the parameter,
    where rclpy's own message would not)."""
    d = ParameterDescriptor(description=doc, read_only=read_only, dynamic_typing=dynamic)
    if bounds is not None and kind is float:
        d.floating_point_range = [FloatingPointRange(from_value=float(bounds[0]),
                                                     to_value=float(bounds[1]), step=0.0)]
    elif bounds is not None and kind is int:
        d.integer_range = [IntegerRange(from_value=int(bounds[0]), to_value=int(bounds[1]),
                                        step=1)]
    return d


def declare_config(node: Node, config_class) -> object:
    """Declare one ROS parameter per field of ``config_class`` (defaults, ranges and
    descriptions from the dataclass) and return the config built from their values.
    Raises ValueError naming the parameter and its allowed range if a value is bad."""
    values = {}
    for f in dataclasses.fields(config_class):
        low, high = f.metadata["range"]
        kind = type(f.default)
        d = descriptor(f.metadata["doc"] + f" (allowed: {low} .. {high})",
                       None if kind is bool else (low, high), kind=kind, dynamic=True)
        values[f.name] = declare(node, f.name, f.default, d, f"{low} .. {high}")
    try:
        return config_class(**values)
    except ValueError as err:
        raise StartupError(node.get_name(), f"parameter {err}") from None


def declare(node: Node, name: str, default, d: ParameterDescriptor, allowed: str):
    """``declare_parameter`` whose failure (a value out of range or of the wrong type given
    with ``-p``) stops the node with a message naming the parameter and what is allowed."""
    try:
        return node.declare_parameter(name, default, d).value
    except ParameterException as err:
        raise StartupError(node.get_name(), f"parameter {name}: {err}; allowed: {allowed} "
                                            f"({type(default).__name__})") from None


def config_validator(config_class, current: Callable[[], object],
                     extra: dict | None = None):
    """An on-set-parameters callback that accepts a batch only if the config it makes is
    valid (and each of ``extra``, name -> (low, high), is a number in range); a rejected
    batch changes nothing and ``ros2 param set`` prints the reason."""
    names = {f.name for f in dataclasses.fields(config_class)}
    extra = extra or {}

    def validate(params) -> SetParametersResult:
        changes = {p.name: p.value for p in params if p.name in names}
        try:
            for p in params:
                if p.name in extra:
                    check_value(p.name, p.value, extra[p.name], float)
            if changes:
                dataclasses.replace(current(), **changes)
        except (ValueError, TypeError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    return validate


def integers_as_floats(names):
    """A pre-set-parameters callback: ``ros2 param set alpha 1`` sends an integer; for a
    float parameter take it as 1.0 instead of refusing it."""
    names = set(names)

    def convert(params):
        return [Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
                if p.name in names and p.type_ == Parameter.Type.INTEGER else p
                for p in params]

    return convert


def declare_executor(node: Node) -> str:
    """The ``executor`` parameter (read only): which rclpy executor spins this node."""
    name = declare(node, "executor", "single", descriptor(
        f"rclpy executor: {' or '.join(EXECUTORS)}", read_only=True), " or ".join(EXECUTORS))
    if name not in EXECUTORS:
        raise StartupError(node.get_name(), f"parameter executor must be one of "
                                            f"{', '.join(EXECUTORS)}, got {name!r}")
    return name


BUSY_WAIT = (0.0, 0.01)  # seconds
BUSY_WAIT_DEFAULT = 0.0003


def declare_busy_wait(node: Node, default: float = BUSY_WAIT_DEFAULT) -> float:
    """The ``busy_wait`` parameter (read only): see ``StepWaiter``."""
    return declare(node, "busy_wait", default, descriptor(
        "seconds to poll for the next lock-step message before blocking, with the single "
        "executor (a blocked process wakes up late on a small machine); 0: never poll",
        BUSY_WAIT, read_only=True), "0 .. 0.01")
