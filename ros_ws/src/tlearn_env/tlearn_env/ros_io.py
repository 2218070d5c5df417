"""Where ROS meets the core: QoS profiles, message <-> core conversions, parameter
declarations built from the config dataclasses, and the spin loop every node uses.

The only module (with the node modules themselves) that imports rclpy or tlearn_msgs; the
models and the learning core never do.
"""

from __future__ import annotations

import array
import contextlib
import dataclasses
import json
import operator
import os
import signal
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np
import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.clock import JumpThreshold
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from tlearn_msgs.msg import Action, EnvSpec, EnvStats, EpisodeStats, GoalState, Observation

from .lockstep import Obs
from .validation import check_value
from .models import TabularMDP

#: Latched facts (``env_spec``): a late subscriber still gets the last one.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: The lock-step topics (``observation``, ``action``, ``goal_state``): only the latest
#: message of each matters, a lost one is re-sent by the env. Also the single learner's
#: ``episode_stats`` publisher (see RECORD_QOS for its subscribers).
STEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
#: The records (``episode_stats``, ``episode_stats_batch``), which nobody re-sends. A
#: subscriber that must see every report, even when it is short of CPU for a moment, needs
#: a deep queue: it subscribes with this QoS. The batch learner also publishes with it (at
#: most 20 reports a second), so a report lost on the way is still there when the
#: subscriber asks for it again, at the writer's next heartbeat (seconds apart).
RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)

#: Seconds a node that is stopping gives the subscribers of its records to receive the last.
LINGER = 0.25

EXECUTORS = ("single", "events")


class StartupError(Exception):
    """A parameter or setting that stops a node from starting (message says which)."""

    def __init__(self, node: str, message: str):
        super().__init__(message)
        self.node = node


def linger(publisher, seconds: float = LINGER) -> None:
    """Give the subscribers of ``publisher`` up to ``seconds`` to receive what it published
    last, before the node goes: a process that exits at once after a publish loses that
    message now and then. Returns as soon as every subscriber has acknowledged it (at once
    without subscribers); the acknowledgements often come later, at the DDS's next
    heartbeat, so this usually takes all of ``seconds`` when someone listens."""
    publisher.wait_for_all_acked(Duration(seconds=seconds))


# -- conversions ---------------------------------------------------------------------------

class Stamper:
    """Stamps headers with a node's clock, which is ROS time: the system clock unless
    simulated time is active (``use_sim_time``), then the clock itself. Whether it is
    active comes from the clock's jump callbacks (``on_clock_change``), not from asking the
    clock at every stamp: that question costs more than the rest of a stamp, and the env
    stamps every observation."""

    def __init__(self, node: Node):
        self.clock = node.get_clock()
        self.simulated = self.clock.ros_time_is_active
        self._on_change = self.clock.create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=None, on_clock_change=True),
            post_callback=self._changed)

    def _changed(self, jump) -> None:
        self.simulated = self.clock.ros_time_is_active

    def stamp(self, msg) -> None:
        ns = self.clock.now().nanoseconds if self.simulated else time.time_ns()
        stamp = msg._header._stamp
        stamp._sec, stamp._nanosec = divmod(ns, 1_000_000_000)


def stamp_now(msg, node: Node) -> None:
    """Set ``msg.header.stamp`` to the node's clock, in place (by the node's ``Stamper``)."""
    stamper = node.__dict__.get("stamper")
    if stamper is None:
        stamper = node.__dict__["stamper"] = Stamper(node)
    stamper.stamp(msg)


def slots(msg_class, fields: str) -> tuple[str, ...]:
    """The slots that hold ``fields`` (space-separated) of a generated message class.

    rosidl_generator_py keeps field ``f`` in the slot ``_f``, behind a property that
    returns it or, set, stores it (checking it first if ``ROS_PYTHON_CHECK_FIELDS=1``).
    The conversions made at every lock-step step read and write the slots: an access in C
    instead of a call of Python per field. They write only values of the field's type.
    Raises ImportError naming the field if a class keeps it otherwise."""
    names = tuple(f"_{f}" for f in fields.split())
    for name in names:
        if name not in msg_class.__slots__:
            raise ImportError(f"{msg_class.__name__} has no slot {name} for its field "
                              f"{name[1:]}: not a message class of rosidl_generator_py's")
    return names


