"""The env side of the lock-step protocol (``tlearn_core.lockstep.LockStepEnv``): it applies
only the answer to its current observation, takes the next episode's first action as the
answer to a terminal one (if the start is certain), and truncates at its step limit.
"""

from __future__ import annotations

import numpy as np
import pytest
from core_helpers import run_to_terminal
from tlearn_core.lockstep import END_OF_EPISODE, BatchLockStepEnv, LockStepEnv, Obs
from tlearn_core.models import TabularMDP, balance_beam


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


def chain(start=1) -> TabularMDP:
    """States 1 .. 3, 3 terminal: action 0 stays (reward 0), action 1 moves on (reward 1)."""
    P = {s: {0: [(1.0, s, 0.0, False)], 1: [(1.0, s + 1, 1.0, s + 1 == 3)]} for s in (1, 2)}
    P[3] = {0: [(1.0, 3, 0.0, True)], 1: [(1.0, 3, 0.0, True)]}
    return TabularMDP("chain", P, start, (3,), rng=np.random.default_rng(0))


def test_the_step_limit_truncates_and_the_cut_steps_action_is_never_applied():
    env = LockStepEnv(chain(), max_episode_steps=2, incarnation=7)
    assert env.current == Obs(1, 0, 1, incarnation=7)
    assert env.answer(1, 0, 0, "a")[0] == "applied"
    verdict, cur = env.answer(1, 1, 0, "a")
    assert verdict == "applied"
    assert (cur.step, cur.state, cur.terminal, cur.truncated) == (2, 1, False, True)
    assert cur.incarnation == 7 and cur.identity == (7, 1, 2)
    applied = env.counts["applied"]
    for action in (0, 1):  # an action for the cut step: ignored, nothing applied
        assert env.answer(1, 2, action, "a") == ("not_end_of_episode", cur)
    assert env.counts["applied"] == applied
    # the start is certain: the next episode's first action is an answer too
    verdict, cur = env.answer(2, 0, 1, "a")
    assert verdict == "first_action"
    assert (cur.episode, cur.step, cur.state, cur.previous_state, cur.incarnation) == \
        (2, 1, 2, 1, 7)
    # a terminal observation at the limit is terminal, not truncated
    verdict, cur = env.answer(2, 1, 1, "a")
    assert (cur.step, cur.terminal, cur.truncated) == (2, True, False)
    assert env.answer(2, 2, END_OF_EPISODE, "a")[1] == Obs(3, 0, 1, incarnation=7)


def test_without_a_step_limit_nothing_is_truncated():
    env = LockStepEnv(chain())
    for step in range(500):
        verdict, cur = env.answer(1, step, 0, "a")
        assert verdict == "applied" and not cur.truncated
    with pytest.raises(ValueError, match="max_episode_steps"):
        LockStepEnv(chain(), max_episode_steps=-1)


def test_a_start_distribution_is_drawn_and_takes_no_first_action():
    mdp = chain(start={1: 0.25, 2: 0.75})
    env = LockStepEnv(mdp, max_episode_steps=1, incarnation=3)
    starts = []
    for _ in range(400):
        cur = env.current
        starts.append(cur.state)
        assert cur.step == 0 and cur.incarnation == 3
        verdict, cur = env.answer(cur.episode, 0, 0, "a")
        assert verdict == "applied" and cur.truncated
        # no certain start: the next episode's first action is not an answer
        assert env.answer(cur.episode + 1, 0, 0, "a")[0] == "future"
        assert env.answer(cur.episode, 1, END_OF_EPISODE, "a")[0] == "next_episode"
    assert set(starts) == {1, 2}
    assert 0.15 < starts.count(1) / len(starts) < 0.35
    assert env.counts.get("first_action", 0) == 0


def test_the_batch_env_truncates_each_copy_at_the_limit_and_draws_starts():
    mdp = chain(start={1: 0.5, 2: 0.5})
    env = BatchLockStepEnv(mdp, 4, max_episode_steps=2, incarnation=9)
    assert env.incarnation == 9 and not env.truncated.any()
    starts = list(env.state)
    stay = np.zeros(4, dtype=np.int64)
    assert env.answer(1, stay) == "applied"
    assert not env.truncated.any() and (env.step == 1).all()
    assert env.answer(2, stay) == "applied"
    assert env.truncated.all() and not env.terminal.any() and (env.step == 2).all()
    before = (env.state.copy(), env.round, dict(env.counts))
    # an action for a cut copy: the answer is refused whole
    assert env.answer(3, np.array([END_OF_EPISODE, END_OF_EPISODE, END_OF_EPISODE, 0])) == \
        "not_end_of_episode"
    assert (env.state == before[0]).all() and env.round == before[1]
    assert env.answer(3, np.full(4, END_OF_EPISODE)) == "applied"
    assert (env.episode == 2).all() and (env.step == 0).all() and not env.truncated.any()
    for _ in range(100):
        starts += list(env.state)
        env.answer(env.round, stay)
        env.answer(env.round, stay)
        env.answer(env.round, np.full(4, END_OF_EPISODE))
    assert set(starts) == {1, 2}
    assert env.counts["episodes"] == 4 * 102
