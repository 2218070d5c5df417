"""Batched trials without ROS: ``BatchLockStepEnv`` (K env copies, one round of K observations,
one answer of K actions) and ``BatchLearner`` (K learners stepped by one compiled call).

The references: hand-computed rounds on a deterministic toy MDP; single learners
(``TLearner`` & co.) driven with the same observations and one shared generator, drawing in
copy order as ``core/batch._round`` does; and ``run_trial`` on the same model.

Per copy and round, ``_round`` does (and the reference loops below mirror it):
    step > 0:  learn(previous_state, action, state, reward, terminal)  [Dyna-Q: planning draws]
    terminal:  answer END_OF_EPISODE; converged / prefers flags (no draws)
    otherwise: (step == 0: a fresh episode, nothing pending) act(state)  [epsilon draw, then
               the random action or the tie-break draw]
"""

from __future__ import annotations

import numpy as np
import pytest
from tlearn_core import (
    ALGORITHMS,
    LEARNERS,
    DynaQConfig,
    QConfig,
    TConfig,
    TD0Config,
    policy_converged,
    run_trial,
)
from tlearn_core.batch import END_OF_EPISODE, BatchLearner
from tlearn_core.kernels import TABLES_OF, Tables
from tlearn_core.learners import compact
from tlearn_core.lockstep import NO_ACTION, NO_STATE, BatchLockStepEnv
from tlearn_core.models import TabularMDP, balance_beam, solve

FIELDS = ("episode", "step", "state", "reward", "terminal", "previous_state", "action")

#: The tables each algorithm's learner object keeps (names as in ``kernels.Tables``).
TABLES = {name: TABLES_OF[code] for name, code in ALGORITHMS.items()}
CONFIGS = {"t": TConfig(), "q": QConfig(), "dyna": DynaQConfig(planning_steps=3),
           "td0": TD0Config()}


# -- helpers ------------------------------------------------------------------------------


def corridor(rng=None) -> TabularMDP:
    """A deterministic toy: from 1, action 0 ends at 3 (reward 1), action 1 goes to 2; from
    2, action 0 ends at 3 (reward 2), action 1 goes back to 1. State 3 is terminal."""
    P = {1: {0: [(1.0, 3, 1.0, True)], 1: [(1.0, 2, 0.0, False)]},
         2: {0: [(1.0, 3, 2.0, True)], 1: [(1.0, 1, 0.0, False)]},
         3: {0: [(1.0, 3, 0.0, True)], 1: [(1.0, 3, 0.0, True)]}}
    return TabularMDP(name="corridor", P=P, start_state=1, terminal_states=(3,),
                      rng=rng or np.random.default_rng(0))


def snapshot(env: BatchLockStepEnv) -> dict:
    """Everything an answer could change: the round, the per-copy arrays, the generator."""
    return {"round": env.round, **{f: getattr(env, f).copy() for f in FIELDS},
            "rng": env.mdp.rng.bit_generator.state}


def assert_same_snapshot(before: dict, after: dict) -> None:
    assert before["round"] == after["round"]
    for f in FIELDS:
        assert np.array_equal(before[f], after[f]), f"{f} moved: {before[f]} -> {after[f]}"
    assert before["rng"] == after["rng"], "an ignored answer drew from the env's generator"


def assert_copies(env: BatchLockStepEnv, **expected) -> None:
    """Each named per-copy array of ``env`` holds the values given, copy by copy."""
    for name, values in expected.items():
        assert getattr(env, name).tolist() == values, (name, getattr(env, name).tolist(), values)


def observe(env: BatchLockStepEnv) -> dict:
    return {f: getattr(env, f).copy() for f in FIELDS}


def batch_step(learner: BatchLearner, obs: dict, truncated=None):
    return learner.step(obs["previous_state"], obs["action"], obs["state"], obs["reward"],
                        obs["terminal"], obs["step"], truncated)


