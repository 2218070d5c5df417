"""``run_trial``, the compiled trial loop: it converges on the balance beam, reports no
convergence when the budget is too small, is reproducible from its seed, refuses bad
arguments."""

from __future__ import annotations

import numpy as np
import pytest
from core_helpers import drive
from tlearn_core import (
    DynaQLearner,
    QConfig,
    QLearner,
    TD0Learner,
    TLearner,
    run_trial,
)
from tlearn_core.learners import LEARNERS, compact, dense_t_values
from tlearn_core.models import TabularMDP, balance_beam, solve

N = 2


A_STAR = 2 * N


TO_3 = {N, N + 1}  # actions a_{n+1} .. a_{2n}: 1 -> 3 for sure


BEAM = (3, 5, 7, 9, 11, 13)


LEARNER = {"t": TLearner, "td0": TD0Learner, "q": QLearner, "dyna": DynaQLearner}


def assert_converged_policy(greedy):
    """``greedy(s)`` -> set of tied-best actions."""
    assert greedy(1) <= TO_3, f"state 1: tied-best {sorted(greedy(1))} must all lead to 3"
    for s in BEAM:
        assert greedy(s) == {A_STAR}, f"state {s}: tied-best {sorted(greedy(s))} != {{a*}}"


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("algo", ["t", "q", "dyna", "td0"])
def test_run_trial_converges_on_balance_beam(algo, seed):
    mdp = balance_beam(N)
    sol = solve(mdp)
    budget = 1_000_000
    result = run_trial(algo, mdp, sol, seed=seed, max_steps=budget)
    assert result.converged, f"{algo} did not converge within {budget} steps"
    assert 0 < result.steps < budget and result.episodes > 0
    assert result.n_actions == 2 * N + 1 and result.algorithm == algo and result.seed == seed
    # the final greedy policy the trial reports is the converged one
    assert_converged_policy(lambda s: set(np.flatnonzero(result.greedy[s])))
    if algo in ("q", "dyna"):
        q = result.tables["q_values"]
        assert_converged_policy(lambda s: set(np.flatnonzero(q[s] == q[s].max())))
    else:
        # T and TD(0) choose with a learned model that run_trial does not return: rebuild
        # the learner by replaying the trial (the equivalence tests show it is the same run)
        g = np.random.default_rng(seed)
        env = balance_beam(N, rng=g)
        L = LEARNER[algo](env.n_states, env.n_actions, rng=g)
        drive(L, env, result.steps)
        name = "t_values" if algo == "t" else "v_values"
        assert np.array_equal(compact(L.tables)[name], result.tables[name])
        assert_converged_policy(lambda s: set(np.flatnonzero(L.greedy_actions(s))))
    if algo == "t":
        # the behaviour shift (1 -> 3 preferred to 1 -> 2) happened, at the latest by now
        T = dense_t_values(result.tables, mdp.n_states)
        assert T[1, 3] > T[1, 2]
        assert 1 <= result.shift_episode <= result.episodes


def test_run_trial_reports_no_convergence_when_the_budget_is_too_small():
    mdp = balance_beam(N)
    result = run_trial("q", mdp, solve(mdp), seed=0, max_steps=50)
    assert not result.converged and result.steps == 50


def test_run_trial_is_reproducible_from_its_seed():
    mdp = balance_beam(N)
    sol = solve(mdp)
    a = run_trial("t", mdp, sol, seed=4, max_steps=100_000)
    b = run_trial("t", mdp, sol, seed=4, max_steps=100_000)
    assert (a.steps, a.episodes, a.shift_episode) == (b.steps, b.episodes, b.shift_episode)
    assert all(np.array_equal(a.tables[name], b.tables[name]) for name in a.tables)
    assert np.array_equal(a.visits, b.visits) and np.array_equal(a.greedy, b.greedy)


def test_run_trial_rejects_bad_arguments():
    mdp = balance_beam(N)
    sol = solve(mdp)
    with pytest.raises(ValueError, match="unknown algorithm 'sarsa'; allowed: t, q, dyna, td0"):
        run_trial("sarsa", mdp, sol)
    with pytest.raises(TypeError, match="t takes a TConfig"):
        run_trial("t", mdp, sol, QConfig())
    with pytest.raises(ValueError, match="max_steps and window must be >= 1"):
        run_trial("t", mdp, sol, max_steps=0)
    with pytest.raises(ValueError, match="max_episode_steps must be >= 0"):
        run_trial("t", mdp, sol, max_episode_steps=-1)
    with pytest.raises(ValueError, match="more than successors=1 distinct successors"):
        run_trial("t", mdp, sol, successors=1)


# -- the results of the dense tables, unchanged ------------------------------------------------


