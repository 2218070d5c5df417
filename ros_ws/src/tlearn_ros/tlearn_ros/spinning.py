"""How every tlearn node spins: the chosen rclpy executor, with the lock-step
subscriptions served from a wait set of their own (``StepWaiter``)."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

EXECUTORS = ("single", "events")


def make_executor(name: str, context=None):
    if name == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    if name == "single":
        return SingleThreadedExecutor(context=context)
    raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, got {name!r}")


def step_subscription(node: Node, sub):
    """Mark ``sub`` as a lock-step subscription of ``node`` (``observation``, ``action`` and
    their batch forms): ``spin`` serves it through a ``StepWaiter``. Returns ``sub``."""
    node.__dict__.setdefault("step_subscriptions", []).append(sub)
    return sub


class StepWaiter:
    """Serves a node's lock-step subscriptions from a wait set of their own.

    rclpy's SingleThreadedExecutor rebuilds its wait set from every entity of the node (the
    parameter services, timers, QoS event handlers: some 20 here) for each callback, and
    after each callback it wakes itself once more through its guard condition: two full
    rounds per message, most of a step's cost. While step messages keep coming (at most
    ``period`` apart), this takes them from a wait set that holds only the step
    subscriptions and calls their callbacks, the same callbacks the executor would call, in
    the same order; every ``period`` it lets the executor run the node's other work (timers,
    services, events) once. rclpy's own ``wait_for_message`` waits the same way.

    ``busy_wait``: seconds to keep trying to take the next message before blocking in the
    wait set. The loop is a ping-pong: while one process works the other waits, and waking a
    blocked process costs more than the work itself on a small VM. Polling starts with the
    first message taken in a ``serve`` (until then it blocks: an idle node woken by a timer
    does not poll), ends at the next message or after ``busy_wait``, and yields the core
    between tries to any thread that has work."""

    def __init__(self, node: Node, subscriptions, period: float = 0.02, busy_wait: float = 0.0):
        from rclpy.impl.implementation_singleton import rclpy_implementation

        self.context = node.context
        self.subscriptions = list(subscriptions)
        self.period = period
        self.busy_wait = busy_wait
        self.wait_set = rclpy_implementation.WaitSet(len(self.subscriptions), 0, 0, 0, 0, 0,
                                                     self.context.handle)

    def _take(self) -> int:
        """Take the next message of each step subscription that has one, and run its
        callback; returns how many."""
        taken = 0
        for sub in self.subscriptions:
            msg_info = sub.handle.take_message(sub.msg_type, sub.raw)
            if msg_info is not None:
                taken += 1
                sub.callback(msg_info[0])
        return taken

    def _poll(self) -> int:
        taken, deadline = 0, time.perf_counter() + self.busy_wait
        while not taken and time.perf_counter() < deadline:
            taken = self._take()
            if not taken:
                os.sched_yield()  # the core to a thread that has work (a DDS receiver, say)
        return taken

    def serve(self, executor, stopping: Callable[[], bool]) -> None:
        """Take step messages until none comes for ``period`` (or ``stopping()``)."""
        others_due = time.monotonic() + self.period
        timeout = int(self.period * 1e9)
        wait_set = self.wait_set
        with contextlib.ExitStack() as handles:
            handles.enter_context(self.context.handle)
            for sub in self.subscriptions:
                handles.enter_context(sub.handle)
            polling = False  # from the first step message on: the loop is running
            while not stopping():
                if not (polling and self._poll()):
                    wait_set.clear_entities()
                    for sub in self.subscriptions:
                        wait_set.add_subscription(sub.handle)
                    wait_set.wait(timeout)
                    if not wait_set.get_ready_entities("subscription"):
                        return
                    self._take()
                    polling = self.busy_wait > 0
                if time.monotonic() >= others_due:
                    executor.spin_once(timeout_sec=0)
                    others_due = time.monotonic() + self.period

    def close(self) -> None:
        """Called once the node stops spinning (a subclass may write what it measured)."""


def spin(node: Node, executor_name: str = "single", stopping=lambda: False,
         busy_wait: float = 0.0, waiter_class: type | None = None) -> None:
    """Spin until shutdown or ``stopping()``. A loop of ``spin_once`` with a timeout, not
    ``spin()``: the EventsExecutor's ``spin()`` in the PyPI wheels busy-waits and ignores
    SIGINT/SIGTERM; this loop idles and stops on a signal with either executor. With the
    single-threaded executor the node's step subscriptions are served by a ``StepWaiter``
    (or ``waiter_class``, a subclass), polling up to ``busy_wait`` seconds for each next
    message, between the executor's rounds; the waiter's ``close()`` is called at the end."""
    executor = make_executor(executor_name, node.context)
    executor.add_node(node)
    steps = node.__dict__.get("step_subscriptions")
    waiter = None
    if steps and executor_name == "single":
        waiter = (waiter_class or StepWaiter)(node, steps, busy_wait=busy_wait)
    try:
        while rclpy.ok(context=node.context) and not stopping():
            executor.spin_once(timeout_sec=0.2)
            if waiter is not None:
                waiter.serve(executor, stopping)
    finally:
        executor.remove_node(node)
        executor.shutdown()
        if waiter is not None:
            waiter.close()
