"""The compiled trial loop (trial.run_trial) and the learner objects driven step by step are
the same computation: same kernels, same random draws in the same order.

Python side, per step (as trial._run): learner.select_action(s) [rng.random() for epsilon,
maybe rng.integers for the random action, else rng.integers for a tie], mdp.step(a)
[rng.random() if the outcome is stochastic], learner.observe(...) [Dyna-Q: planning draws];
at a terminal state mdp.reset() (no seed) and learner.end_episode(); the compiled loop then
checks convergence without drawing. Both sides share ONE generator np.random.default_rng(seed).
"""

from __future__ import annotations

import numpy as np
import pytest
from core_helpers import drive
from tlearn_core import (
    DynaQConfig,
    DynaQLearner,
    Learner,
    QConfig,
    QLearner,
    TConfig,
    TD0Config,
    TD0Learner,
    TLearner,
    run_trial,
)
from tlearn_core import kernels as k
from tlearn_core.learners import compact
from tlearn_core.models import balance_beam, solve

CASES = {
    "t": ("t", TLearner, TConfig()),
    "t_on_policy": ("t", TLearner, TConfig(on_policy=True)),
    "q": ("q", QLearner, QConfig()),
    "q_optimistic": ("q", QLearner, QConfig(q_init=0.5)),
    "dyna": ("dyna", DynaQLearner, DynaQConfig(planning_steps=5)),
    "td0": ("td0", TD0Learner, TD0Config()),
}


def assert_same_tables(learner, result, case=""):
    """The learner's tables equal the trial's (rows cut to the successors seen in both)."""
    mine = compact(learner.tables)
    assert set(mine) == set(result.tables)
    for name, table in mine.items():
        assert np.array_equal(table, result.tables[name]), f"{case}: table {name} differs"


def replay(cls, config, mdp_builder, seed, steps, on_episode_end=None):
    g = np.random.default_rng(seed)
    mdp = mdp_builder(g)
    L = cls(mdp.n_states, mdp.n_actions, config, rng=g)
    episodes = drive(L, mdp, steps, on_episode_end=on_episode_end)
    return L, episodes, mdp


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("case", sorted(CASES))
def test_compiled_trial_equals_learner_driven_step_by_step(case, seed):
    algo, cls, config = CASES[case]
    mdp = balance_beam(3)
    result = run_trial(algo, mdp, solve(mdp), config, seed=seed, max_steps=200_000)
    assert result.converged
    L, episodes, _ = replay(cls, config, lambda g: balance_beam(3, rng=g), seed, result.steps)
    assert episodes == result.episodes
    assert_same_tables(L, result, case)


@pytest.mark.parametrize("case", ["t", "t_on_policy", "q", "dyna", "td0"])
def test_compiled_trial_equals_learner_when_the_budget_ends_mid_episode(case):
    algo, cls, config = CASES[case]
    mdp = balance_beam(3)
    budget = 999  # ends inside an episode for each case with seed 11 (checked below)
    result = run_trial(algo, mdp, solve(mdp), config, seed=11, max_steps=budget)
    assert not result.converged and result.steps == budget
    L, episodes, env = replay(cls, config, lambda g: balance_beam(3, rng=g), 11, budget)
    assert env.state != env.start_state  # the budget did end inside an episode
    assert episodes == result.episodes
    assert_same_tables(L, result, case)


def converged_now(L, solution):
    """The project's convergence check from the learner side: every tied-best greedy action
    is optimal in each check state."""
    return all(solution.optimal[s][L.greedy_actions(s)].all() for s in solution.check_states)


@pytest.mark.parametrize("case", ["t", "q", "td0"])
def test_compiled_trial_stops_at_the_first_episode_end_where_the_policy_is_optimal(case):
    algo, cls, config = CASES[case]
    mdp = balance_beam(2)
    sol = solve(mdp)
    result = run_trial(algo, mdp, sol, config, seed=3, max_steps=200_000)
    assert result.converged
    holder = {}
    ends = []

    def check(step):
        if converged_now(holder["L"], sol):
            ends.append(step)

    g = np.random.default_rng(3)
    env = balance_beam(2, rng=g)
    holder["L"] = cls(env.n_states, env.n_actions, config, rng=g)
    drive(holder["L"], env, result.steps, on_episode_end=check)
    assert ends and ends[0] == result.steps



