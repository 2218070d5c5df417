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
from tlearn_core.models import balance_beam, solve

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
    if algo in ("q", "dyna"):
        q = result.q_values
        assert_converged_policy(lambda s: set(np.flatnonzero(q[s] == q[s].max())))
    else:
        # T and TD(0) choose with a learned model that run_trial does not return: rebuild
        # the learner by replaying the trial (the equivalence tests show it is the same run)
        g = np.random.default_rng(seed)
        env = balance_beam(N, rng=g)
        L = LEARNER[algo](env.n_states, env.n_actions, rng=g)
        drive(L, env, result.steps)
        assert np.array_equal(L.t_values if algo == "t" else L.v_values,
                              result.t_values if algo == "t" else result.v_values)
        assert_converged_policy(lambda s: set(np.flatnonzero(L.greedy_actions(s))))
    if algo == "t":
        # the behaviour shift (1 -> 3 preferred to 1 -> 2) happened, at the latest by now
        assert result.t_values[1, 3] > result.t_values[1, 2]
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
    assert np.array_equal(a.t_values, b.t_values) and np.array_equal(a.visits, b.visits)


def test_run_trial_rejects_bad_arguments():
    mdp = balance_beam(N)
    sol = solve(mdp)
    with pytest.raises(ValueError, match="unknown algorithm 'sarsa'; allowed: t, q, dyna, td0"):
        run_trial("sarsa", mdp, sol)
    with pytest.raises(TypeError, match="t takes a TConfig"):
        run_trial("t", mdp, sol, QConfig())
    with pytest.raises(ValueError, match="max_steps and window must be >= 1"):
        run_trial("t", mdp, sol, max_steps=0)
