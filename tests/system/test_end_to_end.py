"""End to end over topics: the installed executables as separate processes learn the
balance beam with n = 4 (9 actions) until the agent's EpisodeStats report
policy_converged "true" (judged against the env's convergence_reference), within a bounded
time.

Seeds are fixed on every node, so each run takes the same episodes to converge (the
lock-step protocol makes the run independent of timing); only the wall time varies. The
bounds are about 3x the time measured on the 2-core development machine, from process start
(start-up and discovery included; about 1 to 4 s of it):
    env + t_learner, seed 1:                    9 to 16 s (single), 6 s (events executor)
    env + t_learner(act:=false) + skill_controller, seed 2:   9 to 15 s
    env + q_learner, seed 1:                   25 s (about 4,400 episodes, 30,000 steps)
Q-learning stays at n = 4: it converges well within 90 s at the measured speed.
"""

from __future__ import annotations

import time

import pytest
from ros_helpers import assert_judged_once_referenced, collect
from tlearn_msgs.msg import Action, EpisodeStats


def run_until_converged(ros, procs, agent: str, bound: float, record_property) -> EpisodeStats:
    """Spin until ``agent`` publishes EpisodeStats with policy_converged "true"; returns it
(the ones before it say "false": the env publishes its reference)."""
    started = time.monotonic()
    probe = ros.node("watcher")
    stats = collect(probe, EpisodeStats, "episode_stats")

    def converged():
        for proc in procs.started:
            assert proc.running(), f"{proc.label} died:\n{proc.log()}"
        return next((m for m in stats if m.agent == agent
                     and m.policy_converged == EpisodeStats.CONVERGED), None)

    last = ros.spin_until(converged, bound, f"{agent}'s policy_converged (bound {bound:g} s)")
    elapsed = time.monotonic() - started
    mine = [(t, m) for t, m in zip(stats.times, stats) if m.agent == agent]
    (t0, first), t1 = mine[0], stats.times[stats.index(last)]
    rate = (last.total_steps - first.total_steps) / max(t1 - t0, 1e-9)
    record_property("seconds_to_converge", round(elapsed, 2))
    record_property("episodes_to_converge", last.episode)
    print(f"\n{agent}: policy_converged after {elapsed:.1f} s (bound {bound:g} s): episode "
          f"{last.episode}, {last.total_steps} steps, {rate:.0f} steps/s")
    assert last.final_state in (14, 15, 16) and last.total_steps >= last.episode
    assert_judged_once_referenced(stats)
    return last


@pytest.mark.timeout(90)
@pytest.mark.parametrize("executor", ["single", "events"])
def test_t_learner_converges(ros, procs, record_property, executor):
    procs.start("tlearn_env", "env_node", params={"n": 4, "seed": 1, "executor": executor})
    procs.start("tlearn_agent", "t_learner", params={"seed": 1, "executor": executor})
    run_until_converged(ros, procs, "t_learner", 45.0, record_property)


@pytest.mark.timeout(90)
def test_skill_controller_converges_on_t_learner_goals(ros, procs, record_property):
    actions = collect(ros.node("actions"), Action, "action")
    procs.start("tlearn_env", "env_node", params={"n": 4, "seed": 2})
    procs.start("tlearn_agent", "t_learner", params={"seed": 2, "act": False})
    procs.start("tlearn_agent", "skill_controller", params={"seed": 2})
    run_until_converged(ros, procs, "skill_controller", 45.0, record_property)
    # the pair can converge before this subscriber is discovered; it goes on answering
    ros.spin_until(lambda: len(actions) >= 100, 15.0, "100 actions seen here")
    assert actions and {m.agent for m in actions} == {"skill_controller"}, \
        "with act:=false only the skill controller answers the env"


@pytest.mark.timeout(120)
def test_q_learner_converges(ros, procs, record_property):
    procs.start("tlearn_env", "env_node", params={"n": 4, "seed": 1})
    procs.start("tlearn_agent", "q_learner", params={"seed": 1})
    run_until_converged(ros, procs, "q_learner", 75.0, record_property)
