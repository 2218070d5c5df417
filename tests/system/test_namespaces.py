"""Two env + learner pairs in their own namespaces (``-r __ns:=...``), as four processes on
one domain, do not cross-talk."""

from __future__ import annotations

import pytest
from ros_helpers import collect, key
from tlearn_msgs.msg import Action, EpisodeStats, Observation

PAIRS = {"/t_learning": "t_learner", "/q_learning": "q_learner"}


@pytest.mark.timeout(60)
def test_namespaced_pairs_do_not_cross_talk(ros, procs):
    for seed, (namespace, learner) in enumerate(PAIRS.items(), start=1):
        procs.start("tlearn_env", "env_node", namespace=namespace, params={"n": 4, "seed": seed})
        procs.start("tlearn_agent", learner, namespace=namespace, params={"seed": seed})
    probe = ros.node("watcher")
    seen = {ns: {"obs": collect(probe, Observation, f"{ns}/observation"),
                 "act": collect(probe, Action, f"{ns}/action"),
                 "stats": collect(probe, EpisodeStats, f"{ns}/episode_stats")}
            for ns in PAIRS}
    ros.spin_until(lambda: all(len(s["obs"]) >= 300 and len(s["act"]) >= 300
                               and len(s["stats"]) >= 3 for s in seen.values()), 40.0,
                   "300 steps and 3 episodes in both namespaces")
    # nothing was published on the names the nodes would have without a namespace
    for topic in ("/observation", "/action", "/env_spec", "/episode_stats"):
        assert probe.count_publishers(topic) == 0, f"someone publishes on {topic}"

    for ns, learner in PAIRS.items():
        # the graph: one publisher of actions (this namespace's learner) and one of
        # observations (this namespace's env)
        publishers = probe.get_publishers_info_by_topic(f"{ns}/action")
        assert [(p.node_name, p.node_namespace) for p in publishers] == [(learner, ns)]
        publishers = probe.get_publishers_info_by_topic(f"{ns}/observation")
        assert [(p.node_name, p.node_namespace) for p in publishers] == [("env", ns)]
        subscribers = {(s.node_name, s.node_namespace)
                       for s in probe.get_subscriptions_info_by_topic(f"{ns}/action")}
        assert subscribers == {("env", ns), ("watcher", "/")}, subscribers

        actions, observations = seen[ns]["act"], seen[ns]["obs"]
        assert {m.agent for m in actions} == {learner}
        assert {m.agent for m in seen[ns]["stats"]} == {learner}
        # every step this env took was its own learner's answer
        answer = {key(m): m.action for m in actions}
        matched = 0
        for m in observations:
            if m.step > 0 and (m.episode, m.step - 1) in answer:
                assert m.action == answer[(m.episode, m.step - 1)], (ns, m)
                matched += 1
        assert matched >= 100, f"only {matched} observations of {ns} matched an answer"
