"""The QoS profiles of tlearn's topics, and what a node does with them: report a
mismatch, and give its subscribers time to receive a last message."""

from __future__ import annotations

import time

from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .fault_log import FaultLog

#: Latched facts (``env_spec``, ``convergence_reference``): a late subscriber still gets the
#: last one.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: The lock-step topics (``observation``, ``action``, ``goal_state``): only the latest
#: message of each matters, a lost one is re-sent by the env.
STEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
#: Records nobody re-sends, for a subscriber that must see every message even when it is
#: short of CPU for a moment: a deep queue (``env_stats``; a probe of any volatile topic).
#: Volatile, so it matches any publisher here; of ``episode_stats`` it gets the reports
#: published from when it matched on (STATS_QOS for the earlier ones too).
RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: How many of its last reports a learner keeps for subscribers yet to come.
STATS_KEPT = 1000
#: The learners' reports (``episode_stats``, ``episode_stats_batch``), published with it:
#: the last STATS_KEPT reports are kept for a subscriber that matches later and subscribes
#: with this QoS too (TRANSIENT_LOCAL) (a single learner reports only while someone listens,
#: see ``LearnerNode._wants_summary``); a volatile subscriber (RECORD_QOS, say) is
#: compatible and gets the reports from when it matched on. A publish costs what a volatile
#: one does (timed side by side); the history of STATS_KEPT makes a report lost on the
#: way still there when the subscriber asks for it again, at the writer's next heartbeat.
STATS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STATS_KEPT,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: A subscriber that must have every report (``scripts/reproduce --over-ros``): kept all,
#: and, transient local, given those published before the publisher's side matched it too.
ALL_REPORTS_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Seconds a node that is stopping gives the subscribers of its records to receive the last.
LINGER = 0.25


def linger(publisher, seconds: float = LINGER) -> None:
    """Give the subscribers of ``publisher`` up to ``seconds`` to receive what it published
    last, before the node goes: a process that exits at once after a publish loses that
    message now and then. Returns as soon as every subscriber has acknowledged it (at once
    without subscribers); the acknowledgements often come later, at the DDS's next
    heartbeat, so this usually takes all of ``seconds`` when someone listens."""
    publisher.wait_for_all_acked(Duration(seconds=seconds))


def qos_events(node: Node, topic: str, log: FaultLog, publisher: bool,
               profile: QoSProfile = STEP_QOS):
    """Event callbacks that report a QoS mismatch on ``topic`` (e.g. a best-effort
    publisher on a reliable topic: no message would ever arrive) instead of a silent stall;
    ``profile``: the QoS this node uses there."""
    def incompatible(info) -> None:
        policy = getattr(info.last_policy_kind, "name", str(info.last_policy_kind))
        other = "subscription" if publisher else "publisher"
        log.warn("incompatible_qos",
                 f"a {other} on {node.resolve_topic_name(topic)} has incompatible QoS "
                 f"({policy}; {info.total_count} so far): no messages will flow between "
                 f"them; this node uses {profile.reliability.name} / "
                 f"{profile.durability.name}")

    if publisher:
        return PublisherEventCallbacks(incompatible_qos=incompatible)
    return SubscriptionEventCallbacks(incompatible_qos=incompatible)


#: Seconds of signs that a latched message should have come (messages of the node that
#: sent it, or its publisher matched) with none taken, after which ``LatchedReader``
#: subscribes again.
LATCHED_RETRY = 2.0


class LatchedReader:
    """A subscription to a latched topic (LATCHED_QOS) that is made again when its message
    should have come and has not: Fast DDS can leave a late-joining reader without the
    latched sample (eProsima/Fast-DDS#3822), and a new reader is sent it afresh.

    ``awaiting()`` notes a sign (say a message of the node that latches it); ``watch()``,
    called every second or so, counts a matched publisher as one. Once signs have gone on
    for ``LATCHED_RETRY`` seconds with nothing taken, the subscription is made again (and
    again every ``LATCHED_RETRY`` seconds while they go on), counted and warned in ``log``
    as ``kind``. ``callback(msg, info)`` if ``with_info``, else ``callback(msg)``; a message
    taken counts whatever the callback makes of it (``taken``), or, with ``wanted``, only if
    ``wanted(msg)`` says it is the one waited for (another run of the publisher's, say, is
    not). ``rearm()``: what was taken is no longer what is waited for, signs count again."""

    def __init__(self, node: Node, msg_type, topic: str, callback, log: FaultLog, kind: str,
                 with_info: bool = False, wanted=None):
        self.node, self.msg_type, self.topic = node, msg_type, topic
        self.log, self.kind = log, kind
        self.taken = False
        self._since: float | None = None
        if with_info:
            def take(msg, info):
                self.taken = self.taken or wanted is None or wanted(msg)
                callback(msg, info)
        else:
            def take(msg):
                self.taken = self.taken or wanted is None or wanted(msg)
                callback(msg)
        self._take = take
        self.sub = self._subscribe()

    def rearm(self) -> None:
        self.taken = False
        self._since = None

    def _subscribe(self):
        return self.node.create_subscription(self.msg_type, self.topic, self._take,
                                             LATCHED_QOS)

    def watch(self) -> None:
        if not self.taken and self.node.count_publishers(self.topic):
            self.awaiting()

    def awaiting(self) -> None:
        if self.taken:
            return
        now = time.monotonic()
        if self._since is None:
            self._since = now
        elif now - self._since >= LATCHED_RETRY:
            self._since = now
            self.node.destroy_subscription(self.sub)
            self.sub = self._subscribe()
            self.log.warn(self.kind, f"{self.topic}: none taken though it should have come "
                                     f"for {LATCHED_RETRY:g} s; subscribed again (a "
                                     "late-joining reader can miss a latched message)")