def reference_round(learners, obs, solution=None, truncated=None):
    """One round through K single learners that share one generator, in copy order, as
    ``_round`` does (a truncated copy: its transition learned as non-terminal, then ended and
    answered as a terminal one). Returns (actions, converged flags at the copies whose
    episode ended)."""
    actions = np.zeros(len(learners), dtype=np.int64)
    flags = {}
    for k, L in enumerate(learners):
        s, terminal = int(obs["state"][k]), bool(obs["terminal"][k])
        if obs["step"][k] > 0:
            L.observe(int(obs["previous_state"][k]), int(obs["action"][k]), s,
                      float(obs["reward"][k]), terminal)
        if terminal or (truncated is not None and truncated[k]):
            L.end_episode()
            actions[k] = END_OF_EPISODE
            if solution is not None:
                flags[k] = policy_converged(L, solution.optimal, solution.check_states)
        else:
            if obs["step"][k] == 0:
                L.end_episode()
            actions[k] = L.select_action(s)
    return actions, flags


def tables_of(learner: BatchLearner, k: int) -> dict[str, np.ndarray]:
    """Copy k's tables of a BatchLearner that its algorithm's learner object keeps, by name,
    the rows cut to the successors seen (``learners.compact``)."""
    return compact({name: getattr(learner.tables, name)[k]
                    for name in TABLES[learner.algorithm]})


def run_until_converged(env: BatchLockStepEnv, learner: BatchLearner, max_rounds: int):
    """Step env and learner together until every copy has reported convergence at the end
    of an episode; returns each copy's steps up to the end of that episode (-1: never)."""
    k = env.copies
    steps = np.zeros(k, dtype=np.int64)
    at_convergence = np.full(k, -1, dtype=np.int64)
    for _ in range(max_rounds):
        obs = observe(env)
        steps += obs["step"] > 0
        actions, conv, _ = batch_step(learner, obs)
        first = obs["terminal"] & conv & (at_convergence < 0)
        at_convergence[first] = steps[first]
        if np.all(at_convergence >= 0):
            break
        assert env.answer(env.round, actions) == "applied"
    return at_convergence, steps


# -- BatchLockStepEnv ----------------------------------------------------------------------


def test_batch_env_first_round_has_every_copy_at_episode_1_step_0_in_the_start_state():
    env = BatchLockStepEnv(balance_beam(2), copies=4)
    assert env.round == 1
    assert env.episode.tolist() == [1] * 4
    assert env.step.tolist() == [0] * 4
    assert env.state.tolist() == [1] * 4
    assert env.reward.tolist() == [0.0] * 4
    assert env.terminal.tolist() == [False] * 4
    assert env.previous_state.tolist() == [NO_STATE] * 4
    assert env.action.tolist() == [NO_ACTION] * 4
    assert env.counts["episodes"] == 4 and env.counts["applied"] == 0


def test_batch_env_rejects_copies_below_one():
    with pytest.raises(ValueError, match="copies"):
        BatchLockStepEnv(balance_beam(2), copies=0)


def test_batch_env_ignores_a_wrong_answer_whole_and_counts_it_by_kind():
    env = BatchLockStepEnv(corridor(), copies=2)
    assert env.answer(1, [0, 1]) == "applied"  # round 2: copy 0 at terminal 3, copy 1 at 2
    assert env.terminal.tolist() == [True, False]
    before = snapshot(env)
    wrong = [(1, [END_OF_EPISODE, 0], "stale"),
             (0, [END_OF_EPISODE, 0], "stale"),
             (3, [END_OF_EPISODE, 0], "future"),
             (2, [END_OF_EPISODE], "wrong_size"),
             (2, [END_OF_EPISODE, 0, 0], "wrong_size"),
             (2, [[END_OF_EPISODE, 0]], "wrong_size"),
             (2, [END_OF_EPISODE, 2], "out_of_range"),  # 2 actions: 0 and 1
             (2, [END_OF_EPISODE, END_OF_EPISODE], "out_of_range"),  # copy 1 is not terminal
             (2, [0, 0], "not_end_of_episode"),  # a real action for the terminal copy 0
             (2, [1, 0], "not_end_of_episode")]
    for round_, actions, kind in wrong:
        assert env.answer(round_, actions) == kind, (round_, actions)
        assert_same_snapshot(before, snapshot(env))
    assert {k: env.counts[k] for k in ("stale", "future", "wrong_size", "out_of_range",
                                       "not_end_of_episode")} == {
        "stale": 2, "future": 1, "wrong_size": 3, "out_of_range": 2, "not_end_of_episode": 2}
    assert env.counts["applied"] == 2 and env.counts["episodes"] == 2  # unchanged by them


