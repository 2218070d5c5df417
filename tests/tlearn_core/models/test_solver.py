"""Exact solutions: V*, Q* (value iteration), T# (fixed point of the T-learning rule) and the
precision property of section 3.2.1, checked against values computed by hand."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from tlearn_core.models import (
    TabularMDP,
    balance_beam,
    solve,
    t_sharp,
    transition_rewards,
    two_path,
    value_iteration,
)

G = 0.85


def test_two_path_t_sharp_by_hand():
    sol = solve(two_path(2), gamma=G)
    T = sol.t_sharp
    assert T[2, 4] == pytest.approx(1.1)       # reward 1.1, then the episode ends
    assert T[3, 5] == pytest.approx(2.0)       # reward 2, episode ends
    assert T[3, 6] == pytest.approx(0.0)       # reward 0, episode ends
    assert T[1, 2] == pytest.approx(G * 1.1)   # 0 + 0.85 * max T#(2, .) = 0.935
    assert T[1, 3] == pytest.approx(G * 2.0)   # 0 + 0.85 * max(T#(3,5), T#(3,6)) = 1.7
    possible = ~np.isnan(T)
    assert sorted(zip(*np.nonzero(possible))) == [(1, 2), (1, 3), (2, 4), (3, 5), (3, 6)]


def test_two_path_v_star_and_q_star_by_hand():
    # n = 2: actions 0, 1 -> 2; 2, 3 -> 3; a* = 4
    sol = solve(two_path(2), gamma=G)
    q = sol.q_star
    assert q[2] == pytest.approx([1.1] * 5)
    assert q[3, :4] == pytest.approx([0.5 * 2 + 0.5 * 0] * 4)  # = 1.0
    assert q[3, 4] == pytest.approx(2.0)                      # a*: 3 -> 5 for sure
    assert q[1, :2] == pytest.approx([G * 1.1] * 2)           # 0.935
    assert q[1, 2:4] == pytest.approx([G * 2.0] * 2)          # 0.85 * V*(3) = 1.7
    assert q[1, 4] == pytest.approx(0.5 * G * 1.1 + 0.5 * G * 2.0)  # 1.3175
    assert sol.v_star[1:7] == pytest.approx([1.7, 1.1, 2.0, 0.0, 0.0, 0.0])
    assert np.all(q[4:7] == 0.0) and np.all(q[0] == 0.0)


def test_two_path_optimal_and_t_greedy_agree():
    sol = solve(two_path(2), gamma=G)
    assert list(np.flatnonzero(sol.optimal[1])) == [2, 3]
    assert list(np.flatnonzero(sol.t_greedy[1])) == [2, 3]
    assert list(np.flatnonzero(sol.optimal[3])) == [4]
    assert list(np.flatnonzero(sol.t_greedy[3])) == [4]
    assert sol.optimal[2].all()
    assert sol.precision and sol.precision_failures == ()
    assert list(sol.check_states) == [1, 3]


def test_balance_beam_t_sharp_by_hand():
    sol = solve(balance_beam(3), gamma=G)
    T = sol.t_sharp
    # beam: T#(13, 15) = 2, each step back multiplies by 0.85
    for k, s in enumerate((13, 11, 9, 7, 5, 3)):
        assert T[s, s + 2] == pytest.approx(G ** k * 2.0)
        assert T[s, 16] == pytest.approx(0.0)
    # even chain: T#(12, 14) = 1, each step back multiplies by 0.85
    for k, s in enumerate((12, 10, 8, 6, 4, 2)):
        assert T[s, s + 2] == pytest.approx(G ** k * 1.0)
    assert T[1, 3] == pytest.approx(G ** 6 * 2.0)
    assert T[1, 2] == pytest.approx(G ** 6 * 1.0)


def test_balance_beam_q_star_by_hand():
    n = 3
    sol = solve(balance_beam(n), gamma=G)
    q = sol.q_star
    # beam state s = 13 - 2k: a* makes every step, so Q*(s, a*) = V*(s) = 0.85^k * 2;
    # any other action: 0.5 * (that same step) + 0.5 * (fall to 16, worth 0) = half of it
    for k, s in enumerate((13, 11, 9, 7, 5, 3)):
        assert q[s, 2 * n] == pytest.approx(G ** k * 2.0)
        assert q[s, :2 * n] == pytest.approx([0.5 * G ** k * 2.0] * (2 * n))
        assert sol.v_star[s] == pytest.approx(G ** k * 2.0)
    # even state s = 12 - 2k: every action, V*(s) = 0.85^k * 1
    for k, s in enumerate((12, 10, 8, 6, 4, 2)):
        assert q[s] == pytest.approx([G ** k] * (2 * n + 1))
    # state 1: -> 2 is worth 0.85 * V*(2) = 0.85^6; -> 3 is worth 0.85 * V*(3) = 0.85^6 * 2
    assert q[1, :n] == pytest.approx([G ** 6] * n)
    assert q[1, n:2 * n] == pytest.approx([G ** 6 * 2.0] * n)
    assert q[1, 2 * n] == pytest.approx(0.5 * G ** 6 + 0.5 * G ** 6 * 2.0)
    assert sol.v_star[1] == pytest.approx(G ** 6 * 2.0)


def test_balance_beam_check_states_and_precision():
    n = 2
    sol = solve(balance_beam(n), gamma=G)
    assert list(sol.check_states) == [1, 3, 5, 7, 9, 11, 13]
    assert sol.precision and sol.precision_failures == ()
    # the project's definition of the optimal sets
    assert list(np.flatnonzero(sol.optimal[1])) == [2, 3]  # the actions 1 -> 3 for sure
    for s in (3, 5, 7, 9, 11, 13):
        assert list(np.flatnonzero(sol.optimal[s])) == [2 * n]  # exactly {a*}
    for s in (2, 4, 6, 8, 10, 12):
        assert sol.optimal[s].all()


def test_two_path_without_a_star_fails_precision_at_state_1():
    sol = solve(two_path(2, with_a_star=False), gamma=G)
    # Q*(1, ->2) = 0.85 * 1.1 = 0.935 > Q*(1, ->3) = 0.85 * (0.5 * 2) = 0.85 ...
    assert sol.q_star[1, :2] == pytest.approx([0.935, 0.935])
    assert sol.q_star[1, 2:] == pytest.approx([0.85, 0.85])
    # ... but T#(1, 3) = 1.7 > T#(1, 2) = 0.935: the lookahead prefers 3 (section 3.2.1)
    assert sol.t_sharp[1, 3] == pytest.approx(1.7)
    assert list(np.flatnonzero(sol.optimal[1])) == [0, 1]
    assert list(np.flatnonzero(sol.t_greedy[1])) == [2, 3]
    assert sol.precision is False
    assert sol.precision_failures == (1,)
    assert list(sol.check_states) == [1]


def test_value_iteration_takes_gamma_one_on_an_episodic_mdp_and_rejects_more():
    # undiscounted: V*(3) = 2 (a* to 5), V*(1) = max(V*(2) = 1.1, V*(3) = 2) = 2
    v, _ = value_iteration(two_path(1), 1.0)
    assert v[1] == pytest.approx(2.0) and v[2] == pytest.approx(1.1)
    with pytest.raises(ValueError, match=r"gamma must be in \[0, 1\]"):
        value_iteration(two_path(1), 1.5)


def test_gamma_zero_gives_immediate_rewards():
    T = t_sharp(two_path(1), 0.0)
    assert T[1, 2] == 0.0 and T[1, 3] == 0.0 and T[2, 4] == pytest.approx(1.1)


def test_transition_rewards_rejects_action_dependent_rewards():
    P = copy.deepcopy(two_path(1).P)
    P[2][1] = [(1.0, 4, 0.5, True)]  # 2 -> 4 pays 1.1 under a_0 but 0.5 under a_1
    mdp = TabularMDP(name="toy", P=P, start_state=1, terminal_states=(4, 5, 6))
    with pytest.raises(ValueError, match="reward of 2 -> 4 depends on the action"):
        transition_rewards(mdp)


def test_transition_rewards_table():
    R = transition_rewards(two_path(1))
    assert R[2, 4] == pytest.approx(1.1) and R[3, 5] == 2.0 and R[3, 6] == 0.0 and R[1, 2] == 0.0
    assert np.isnan(R[1, 4]) and np.isnan(R[4, 4])  # impossible, and from a terminal


# -- reference(), check_precision(), rewards that depend on the action ------------------

from tlearn_core.models import (  # noqa: E402
    DENSE_MAX_STATES,
    check_precision,
    make_model,
    reference,
)

BUILT_INS = [("balance_beam", n) for n in (1, 2, 5, 50)] + [
    ("two_path", n) for n in (1, 3)] + [("two_path_no_a_star", n) for n in (1, 3)]


@pytest.mark.parametrize("model,n", BUILT_INS)
def test_reference_equals_solve_on_the_built_ins(model, n):
    mdp = make_model(model, {"n": n})
    sol, ref = solve(mdp, G), reference(mdp, G)
    assert ref.gamma == G
    assert np.array_equal(ref.check_states, sol.check_states)
    assert ref.check_states.dtype == np.int64
    assert np.array_equal(ref.optimal, sol.optimal)
    assert ref.shift == mdp.shift == (1, 3, 2)
    assert np.array_equal(ref.to_actions, mdp.actions_reaching(1, 3))
    assert np.array_equal(ref.alt_actions, mdp.actions_reaching(1, 2))


@pytest.mark.parametrize("model,n", BUILT_INS)
def test_solve_t_sharp_is_the_dense_iteration_exactly(model, n):
    mdp = make_model(model, {"n": n})
    sol = solve(mdp, G)
    np.testing.assert_array_equal(sol.t_sharp, t_sharp(mdp, G))  # NaN where impossible
    p = check_precision(mdp, G)
    assert p.holds == sol.precision and p.failures == sol.precision_failures
    assert sol.reward_conflicts == () and p.reason == sol.reason
    assert np.array_equal(p.t_greedy, sol.t_greedy)


def test_check_precision_names_the_failure_of_two_path_without_a_star():
    p = check_precision(two_path(2, with_a_star=False), G)
    assert not p.holds and p.failures == (1,)
    assert p.reason == "the T#-greedy actions differ from the optimal ones at 1 of 3 " \
                       "non-terminal states"
    assert p.lookahead[1] == pytest.approx([0.935, 0.935, 1.7, 1.7])
    assert p.t_sharp_of(1) == [(2, pytest.approx(0.935)), (3, pytest.approx(1.7))]


def test_reference_check_states_are_those_reachable_under_optimal_actions():
    # two_path without a*: 1 -> 2 is optimal, so 3 (whose optimal set is not every action
    # only if a* existed) is not reached; with a*, 1 -> 3 and 3 are checked
    assert list(reference(two_path(2, with_a_star=False), G).check_states) == [1]
    # a start distribution: a second start state whose optimal action matters is checked
    P = copy.deepcopy(two_path(1).P)
    mdp = TabularMDP(name="two starts", P=P, start_state={1: 0.5, 3: 0.5},
                     terminal_states=(4, 5, 6))
    assert list(reference(mdp, G).check_states) == [1, 3]
    P = copy.deepcopy(two_path(1, with_a_star=False).P)
    mdp = TabularMDP(name="two starts", P=P, start_state={1: 0.5, 2: 0.5},
                     terminal_states=(4, 5, 6))
    ref = reference(mdp, G)
    assert list(ref.check_states) == [1] and ref.shift is None
    assert not ref.to_actions.any() and not ref.alt_actions.any()
    assert ref.to_actions.shape == (mdp.n_actions,)


def action_dependent_rewards() -> TabularMDP:
    P = copy.deepcopy(two_path(1).P)
    P[2][1] = [(1.0, 4, 0.5, True)]  # 2 -> 4 pays 1.1 under a_0 but 0.5 under a_1
    return TabularMDP(name="toy", P=P, start_state=1, terminal_states=(4, 5, 6))


def test_solve_reports_rewards_that_depend_on_the_action_instead_of_raising():
    sol = solve(action_dependent_rewards(), G)
    assert sol.reward_conflicts == ((2, 4, (0.5, 1.1)),)
    assert sol.t_sharp is None and sol.t_greedy is None
    assert sol.precision is False and sol.precision_failures == ()
    assert "rewards depend on the action" in sol.reason and "T# is not defined" in sol.reason
    assert sol.q_star[2] == pytest.approx([1.1, 0.5, 1.1])  # V*, Q* stay defined
    assert list(sol.check_states) == [1, 2, 3]


def test_solve_on_cliff_walking_and_taxi_does_not_raise():
    for ref in ("gymnasium:CliffWalking-v1", "gymnasium:Taxi-v4"):
        sol = solve(make_model(ref), G)
        assert sol.reward_conflicts and sol.t_sharp is None and not sol.precision


def test_solve_refuses_models_above_its_dense_limit():
    mdp = make_model("gridworld:gridworld", {"width": DENSE_MAX_STATES + 1, "height": 1})
    with pytest.raises(ValueError, match=f"at most DENSE_MAX_STATES={DENSE_MAX_STATES} states"):
        solve(mdp, G)


def test_reference_and_precision_on_a_10000_state_gridworld_are_quick():
    import time

    start = time.perf_counter()
    mdp = make_model("gridworld:gridworld", {"step_reward": -1.0})  # 100 x 100
    built = time.perf_counter() - start
    # gamma 0.99: at 0.85 the actions of the far corner differ by less than 0.85^197 < 1e-13,
    # which the optimal sets count as ties
    ref = reference(mdp, 0.99)
    p = check_precision(mdp, 0.99)
    took = time.perf_counter() - start
    assert mdp.n_states == 10_000 and built < 5.0 and took < 15.0, (built, took)
    # every move is sure: the T#-greedy actions are the optimal ones everywhere
    assert p.holds and p.transitions[0].size < 4 * 10_000
    # from the top-left corner down and right are optimal; the start is a check state
    assert list(np.flatnonzero(ref.optimal[1])) == [1, 2]
    assert ref.check_states[0] == 1 and 10_000 not in ref.check_states
    assert ref.check_states.size > 100
