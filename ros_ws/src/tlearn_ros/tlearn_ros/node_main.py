"""``main()`` of every tlearn executable (``run``)."""

from __future__ import annotations

import faulthandler
import os
import re
import signal
import sys
import tempfile
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from . import parameters
from .parameters import StartupError
from .starting import SIGNALS, Interrupted, program, stopped_while_starting
from .spinning import StepWaiter, spin


#: Seconds the middleware has to destroy the nodes and shut the context down once the nodes
#: have done their last work (saved, reported). Past it the process writes every thread's
#: traceback to stderr ("Timeout (0:00:03)!", faulthandler's watchdog, which needs no
#: Python lock: a destroy hung in the middleware holds it) and exits with status 1, instead
#: of hanging on.
MIDDLEWARE_TEARDOWN = 3.0


def _init(args) -> None:
    """``rclpy.init``; a ROS argument rcl cannot parse stops the start-up with one line
    naming it and the forms that work (``StartupError``). rcl's own report of it (an error
    log line, on stderr) is held back while rclpy.init runs and written out only if the
    start-up goes on."""
    saved = os.dup(2)
    failure = None
    with tempfile.TemporaryFile() as held:
        sys.stderr.flush()
        os.dup2(held.fileno(), 2)
        try:
            rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        except _rclpy.RCLError as err:
            failure = err
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            if failure is None:
                held.seek(0)
                text = held.read()
                if text:
                    os.write(2, text)
    if failure is not None:
        text = str(failure)
        rule = re.search(r"rule: '([^']*)'", text)
        what = (f"cannot parse the ROS argument {rule.group(1)!r}" if rule
                else f"bad ROS arguments ({text.split(', at ')[0]})")
        raise StartupError(program(args), f"{what}; the forms that work: -p name:=value "
                                          "(an empty string: -p name:=\"''\"), "
                                          "-r from:=to, --params-file FILE") from None


def run(make_node: Callable[[], Node] | list[Callable[[], Node]], args=None,
        waiter_class: type = StepWaiter,
        check: Callable[[list[Node]], None] | None = None) -> int:
    """``main()`` of every executable, after ros2/examples' talker: init, build the node,
    spin, and tear down on Ctrl-C or SIGTERM without a traceback, exit status 0 (or the
    node's ``exit_status`` after its ``destroy_node``: 1 when a learner's save at shutdown
    failed). A bad parameter at start-up prints what was wrong and exits with status 2.

    rclpy's own signal handlers are off: they shut the context down in the middle of a
    callback (then a publish fails) or raise KeyboardInterrupt inside native code. Ours only
    note the signal; the callback running finishes, the spin loop ends, the node is torn
    down in order (``_tear_down``: its last work, then the middleware's part, bounded by
    ``MIDDLEWARE_TEARDOWN``). While the node is still being built (a large model takes a
    while), nothing would look at that note: the first signal then raises
    ``starting.Interrupted`` out of the construction, the start-up stops with one line, exit
    status 0 as for a stop later on.

    Before the spin: a ROS argument rcl cannot parse, or an override that names no
    declared parameter (``parameters.check_overrides``), stops the start-up with one line,
    exit status 2. A node that finds out only from a message that it cannot start (a
    learner's ``load_path`` that does not fit the env announced) appends the
    ``StartupError`` to its ``refusals`` list instead of raising it in the callback (an
    executor would log a traceback): the spin ends, the same one line, exit status 2.

    ``waiter_class``: what serves the node's lock-step subscriptions (see ``spin``); a
    profiler passes a subclass of ``StepWaiter`` that times them.

    ``make_node`` may be a list: the nodes composed in one process (``composed``), built in
    that order in one context and spun on one executor (the one they all name: nodes that
    name different ones stop the start-up), polling for the longest ``busy_wait`` any of
    them has; ``check`` given the nodes (it raises ``StartupError`` for a composition that
    cannot work), then the overrides checked together (``parameters.check_group``); torn
    down in the reverse order; the exit status is the highest any of them gives."""
    makers = make_node if isinstance(make_node, (list, tuple)) else [make_node]
    stop = []
    starting = [True]  # until the nodes are built, a signal stops the start-up at once

    def on_signal(number, frame):
        stop.append(number)
        if starting[0]:  # nothing looks at ``stop`` before the spin loop: stop here
            starting[0] = False
            raise Interrupted(number)

    for signum in SIGNALS:
        signal.signal(signum, on_signal)
    nodes: list[Node] = []
    try:
        _init(args)
        if len(makers) == 1:
            nodes.append(makers[0]())
            parameters.check_overrides(nodes[0], args)
        else:
            with parameters.deferred_checks():
                for make in makers:
                    nodes.append(make())
            if check is not None:
                check(nodes)
            parameters.check_group(nodes, args)
        starting[0] = False
        executor_name = _one_executor(nodes)
        refusals = [getattr(node, "refusals", []) for node in nodes]
        spin(nodes, executor_name, lambda: bool(stop or any(refusals)),
             max(getattr(node, "busy_wait", 0.0) for node in nodes), waiter_class)
        for refused in refusals:
            if refused and not stop:
                raise refused[0]
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Interrupted as err:
        starting[0] = False
        stopped_while_starting(program(args), err.signum)
    except StartupError as err:
        starting[0] = False
        print(f"[{err.node}] cannot start: {err}", file=sys.stderr, flush=True)
        return 2
    finally:
        starting[0] = False
        _tear_down(nodes)
        # Torn down: a signal from now on finds nothing to stop. Ignored, not left to the
        # interpreter's exit (which restores the default action, and a SIGINT then ends the
        # process with -2): Ctrl-C reaches a node started by ``ros2 launch`` twice, once
        # from the terminal and once forwarded by launch, which reports "process has died".
        for signum in SIGNALS:
            signal.signal(signum, signal.SIG_IGN)
    # a node whose teardown failed (a learner's last checkpoint) says so with its exit status
    return max((getattr(node, "exit_status", 0) for node in nodes), default=0)


def _tear_down(nodes: list[Node]) -> None:
    """Each node's last work (its ``finish``, if it has one: a learner's last checkpoint, a
    recorder's bag), then the nodes destroyed, in the reverse order, and the context shut
    down within ``MIDDLEWARE_TEARDOWN`` seconds (see there)."""
    for node in reversed(nodes):
        finish = getattr(node, "finish", None)
        if finish is not None:
            finish()
    faulthandler.dump_traceback_later(MIDDLEWARE_TEARDOWN, exit=True)
    try:
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()
    finally:
        faulthandler.cancel_dump_traceback_later()


def _one_executor(nodes: list[Node]) -> str:
    """The executor every node names (its ``executor`` parameter); nodes composed in one
    process that name different ones cannot share it (``StartupError``)."""
    names = {node.get_name(): getattr(node, "executor_name", "single") for node in nodes}
    if len(set(names.values())) > 1:
        given = ", ".join(f"{node} {name}" for node, name in names.items())
        raise StartupError(nodes[0].get_name(), f"parameter executor: nodes composed in one "
                           f"process spin on one executor, but they name different ones "
                           f"({given}); give one to all: -p executor:=single or events")
    return next(iter(names.values()))
