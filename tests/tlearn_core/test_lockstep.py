"""The env side of the lock-step protocol (``tlearn_core.lockstep.LockStepEnv``): it applies
only the answer to its current observation, and takes the next episode's first action as the
answer to a terminal one.
"""

from __future__ import annotations

import numpy as np
import pytest
from core_helpers import run_to_terminal
from tlearn_core.lockstep import END_OF_EPISODE, LockStepEnv
from tlearn_core.models import balance_beam


def test_env_takes_end_of_episode_then_publishes_step_0():
    env = LockStepEnv(balance_beam(2, rng=np.random.default_rng(0)))
    end = run_to_terminal(env)
    verdict, cur = env.answer(end.episode, end.step, END_OF_EPISODE, "a")
    assert verdict == "next_episode"
    assert (cur.episode, cur.step, cur.state) == (end.episode + 1, 0, env.mdp.start_state)


def test_env_takes_the_first_action_of_the_next_episode_as_the_answer():
    env = LockStepEnv(balance_beam(2, rng=np.random.default_rng(0)))
    end = run_to_terminal(env)
    applied = env.counts["applied"]
    verdict, cur = env.answer(end.episode + 1, 0, 3, "a")
    assert verdict == "first_action"
    assert (cur.episode, cur.step) == (end.episode + 1, 1)
    assert (cur.previous_state, cur.action) == (env.mdp.start_state, 3)
    assert env.counts["applied"] == applied + 1
    assert env.counts["next_episode"] == env.counts["first_action"] == 1
    assert env.counts["episodes"] == 2
    # the same answer again is stale: the episode has moved on
    assert env.answer(end.episode + 1, 0, 3, "a")[0] == "stale"


@pytest.mark.parametrize("answer, verdict", [
    ((1, 0, 9), "out_of_range"),          # balance_beam(2) has 5 actions
    ((1, 0, -1), "out_of_range"),
    ((2, 0, 0), "future"),                # two episodes ahead
])
def test_env_refuses_a_bad_first_action_and_changes_nothing(answer, verdict):
    env = LockStepEnv(balance_beam(2, rng=np.random.default_rng(0)))
    end = run_to_terminal(env)
    episode, step, action = answer
    before = (env.current, dict(env.counts))
    assert env.answer(end.episode + episode, step, action, "a")[0] == verdict
    assert env.current == before[0]
    assert {k: v for k, v in env.counts.items() if k != verdict} == {
        k: v for k, v in before[1].items() if k != verdict}


def test_env_refuses_a_first_action_from_another_agent():
    env = LockStepEnv(balance_beam(2, rng=np.random.default_rng(0)))
    end = run_to_terminal(env)
    assert env.answer(end.episode + 1, 0, 0, "b")[0] == "other_agent"
    assert env.current == end
