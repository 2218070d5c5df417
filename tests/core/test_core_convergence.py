"""Convergence: learned T-values reach T#, and every algorithm's policy converges on the
balance beam to what the project calls converged (state 1: every tied-best action leads to 3
for sure; states 3, 5, ..., 13: the tied-best set is exactly {a*})."""

from __future__ import annotations

import numpy as np
import pytest
from core_helpers import drive
from tlearn_core import (
    DynaQLearner,
    QConfig,
    QLearner,
    TConfig,
    TD0Learner,
    TLearner,
    run_trial,
)
from tlearn_core.models import balance_beam, solve, two_path

# Why T-values converge *exactly* with a constant alpha = 0.5 in a stochastic environment:
# rewards depend on the transition only, so the off-policy target of T(s, s'),
# R(s, s') + gamma * max_s'' T(s', s''), is the same whichever action was taken and whichever
# outcome happened. Once the row T(s', .) has settled, every visit of s -> s' halves the error
# of T(s, s'). (Not so for Q(3, a) with an unskilled a: its target is 2 or 0 by a coin flip,
# and with alpha = 0.5 it keeps moving; only its average is Q*.)


def random_policy_t(mdp_builder, seed, episodes):
    g = np.random.default_rng(seed)
    mdp = mdp_builder(g)
    L = TLearner(mdp.n_states, mdp.n_actions, TConfig(epsilon=1.0), rng=g)  # uniform actions
    done = 0
    while done < episodes:
        done += drive(L, mdp, 1000)
    return mdp, L


def test_t_values_converge_to_t_sharp_on_two_path():
    mdp, L = random_policy_t(lambda g: two_path(2, rng=g), seed=0, episodes=3000)
    T_sharp = solve(mdp).t_sharp
    possible = ~np.isnan(T_sharp)
    assert np.array_equal(L.seen, possible)  # every possible transition, nothing else
    # T#(1,2) = 0.935, T#(1,3) = 1.7, T#(2,4) = 1.1, T#(3,5) = 2, T#(3,6) = 0
    assert L.t_values[1, 3] == pytest.approx(0.85 * 2, abs=1e-9)
    assert L.t_values[1, 2] == pytest.approx(0.85 * 1.1, abs=1e-9)
    assert np.allclose(L.t_values[possible], T_sharp[possible], rtol=0, atol=1e-9)
    assert np.all(L.t_values[~possible] == 0.0)
    # the lookahead at state 1 now prefers the actions that reach 3 for sure
    assert L.goal_state(1) == 3 and L.goal_state(3) == 5


def test_t_values_converge_to_t_sharp_on_the_balance_beam():
    mdp, L = random_policy_t(lambda g: balance_beam(2, rng=g), seed=1, episodes=6000)
    T_sharp = solve(mdp).t_sharp
    possible = ~np.isnan(T_sharp)
    assert np.array_equal(L.seen, possible)
    assert L.t_values[1, 3] == pytest.approx(0.85 ** 6 * 2, abs=1e-9)
    assert L.t_values[1, 2] == pytest.approx(0.85 ** 6, abs=1e-9)
    assert np.allclose(L.t_values[possible], T_sharp[possible], rtol=0, atol=1e-9)


def test_t_values_without_a_star_still_prefer_3_the_reports_failure_case():
    # section 3.2.1: without a*, T-learning still values 1 -> 3 above 1 -> 2 (1.7 > 0.935)
    # although Q*(1, ->3) = 0.85 < Q*(1, ->2) = 0.935
    mdp, L = random_policy_t(lambda g: two_path(2, with_a_star=False, rng=g), seed=2,
                             episodes=2000)
    assert L.t_values[1, 3] == pytest.approx(1.7, abs=1e-9)
    assert L.t_values[1, 2] == pytest.approx(0.935, abs=1e-9)
    assert L.prefers(1, 3, 2)


# -- run_trial on the balance beam ---------------------------------------------------------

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
