"""``tlearn_ros.qos``: a learner's reports (``episode_stats``, published with STATS_QOS) are
kept for a subscriber that matches later, and a volatile subscriber still gets the new ones."""

from __future__ import annotations

import pytest
from ros_helpers import collect
from tlearn_msgs.msg import EpisodeStats
from tlearn_ros import qos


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