#: An Observation's fields but the header, in ``Obs``'s order; an Action's, in the order
#: ``LockStepEnv.answer`` takes them; the header's stamp.
_OBS_SLOTS = slots(Observation, "episode step state reward terminal previous_state action")
_ACTION_SLOTS = slots(Action, "episode step action agent")
slots(Observation, "header")
slots(type(Observation().header), "stamp")
slots(type(Observation().header.stamp), "sec nanosec")
#: ``(episode, step, action, agent)`` of an Action.
action_fields = operator.attrgetter(*_ACTION_SLOTS)


def obs_to_msg(obs: Obs, node: Node, msg: Observation | None = None) -> Observation:
    """``obs`` as an Observation stamped now (into ``msg`` if given: the env refills one)."""
    msg = Observation() if msg is None else msg
    stamp_now(msg, node)
    (msg._episode, msg._step, msg._state, msg._reward, msg._terminal, msg._previous_state,
     msg._action) = (obs.episode, obs.step, obs.state, float(obs.reward), bool(obs.terminal),
                     obs.previous_state, obs.action)
    return msg


def msg_to_obs(msg: Observation, _new=tuple.__new__,
               _fields=operator.attrgetter(*_OBS_SLOTS)) -> Obs:
    stamp = msg._header._stamp  # (the Obs made from a tuple: a learner does this every step)
    return _new(Obs, (*_fields(msg), stamp._sec * 1_000_000_000 + stamp._nanosec))


def spec_key(model: str, n: int) -> str:
    """The text that identifies an env in saved tables."""
    return f"{model} n={n}"


def spec_to_msg(mdp: TabularMDP, model: str) -> EnvSpec:
    msg = EnvSpec()
    msg.model, msg.n = model, int(mdp.n or 0)
    msg.n_states, msg.n_actions = mdp.n_states, mdp.n_actions
    msg.state_labels = list(mdp.state_labels)
    msg.start_state = mdp.start_state
    msg.terminal_states = list(mdp.terminal_states)
    msg.a_star = EnvSpec.NO_ACTION if mdp.a_star is None else mdp.a_star
    return msg


def as_field(typecode: str, values: np.ndarray) -> array.array:
    """``values`` as the array.array a numeric sequence field of that type code holds
    (``"I"`` uint32, ``"i"`` int32, ``"d"`` float64): rosidl copies it whole, where a list
    is converted element by element (no copy on our side if ``values`` is of that type)."""
    dtype = {"I": np.uint32, "i": np.int32, "d": np.float64}[typecode]
    return array.array(typecode, np.ascontiguousarray(values, dtype=dtype).tobytes())


def goal_to_msg(obs: Obs, goal: int, goal_value: float, states: np.ndarray,
                values: np.ndarray, node: Node, msg: GoalState | None = None) -> GoalState:
    """The goal of ``obs.state``, its T value, and its row of T (the observed successors
    ``states``, int32 in ascending order, and their ``values``), stamped now (into ``msg``
    if given)."""
    msg = GoalState() if msg is None else msg
    stamp_now(msg, node)
    msg.episode, msg.step, msg.state = obs.episode, obs.step, obs.state
    msg.goal_state, msg.t_value = goal, goal_value
    msg.successors = as_field("i", states)
    msg.successor_values = as_field("d", values)
    return msg


def env_stats_to_msg(copies: int, episode: int, step: int, counts, ignored_kinds,
                     node: Node) -> EnvStats:
    msg = EnvStats()
    stamp_now(msg, node)
    msg.copies, msg.episode, msg.step = int(copies), int(episode), int(step)
    msg.applied_steps = int(counts.get("applied", 0))
    msg.episodes_started = int(counts.get("episodes", 0))
    msg.resent = int(counts.get("resent", 0))
    kinds = [k for k in ignored_kinds if counts.get(k, 0)]
    msg.ignored_kinds = kinds
    msg.ignored_counts = [int(counts[k]) for k in kinds]
    return msg


def summary_to_msg(summary, agent: str, counts, node: Node,
                   msg: EpisodeStats | None = None) -> EpisodeStats:
    """``summary`` as an EpisodeStats stamped now (into ``msg`` if given: a learner refills
    one)."""
    msg = EpisodeStats() if msg is None else msg
    stamp_now(msg, node)
    msg.agent = agent
    msg.episode, msg.steps, msg.total_steps = summary.episode, summary.steps, summary.total_steps
    msg.episode_return = float(summary.episode_return)
    msg.final_state = summary.final_state
    msg.policy_converged = bool(summary.policy_converged)
    msg.ignored_observations = sum(counts.get(k, 0) for k in ("stale", "invalid", "no_spec"))
    msg.resent_observations = counts.get("duplicate", 0)
    return msg