def test_batch_env_applied_round_moves_live_copies_and_restarts_terminal_ones():
    env = BatchLockStepEnv(corridor(), copies=2)
    # round 1 -> 2: copy 0 takes 0 (1 -> 3, reward 1, terminal), copy 1 takes 1 (1 -> 2)
    assert env.answer(1, [0, 1]) == "applied"
    assert env.round == 2
    assert_copies(env, episode=[1, 1], step=[1, 1], state=[3, 2], reward=[1.0, 0.0],
                  terminal=[True, False], previous_state=[1, 1], action=[0, 1])
    assert (env.counts["applied"], env.counts["episodes"]) == (2, 2)

    # round 2 -> 3: copy 0 ends its episode and starts episode 2; copy 1 takes 0 (2 -> 3)
    assert env.answer(2, [END_OF_EPISODE, 0]) == "applied"
    assert env.round == 3
    assert_copies(env, episode=[2, 1], step=[0, 2], state=[1, 3], reward=[0.0, 2.0],
                  terminal=[False, True], previous_state=[NO_STATE, 2], action=[NO_ACTION, 0])
    assert (env.counts["applied"], env.counts["episodes"]) == (3, 3)

    # round 3 -> 4: copy 0 takes 1 (1 -> 2); copy 1 restarts
    assert env.answer(3, [1, END_OF_EPISODE]) == "applied"
    assert env.episode.tolist() == [2, 2] and env.step.tolist() == [1, 0]
    assert env.state.tolist() == [2, 1]
    assert env.previous_state.tolist() == [1, NO_STATE] and env.action.tolist() == [1, NO_ACTION]
    assert (env.counts["applied"], env.counts["episodes"]) == (4, 4)

    # round 4 -> 5: both end (2 -> 3 reward 2, 1 -> 3 reward 1); 5 -> 6: both restart
    assert env.answer(4, [0, 0]) == "applied"
    assert env.terminal.tolist() == [True, True] and env.reward.tolist() == [2.0, 1.0]
    assert env.step.tolist() == [2, 1]
    assert env.answer(5, [END_OF_EPISODE, END_OF_EPISODE]) == "applied"
    assert env.round == 6
    assert env.episode.tolist() == [3, 3] and env.step.tolist() == [0, 0]
    assert env.state.tolist() == [1, 1] and env.terminal.tolist() == [False, False]
    # applied counts live copies only: 2 + 1 + 1 + 2 + 0; episodes: 2 first + 4 restarts
    assert (env.counts["applied"], env.counts["episodes"]) == (6, 6)


def test_batch_env_draws_the_copies_outcomes_from_one_generator_in_copy_order():
    seed, copies = 5, 6
    mdp = balance_beam(2, rng=np.random.default_rng(seed))
    env = BatchLockStepEnv(mdp, copies)
    a_star = mdp.a_star  # from state 1: 2 or 3 with probability 1/2 each, one draw per copy
    # copy 2 takes a deterministic action (1 -> 2) and must not draw
    actions = [a_star, a_star, 0, a_star, a_star, a_star]
    assert env.answer(1, actions) == "applied"
    g = np.random.default_rng(seed)
    want = [(2 if g.random() < 0.5 else 3) if a == a_star else 2 for a in actions]
    assert env.state.tolist() == want
    assert env.mdp.rng.bit_generator.state == g.bit_generator.state


