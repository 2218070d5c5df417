"""``ros2 run tlearn_ros recorder``: a rosbag2 bag (MCAP or sqlite3) of a run's topics, for
``ros2 bag info`` / ``ros2 bag play`` and Foxglove (``bags`` writes it; docs/bags.md).

Node ``recorder``. Parameters (read only): ``output`` (the bag folder to make; never written
over), ``topics`` (default ``episode_stats`` and ``env_stats``; relative names, so a namespace
applies: ``-r __ns:=/t_learning``), ``steps`` (true: ``observation`` and ``action`` too),
``storage`` (``mcap`` or ``sqlite3``), ``executor``, ``busy_wait`` (default 0: the recorder
never polls, the loop's two processes need the cores).

Each message is written as it came, serialized (a raw subscription: no deserializing), with
its receive time. The project's topics are known by name (``TOPICS``: the type, the QoS
their publishers offer and the one recorded with), so the recorder subscribes to them at
once, before their publishers exist; another topic is subscribed to once a publisher shows
its type in the ROS graph. ``episode_stats`` is recorded transient local (keep last 1000, as
the learner keeps them), so reports published before the recorder matched are in the bag
too; the other topics reliable with a deep queue (``qos.RECORD_QOS``), from the moment
the recorder matched their publisher (it logs each match). Messages the middleware lost on
the way (a recorder that fell behind the publisher's history, 10 on the step topics) are
warned about (kind ``message_lost``) and counted. The bag is written as ``OUTPUT.partial``
and renamed ``OUTPUT`` when the node stops cleanly (SIGINT, SIGTERM), after it took what was
still queued; a log line then says how many messages of each topic it holds. A write that
fails (a full disk) stops the node, exit status 1, leaving ``OUTPUT.partial``.
"""

from __future__ import annotations

import importlib
import time
from pathlib import Path

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from . import bags, fault_log, node_main, parameters, qos, spinning

#: The project's topics, by their last name: (type, the QoS their publishers offer, the QoS
#: the recorder subscribes with). docs/protocol.md has the first two.
TOPICS = {
    "episode_stats": ("tlearn_msgs/msg/EpisodeStats", qos.STATS_QOS, qos.STATS_QOS),
    "env_stats": ("tlearn_msgs/msg/EnvStats", qos.STEP_QOS, qos.RECORD_QOS),
    "observation": ("tlearn_msgs/msg/Observation", qos.STEP_QOS, qos.RECORD_QOS),
    "action": ("tlearn_msgs/msg/Action", qos.STEP_QOS, qos.RECORD_QOS),
    "goal_state": ("tlearn_msgs/msg/GoalState", qos.STEP_QOS, qos.RECORD_QOS),
    "env_spec": ("tlearn_msgs/msg/EnvSpec", qos.LATCHED_QOS, qos.LATCHED_QOS),
    "convergence_reference": ("tlearn_msgs/msg/ConvergenceReference", qos.LATCHED_QOS,
                              qos.LATCHED_QOS),
    "observation_batch": ("tlearn_msgs/msg/BatchObservation", qos.STEP_QOS, qos.RECORD_QOS),
    "action_batch": ("tlearn_msgs/msg/BatchAction", qos.STEP_QOS, qos.RECORD_QOS),
    "episode_stats_batch": ("tlearn_msgs/msg/BatchEpisodeStats", qos.STATS_QOS,
                            qos.STATS_QOS),
}
#: What ``topics`` is by default.
DEFAULT_TOPICS = ("episode_stats", "env_stats")
#: What ``steps:=true`` adds: the lock-step topics of a single env (docs/protocol.md).
STEP_TOPICS = ("observation", "action")
#: Seconds between looks at the ROS graph for the type of a topic not in ``TOPICS``.
GRAPH_PERIOD = 0.5
#: Seconds a stopping recorder goes on taking what is still queued, at most.
DRAIN_SECONDS = 1.0


def message_class(msgtype: str):
    """The Python class of ``package/msg/Type`` (imported from ``package.msg``)."""
    package, _, name = bags.full_type(msgtype).split("/")
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError):
        raise bags.BagError(f"type {msgtype}: its Python message class {package}.msg.{name} "
                            "cannot be imported (is its package built and sourced?)") from None


