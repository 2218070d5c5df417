"""How every tlearn node spins: the chosen rclpy executor. The "single" one is a
``LockStepExecutor``: rclpy's single-threaded executor that serves the node's lock-step
subscriptions from a wait set of their own (``StepWaiter``) between its rounds.

The wait set and the take of a message are rclpy internals, all of them behind
``StepWaitSet``; where they are missing or fail (another rclpy), the executor logs it once
and runs as rclpy's plain single-threaded executor."""

from __future__ import annotations

import collections
import contextlib
import functools
import inspect
import os
import time
import weakref
from collections.abc import Callable

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

EXECUTORS = ("single", "events")

#: The lock-step subscriptions of each node (``step_subscription``), in the order they were
#: marked: weak references both ways, so a node and its subscriptions go as they would
#: without this, and nothing is written into rclpy's objects.
_step_subscriptions: weakref.WeakKeyDictionary[Node, list[weakref.ref]] = \
    weakref.WeakKeyDictionary()


def step_subscription(node: Node, sub):
    """Mark ``sub`` as a lock-step subscription of ``node`` (``observation``, ``action`` and
    their batch forms): a ``LockStepExecutor`` the node is added to afterwards serves it
    through a ``StepWaiter``. Returns ``sub``."""
    _step_subscriptions.setdefault(node, []).append(weakref.ref(sub))
    return sub


def step_subscriptions(node: Node) -> list:
    """The lock-step subscriptions of ``node`` that still exist, in the order marked."""
    return [sub for sub in (ref() for ref in _step_subscriptions.get(node, ())) if sub]


def wants_message_info(callback) -> bool:
    """Whether a subscription ``callback`` takes the message and its MessageInfo (two
    arguments) rather than the message alone: the test rclpy's own subscriptions make."""
    try:
        inspect.signature(callback).bind(object())
    except TypeError:
        return True
    return False


class FastPathUnavailable(RuntimeError):
    """rclpy lacks (or refused) what ``StepWaitSet`` needs."""


def _rclpy_implementation():
    """rclpy's C extension, where its wait sets and subscription handles come from."""
    from rclpy.impl.implementation_singleton import rclpy_implementation

    return rclpy_implementation


class StepWaitSet:
    """The rclpy internals the lock-step fast path uses, and nothing else does: a wait set
    that holds only the given subscriptions, and taking a message from a subscription
    without the executor. Raises ``FastPathUnavailable`` (naming the cause) at construction
    if this rclpy does not have them as used here."""

    def __init__(self, context, subscriptions):
        self.context = context
        self.subscriptions = list(subscriptions)
        try:
            wait_set_type = _rclpy_implementation().WaitSet
            self.handles = [sub.handle for sub in self.subscriptions]
            for handle in self.handles:
                if not callable(getattr(handle, "take_message", None)):
                    raise AttributeError(f"{type(handle).__name__} has no take_message")
            self.wait_set = wait_set_type(len(self.handles), 0, 0, 0, 0, 0, context.handle)
            #: for each subscription, in order: take its next message (only inside
            #: ``held()``); returns None if it has none, else a pair, the message first
            self.takes = [functools.partial(handle.take_message, sub.msg_type, sub.raw)
                          for sub, handle in zip(self.subscriptions, self.handles)]
        except Exception as err:
            raise FastPathUnavailable(f"{type(err).__name__}: {err}") from err

    def held(self) -> contextlib.ExitStack:
        """A context in which the context's and the subscriptions' handles stay valid (what
        rclpy's executor holds while it waits and takes)."""
        handles = contextlib.ExitStack()
        handles.enter_context(self.context.handle)
        for handle in self.handles:
            handles.enter_context(handle)
        return handles

    def wait(self, timeout_ns: int) -> bool:
        """Wait up to ``timeout_ns`` for a message on any subscription: whether one came.
        Only inside ``held()``."""
        wait_set = self.wait_set
        wait_set.clear_entities()
        for handle in self.handles:
            wait_set.add_subscription(handle)
        wait_set.wait(timeout_ns)
        return bool(wait_set.get_ready_entities("subscription"))


