"""The QoS profiles of tlearn's topics, and what a node does with them: report a
mismatch, and give its subscribers time to receive a last message."""

from __future__ import annotations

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