def recording_qos(offered: QoSProfile) -> QoSProfile:
    """A subscription QoS that matches a publisher offering ``offered`` and keeps a deep
    queue: its reliability, transient local if it is (then it gets what it keeps)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=max(1000, int(offered.depth or 0)),
        reliability=(ReliabilityPolicy.BEST_EFFORT
                     if offered.reliability == ReliabilityPolicy.BEST_EFFORT
                     else ReliabilityPolicy.RELIABLE),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL
                    if offered.durability == DurabilityPolicy.TRANSIENT_LOCAL
                    else DurabilityPolicy.VOLATILE))


class RecorderNode(Node):
    """The recorder (see the module docstring)."""

    #: the process's exit status after ``destroy_node``: 1 if the bag could not be finished
    exit_status = 0

    def __init__(self, **kwargs):
        super().__init__("recorder", **kwargs)
        self.bag: bags.BagWriter | None = None
        output = parameters.declare(self, "output", "", parameters.descriptor(
            "the bag folder to make (a path; refused if it exists); written as "
            "OUTPUT.partial and renamed OUTPUT when the recorder stops cleanly",
            read_only=True), "the path of a folder that does not exist")
        names = parameters.declare(self, "topics", list(DEFAULT_TOPICS), parameters.descriptor(
            "the topics to record, relative names (a namespace applies) or absolute; the "
            f"project's ({', '.join(TOPICS)}) are known by name, another is recorded once a "
            "publisher shows its type", read_only=True), "a list of topic names")
        steps = parameters.declare(self, "steps", False, parameters.descriptor(
            f"also record the step topics ({', '.join(STEP_TOPICS)}): every message of the "
            "loop", read_only=True), "true or false")
        storage = parameters.declare(self, "storage", "mcap", parameters.descriptor(
            f"the bag's storage: {' or '.join(bags.STORAGES)}", read_only=True),
            " or ".join(bags.STORAGES))
        self.executor_name = parameters.declare_executor(self)
        self.busy_wait = parameters.declare_busy_wait(self, default=0.0)
        parameters.check_overrides(self)  # all declared: a misspelled one stops us here
        if not output.strip():
            raise parameters.StartupError(self.get_name(), "parameter output: give the bag "
                                          "folder to make, e.g. -p output:=bags/run1")
        if storage not in bags.STORAGES:
            raise parameters.StartupError(self.get_name(), f"parameter storage: one of "
                                          f"{', '.join(bags.STORAGES)}, got {storage!r}")
        wanted = [*(STEP_TOPICS if steps else ()), *names]
        if not wanted:
            raise parameters.StartupError(self.get_name(), "parameter topics: no topic to "
                                          "record (give topics, or steps:=true)")
        self.topics = self._resolve(wanted)
        self.kinds = fault_log.FaultLog(self)
        try:
            self.bag = bags.BagWriter(Path(output).expanduser(), storage)
        except bags.BagError as err:
            raise parameters.StartupError(self.get_name(), f"parameter output: {err}") from None
        #: topics waiting for a publisher to show their type: full name -> (relative name)
        self.pending: dict[str, str] = {}
        #: messages the middleware reported lost, by topic
        self.lost: dict[str, int] = {}
        self.failed = self.draining = False
        try:
            for full, name in self.topics.items():
                known = TOPICS.get(full.rsplit("/", 1)[-1])
                if known is None:
                    self.pending[full] = name
                else:
                    self._record(full, *known)
        except bags.BagError as err:
            self.bag.discard()
            raise parameters.StartupError(self.get_name(), str(err)) from None
        self.graph_timer = None
        if self.pending:
            self.graph_timer = spinning.steady_timer(self, GRAPH_PERIOD, self._look_up_types)
        waiting = (f"; waiting for a publisher to show the type of {', '.join(self.pending)}"
                   if self.pending else "")
        self.get_logger().info(
            f"recording {', '.join(self.topics)} into {self.bag.partial} ({storage}); it "
            f"becomes {self.bag.output} when this node stops{waiting}")

    def _resolve(self, names) -> dict[str, str]:
        """Full topic name -> the name given, each topic once, the step topics first (the
        bag's writer finds the first connections soonest)."""
        topics: dict[str, str] = {}
        for name in names:
            try:
                full = self.resolve_topic_name(str(name).strip())
            except Exception as err:  # rclpy's InvalidTopicNameException and kin
                raise parameters.StartupError(self.get_name(), f"parameter topics: {name!r} "
                                              f"is not a topic name ({err})") from None
            topics.setdefault(full, str(name))
        return topics

    def _record(self, full: str, msgtype: str, offered: QoSProfile | None,
                profile: QoSProfile) -> None:
        """Add ``full`` to the bag and subscribe to it, raw, with ``profile``."""
        msg_class = message_class(msgtype)  # before the bag has a connection for it
        connection = self.bag.add(full, msgtype, offered)
        write, clock = self.bag.write, time.time_ns

        def on_message(data: bytes) -> None:
            if self.failed:
                return
            try:
                write(connection, clock(), data)
            except Exception as err:  # noqa: BLE001 (a full disk, a storage error: stop)
                self._fail(err)  # raises SystemExit(1) out of the spin

        events = qos.qos_events(self, full, self.kinds, False, profile)
        events.matched = lambda info: self._on_matched(full, info)
        events.message_lost = lambda info: self._on_lost(full, info)
        spinning.step_subscription(self, self.create_subscription(
            msg_class, full, on_message, profile, raw=True, event_callbacks=events))

    def _on_matched(self, topic: str, info) -> None:
        """Say when a publisher of ``topic`` is matched or gone: from then on its messages
        are recorded (until then a volatile topic's are not)."""
        if info.current_count_change:
            self.get_logger().info(f"{topic}: {info.current_count} publisher(s) matched")

    def _on_lost(self, topic: str, info) -> None:
        """The middleware lost messages of ``topic`` before the recorder took them (it fell
        behind the publisher by more than the publisher keeps): said, and counted in the
        bag's summary line."""
        self.lost[topic] = int(info.total_count)
        self.kinds.warn("message_lost", f"{info.total_count_change} message(s) on {topic} "
                                        f"lost before the recorder took them "
                                        f"({info.total_count} in all): it fell behind")

    def _look_up_types(self) -> None:
        """For each topic still pending: once a publisher is in the graph, record it with
        that publisher's type and a QoS that matches it."""
        for full in list(self.pending):
            infos = self.get_publishers_info_by_topic(full)
            if not infos:
                continue
            info = infos[0]
            types = sorted({i.topic_type for i in infos})
            if len(types) > 1:
                self.kinds.warn("several_types", f"publishers of {full} have several types "
                                                 f"({', '.join(types)}): recording "
                                                 f"{info.topic_type}")
            try:
                self._record(full, info.topic_type, info.qos_profile,
                             recording_qos(info.qos_profile))
            except bags.BagError as err:
                self.kinds.warn("not_recorded", f"{full} is not recorded: {err}")
            else:
                self.get_logger().info(f"recording {full} ({info.topic_type}) too")
            del self.pending[full]
        if not self.pending and self.graph_timer is not None:
            self.graph_timer.cancel()

    def _fail(self, err: Exception) -> None:
        """A write failed: stop recording (the node stops, exit status 1), leaving what was
        written in OUTPUT.partial."""
        self.failed = True
        self.exit_status = 1
        self.bag.abort()
        self.get_logger().error(f"cannot write the bag ({type(err).__name__}: {err}); "
                                f"stopping; what was written so far is in {self.bag.partial}")
        if not self.draining:  # out of the spin, through node_main's teardown: exit 1
            raise SystemExit(1)

    def _drain(self) -> None:
        """Take what is still queued (messages that came just before the stop), for at most
        ``DRAIN_SECONDS``: until two rounds in a row write nothing."""
        if self.graph_timer is not None:
            self.graph_timer.cancel()
        self.draining = True
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self)
        try:
            deadline, idle = time.monotonic() + DRAIN_SECONDS, 0
            while idle < 2 and time.monotonic() < deadline:
                before = sum(self.bag.counts.values())
                executor.spin_once(timeout_sec=0.02)
                idle = idle + 1 if sum(self.bag.counts.values()) == before else 0
        finally:
            executor.remove_node(self)
            executor.shutdown()

    def finish(self) -> None:
        """The bag drained and closed before the middleware takes the node down, once:
        ``node_main.run`` calls it before it destroys the nodes, ``destroy_node`` in any
        case."""
        bag = self.bag
        if bag is not None and not bag.closed:
            if rclpy.ok(context=self.context):
                self._drain()
            try:
                path = bag.close()
            except Exception as err:  # noqa: BLE001 (said, and the exit status says it)
                self.exit_status = 1
                self.get_logger().error(f"cannot finish the bag ({type(err).__name__}: "
                                        f"{err}); what was written is in {bag.partial}")
            else:
                lost = ", ".join(f"{topic} {n:,}" for topic, n in self.lost.items() if n)
                self.get_logger().info(f"wrote {path}: {bag.summary()}"
                                       + (f"; lost on the way: {lost}" if lost else ""))

    def destroy_node(self) -> None:
        self.finish()
        super().destroy_node()


def main(args=None) -> int:
    return node_main.run(RecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
