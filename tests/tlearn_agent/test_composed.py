"""The composed executable's command line: which executables compose, and the ``-p NODE:
name:=value`` rules it hands to each node itself (rcl applies such a rule only in the root
namespace). Running the nodes composed: tests/system/test_composition.py."""

from __future__ import annotations

import pytest
from rclpy.parameter import Parameter
from tlearn_agent import composed


@pytest.mark.parametrize("names, built", [
    ([], ["env_node", "t_learner"]),
    (["t_learner", "env_node"], ["env_node", "t_learner"]),
    (["env_node", "t_learner", "skill_controller"], ["env_node", "t_learner", "skill_controller"]),
    (["batch_learner", "batch_env"], ["batch_env", "batch_learner"]),
])
def test_the_env_is_built_first(names, built):
    assert composed.check_names(names) == built


@pytest.mark.parametrize("names, said", [
    (["env_node", "t_lerner"], "no executable 't_lerner' to compose; the ones there are: "),
    (["env_node", "recorder"], "no executable 'recorder'"),
    (["env_node", "q_learner", "q_learner"], "q_learner named twice"),
    (["t_learner"], "compose one env (env_node or batch_env) and at least one learner"),
    (["env_node"], "and at least one learner; given: env_node"),
    (["env_node", "batch_env", "t_learner"], "compose one env"),
    (["batch_env", "q_learner"], "batch_env does not serve q_learner"),
    (["env_node", "batch_learner"], "env_node does not serve batch_learner"),
])
def test_what_does_not_compose_is_refused_naming_it(names, said):
    with pytest.raises(ValueError) as refused:
        composed.check_names(names)
    assert said in str(refused.value)


def test_rules_aimed_at_a_composed_node_are_handed_to_it():
    argv = ["composed", "env_node", "t_learner", "--ros-args", "-r", "__ns:=/x",
            "-p", "seed:=3", "-p", "t_learner:act:=false", "--param", "env:n:=4",
            "-p", "t_learner:table_dir:=/tmp/t", "-p", "other:alpha:=0.5",
            "-p", "env:model_kwargs:='{\"n\": 3}'"]
    rest, aimed = composed.aimed_rules(argv, {"env", "t_learner"})
    assert rest == ["composed", "env_node", "t_learner", "--ros-args", "-r", "__ns:=/x",
                    "-p", "seed:=3", "-p", "other:alpha:=0.5"]
    as_values = {node: [(p.name, p.value, p.type_) for p in params]
                 for node, params in aimed.items()}
    assert as_values == {
        "t_learner": [("act", False, Parameter.Type.BOOL),
                      ("table_dir", "/tmp/t", Parameter.Type.STRING)],
        "env": [("n", 4, Parameter.Type.INTEGER),
                ("model_kwargs", '{"n": 3}', Parameter.Type.STRING)]}


@pytest.mark.parametrize("rule, said", [
    (["-r", "__node:=x"], "composed nodes keep their own names"),
    (["-p", "env:n:="], "no value; an empty string is -p env:n:=\"''\""),
    (["-p", "env:model:=[a, b"], "the value is not YAML"),
    (["-p", "env:model:={a: 1}"], "not a parameter value"),
])
def test_a_rule_that_cannot_be_handed_over_is_refused(rule, said):
    with pytest.raises(ValueError) as refused:
        composed.aimed_rules(["composed", "--ros-args", *rule], {"env", "t_learner"})
    assert said in str(refused.value)


def test_the_command_line_refusals_exit_2_before_ros_starts(capsys):
    assert composed.main(["composed", "env_node", "t_lerner"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("[composed] cannot start: no executable 't_lerner'") \
        and "usage: ros2 run tlearn_agent composed" in err
