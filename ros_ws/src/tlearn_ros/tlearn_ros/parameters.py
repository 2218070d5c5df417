"""ROS parameters declared from the core's config dataclasses (defaults, ranges,
descriptions), validated as a batch; a bad value at start-up stops the node with one line
(``StartupError``)."""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import sys
import weakref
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
    with ``-p``) stops the node with a message naming the parameter and what is allowed.
    A float parameter given an integer (``alpha: 1`` in a parameter file, ``-p alpha:=1``)
    takes it as 1.0, as ``ros2 param set`` does (``integers_as_floats``)."""
    if isinstance(default, float):
        _integer_override_as_float(node, name)
    try:
        return node.declare_parameter(name, default, d).value
    except ParameterException as err:
        raise StartupError(node.get_name(), f"parameter {name}: {err}; allowed: {allowed} "
                                            f"({type(default).__name__})") from None


def _integer_override_as_float(node: Node, name: str) -> None:
    """An INTEGER override of ``name`` (from ``-p`` or a parameter file) made a DOUBLE in
    rclpy's record of the overrides, before the parameter is declared from it. An rclpy
    without that record leaves it: the declaration then refuses the integer, by name."""
    overrides = getattr(node, "_parameter_overrides", None)
    given = overrides.get(name) if isinstance(overrides, dict) else None
    if given is not None and given.type_ == Parameter.Type.INTEGER:
        overrides[name] = Parameter(name, Parameter.Type.DOUBLE, float(given.value))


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


def text_rules(args, names) -> list[str]:
    """``args`` (default ``sys.argv``) with each ``-p NAME:={...}`` rule of a text parameter
    in ``names`` made a YAML string: rcl reads a rule's value as YAML, and a JSON object is a
    YAML mapping, which it refuses (``-p model_kwargs:='{"n": 4}'`` in a shell). A value that
    is not an object, or already quoted, is left alone."""
    argv = list(sys.argv if args is None else args)
    for i in range(1, len(argv)):
        rule = argv[i]
        if argv[i - 1] not in ("-p", "--param") or ":=" not in rule:
            continue
        name, value = rule.split(":=", 1)
        if name.rpartition(":")[2] in names and value.lstrip().startswith("{"):
            argv[i] = f"{name}:='{value.replace(chr(39), chr(39) * 2)}'"
    return argv


def _command_line_names(node: Node, args, aimed_only: bool = False) -> list[str]:
    """The names of the ``-p`` rules of the command line that reach this node (with
    ``aimed_only``: of those aimed at it by name, ``-p NODE:name:=value``)."""
    return [name for target, name in _rules(args)
            if (not target and not aimed_only) or target.lstrip("/") == node.get_name()]


def _rules(args) -> list[tuple[str, str]]:
    """The ``-p [NODE:]name:=value`` rules of the command line (default ``sys.argv``): each
    (NODE or "", name)."""
    argv = list(sys.argv if args is None else args)
    return [rule.split(":=", 1)[0].rpartition(":")[::2] for flag, rule in zip(argv, argv[1:])
            if flag in ("-p", "--param") and ":=" in rule]


def _override_names(node: Node, cli: list[str]) -> list[str]:
    """The names of every parameter override the node got (``-p``, ``--params-file``): from
    rclpy's record of them on the node; an rclpy without it: the command line's."""
    overrides = getattr(node, "_parameter_overrides", None)
    return list(overrides) if isinstance(overrides, dict) else list(cli)


_checked: weakref.WeakSet = weakref.WeakSet()  # the nodes check_overrides has seen


def _nearest(name: str, own: list[str]) -> str:
    """``name`` with the nearest of the names ``own``, for a refusal."""
    near = difflib.get_close_matches(name, own, n=3)
    return f"{name} (nearest: {', '.join(near)})" if near else name


def _unknown(node: Node, names, own: list[str]) -> list[str]:
    """``names`` the node did not declare, each with its nearest declared names."""
    return [_nearest(name, own) for name in names
            if not node.has_parameter(name) and not name.startswith("qos_overrides.")]


#: While true (``deferred_checks``), ``check_overrides`` checks nothing: nodes composed in
#: one process are checked together once all are built (``check_group``).
_deferred = [False]


@contextlib.contextmanager
def deferred_checks():
    """A context in which ``check_overrides`` checks nothing (the nodes built in it are
    checked with ``check_group`` afterwards)."""
    _deferred[0] = True
    try:
        yield
    finally:
        _deferred[0] = False


def check_group(nodes, args=None) -> None:
    """``check_overrides`` for nodes composed in one process: a rule every node gets
    (``-p name:=value``, a file's ``/**``) is refused (or warned about) only if none of them
    declared it; one aimed at a node (a file's ``env:`` entry) is checked against that
    node."""
    names = sorted({name for node in nodes for name in node.list_parameters([], 0).names
                    if not name.startswith("qos_overrides.")})
    everyone = [name for target, name in _rules(args) if not target]
    parts = [_nearest(name, names) for name in everyone
             if name not in names and not name.startswith("qos_overrides.")]
    if parts:
        raise StartupError(", ".join(node.get_name() for node in nodes),
                           f"no such parameter in any node of this process: "
                           f"{'; '.join(parts)}")
    for node in nodes:
        check_overrides(node, args, others=[other for other in nodes if other is not node])


def refuse_unknown(node: Node, names) -> None:
    """Refuse (``StartupError``, one line with the nearest declared names) the ``names``
    given to ``node`` that it did not declare."""
    own = [name for name in sorted(node.list_parameters([], 0).names)
           if not name.startswith("qos_overrides.")]
    parts = _unknown(node, names, own)
    if not parts:
        return
    listed = "" if len(parts) == 1 and "nearest" in parts[0] else \
        f"; the parameters of {node.get_name()}: {', '.join(own)}"
    raise StartupError(node.get_name(), f"no such parameter: {'; '.join(parts)}{listed}")


def check_overrides(node: Node, args=None, others=()) -> None:
    """Refuse a ``-p`` override of the command line that names no parameter the node
    declared (a misspelled name would otherwise be ignored in silence): one line naming it
    and the nearest declared names. An unknown name that comes only from a parameter file
    is warned about, not refused: a file's ``/**`` entries reach every node it is given to.
    rclpy's own parameters (``use_sim_time``, ...) are declared ones too; QoS overrides
    (``qos_overrides.*``) are left to rclpy. ``node_main.run`` calls it once the node is
    built; a node that logs while it is being built calls it before, once all its
    parameters are declared, so that a refusal is the only line. Checks a node once.
    ``others``: the nodes composed with it in one process (see ``check_group``); a name
    one of them declared is not this node's to refuse unless the rule was aimed at this
    node."""
    if _deferred[0] or node in _checked:
        return
    _checked.add(node)
    own = [name for name in sorted(node.list_parameters([], 0).names)
           if not name.startswith("qos_overrides.")]
    elsewhere = {name for other in others for name in other.list_parameters([], 0).names}
    aimed = _command_line_names(node, args, aimed_only=True)
    cli = _command_line_names(node, args)
    from_files = [n for n in _override_names(node, cli) if n not in cli and n not in elsewhere]
    ignored = _unknown(node, from_files, own)
    if ignored:
        node.get_logger().warning(
            f"parameter file entries that name no parameter of {node.get_name()}, ignored: "
            f"{'; '.join(ignored)}")
    refuse_unknown(node, [n for n in cli if n in aimed or n not in elsewhere])