# -- BatchLearner equals K independent learners -------------------------------------------


@pytest.mark.parametrize("algorithm", ["t", "q", "dyna", "td0"])
@pytest.mark.parametrize("copies", [1, 5])
def test_batch_learner_equals_single_learners_sharing_one_generator_in_copy_order(
        algorithm, copies):
    mdp = balance_beam(2, rng=np.random.default_rng(100 + copies))
    solution = solve(mdp)
    s_, to, alt = mdp.shift
    shift = (mdp.shift, mdp.actions_reaching(s_, to), mdp.actions_reaching(s_, alt))
    config = CONFIGS[algorithm]
    batch = BatchLearner(algorithm, mdp.n_states, mdp.n_actions, copies, config,
                         rng=np.random.default_rng(7), optimal=solution.optimal,
                         check_states=solution.check_states, shift=shift)
    g = np.random.default_rng(7)
    singles = [LEARNERS[algorithm](mdp.n_states, mdp.n_actions, config, rng=g)
               for _ in range(copies)]
    env = BatchLockStepEnv(mdp, copies)
    ended = 0
    for r in range(400):
        obs = observe(env)
        actions, conv, _ = batch_step(batch, obs)
        want, flags = reference_round(singles, obs, solution)
        assert np.array_equal(actions, want), f"round {r + 1}: {actions} != {want}"
        for k, flag in flags.items():
            assert conv[k] == flag, f"round {r + 1}, copy {k}: converged {conv[k]} != {flag}"
        ended += len(flags)
        assert env.answer(env.round, actions) == "applied"
    assert ended >= 40 * copies  # the run crossed many episode ends
    assert batch.rng.bit_generator.state == g.bit_generator.state, "different numbers of draws"
    for k, single in enumerate(singles):
        mine, theirs = tables_of(batch, k), compact(single.tables)
        for name in TABLES[algorithm]:
            assert np.array_equal(mine[name], theirs[name]), (
                f"copy {k}: table {name} differs from the single learner's")


@pytest.mark.parametrize("algorithm", ["t", "q"])
def test_one_batch_copy_with_the_env_on_the_same_generator_reproduces_run_trial(algorithm):
    """With K=1 and env and learner on one generator, the draws come in run_trial's order
    (act, env outcome, learn): the same trial, step for step."""
    seed = 3
    reference = run_trial(algorithm, balance_beam(2), solve(balance_beam(2)), seed=seed)
    assert reference.converged
    g = np.random.default_rng(seed)
    mdp = balance_beam(2, rng=g)
    solution = solve(mdp)
    batch = BatchLearner(algorithm, mdp.n_states, mdp.n_actions, 1, rng=g,
                         optimal=solution.optimal, check_states=solution.check_states)
    env = BatchLockStepEnv(mdp, 1)
    at_convergence, _ = run_until_converged(env, batch, max_rounds=10 * reference.steps)
    assert at_convergence[0] == reference.steps
    mine = tables_of(batch, 0)
    for name, table in reference.tables.items():
        assert np.array_equal(mine[name], table), name


# -- a whole batched run against run_trial ----------------------------------------------------


