"""What the launch files of tlearn_agent (launch/*.launch.py) share: their arguments
(model, size, seed) and the nodes they start, each with its installed parameter file
(config/*.yaml, the report's settings) and the launch arguments over it; and the 2-core
placement of the skill decomposition (docs/ros.md) as launch prefixes."""

import os
import shutil

from launch.actions import DeclareLaunchArgument
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

ARGUMENTS = (
    ("model", "balance_beam", "the MDP: a built-in (balance_beam, two_path, chain), "
     "gymnasium:<id>, a P table file (.json or .npz) or package.module:function"),
    ("n", "4", "size of a built-in model (2n + 1 actions); ignored for the other models"),
    ("model_kwargs", "{}", "the model's arguments as a JSON object"),
    ("seed", "1", "seed of every node's random generator; -1: fresh entropy"),
)


def declare_arguments(extra=()) -> list:
    """A DeclareLaunchArgument for each of ARGUMENTS and ``extra`` (name, default, doc)."""
    return [DeclareLaunchArgument(name, default_value=default, description=doc)
            for name, default, doc in (*ARGUMENTS, *extra)]


def values(context) -> dict:
    """The launch arguments as this launch was given them."""
    return {name: context.launch_configurations[name] for name, _, _ in ARGUMENTS}


def config(context, package: str, executable: str) -> str:
    """The installed parameter file of ``executable``."""
    share = FindPackageShare(package).perform(context)
    return f"{share}/config/{executable}.yaml"


def env_node(context, namespace: str, args: dict, prefix: str | None = None,
             **params) -> Node:
    """env_node with its parameter file, the model, its size (built-ins only), the seed and
    ``params``, its command after ``prefix`` (if given)."""
    params = {"model": args["model"], "model_kwargs": args["model_kwargs"],
              "seed": int(args["seed"]), **params}
    if args["model"].isidentifier():  # a built-in: sized by n
        params["n"] = int(args["n"])
    return Node(package="tlearn_env", executable="env_node", namespace=namespace,
                parameters=[config(context, "tlearn_env", "env_node"), params],
                output="screen", prefix=prefix)


def learner(context, executable: str, namespace: str, args: dict, prefix: str | None = None,
            **params) -> Node:
    """A tlearn_agent node with its parameter file, the seed and ``params``, its command
    after ``prefix`` (if given)."""
    return Node(package="tlearn_agent", executable=executable, namespace=namespace,
                parameters=[config(context, "tlearn_agent", executable),
                            {"seed": int(args["seed"]), **params}],
                output="screen", prefix=prefix)


#: The skill decomposition's 2-core placement (docs/ros.md): each node's CPU (0: the first
#: this launch may use, 1: the second), whether it runs under SCHED_BATCH (woken, it does
#: not preempt the process running on its CPU) and its busy_wait (None: its default). The
#: env and the controller share a CPU and block at once; the T-learner, the middle hop,
#: polls on the other.
TWO_CORES = {"env_node": (0, False, 0.0), "t_learner": (1, False, None),
             "skill_controller": (0, True, 0.0)}


def flag(context, name: str) -> bool:
    """The launch argument ``name`` as a boolean; raises naming what is allowed."""
    value = context.launch_configurations[name].strip().lower()
    if value not in ("true", "false"):
        raise ValueError(f"launch argument {name}:={value!r}: allowed: true or false")
    return value == "true"


def placement(context) -> dict[str, tuple[str | None, dict]]:
    """The launch prefix (None: none) and the parameters of each of TWO_CORES's nodes as
    the launch argument ``two_cores`` places them: with true, taskset on the first or second
    CPU this launch may use, and chrt for SCHED_BATCH (no privileges needed). Raises with
    fewer than two CPUs, or without taskset and chrt (util-linux)."""
    if not flag(context, "two_cores"):
        return {executable: (None, {}) for executable in TWO_CORES}
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        raise RuntimeError(f"two_cores:=true needs two CPUs; this launch may use {len(cpus)} "
                           f"({', '.join(map(str, cpus))})")
    missing = [tool for tool in ("taskset", "chrt") if shutil.which(tool) is None]
    if missing:
        raise RuntimeError(f"two_cores:=true starts the nodes under taskset and chrt "
                           f"(util-linux); not on PATH: {', '.join(missing)}")
    placed = {}
    for executable, (cpu, batch, busy_wait) in TWO_CORES.items():
        prefix = f"taskset -c {cpus[cpu]}"
        placed[executable] = (f"chrt -b 0 {prefix}" if batch else prefix,
                              {} if busy_wait is None else {"busy_wait": busy_wait})
    return placed