class StepWaiter:
    """Serves a node's lock-step subscriptions from a wait set of their own.

    rclpy's SingleThreadedExecutor rebuilds its wait set from every entity of the node (the
    parameter services, timers, QoS event handlers: some 20 here) for each callback, and
    after each callback it wakes itself once more through its guard condition: two full
    rounds per message, most of a step's cost. While step messages keep coming (at most
    ``period`` apart), this takes them from a wait set that holds only the step
    subscriptions (``StepWaitSet``) and calls their callbacks, the same callbacks the
    executor would call, in the same order; every ``period`` it lets the executor run the
    node's other work (timers, services, events) once. rclpy's own ``wait_for_message``
    waits the same way.

    ``busy_wait``: seconds to keep trying to take the next message before blocking in the
    wait set. The loop is a ping-pong: while one process works the other waits, and waking a
    blocked process costs more than the work itself on a small VM. Polling starts with the
    first message taken in a ``serve`` (until then it blocks: an idle node woken by a timer
    does not poll), ends at the next message or after ``busy_wait``, and yields the core
    between tries to any thread that has work.

    ``nodes``: the nodes composed with ``node`` in one process, all of whose step
    subscriptions this waiter serves (``LockStepExecutor`` gives them when it holds more
    than one). A step message one of them publishes to another (the env's observation to
    its learners, an action back) is then handed over in the process, rclcpp's
    intra-process way: the publisher's ``publish`` puts it on this waiter's queue for the
    subscriptions of its topic, and the next take runs their callbacks with it (with no
    MessageInfo: it comes from this process); nothing goes through DDS while nobody outside
    the process subscribes. Each ``period`` the waiter asks each such publisher how many
    subscriptions it has; with one from outside (``ros2 topic echo``, a recorder of the
    step topics, another process's node) the topic goes through DDS as it would apart,
    for every subscription, until that one is gone. A topic that another node of the
    process subscribes to outside the step subscriptions always goes through DDS.
    ``unlink()`` gives the publishers back their own ``publish``.

    Raises ``FastPathUnavailable`` if this rclpy lacks what ``StepWaitSet`` needs."""

    def __init__(self, node: Node, subscriptions, period: float = 0.02, busy_wait: float = 0.0,
                 nodes=()):
        self.context = node.context
        self.subscriptions = list(subscriptions)
        self.period = period
        self.busy_wait = busy_wait
        self.wait_set = StepWaitSet(self.context, self.subscriptions)
        self._steps = [(sub, take, wants_message_info(sub.callback))
                       for sub, take in zip(self.subscriptions, self.wait_set.takes)]
        self._queue: collections.deque = collections.deque()
        self._links: list[_InProcess] = []
        if len(nodes) > 1:
            self._link(list(nodes))

    def _link(self, nodes: list[Node]) -> None:
        """Hand the step messages between ``nodes`` over in the process (see the class)."""
        with_info = {id(sub): info for sub, _, info in self._steps}  # the served ones
        by_topic: dict[str, list] = {}
        for node in nodes:
            for sub in node.subscriptions:
                by_topic.setdefault(sub.topic_name, []).append(sub)
        for node in nodes:
            for pub in node.publishers:
                subs = by_topic.get(pub.topic_name, [])
                if subs and all(id(sub) in with_info and sub.msg_type is pub.msg_type
                                for sub in subs):
                    self._links.append(_InProcess(pub, [
                        (sub.callback, with_info[id(sub)]) for sub in subs], self._queue))

    def _check_outside(self) -> None:
        """For each linked publisher: whether a subscription outside the process listens."""
        for link in self._links:
            link.outside = link.pub.get_subscription_count() > link.local

    def unlink(self) -> None:
        """The linked publishers' own ``publish`` back (what ``_link`` replaced)."""
        for link in self._links:
            link.undo()
        self._links.clear()
        self._queue.clear()

    def _take(self) -> int:
        """Take the next message of each step subscription that has one, and run its
        callback: with the message, and its MessageInfo too if the callback takes two
        arguments (as rclpy's executor does); then the messages handed over in the process,
        in the order they were published; returns how many."""
        taken = 0
        for sub, take, with_info in self._steps:
            msg_info = take()
            if msg_info is not None:
                taken += 1
                if with_info:
                    sub.callback(*msg_info)
                else:
                    sub.callback(msg_info[0])
        queue = self._queue
        for _ in range(len(queue)):  # those there now: what their callbacks publish, next time
            callback, msg, with_info = queue.popleft()
            taken += 1
            if with_info:
                callback(msg, None)
            else:
                callback(msg)
        return taken

    def _poll(self) -> int:
        taken, deadline = 0, time.perf_counter() + self.busy_wait
        while not taken and time.perf_counter() < deadline:
            taken = self._take()
            if not taken:
                os.sched_yield()  # the core to a thread that has work (a DDS receiver, say)
        return taken

    def serve(self, executor, stopping: Callable[[], bool]) -> None:
        """Take step messages until none comes for ``period`` (or ``stopping()``); every
        ``period`` meanwhile, one ``executor.spin_once(timeout_sec=0)`` for the other work."""
        others_due = time.monotonic() + self.period
        timeout = int(self.period * 1e9)
        wait_set = self.wait_set
        queue = self._queue
        self._check_outside()
        with wait_set.held():
            polling = False  # from the first step message on: the loop is running
            while not stopping():
                if not ((queue and self._take()) or (polling and self._poll())):
                    if not wait_set.wait(timeout):
                        return
                    self._take()
                    polling = self.busy_wait > 0
                if time.monotonic() >= others_due:
                    executor.spin_once(timeout_sec=0)
                    self._check_outside()
                    others_due = time.monotonic() + self.period

    def close(self) -> None:
        """Called once the node stops spinning (a subclass may write what it measured)."""


