"""What the launch files of tlearn_agent (launch/*.launch.py) share: their arguments
(model, size, seed) and the nodes they start, each with its installed parameter file
(config/*.yaml, the report's settings) and the launch arguments over it."""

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


def env_node(context, namespace: str, args: dict) -> Node:
    """env_node with its parameter file, the model, its size (built-ins only) and the seed."""
    params = {"model": args["model"], "model_kwargs": args["model_kwargs"],
              "seed": int(args["seed"])}
    if args["model"].isidentifier():  # a built-in: sized by n
        params["n"] = int(args["n"])
    return Node(package="tlearn_env", executable="env_node", namespace=namespace,
                parameters=[config(context, "tlearn_env", "env_node"), params],
                output="screen")


def learner(context, executable: str, namespace: str, args: dict, **params) -> Node:
    """A tlearn_agent node with its parameter file, the seed and ``params``."""
    return Node(package="tlearn_agent", executable=executable, namespace=namespace,
                parameters=[config(context, "tlearn_agent", executable),
                            {"seed": int(args["seed"]), **params}],
                output="screen")
