"""tlearn_ros.parameters: a ``-p`` override naming no declared parameter is refused at start
(issue 17, case 8), with the nearest declared names; rclpy's own parameters are not, nor are
unknown names that come only from a parameter file (warned about)."""

from __future__ import annotations

import pytest
from rclpy.node import Node
from ros_helpers import parameter_overrides
from tlearn_ros import parameters


def _cli(**overrides) -> list[str]:
    """The command line that gives ``overrides`` with ``-p``."""
    args = ["probe", "--ros-args"]
    for name, value in overrides.items():
        args += ["-p", f"{name}:={value}"]
    return args


def _node(ros, **overrides) -> Node:
    node = ros.add(Node("probe", context=ros.context,
                        parameter_overrides=parameter_overrides(**overrides)))
    parameters.declare(node, "checkpoint_path", "", parameters.descriptor("where"), "a path")
    parameters.declare(node, "checkpoint_every", 10, parameters.descriptor(
        "how often", (1, 100), kind=int), "1 .. 100")
    return node


def test_a_misspelled_override_is_refused_naming_the_nearest(ros):
    node = _node(ros, chekpoint_path="x")
    with pytest.raises(parameters.StartupError) as err:
        parameters.check_overrides(node, _cli(chekpoint_path="x"))
    assert str(err.value) == ("no such parameter: chekpoint_path (nearest: checkpoint_path, "
                              "checkpoint_every)")
    assert err.value.node == "probe"


def test_an_override_like_no_name_lists_the_parameters(ros):
    node = _node(ros, zzz=1)
    with pytest.raises(parameters.StartupError, match="no such parameter: zzz; the "
                       "parameters of probe: checkpoint_every, checkpoint_path, "):
        parameters.check_overrides(node, _cli(zzz=1))


def test_declared_and_rclpy_parameters_pass(ros):
    node = _node(ros, checkpoint_path="x", use_sim_time=True,
                 start_type_description_service=True,
                 **{"qos_overrides./topic.publisher.depth": 3})
    parameters.check_overrides(node, _cli(checkpoint_path="x", use_sim_time="true"))
    assert node.get_parameter("checkpoint_path").value == "x"  # nothing refused


def test_an_unknown_name_from_a_parameter_file_is_not_refused(ros):
    """A file's ``/**`` entries reach every node it is given to: a name another node declares
    is no misspelling of this one's."""
    node = _node(ros, chekpoint_path="x", other_nodes_parameter=1)
    parameters.check_overrides(node, ["probe", "--ros-args", "--params-file", "p.yaml"])


def test_each_node_is_checked_once(ros):
    node = _node(ros, chekpoint_path="x")
    with pytest.raises(parameters.StartupError):
        parameters.check_overrides(node, _cli(chekpoint_path="x"))
    # already said: run's second call says nothing more
    parameters.check_overrides(node, _cli(chekpoint_path="x"))
