"""``ros2 run tlearn_agent composed [EXECUTABLE ...] --ros-args ...``: an env and its learners
as nodes of one process, spun on one executor: rclpy's counterpart of rclcpp's composed
nodes.

The executables named (default: ``env_node t_learner``) are built as the nodes they run
apart: the same names, topics, parameters and services, in the namespace given
(``-r __ns:=/x``), so ``ros2 node list``, ``ros2 topic echo`` and ``ros2 param`` see the
graph they would see with one process each. What changes is the transport: a message
between two nodes of the process is handed over inside it, not sent to another process,
and one wait set serves every node's step topics. For example::

    ros2 run tlearn_agent composed env_node t_learner --ros-args -p n:=4 -p seed:=1
    ros2 run tlearn_agent composed env_node t_learner skill_controller \\
        --ros-args -p t_learner:act:=false

A ``-p name:=value`` reaches every node that declares ``name`` (``seed`` reaches all); one
node's own is ``-p NODE:name:=value`` (NODE: env, t_learner, q_learner, skill_controller,
batch_learner), in any namespace (rcl itself applies such a rule only in the root namespace:
this executable hands it to its node), or the node's section of a ``--params-file``.
Compose for speed on one machine; run the nodes apart (``ros2 run`` each) to spread them
over machines or to keep a crash of one from taking the others down.
"""

from __future__ import annotations

import sys

import yaml
from rclpy.parameter import Parameter
from tlearn_env.batch_env import BatchEnvNode
from tlearn_env.env_node import EnvNode
from tlearn_ros import node_main, parameters
from tlearn_ros.parameters import StartupError

from .batch_learner import BatchLearnerNode
from .q_learner_node import QLearnerNode
from .skill_controller_node import SkillControllerNode
from .t_learner_node import TLearnerNode

#: The executables that compose: name -> (node class, node name), the envs first.
ENVS = {"env_node": (EnvNode, "env"), "batch_env": (BatchEnvNode, "env")}
LEARNERS = {"t_learner": (TLearnerNode, "t_learner"), "q_learner": (QLearnerNode, "q_learner"),
            "skill_controller": (SkillControllerNode, "skill_controller"),
            "batch_learner": (BatchLearnerNode, "batch_learner")}
DEFAULT = ("env_node", "t_learner")
USAGE = ("usage: ros2 run tlearn_agent composed [EXECUTABLE ...] [--ros-args ...]: one env "
         f"({' or '.join(ENVS)}) and its learners ({', '.join(LEARNERS)}); default: "
         f"{' '.join(DEFAULT)}")


def check_names(names: list[str]) -> list[str]:
    """The executables to compose, in the order they are built (the env first); ValueError
    naming what is wrong: an unknown name, one named twice, not exactly one env, no learner,
    a batch env with a single learner or the other way round."""
    names = list(names) or list(DEFAULT)
    unknown = [name for name in names if name not in ENVS and name not in LEARNERS]
    if unknown:
        raise ValueError(f"no executable {', '.join(map(repr, unknown))} to compose; the ones "
                         f"there are: {', '.join([*ENVS, *LEARNERS])}")
    twice = sorted({name for name in names if names.count(name) > 1})
    if twice:
        raise ValueError(f"{', '.join(twice)} named twice: two nodes of one name in one "
                         "namespace would clash")
    envs = [name for name in names if name in ENVS]
    learners = [name for name in names if name in LEARNERS]
    if len(envs) != 1 or not learners:
        raise ValueError(f"compose one env ({' or '.join(ENVS)}) and at least one learner; "
                         f"given: {' '.join(names)}")
    batch = envs[0] == "batch_env"
    mismatched = [name for name in learners if (name == "batch_learner") != batch]
    if mismatched:
        raise ValueError(f"{envs[0]} does not serve {', '.join(mismatched)}: batch_env goes "
                         "with batch_learner, env_node with t_learner, q_learner, "
                         "skill_controller")
    return envs + learners


def node_name(executable: str) -> str:
    """The name of the node ``executable`` runs."""
    return {**ENVS, **LEARNERS}[executable][1]


def aimed_rules(argv: list[str], names) -> tuple[list[str], dict[str, list[Parameter]]]:
    """``argv`` without its ``-p NODE:name:=value`` rules whose NODE is one of ``names``
    (the composed nodes), and those rules as parameter overrides by node, each value read
    as YAML, as rcl reads it. ValueError for a value that is no YAML, or empty, and for a
    ``-r __node:=`` remap (it would give every node of the process one name)."""
    rest, aimed = list(argv[:1]), {}
    i = 1
    while i < len(argv):
        flag, rule = argv[i], argv[i + 1] if i + 1 < len(argv) else ""
        if flag in ("-r", "--remap") and rule.split(":=", 1)[0] == "__node":
            raise ValueError(f"-r {rule}: composed nodes keep their own names (env, "
                             "t_learner, ...); give each process a namespace instead "
                             "(-r __ns:=/name)")
        target, _, name = rule.split(":=", 1)[0].rpartition(":")
        if flag in ("-p", "--param") and ":=" in rule and target in names:
            value = rule.split(":=", 1)[1]
            try:
                parsed = yaml.safe_load(value)
            except yaml.YAMLError as err:
                raise ValueError(f"-p {rule}: the value is not YAML ({err})") from None
            if parsed is None:
                raise ValueError(f"-p {rule}: no value; an empty string is "
                                 f"-p {target}:{name}:=\"''\"")
            try:
                aimed.setdefault(target, []).append(Parameter(name, value=parsed))
            except TypeError:
                raise ValueError(f"-p {rule}: not a parameter value (a bool, int, float, "
                                 "string or a list of one of them)") from None
            i += 2
            continue
        rest.append(flag)
        i += 1
    return rest, aimed


def _maker(executable: str, overrides: list[Parameter]):
    """A function that builds the node of ``executable`` with ``overrides``."""
    node_class = {**ENVS, **LEARNERS}[executable][0]
    return lambda: node_class(parameter_overrides=overrides)


def check_answers(nodes) -> None:
    """A skill controller answers the env in place of a T-learner; a composed T-learner
    that answers too (act:=true) would race it for every step (``StartupError``)."""
    by_name = {node.get_name(): node for node in nodes}
    t = by_name.get("t_learner")
    if "skill_controller" in by_name and t is not None and t.answers:
        raise StartupError("t_learner", "composed with skill_controller, the T-learner must "
                           "leave the answers to it: -p t_learner:act:=false")


def main(args=None) -> int:
    argv = list(sys.argv if args is None else args)
    ros_at = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    try:
        names = check_names(argv[1:ros_at])
        # -p model_kwargs:='{"n": 4}' as the shell leaves it, as the env executables take it
        argv, aimed = aimed_rules(parameters.text_rules(argv, ("model_kwargs",)),
                                  {node_name(name) for name in names})
    except ValueError as err:
        print(f"[composed] cannot start: {err}\n{USAGE}", file=sys.stderr, flush=True)
        return 2

    def check(nodes) -> None:
        for node in nodes:  # a rule aimed at a node names one of its parameters
            parameters.refuse_unknown(node, [p.name for p in aimed.get(node.get_name(), [])])
        check_answers(nodes)

    return node_main.run([_maker(name, aimed.get(node_name(name), [])) for name in names],
                         argv, check=check)


if __name__ == "__main__":
    raise SystemExit(main())