@pytest.mark.parametrize("at_the_end", ["end_and_start", "step"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_compiled_step_equals_observe_then_select_action(case, at_the_end):
    """``Learner.step`` (one compiled call, what the learner nodes use) picks the same
    actions and learns the same tables as ``observe`` then ``select_action`` (the
    uncompiled ``Learner.step``) from the same generator state; at an episode's end, so does
    ``end_and_start`` (the next episode's first action chosen in the same call) against
    ``observe``, ``end_episode`` and ``select_action``."""
    _, cls, config = CASES[case]
    mdp = balance_beam(3, rng=np.random.default_rng(5))
    fused = cls(mdp.n_states, mdp.n_actions, config, rng=np.random.default_rng(9))
    plain = cls(mdp.n_states, mdp.n_actions, config, rng=np.random.default_rng(9))
    s, _ = mdp.reset()
    a = plain.select_action(s)
    assert fused.select_action(s) == a
    episodes = 0
    for _ in range(3000):
        s2, r, terminal, _, _ = mdp.step(a)
        if terminal and at_the_end == "end_and_start":
            start, _ = mdp.reset()
            a_plain = Learner.end_and_start(plain, s, a, s2, r, start)
            assert fused.end_and_start(s, a, s2, r, start) == a_plain
            episodes += 1
            s, a = start, a_plain
            continue
        a_fused = fused.step(s, a, s2, r, terminal)
        a_plain = Learner.step(plain, s, a, s2, r, terminal)
        assert a_fused == a_plain
        if terminal:
            assert a_fused == -1
            episodes += 1
            fused.end_episode()
            plain.end_episode()
            s, _ = mdp.reset()
            a = plain.select_action(s)
            assert fused.select_action(s) == a
        else:
            s, a = s2, a_plain
    assert episodes > 10
    for name in plain.tables:
        assert np.array_equal(fused.tables[name], plain.tables[name]), name
    assert fused.step(1, 0, 2, 0.0, False, choose=False) == -1


@pytest.mark.parametrize("case", sorted(CASES) + ["skill"])
def test_one_call_step_equals_the_separate_calls(case):
    """``step`` and ``end_and_start`` (``kernels.learn_and_choose``: learning and choice in
    one compiled call) pick the same actions, learn the same tables and leave the generator
    in the same state as ``observe``, ``end_episode`` and ``select_action`` called one at a
    time (``kernels.learn``, then ``kernels.epsilon_greedy``), the skill controller too."""
    from tlearn_core import SkillConfig, SkillController

    mdp = balance_beam(3, rng=np.random.default_rng(6))
    if case == "skill":
        cls, config = SkillController, SkillConfig()
    else:
        _, cls, config = CASES[case]
    fused, plain = (cls(mdp.n_states, mdp.n_actions, config, rng=np.random.default_rng(3))
                    for _ in range(2))
    if case == "skill":
        for learner in (fused, plain):
            for s in range(1, mdp.n_states - 1):
                learner.set_goal(s, s + 2)
    s, _ = mdp.reset()
    a = plain.select_action(s)
    assert fused.select_action(s) == a
    episodes = 0
    for i in range(3000):
        s2, r, terminal, _, _ = mdp.step(a)
        plain.observe(s, a, s2, r, terminal)
        if terminal:
            start, _ = mdp.reset()
            plain.end_episode()
            a_plain = plain.select_action(start)
            if i % 2:
                a_fused = fused.end_and_start(s, a, s2, r, start)
            else:
                assert fused.step(s, a, s2, r, True) == -1
                fused.end_episode()
                a_fused = fused.select_action(start)
            episodes += 1
            s2 = start
        else:
            a_plain = plain.select_action(s2)
            a_fused = fused.step(s, a, s2, r, False)
        assert a_fused == a_plain
        assert fused.rng.bit_generator.state == plain.rng.bit_generator.state
        s, a = s2, a_plain
    assert episodes > 10
    for name in plain.tables:
        assert np.array_equal(fused.tables[name], plain.tables[name]), name


@pytest.mark.parametrize("case", sorted(CASES))
def test_compiled_convergence_check_equals_the_python_one(case):
    """``policy_converged`` (one compiled call for these learners) agrees with the check
    written out over ``action_values``, at every episode end of a run that converges."""
    from tlearn_core import kernels as k
    from tlearn_core.learners import policy_converged

    algo, cls, config = CASES[case]
    mdp = balance_beam(3, rng=np.random.default_rng(4))
    sol = solve(mdp)
    L = cls(mdp.n_states, mdp.n_actions, config, rng=np.random.default_rng(8))
    seen = []

    def check(_):
        by_hand = all(k.greedy_within(L.action_values(int(s)), sol.optimal[int(s)])
                      for s in sol.check_states)
        assert policy_converged(L, sol.optimal, sol.check_states) == by_hand
        seen.append(by_hand)

    drive(L, mdp, 100_000 if algo == "q" else 30_000, on_episode_end=check)  # converges
    assert True in seen and False in seen


# -- the rules at the kernel level: a cut episode, a full row ---------------------------------


def kernel_tables(algo, n_states=6, n_actions=3, successors=4):
    return k.new_tables(algo, n_states + 1, n_actions, 0.0, successors)


def t_of(tables, s, s2):
    return k.slot_value(tables.succ, tables.n_succ, tables.t_values, s, s2)


@pytest.mark.parametrize("on_policy", [False, True])
def test_a_truncated_transition_bootstraps_where_a_terminal_one_takes_r_alone(on_policy):
    """The same transition 1 -> 3 (r = 0.5) after T(3, 5) = 1: as a terminal one its target
    is r; cut by a time limit (learned as non-terminal, then the episode ended) it is
    r + gamma max_s'' T(3, s'') off-policy, and on-policy it waits for a successor that never
    comes (the backup is dropped at the episode's end)."""
    params = k.Params(0.5, 0.85, 0.0, 0.75, on_policy, 0)
    g = np.random.default_rng(0)
    ends = {}
    for how in ("terminal", "truncated"):
        tables = kernel_tables(k.T_LEARNING)
        assert k.learn(k.T_LEARNING, tables, params, 3, 0, 5, 2.0, True, g)  # T(3, 5) = 1
        assert k.learn(k.T_LEARNING, tables, params, 1, 1, 3, 0.5, how == "terminal", g)
        if how == "truncated":
            k.end_episode(tables)
        assert tables.pending[0] == 0
        # the next episode starts at 3: nothing may be backed up into T(1, 3) any more
        assert k.learn(k.T_LEARNING, tables, params, 3, 0, 5, 2.0, True, g)
        ends[how] = t_of(tables, 1, 3)
    assert ends["terminal"] == 0.5 * 0.5
    assert ends["truncated"] == (0.0 if on_policy else 0.5 * (0.5 + 0.85 * 1.0))


@pytest.mark.parametrize("algo", [k.Q_LEARNING, k.DYNA_Q, k.TD0])
def test_a_truncated_transition_bootstraps_for_the_baselines_too(algo):
    params = k.Params(0.5, 0.85, 0.0, 0.75, False, 0)
    g = np.random.default_rng(0)
    got = {}
    for terminal in (True, False):
        tables = kernel_tables(algo)
        if algo == k.TD0:
            tables.v_values[3] = 1.0  # V(3)
        else:
            tables.q_values[3, 2] = 1.0  # max_a Q(3, a)
        assert k.learn(algo, tables, params, 1, 1, 3, 0.5, terminal, g)
        got[terminal] = tables.v_values[1] if algo == k.TD0 else tables.q_values[1, 1]
        if algo != k.Q_LEARNING:
            assert tables.terminal_seen[3] == terminal  # a cut episode's state is not terminal
    assert got[True] == 0.5 * 0.5
    assert got[False] == 0.5 * (0.5 + 0.85 * 1.0)


@pytest.mark.parametrize("algo", [k.T_LEARNING, k.DYNA_Q, k.TD0, k.SKILL])
def test_a_new_successor_of_a_full_row_is_refused_before_anything_changes_or_is_drawn(algo):
    params = k.Params(0.5, 0.85, 0.5, 0.75, True, 3)
    tables = kernel_tables(algo, successors=2)
    g = np.random.default_rng(1)
    draws = g
    for s2 in (4, 2):
        assert k.learn(algo, tables, params, 1, 0, s2, 1.0, False, draws)
    assert list(tables.succ[1]) == [2, 4] and tables.n_succ[1] == 2
    before = [t.copy() for t in tables]
    state = g.bit_generator.state
    assert not k.learn(algo, tables, params, 1, 0, 3, 1.0, False, draws)
    values = np.zeros(3)
    assert k.learn_and_choose(algo, tables, params, 1, 0, 3, 1.0, False, 3, values,
                              draws) == k.ROW_FULL
    assert all(np.array_equal(a, b) for a, b in zip(before, tables))
    assert g.bit_generator.state == state
    # a successor already in the full row is learned as always
    assert k.learn(algo, tables, params, 1, 2, 4, 1.0, False, draws)
    assert tables.c_sas[1, 2, 1] == 1


def test_a_widened_row_keeps_its_successors_and_takes_new_ones_in_ascending_order():
    params = k.Params(0.5, 0.85, 0.0, 0.75, False, 0)
    tables = kernel_tables(k.T_LEARNING, n_states=9, successors=2)
    g = np.random.default_rng(0)
    order = [7, 3, 9, 1, 5, 3, 8]
    done = []
    for s2 in order:
        while not k.learn(k.T_LEARNING, tables, params, 2, s2 % 3, s2, float(s2), True, g):
            own = {name: getattr(tables, name) for name in k.TABLES_OF[k.T_LEARNING]}
            tables = tables._replace(**k.widen(own, 2 * tables.succ.shape[1]))
        done.append(s2)
    row = sorted(set(order))
    n = tables.n_succ[2]
    assert tables.succ.shape[1] == 8 and list(tables.succ[2, :n]) == row
    # each successor's T value and count moved with it: T(2, s2) = s2 / 2 (r = s2, once)
    # or 3/4 s2 (twice: 3)
    for i, s2 in enumerate(row):
        assert tables.t_values[2, i] == (0.75 if s2 == 3 else 0.5) * s2
        assert tables.c_sas[2, s2 % 3, i] == order.count(s2)
    assert not tables.t_values[2, n:].any() and not tables.c_sas[2, :, n:].any()


# -- views without reference counts --------------------------------------------------------


def test_a_view_is_the_same_memory_and_refuses_a_strided_array():
    import numba
    from tlearn_core.kernels import view

    @numba.njit
    def write_through(a):
        v = view(a)
        v[1, 2] = 7.0
        return v.shape[0] * 10 + v.shape[1], v[0, 0]

    a = np.zeros((3, 4))
    a[0, 0] = 5.0
    assert write_through(a) == (34, 5.0) and a[1, 2] == 7.0
    with pytest.raises(ValueError, match="C-contiguous arrays only"):
        write_through(np.zeros((3, 8))[:, ::2])


def test_borrowed_tables_are_views_of_every_table():
    tables = k.new_tables(k.T_LEARNING, 5, 3, 0.0, 2)
    views = k.borrowed(tables)
    for name in k.Tables._fields:
        mine, theirs = getattr(tables, name), getattr(views, name)
        assert theirs.shape == mine.shape and theirs.dtype == mine.dtype, name
    views.t_values[2, 1] = 0.25
    assert tables.t_values[2, 1] == 0.25
