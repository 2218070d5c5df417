"""The QoS profiles of tlearn's topics, and what a node does with them: report a
mismatch, and give its subscribers time to receive a last message."""

from __future__ import annotations

from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .fault_log import FaultLog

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


def linger(publisher, seconds: float = LINGER) -> None:
    """Give the subscribers of ``publisher`` up to ``seconds`` to receive what it published
    last, before the node goes: a process that exits at once after a publish loses that
    message now and then. Returns as soon as every subscriber has acknowledged it (at once
    without subscribers); the acknowledgements often come later, at the DDS's next
    heartbeat, so this usually takes all of ``seconds`` when someone listens."""
    publisher.wait_for_all_acked(Duration(seconds=seconds))


def qos_events(node: Node, topic: str, log: FaultLog, publisher: bool):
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
