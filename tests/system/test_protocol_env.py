"""An env written against the protocol as documented, not with this project's env code
(tests/support/protocol_env.py: rclpy and tlearn_msgs only), drives the installed t_learner
to a converged greedy policy on a model of its own, published with its own
ConvergenceReference: re-sends with fresh stamps (answers dropped on purpose) and truncated
episodes included, and no step learned twice."""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import pytest
from ros_helpers import assert_judged_once_referenced, collect
from tlearn_msgs.msg import EpisodeStats
from tlearn_ros import qos

SCRIPT = Path(__file__).resolve().parents[1] / "support" / "protocol_env.py"
ENDED = re.compile(r"^episode (\d+): (\d+) steps, (terminal|truncated)$", re.M)
SUMMARY = re.compile(r"applied (\d+) steps in (\d+) episodes; dropped (\d+) answers; "
                     r"re-sent (\d+) observations")


@pytest.mark.timeout(150)
def test_an_env_written_from_the_protocol_drives_t_learner_to_convergence(ros, procs):
    started = time.monotonic()
    stats = collect(ros.node("watcher"), EpisodeStats, "episode_stats", qos.RECORD_QOS)
    learner = procs.start("tlearn_agent", "t_learner", params={"seed": 3})
    # every episode reported: episode_stats flow only to matched subscribers
    ros.wait_matched(stats.subscription)
    env = procs.spawn([sys.executable, str(SCRIPT), "--seed", "3", "--drop-every", "40",
                       "--ros-args", "-r", "__node:=env"], "protocol_env")

    def converged():
        for proc in (env, learner):
            assert proc.running(), f"{proc.label} died:\n{proc.log()}"
        return next((m for m in stats if m.policy_converged == EpisodeStats.CONVERGED), None)

    last = ros.spin_until(converged, 100.0, "t_learner's policy_converged 'true'")
    seconds = time.monotonic() - started
    ros.spin_until(lambda: stats[-1].episode > last.episode + 5, 20.0, "5 episodes more")
    procs.stop_all()
    log = env.log()
    summary = SUMMARY.search(log)
    assert summary, log[-2000:]
    applied, episodes, dropped, resent = (int(x) for x in summary.groups())
    print(f"\nprotocol env: t_learner converged after {seconds:.1f} s, episode {last.episode}"
          f" ({last.total_steps} steps); env applied {applied} steps in {episodes} episodes, "
          f"dropped {dropped} answers, re-sent {resent} observations")
    assert dropped >= 1 and resent >= dropped, "no answer was dropped: nothing was re-sent"

    ended = {int(e): (int(s), kind) for e, s, kind in ENDED.findall(log)}
    truncated = [e for e, (_, kind) in ended.items() if kind == "truncated"]
    assert truncated, "no episode was truncated: the test does not test truncation"
    # what the learner reports, episode by episode, is what the env ran: no step learned
    # twice (a re-sent observation taken again would count one more), none lost
    total = 0
    mine = {m.episode: m for m in stats}
    for episode in sorted(ended):
        steps, kind = ended[episode]
        total += steps
        assert episode in mine or episode > last.episode + 5, f"episode {episode} unreported"
        if episode in mine:
            m = mine[episode]
            assert (m.steps, m.truncated, m.total_steps) == (steps, kind == "truncated",
                                                             total), (episode, m, ended[episode])
    assert any(mine[e].truncated for e in truncated if e in mine), \
        "no truncated episode was reported as truncated"
    assert_judged_once_referenced(stats)


@pytest.mark.timeout(60)
def test_an_env_that_publishes_no_reference_gets_unknown(ros, procs):
    """No convergence_reference (a robot's env, which does not know its model): the learner
    learns and reports, and its policy_converged is "unknown", not "false"."""
    stats = collect(ros.node("watcher"), EpisodeStats, "episode_stats", qos.RECORD_QOS)
    env = procs.spawn([sys.executable, str(SCRIPT), "--no-reference", "--ros-args", "-r",
                       "__node:=env"], "protocol_env")
    learner = procs.start("tlearn_agent", "t_learner", params={"seed": 1})

    def twenty():
        for proc in (env, learner):
            assert proc.running(), f"{proc.label} died:\n{proc.log()}"
        return len(stats) >= 20

    ros.spin_until(twenty, 40.0, "20 episode_stats")
    assert {m.policy_converged for m in stats} == {EpisodeStats.UNKNOWN}
    assert stats[-1].total_steps > stats[0].total_steps