# -- parameters ----------------------------------------------------------------------------

def descriptor(doc: str, bounds=None, read_only: bool = False, kind=float,
               dynamic: bool = False) -> ParameterDescriptor:
    """A parameter descriptor with a description and, for numbers, an inclusive range.
    ``dynamic``: rclpy does not check the type (our validator does, naming the parameter,
    where rclpy's own message would not)."""
    d = ParameterDescriptor(description=doc, read_only=read_only, dynamic_typing=dynamic)
    if bounds is not None and kind is float:
        d.floating_point_range = [FloatingPointRange(from_value=float(bounds[0]),
                                                     to_value=float(bounds[1]), step=0.0)]
    elif bounds is not None and kind is int:
        d.integer_range = [IntegerRange(from_value=int(bounds[0]), to_value=int(bounds[1]),
                                        step=1)]
    return d


def declare_config(node: Node, config_class) -> object:
    """Declare one ROS parameter per field of ``config_class`` (defaults, ranges and
    descriptions from the dataclass) and return the config built from their values.
    Raises ValueError naming the parameter and its allowed range if a value is bad."""
    values = {}
    for f in dataclasses.fields(config_class):
        low, high = f.metadata["range"]
        kind = type(f.default)
        d = descriptor(f.metadata["doc"] + f" (allowed: {low} .. {high})",
                       None if kind is bool else (low, high), kind=kind, dynamic=True)
        values[f.name] = declare(node, f.name, f.default, d, f"{low} .. {high}")
    try:
        return config_class(**values)
    except ValueError as err:
        raise StartupError(node.get_name(), f"parameter {err}") from None


def declare(node: Node, name: str, default, d: ParameterDescriptor, allowed: str):
    """``declare_parameter`` whose failure (a value out of range or of the wrong type given
    with ``-p``) stops the node with a message naming the parameter and what is allowed."""
    try:
        return node.declare_parameter(name, default, d).value
    except ParameterException as err:
        raise StartupError(node.get_name(), f"parameter {name}: {err}; allowed: {allowed} "
                                            f"({type(default).__name__})") from None


