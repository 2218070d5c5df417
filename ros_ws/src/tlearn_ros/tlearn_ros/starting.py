"""The entry point of every tlearn executable (the packages' ``executables`` modules, named
by their setup.py): the node's module is imported with SIGINT and SIGTERM already caught.
A signal while the imports run (rclpy, numpy, numba: a second or more, longer on a busy
machine) then stops the start-up with node_main's one line and status 0, as a signal while
the node is built does; without it, SIGINT would end the process with a KeyboardInterrupt
traceback and SIGTERM with the default action. This module imports nothing heavy: it is
what runs before those imports."""

from __future__ import annotations

import importlib
import os
import signal
import sys
from collections.abc import Callable

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(BaseException):
    """A signal while an executable starts: while its module is imported (``entry``) or its
    node is built (node_main.run). A BaseException: no ``except Exception`` on the way
    catches it."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def program(argv: list[str] | None = None) -> str:
    """The executable's name as its messages give it: ``argv[0]`` without its directory."""
    argv = sys.argv if argv is None else argv
    return os.path.basename(argv[0]) if argv else "tlearn"


def stopped_while_starting(program_name: str, signum: int) -> None:
    """The one line of a start-up a signal stopped (here and in node_main)."""
    print(f"[{program_name}] stopped while starting ({signal.Signals(signum).name})",
          file=sys.stderr, flush=True)


def entry(module: str) -> Callable[[], int]:
    """A console script's entry point: ``module`` imported, a signal meanwhile stopping the
    start-up (above), then the handlers put back as they were and ``module.main()`` called
    (node_main.run installs its own first thing)."""
    def main() -> int:
        raised = []

        def on_signal(number, frame):
            if not raised:  # once: Ctrl-C under ros2 launch comes twice (terminal, launch)
                raised.append(number)
                raise Interrupted(number)

        before = {signum: signal.signal(signum, on_signal) for signum in SIGNALS}
        try:
            run = importlib.import_module(module).main
        except Interrupted as err:
            stopped_while_starting(program(), err.signum)
            return 0
        finally:
            for signum, handler in before.items():
                signal.signal(signum, handler)
        return run()

    main.module = module
    return main