class _InProcess:
    """One publisher whose step messages a ``StepWaiter`` hands over in the process to
    ``targets`` (its topic's subscriptions there: each callback, and whether it takes a
    MessageInfo) while ``outside`` is false (no subscription outside the process listens;
    the waiter sets it)."""

    def __init__(self, pub, targets: list, queue: collections.deque):
        self.pub = pub
        self.local = len(targets)
        self.outside = False
        own_publish = pub.publish

        def publish(msg) -> None:
            if self.outside:  # DDS for every subscription, as apart
                own_publish(msg)
                return
            for callback, with_info in targets:
                queue.append((callback, msg, with_info))

        pub.publish = publish

    def undo(self) -> None:
        if self.pub.__dict__.get("publish") is not None:
            del self.pub.publish


class LockStepExecutor(SingleThreadedExecutor):
    """rclpy's single-threaded executor, and after each of its rounds a ``serve`` of one
    ``StepWaiter`` (``waiter_class``, a subclass, if given) over the lock-step subscriptions
    (``step_subscription``, marked before ``add_node``) of every node added, while step
    messages keep coming. One waiter for all: nodes composed in one process (an env and its
    learner) hand each other their step messages inside one serve, where a waiter each
    would serve one node until the other's silence ended it. The waiter is built at the
    first round after a node was added or removed, from the first of those nodes (its
    context; a profiling subclass also takes its name and publishers). ``stopping()`` ends
    a serve early; ``busy_wait`` goes to the waiter. If the waiter cannot be made on this
    rclpy (``FastPathUnavailable``), the step subscriptions are served as by the plain
    executor, and the first node's logger says so once."""

    def __init__(self, *, context=None, stopping: Callable[[], bool] | None = None,
                 busy_wait: float = 0.0, waiter_class: type | None = None) -> None:
        super().__init__(context=context)
        self.stopping = stopping or (lambda: False)
        self.busy_wait = busy_wait
        self.waiter_class = waiter_class or StepWaiter
        self._step_nodes: list[Node] = []  # the nodes added that have step subscriptions
        self._waiter: StepWaiter | None = None
        self._stale = False  # nodes came or went since the waiter was built
        self._warned = False

    def add_node(self, node: Node) -> bool:
        added = super().add_node(node)
        if added and step_subscriptions(node):
            self._step_nodes.append(node)
            self._stale = True
        return added

    def remove_node(self, node: Node) -> None:
        super().remove_node(node)
        if node in self._step_nodes:
            self._step_nodes.remove(node)
            self._close_waiter()
            self._stale = True

    def _close_waiter(self) -> None:
        waiter, self._waiter = self._waiter, None
        if waiter is not None:
            waiter.unlink()
            waiter.close()

    def _build_waiter(self) -> None:
        """The waiter anew if nodes came or went since it was built."""
        if not self._stale:
            return
        self._stale = False
        self._close_waiter()
        if not self._step_nodes:
            return
        steps = [sub for node in self._step_nodes for sub in step_subscriptions(node)]
        try:
            self._waiter = self.waiter_class(self._step_nodes[0], steps,
                                             busy_wait=self.busy_wait,
                                             nodes=list(self._step_nodes))
        except FastPathUnavailable as err:
            if not self._warned:
                self._warned = True
                self._step_nodes[0].get_logger().warning(
                    f"lock-step fast path off, the plain executor serves the step "
                    f"subscriptions: this rclpy lacks what it needs ({err})")

    def waiter(self, node: Node) -> StepWaiter | None:
        """What serves ``node``'s lock-step subscriptions (built at the first round after
        it was added); None: the plain executor does."""
        self._build_waiter()
        return self._waiter if node in self._step_nodes else None

    def spin_once(self, timeout_sec: float | None = None) -> None:
        super().spin_once(timeout_sec)
        self._build_waiter()
        if self._waiter is not None:
            # the nodes' other work meanwhile: the plain round, not this one
            self._waiter.serve(super(), self.stopping)

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        done = super().shutdown(timeout_sec)
        self._close_waiter()
        self._step_nodes.clear()
        return done


