"""``tlearn_ros.qos``: a learner's reports (``episode_stats``, published with STATS_QOS) are
kept for a subscriber that matches later, and a volatile subscriber still gets the new ones;
a ``LatchedReader`` counts as taken only what it waits for."""

from __future__ import annotations

import pytest
from ros_helpers import collect
from std_msgs.msg import String
from tlearn_msgs.msg import EpisodeStats
from tlearn_ros import fault_log, qos


@pytest.mark.parametrize("late_qos", ["STATS_QOS", "ALL_REPORTS_QOS"])
def test_reports_published_before_a_subscriber_matched_are_kept(ros, late_qos):
    learner = ros.node("learner")
    pub = learner.create_publisher(EpisodeStats, "episode_stats", qos.STATS_QOS)
    for episode in range(1, 6):  # nobody listens yet
        pub.publish(EpisodeStats(episode=episode, policy_converged=EpisodeStats.UNKNOWN))
    probe = ros.node("probe")
    late = collect(probe, EpisodeStats, "episode_stats", getattr(qos, late_qos))
    volatile = collect(probe, EpisodeStats, "episode_stats", qos.RECORD_QOS)
    ros.spin_until(lambda: len(late) >= 5, 10.0, "the 5 reports published before")
    ros.spin_until(lambda: pub.get_subscription_count() == 2, 10.0, "both subscriptions")
    pub.publish(EpisodeStats(episode=6))
    ros.spin_until(lambda: len(late) >= 6 and volatile, 10.0, "the next report on both")
    assert [m.episode for m in late] == [1, 2, 3, 4, 5, 6]
    assert [m.episode for m in volatile] == [6]  # compatible: gets what comes after it matched


def test_the_kept_reports_are_the_last_stats_kept():
    assert qos.STATS_QOS.depth == qos.STATS_KEPT >= 100
    assert qos.STATS_QOS.durability == qos.LATCHED_QOS.durability
    assert qos.STATS_QOS.reliability == qos.RECORD_QOS.reliability


def test_a_latched_reader_with_wanted_counts_only_what_it_waits_for(ros, monkeypatch):
    """With ``wanted``, a message that is not the one waited for reaches the callback but
    leaves the reader waiting (and subscribing again after LATCHED_RETRY of signs); the one
    waited for ends that; ``rearm()`` makes it wait again."""
    monkeypatch.setattr(qos, "LATCHED_RETRY", 0.0)
    node = ros.node("reader")
    got = []
    reader = qos.LatchedReader(node, String, "latched", got.append,
                               fault_log.FaultLog(node, timer=False), "latched_missed",
                               wanted=lambda msg: msg.data == "wanted")
    pub = ros.node("writer").create_publisher(String, "latched", qos.LATCHED_QOS)
    pub.publish(String(data="other"))
    ros.spin_until(lambda: got, 10.0, "the first message")
    assert not reader.taken
    first = reader.sub
    reader.awaiting()
    reader.awaiting()  # signs for LATCHED_RETRY (0 s here) with nothing wanted taken
    assert reader.sub is not first and reader.log.counts["latched_missed"] == 1
    pub.publish(String(data="wanted"))
    ros.spin_until(lambda: reader.taken, 10.0, "the message waited for")
    reader.awaiting()
    reader.awaiting()
    assert reader.log.counts["latched_missed"] == 1  # it has what it waits for
    reader.rearm()
    assert not reader.taken
    reader.awaiting()
    reader.awaiting()
    assert reader.log.counts["latched_missed"] == 2
