"""``python -m bench.profiled_node DIR MODULE:CLASS --ros-args ...``: run a node as its
executable does (``node_main.run``), with its lock-step steps timed by a ``TimedStepWaiter``,
which writes their medians to the directory DIR as the node stops (``scripts/bench
--profile``). For example ``python -m bench.profiled_node /tmp/times
tlearn_env.env_node:EnvNode --ros-args -p n:=4``."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

from tlearn_ros import node_main, parameters

from bench.profiling import TimedStepWaiter

USAGE = "usage: python -m bench.profiled_node DIR MODULE:CLASS [--ros-args ...]"


def node_class(spec: str) -> type:
    """The class ``MODULE:CLASS`` names; ValueError, saying what was wrong, if none."""
    module_name, _, class_name = spec.partition(":")
    if not module_name or not class_name:
        raise ValueError(f"{spec!r}: name the node class as MODULE:CLASS, e.g. "
                         "tlearn_env.env_node:EnvNode")
    try:
        return getattr(importlib.import_module(module_name), class_name)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"{spec!r}: no such node class ({err})") from None


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if len(argv) < 2 or argv[0].startswith("-") or argv[1].startswith("-"):
        print(USAGE, file=sys.stderr)
        return 2
    directory, spec, ros_args = Path(argv[0]), argv[1], argv[2:]
    if not directory.is_dir():
        print(f"{USAGE}\n{directory}: not a directory", file=sys.stderr)
        return 2
    try:
        make_node = node_class(spec)
    except ValueError as err:
        print(f"{USAGE}\n{err}", file=sys.stderr)
        return 2
    # model_kwargs's JSON object as text, as the env executables take it
    args = parameters.text_rules([sys.argv[0], *ros_args], ("model_kwargs",))
    return node_main.run(make_node, args, waiter_class=TimedStepWaiter.writing_to(directory))


if __name__ == "__main__":
    sys.exit(main())