def test_batched_t_run_converges_in_every_copy_like_run_trial():
    mdp_for_trials = balance_beam(2)
    solution = solve(mdp_for_trials)
    trial_steps = np.array([run_trial("t", mdp_for_trials, solution, seed=s).steps
                            for s in range(40)])
    batched = []
    for group in range(2):  # 2 groups of K = 20 copies: 40 trials
        mdp = balance_beam(2, rng=np.random.default_rng(1000 + group))
        env = BatchLockStepEnv(mdp, 20)
        learner = BatchLearner("t", mdp.n_states, mdp.n_actions, 20,
                               rng=np.random.default_rng(2000 + group),
                               optimal=solution.optimal, check_states=solution.check_states)
        at_convergence, steps = run_until_converged(env, learner, max_rounds=200_000)
        assert np.all(at_convergence > 0), f"copies never converged: {at_convergence}"
        assert env.counts["applied"] == steps.sum()  # every applied step was learned once
        batched.extend(at_convergence.tolist())
    batched = np.array(batched)
    ratio = batched.mean() / trial_steps.mean()
    assert 1 / 1.35 <= ratio <= 1.35, (
        f"mean steps to convergence: batched {batched.mean():.0f}, "
        f"run_trial {trial_steps.mean():.0f}")
    # and the spreads are alike (loose: a factor of 2 between standard deviations)
    assert 0.5 <= batched.std() / trial_steps.std() <= 2.0


# -- BatchLearner.step input checks ---------------------------------------------------------


def started_learner(copies=3):
    """A T batch learner that has learned a few steps (so its tables are not all zero)."""
    learner = BatchLearner("t", 16, 5, copies, rng=np.random.default_rng(1))
    first = learner.step([NO_STATE] * copies, [NO_ACTION] * copies, [1] * copies,
                         [0.0] * copies, [False] * copies, [0] * copies)[0]
    learner.step([1] * copies, first, [2 if a < 2 else 3 for a in first], [0.0] * copies,
                 [False] * copies, [1] * copies)
    return learner


def good_round(copies=3) -> dict:
    return {"previous_state": [1] * copies, "action": [0] * copies, "state": [2] * copies,
            "reward": [0.0] * copies, "terminal": [False] * copies, "step": [1] * copies}


BAD_ROUNDS = {
    "state_list_too_short": ("state", [2, 2], "entries"),
    "reward_list_too_long": ("reward", [0.0] * 4, "entries"),
    "step_a_scalar": ("step", 1, "entries"),
    "state_above_n_states": ("state", [2, 17, 2], "state is out of range"),
    "state_zero": ("state", [2, 2, 0], "state is out of range"),
    "previous_state_out_of_range": ("previous_state", [1, 0, 1], "previous_state"),
    "action_out_of_range": ("action", [0, 5, 0], "action"),
    "action_negative_after_a_step": ("action", [0, 0, -1], "action"),
    "reward_nan": ("reward", [0.0, float("nan"), 0.0], "NaN"),
    "reward_infinite": ("reward", [float("inf"), 0.0, 0.0], "infinite"),
}


@pytest.mark.parametrize("case", sorted(BAD_ROUNDS))
def test_batch_learner_step_rejects_bad_input_and_changes_no_table(case):
    field, value, message = BAD_ROUNDS[case]
    learner = started_learner()
    before = [t.copy() for t in learner.tables]
    rng_before = learner.rng.bit_generator.state
    inputs = dict(good_round(), **{field: value})
    with pytest.raises(ValueError, match=message):
        learner.step(**inputs)
    for name, old, new in zip(Tables._fields, before, learner.tables):
        assert np.array_equal(old, new), f"table {name} changed on a rejected round"
    assert learner.rng.bit_generator.state == rng_before


def test_batch_learner_rejects_an_unknown_algorithm_and_zero_copies():
    with pytest.raises(ValueError, match="unknown algorithm"):
        BatchLearner("sarsa", 16, 5, 2)
    with pytest.raises(ValueError, match="copies"):
        BatchLearner("t", 16, 5, 0)


# -- time limits, and rows that grow --------------------------------------------------------