def test_the_first_trials_of_the_committed_sweep_take_the_same_steps():
    """docs/results/trials.csv (``scripts/reproduce --sweep``, before the tables kept only the
    successors seen): the first 20 trials of T at 3 and 101 actions and of Q at 3 take the
    same steps, episodes and behaviour shift from their recorded seeds."""
    import csv
    import pathlib

    path = pathlib.Path(__file__).parents[2] / "docs" / "results" / "trials.csv"
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    checked = 0
    for algorithm, n_actions in (("t", 3), ("q", 3), ("t", 101)):
        mdp = balance_beam((n_actions - 1) // 2)
        sol = solve(mdp)
        group = [r for r in rows if r["algorithm"] == algorithm
                 and int(r["n_actions"]) == n_actions][:20]
        assert len(group) == 20
        for row in group:
            result = run_trial(algorithm, mdp, sol, seed=int(row["seed"]))
            assert (result.steps, result.episodes, result.shift_episode) == (
                int(row["steps"]), int(row["episodes"]), int(row["shift_episode"])), row
            checked += 1
    assert checked == 60


# -- start distributions and time limits ------------------------------------------------------


def chain(start_state, max_episode_steps=None, rng=None):
    """States 1..5 in a row: action 0 steps right (5: terminal, reward 1), action 1 stays
    (reward 0); from 1 and 2 action 1 may also slip right (a second successor)."""
    P = {}
    for s in range(1, 5):
        right = (1.0, s + 1, 1.0 if s == 4 else 0.0, s == 4)
        stay = ([(0.7, s, 0.0, False), (0.3, s + 1, 0.0, False)] if s < 3
                else [(1.0, s, 0.0, False)])
        P[s] = {0: [right], 1: stay}
    P[5] = {0: [(1.0, 5, 0.0, True)], 1: [(1.0, 5, 0.0, True)]}
    return TabularMDP(name="chain", P=P, start_state=start_state, terminal_states=(5,),
                      max_episode_steps=max_episode_steps,
                      rng=rng if rng is not None else np.random.default_rng())


def replay_cut(cls, mdp, steps, limit):
    """``drive`` with a time limit: the cut step learned as non-terminal, then the episode
    ended (as the trial loop does); returns (learner, episodes, cut episodes)."""
    L = cls(mdp.n_states, mdp.n_actions, rng=mdp.rng)
    s, _ = mdp.reset()
    episodes = cut = in_episode = 0
    for _ in range(steps):
        a = L.select_action(s)
        s2, r, terminal, _, _ = mdp.step(a)
        L.observe(s, a, s2, r, terminal)
        in_episode += 1
        if terminal or in_episode == limit:
            episodes += 1
            cut += not terminal
            in_episode = 0
            L.end_episode()
            s, _ = mdp.reset()
        else:
            s = s2
    return L, episodes, cut


@pytest.mark.parametrize("algo", ["t", "q", "dyna", "td0"])
@pytest.mark.parametrize("start", [1, {1: 0.5, 2: 0.3, 4: 0.2}])
def test_a_trial_with_a_start_distribution_and_a_time_limit_is_the_learner_driven_by_hand(
        algo, start):
    """Each episode starts in a state drawn from the model's start distribution (no draw when
    it is certain) and is cut after 3 steps: the cut transition learned as non-terminal and
    the episode ended there; the trial is the learner driven so, draw for draw."""
    check = np.array([3], dtype=np.int64)
    never = type("Never", (), {"check_states": check,
                               "optimal": np.zeros((6, 2), dtype=bool)})()  # never converges
    budget, limit = 600, 3
    result = run_trial(algo, chain(start), never, seed=5, max_steps=budget,
                       max_episode_steps=limit, visit_states=())
    L, episodes, cut = replay_cut(LEARNERS[algo], chain(start, rng=np.random.default_rng(5)),
                                  budget, limit)
    assert cut > 20 and episodes == result.episodes
    mine = compact(L.tables)
    for name, table in result.tables.items():
        assert np.array_equal(mine[name], table), name
    # the model's own limit is the default; 0 turns it off
    own = run_trial(algo, chain(start, max_episode_steps=limit), never, seed=5,
                    max_steps=budget, visit_states=())
    assert own.episodes == result.episodes
    off = run_trial(algo, chain(start, max_episode_steps=limit), never, seed=5,
                    max_steps=budget, max_episode_steps=0, visit_states=())
    assert off.episodes < result.episodes


def test_a_cut_episode_counts_for_the_convergence_check():
    """Convergence is checked at every episode end, a cut one too: against a reference that
    any policy meets, a trial with a limit of 1 step (none terminal from state 3) stops at
    its first step; without a limit, at its first terminal state."""
    check = np.array([3], dtype=np.int64)
    anything = type("Anything", (), {"check_states": check,
                                     "optimal": np.ones((6, 2), dtype=bool)})()
    cut = run_trial("t", chain(3), anything, seed=0, max_episode_steps=1)
    assert (cut.converged, cut.steps, cut.episodes) == (True, 1, 1)
    whole = run_trial("t", chain(3), anything, seed=0)
    assert whole.converged and whole.episodes == 1 and whole.steps >= 2