def config_validator(config_class, current: Callable[[], object],
                     extra: dict | None = None):
    """An on-set-parameters callback that accepts a batch only if the config it makes is
    valid (and each of ``extra``, name -> (low, high), is a number in range); a rejected
    batch changes nothing and ``ros2 param set`` prints the reason."""
    names = {f.name for f in dataclasses.fields(config_class)}
    extra = extra or {}

    def validate(params) -> SetParametersResult:
        changes = {p.name: p.value for p in params if p.name in names}
        try:
            for p in params:
                if p.name in extra:
                    check_value(p.name, p.value, extra[p.name], float)
            if changes:
                dataclasses.replace(current(), **changes)
        except (ValueError, TypeError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    return validate


def integers_as_floats(names):
    """A pre-set-parameters callback: ``ros2 param set alpha 1`` sends an integer; for a
    float parameter take it as 1.0 instead of refusing it."""
    names = set(names)

    def convert(params):
        return [Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
                if p.name in names and p.type_ == Parameter.Type.INTEGER else p
                for p in params]

    return convert


# -- faults the user should hear about -----------------------------------------------------

class KindLog:
    """Warnings about ignored input, rate-limited per kind: the first of each kind is logged
    at once, later ones are counted and summed up at most every ``period`` seconds, so a
    flood of one kind neither floods the log nor hides the first of another."""

    def __init__(self, node: Node, period: float = 10.0):
        self.node = node
        self.period = period
        self.counts: Counter[str] = Counter()
        self._last: dict[str, float] = {}
        self._unlogged: Counter[str] = Counter()

    def warn(self, kind: str, text: str) -> None:
        self.counts[kind] += 1
        now = time.monotonic()
        if kind not in self._last:
            self.node.get_logger().warning(f"{text} [{kind}; first of its kind]")
            self._last[kind] = now
        elif now - self._last[kind] >= self.period:
            more = self._unlogged[kind]
            self.node.get_logger().warning(
                f"{text} [{kind}; {more + 1} since the last report, {self.counts[kind]} in all]")
            self._last[kind] = now
            self._unlogged[kind] = 0
        else:
            self._unlogged[kind] += 1


def qos_events(node: Node, topic: str, log: KindLog, publisher: bool):
    """Event callbacks that report a QoS mismatch on ``topic`` (e.g. a best-effort
    publisher on a reliable topic: no message would ever arrive) instead of a silent stall."""
    def incompatible(info) -> None:
        policy = getattr(info.last_policy_kind, "name", str(info.last_policy_kind))
        other = "subscription" if publisher else "publisher"
        log.warn("incompatible_qos",
                 f"a {other} on {node.resolve_topic_name(topic)} has incompatible QoS "
                 f"({policy}; {info.total_count} so far): no messages will flow between "
                 f"them; this node uses {STEP_QOS.reliability.name} / "
                 f"{STEP_QOS.durability.name}")

    if publisher:
        return PublisherEventCallbacks(incompatible_qos=incompatible)
    return SubscriptionEventCallbacks(incompatible_qos=incompatible)


# -- running a node ------------------------------------------------------------------------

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


#: A directory in this environment variable: every node ``spin`` serves through a
#: ``StepWaiter`` times its lock-step steps and writes the medians there as it stops
#: (``scripts/bench --profile``). Unset, nothing is timed.
STEP_TIMES_ENV = "TLEARN_STEP_TIMES"

#: The parts of a step ``TimedStepWaiter`` times, in the order they happen (microseconds).
STEP_PARTS = ("wait", "take", "before_publish", "publish", "after_publish")


class TimedStepWaiter(StepWaiter):
    """A ``StepWaiter`` that times each lock-step message it takes: the wait since the last
    step's callback ended (polling or blocked), the take, the callback's work before its
    first publish (the answer), that publish, and the callback's work after it. ``write``
    saves the medians over the steps (the first 500 left out: start-up; at most the first
    ``MAX_STEPS`` kept, so a long run does not grow without end), with their count, as JSON
    in ``directory``, one file per process."""

    MAX_STEPS = 200_000

    def __init__(self, node: Node, subscriptions, directory: str, **kwargs):
        super().__init__(node, subscriptions, **kwargs)
        self.path = Path(directory) / f"{node.get_name()}-{os.getpid()}.json"
        self.node_name = node.get_fully_qualified_name()
        self.rows: list[tuple[int, ...]] = []
        self._ended = self._publish_ended = None
        self._published = 0  # not None: no step under way
        for pub in node.publishers:
            pub.publish = self._timed(pub.publish)

    def _timed(self, publish):
        def timed(msg) -> None:
            if self._published is None:  # the first publish of the step: its answer
                self._published = time.perf_counter_ns()
                publish(msg)
                self._publish_ended = time.perf_counter_ns()
            else:
                publish(msg)
        return timed

    def _take(self) -> int:
        taken = 0
        for sub in self.subscriptions:
            asked = time.perf_counter_ns()
            msg_info = sub.handle.take_message(sub.msg_type, sub.raw)
            if msg_info is not None:
                taken += 1
                took = time.perf_counter_ns()
                self._published = None
                sub.callback(msg_info[0])
                ended = time.perf_counter_ns()
                if self._published is not None and self._ended is not None \
                        and len(self.rows) < self.MAX_STEPS:
                    self.rows.append((asked - self._ended, took - asked,
                                      self._published - took,
                                      self._publish_ended - self._published,
                                      ended - self._publish_ended))
                self._published = 0  # publishing between steps (a timer) is not timed
                self._ended = ended
        return taken

    def write(self) -> None:
        rows = np.array(self.rows[500:], dtype=float) / 1e3
        summary = {"node": self.node_name, "steps": len(rows)}
        if len(rows):
            summary.update(zip(STEP_PARTS, np.median(rows, axis=0).round(2).tolist()))
            # the means: the slow steps the medians leave out (an episode's end, a report),
            # but not the wait, which spans the pauses between a bench's measurements
            means = rows[:, 1:].mean(axis=0).round(2).tolist()
            summary["mean"] = dict(zip(STEP_PARTS[1:], means))
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        tmp.write_text(json.dumps(summary) + "\n")
        os.replace(tmp, self.path)


def spin(node: Node, executor_name: str = "single", stopping=lambda: False,
         busy_wait: float = 0.0) -> None:
    """Spin until shutdown or ``stopping()``. A loop of ``spin_once`` with a timeout, not
    ``spin()``: the EventsExecutor's ``spin()`` in the PyPI wheels busy-waits and ignores
    SIGINT/SIGTERM; this loop idles and stops on a signal with either executor. With the
    single-threaded executor the node's step subscriptions are served by a ``StepWaiter``
    (polling up to ``busy_wait`` seconds for each next message) between the executor's
    rounds."""
    executor = make_executor(executor_name, node.context)
    executor.add_node(node)
    steps = node.__dict__.get("step_subscriptions")
    waiter = None
    if steps and executor_name == "single":
        timed_to = os.environ.get(STEP_TIMES_ENV)
        waiter = (TimedStepWaiter(node, steps, timed_to, busy_wait=busy_wait) if timed_to
                  else StepWaiter(node, steps, busy_wait=busy_wait))
    try:
        while rclpy.ok(context=node.context) and not stopping():
            executor.spin_once(timeout_sec=0.2)
            if waiter is not None:
                waiter.serve(executor, stopping)
    finally:
        executor.remove_node(node)
        executor.shutdown()
        if isinstance(waiter, TimedStepWaiter):
            waiter.write()


#: CPUs to run this process on, every thread of it: comma-separated CPU numbers ("1",
#: "0,1"), applied to the threads there are before rclpy starts its own (which inherit it).
#: ``scripts/bench`` sets it to give the two processes of a measured pair one CPU each, the
#: same placement for the ceiling and the loops. Unset or empty: the scheduler places it.
CPUS_ENV = "TLEARN_CPUS"


def pin_to_cpus(text: str | None) -> set[int] | None:
    """Pin this process to the CPUs ``text`` names (``CPUS_ENV``'s format); returns them,
    or None for no text. Raises ValueError naming what was wrong and the CPUs allowed."""
    if not text or not text.strip():
        return None
    allowed = os.sched_getaffinity(0)
    try:
        cpus = {int(part) for part in text.split(",")}
    except ValueError:
        cpus = set()
    if not cpus or not cpus <= allowed:
        raise ValueError(f"{CPUS_ENV}={text!r}: give comma-separated CPU numbers out of "
                         f"{','.join(map(str, sorted(allowed)))} (the CPUs this process may use)")
    # every thread there is, this one among them (numpy's BLAS starts its own at import);
    # the ones started later inherit it
    for task in os.listdir("/proc/self/task"):
        with contextlib.suppress(ProcessLookupError):  # a thread that ended meanwhile
            os.sched_setaffinity(int(task), cpus)
    return cpus


def run(make_node: Callable[[], Node], args=None) -> int:
    """``main()`` of every executable, after ros2/examples' talker: init, build the node,
    spin, and tear down on Ctrl-C or SIGTERM without a traceback, exit status 0. A bad
    parameter at start-up prints what was wrong and exits with status 2.

    rclpy's own signal handlers are off: they shut the context down in the middle of a
    callback (then a publish fails) or raise KeyboardInterrupt inside native code. Ours only
    note the signal; the callback running finishes, the spin loop ends, the node is torn
    down in order."""
    try:
        pin_to_cpus(os.environ.get(CPUS_ENV))
    except ValueError as err:
        print(f"cannot start: {err}", file=sys.stderr, flush=True)
        return 2
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda number, frame: stop.append(number))
    node = None
    try:
        node = make_node()
        spin(node, node.executor_name, lambda: bool(stop), getattr(node, "busy_wait", 0.0))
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


def declare_executor(node: Node) -> str:
    """The ``executor`` parameter (read only): which rclpy executor spins this node."""
    name = declare(node, "executor", "single", descriptor(
        f"rclpy executor: {' or '.join(EXECUTORS)}", read_only=True), " or ".join(EXECUTORS))
    if name not in EXECUTORS:
        raise StartupError(node.get_name(), f"parameter executor must be one of "
                                            f"{', '.join(EXECUTORS)}, got {name!r}")
    return name


BUSY_WAIT = (0.0, 0.01)  # seconds
BUSY_WAIT_DEFAULT = 0.0003


def declare_busy_wait(node: Node, default: float = BUSY_WAIT_DEFAULT) -> float:
    """The ``busy_wait`` parameter (read only): see ``StepWaiter``."""
    return declare(node, "busy_wait", default, descriptor(
        "seconds to poll for the next lock-step message before blocking, with the single "
        "executor (a blocked process wakes up late on a small machine); 0: never poll",
        BUSY_WAIT, read_only=True), "0 .. 0.01")