def steady_timer(node: Node, period: float, callback: Callable[[], None]):
    """A timer of ``node`` on steady time, not on the node's ROS clock: with
    ``use_sim_time`` and nobody on ``/clock`` ROS time stands still, and so would a timer on
    it. The loop's own timing (re-sends, reports, the silence watch, the goal timeout) uses
    these; message stamps keep following ROS time."""
    return node.create_timer(period, callback, clock=_STEADY)


_STEADY = Clock(clock_type=ClockType.STEADY_TIME)


def make_executor(name: str, context=None, *, stopping: Callable[[], bool] | None = None,
                  busy_wait: float = 0.0, waiter_class: type | None = None):
    """The executor ``name`` (one of ``EXECUTORS``) in ``context``. "single": a
    ``LockStepExecutor`` with ``stopping``, ``busy_wait`` and ``waiter_class``; "events":
    rclpy's EventsExecutor, which has no lock-step fast path (those three do not apply)."""
    if name == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    if name == "single":
        return LockStepExecutor(context=context, stopping=stopping, busy_wait=busy_wait,
                                waiter_class=waiter_class)
    raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, got {name!r}")


def spin(nodes: Node | list[Node], executor_name: str = "single", stopping=lambda: False,
         busy_wait: float = 0.0, waiter_class: type | None = None) -> None:
    """Spin ``nodes`` (one node, or several composed in one process, all in one context) on
    one executor until shutdown or ``stopping()``. A loop of ``spin_once`` with a timeout,
    not ``spin()``: the EventsExecutor's ``spin()`` in the PyPI wheels busy-waits and
    ignores SIGINT/SIGTERM; this loop idles and stops on a signal with either executor.
    With the single-threaded executor (a ``LockStepExecutor``) the nodes' step
    subscriptions are served by one ``StepWaiter`` (or ``waiter_class``, a subclass),
    polling up to ``busy_wait`` seconds for each next message; the waiter's ``close()`` is
    called at the end."""
    nodes = [nodes] if isinstance(nodes, Node) else list(nodes)
    context = nodes[0].context
    executor = make_executor(executor_name, context, stopping=stopping,
                             busy_wait=busy_wait, waiter_class=waiter_class)
    for node in nodes:
        executor.add_node(node)
    try:
        while rclpy.ok(context=context) and not stopping():
            executor.spin_once(timeout_sec=0.2)
    finally:
        for node in nodes:
            executor.remove_node(node)
        executor.shutdown()
