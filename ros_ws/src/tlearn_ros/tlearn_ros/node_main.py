"""``main()`` of every tlearn executable (``run``)."""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from .parameters import StartupError
from .spinning import StepWaiter, spin


def run(make_node: Callable[[], Node], args=None, waiter_class: type = StepWaiter) -> int:
    """``main()`` of every executable, after ros2/examples' talker: init, build the node,
    spin, and tear down on Ctrl-C or SIGTERM without a traceback, exit status 0. A bad
    parameter at start-up prints what was wrong and exits with status 2.

    rclpy's own signal handlers are off: they shut the context down in the middle of a
    callback (then a publish fails) or raise KeyboardInterrupt inside native code. Ours only
    note the signal; the callback running finishes, the spin loop ends, the node is torn
    down in order.

    ``waiter_class``: what serves the node's lock-step subscriptions (see ``spin``); a
    profiler passes a subclass of ``StepWaiter`` that times them."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda number, frame: stop.append(number))
    node = None
    try:
        node = make_node()
        spin(node, node.executor_name, lambda: bool(stop), getattr(node, "busy_wait", 0.0),
             waiter_class)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except StartupError as err:
        print(f"[{err.node}] cannot start: {err}", file=sys.stderr, flush=True)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