@pytest.mark.parametrize("algorithm", ["t", "q", "dyna", "td0"])
def test_a_truncated_copy_learns_as_non_terminal_and_is_answered_as_a_terminal_one(algorithm):
    """Copies cut by a time limit (every 3rd step of the env, here) learn their transition as
    a non-terminal one (bootstrapping), get ``END_OF_EPISODE`` and the flags, and start a
    new episode: the batch learner equals single learners driven so, draw for draw."""
    copies, limit = 4, 3
    mdp = balance_beam(2, rng=np.random.default_rng(11))
    solution = solve(mdp)
    config = CONFIGS[algorithm]
    batch = BatchLearner(algorithm, mdp.n_states, mdp.n_actions, copies, config,
                         rng=np.random.default_rng(5), optimal=solution.optimal,
                         check_states=solution.check_states)
    g = np.random.default_rng(5)
    singles = [LEARNERS[algorithm](mdp.n_states, mdp.n_actions, config, rng=g)
               for _ in range(copies)]
    # K copies of the env, each cut after ``limit`` steps (BatchLockStepEnv has no limit)
    obs = {"episode": np.ones(copies, dtype=np.int64),
           "step": np.zeros(copies, dtype=np.int64),
           "state": np.full(copies, mdp.start_state, dtype=np.int64),
           "reward": np.zeros(copies), "terminal": np.zeros(copies, dtype=bool),
           "previous_state": np.full(copies, NO_STATE, dtype=np.int64),
           "action": np.full(copies, NO_ACTION, dtype=np.int64)}
    cut = 0
    for r in range(300):
        truncated = (obs["step"] == limit) & ~obs["terminal"]
        actions, conv, _ = batch_step(batch, obs, truncated)
        want, flags = reference_round(singles, obs, solution, truncated)
        assert np.array_equal(actions, want), f"round {r + 1}: {actions} != {want}"
        for k, flag in flags.items():
            assert conv[k] == flag
        cut += int(truncated.sum())
        for k, a in enumerate(actions):
            if a == END_OF_EPISODE:
                obs["episode"][k] += 1
                obs["step"][k], obs["state"][k], obs["reward"][k] = 0, mdp.start_state, 0.0
                obs["terminal"][k] = False
                obs["previous_state"][k], obs["action"][k] = NO_STATE, NO_ACTION
                continue
            mdp.state = int(obs["state"][k])
            s2, reward, terminal, _, _ = mdp.step(int(a))
            obs["previous_state"][k], obs["action"][k] = obs["state"][k], a
            obs["state"][k], obs["reward"][k], obs["terminal"][k] = s2, reward, terminal
            obs["step"][k] += 1
    assert cut > 20
    for k, single in enumerate(singles):
        mine, theirs = tables_of(batch, k), compact(single.tables)
        for name in TABLES[algorithm]:
            assert np.array_equal(mine[name], theirs[name]), (k, name)


@pytest.mark.parametrize("algorithm", ["t", "dyna", "td0"])
def test_batch_rows_grow_when_full_and_the_round_resumes_where_it_stopped(algorithm):
    """Copies with room for 1 successor per state widen their rows as they meet more (every
    copy at once, the round resumed at the copy whose row was full): the same actions and
    tables as copies with room for every state from the start."""
    mdp = balance_beam(2, rng=np.random.default_rng(3))
    narrow, wide = (BatchLearner(algorithm, mdp.n_states, mdp.n_actions, 3,
                                 CONFIGS[algorithm], rng=np.random.default_rng(8),
                                 successors=n) for n in (1, mdp.n_states))
    env = BatchLockStepEnv(mdp, 3)
    for _ in range(500):
        obs = observe(env)
        actions = batch_step(narrow, obs)[0]
        assert np.array_equal(actions, batch_step(wide, obs)[0])
        assert env.answer(env.round, actions) == "applied"
    assert 1 < narrow.slots < mdp.n_states and wide.slots == mdp.n_states
    assert narrow.rng.bit_generator.state == wide.rng.bit_generator.state
    for k in range(3):
        mine, theirs = tables_of(narrow, k), tables_of(wide, k)
        for name in TABLES[algorithm]:
            assert np.array_equal(mine[name], theirs[name]), (k, name)
