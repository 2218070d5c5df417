"""``TabularMDP``: the checks of a table, and its dynamics (reset, step, the generator)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from tlearn_core.models import TabularMDP, balance_beam, two_path


def small_table():
    """A valid copy of two_path(n=1)'s table (6 states, 3 actions) to break on purpose."""
    return copy.deepcopy(two_path(1).P)


def build(P, **kw):
    args = dict(name="toy", P=P, start_state=1, terminal_states=(4, 5, 6))
    args.update(kw)
    return TabularMDP(**args)


def test_tabular_mdp_accepts_a_valid_table():
    mdp = build(small_table())
    assert (mdp.n_states, mdp.n_actions) == (6, 3)
    assert mdp.state_labels == ("1", "2", "3", "4", "5", "6")


def test_tabular_mdp_rejects_probabilities_not_summing_to_one():
    P = small_table()
    P[3][0] = [(0.5, 5, 2.0, True), (0.4, 6, 0.0, True)]
    with pytest.raises(ValueError, match=r"P\[3\]\[0\] sum to 0.9.*not 1"):
        build(P)


@pytest.mark.parametrize("prob", [0.0, -0.5, 1.5, float("nan")])
def test_tabular_mdp_rejects_probability_outside_0_1(prob):
    P = small_table()
    P[2][1] = [(prob, 4, 1.1, True)]
    with pytest.raises(ValueError, match=r"P\[2\]\[1\] has probability .*allowed: 0 < p <= 1"):
        build(P)


@pytest.mark.parametrize("s2", [0, 7, -1])
def test_tabular_mdp_rejects_next_state_out_of_range(s2):
    P = small_table()
    P[2][0] = [(1.0, s2, 1.1, True)]
    with pytest.raises(ValueError, match=rf"P\[2\]\[0\] leads to state {s2}; allowed: 1..6"):
        build(P)


def test_tabular_mdp_rejects_missing_action():
    P = small_table()
    del P[2][1]
    with pytest.raises(ValueError, match=r"state 2 must have actions 0..2, got \[0, 2\]"):
        build(P)


def test_tabular_mdp_rejects_extra_action_in_one_row():
    P = small_table()
    P[3][3] = [(1.0, 5, 2.0, True)]
    with pytest.raises(ValueError, match="state 3 must have actions 0..2"):
        build(P)


def test_tabular_mdp_rejects_missing_state_row():
    P = small_table()
    del P[5]
    with pytest.raises(ValueError, match="must have a row for every state"):
        build(P, terminal_states=(4, 6))


def test_tabular_mdp_rejects_empty_outcome_list():
    P = small_table()
    P[1][0] = []
    with pytest.raises(ValueError, match=r"P\[1\]\[0\] has no outcomes"):
        build(P)


def test_tabular_mdp_rejects_non_finite_reward():
    P = small_table()
    P[2][0] = [(1.0, 4, float("inf"), True)]
    with pytest.raises(ValueError, match=r"P\[2\]\[0\] has reward inf"):
        build(P)


def test_tabular_mdp_rejects_terminal_start_state():
    with pytest.raises(ValueError, match="the start state 4 is terminal"):
        build(small_table(), start_state=4)


@pytest.mark.parametrize("field,value", [("start_state", 7), ("terminal_states", (4, 5, 9))])
def test_tabular_mdp_rejects_start_or_terminal_state_out_of_range(field, value):
    with pytest.raises(ValueError, match="is not in 1..6"):
        build(small_table(), **{field: value})


def test_tabular_mdp_rejects_a_star_out_of_range():
    with pytest.raises(ValueError, match=r"a_star 3 is not in 0..2"):
        build(small_table(), a_star=3)


def test_tabular_mdp_rejects_empty_table_with_a_value_error():
    # An empty P passes the "a row for every state 1..0" check vacuously and then fails with
    # a bare KeyError: 1 in _validate (n_actions = len(self.P[1])) instead of a clear message.
    with pytest.raises(ValueError):
        TabularMDP(name="empty", P={}, start_state=1, terminal_states=())


@pytest.mark.parametrize("case", ["not_terminated_into_terminal", "terminated_into_non_terminal"])
def test_tabular_mdp_rejects_terminated_flag_that_disagrees_with_terminal_states(case):
    # The `terminated` flag of an outcome and `terminal_states` are two descriptions of the
    # same thing and nothing checks that they agree:
    # - 2 -> 4 flagged "not terminated" though 4 is terminal: step() returns terminated=False
    #   on reaching 4 and then refuses to step ("the episode has ended").
    # - 1 -> 2 flagged "terminated" though 2 is not terminal: value_iteration (which uses the
    #   flag) gives Q*(1, a_1) = 0 while t_sharp (which uses terminal_states) gives
    #   T#(1, 2) = 0.85 * 1.1 = 0.935, so the precision check compares inconsistent models.
    P = small_table()
    if case == "not_terminated_into_terminal":
        P[2] = {a: [(1.0, 4, 1.1, False)] for a in range(3)}
    else:
        P[1][0] = [(1.0, 2, 0.0, True)]
    with pytest.raises(ValueError):
        build(P)


def test_step_before_reset_is_an_error():
    mdp = two_path(2)
    with pytest.raises(RuntimeError, match="reset"):
        mdp.step(0)


@pytest.mark.parametrize("action", [-1, 5, 100])
def test_step_rejects_out_of_range_action(action):
    mdp = two_path(2)
    mdp.reset(seed=0)
    with pytest.raises(ValueError, match=r"action .* out of range; allowed: 0..4"):
        mdp.step(action)
    assert mdp.state == 1  # nothing moved


def test_step_after_terminal_is_an_error_until_reset():
    mdp = two_path(2)
    s, info = mdp.reset(seed=0)
    assert (s, info) == (1, {})
    assert mdp.step(0) == (2, 0.0, False, False, {"prob": 1.0})  # a_1: 1 -> 2 for sure
    s2, r, terminated, truncated, info = mdp.step(3)
    assert (s2, r, terminated, truncated) == (4, 1.1, True, False)
    with pytest.raises(RuntimeError, match="episode has ended"):
        mdp.step(0)
    assert mdp.reset()[0] == 1
    assert mdp.step(2)[0] == 3  # a_{n+1}: 1 -> 3 for sure


def test_step_reports_outcome_probability_for_stochastic_actions():
    mdp = two_path(2)
    mdp.reset(seed=1)
    s2, r, terminated, _, info = mdp.step(4)  # a* at 1: 2 or 3, each 0.5
    assert s2 in (2, 3) and r == 0.0 and not terminated and info["prob"] == 0.5


def _trajectory(mdp, seed, actions):
    out = []
    mdp.reset(seed=seed)
    for a in actions:
        step = mdp.step(a)
        out.append(step[:3])
        if step[2]:
            mdp.reset()
    return out


def test_reset_with_seed_makes_trajectories_reproducible():
    actions = [4, 0, 1, 5, 4, 6, 0, 2] * 50  # a mix of stochastic and deterministic moves
    a = _trajectory(balance_beam(3), 7, actions)
    b = _trajectory(balance_beam(3), 7, actions)
    c = _trajectory(balance_beam(3), 8, actions)
    assert a == b
    assert a != c  # 400 steps with ~200 coin flips: different seeds differ


def test_injected_generator_is_used_by_step():
    g1, g2 = np.random.default_rng(3), np.random.default_rng(3)
    m1, m2 = balance_beam(2, rng=g1), balance_beam(2, rng=g2)
    m1.reset(), m2.reset()
    assert m1.rng is g1
    seq1, seq2 = [], []
    for m, seq in ((m1, seq1), (m2, seq2)):
        for _ in range(40):
            m.reset()
            seq.append(m.step(4)[0])  # a* at state 1: a coin flip drawn from the generator
    assert seq1 == seq2
    assert set(seq1) == {2, 3}


def test_the_env_draws_from_its_generator_of_the_moment():
    """``advance`` draws through the addresses of the model's generator, and of the new one
    after ``reset(seed)`` or an assignment: the outcomes of ``sample_outcome`` with it."""
    from tlearn_core.models import sample_outcome

    mdp = balance_beam(3)
    table = mdp.table
    for rng_of in (lambda: mdp.reset(5), lambda: setattr(mdp, "rng", np.random.default_rng(6))):
        rng_of()
        reference = copy.deepcopy(mdp.rng)
        for _ in range(300):
            s, a = mdp.state, int(reference.integers(0, mdp.n_actions))
            mdp.rng.integers(0, mdp.n_actions)  # the same draw, to stay in step
            k = sample_outcome(table.out_prob, table.n_out, s, a, reference)
            s2, *_ = mdp.advance(a)
            assert s2 == mdp.P[s][a][k][1]
            if mdp.is_terminal(s2):
                mdp.reset()


# -- start distributions, time limits, successor bounds -------------------------------------

def _two_starts(start):
    P = {1: {0: [(1.0, 3, 1.0, True)]}, 2: {0: [(1.0, 3, 0.0, True)]},
         3: {0: [(1.0, 3, 0.0, True)]}}
    return TabularMDP("two_starts", P, start, (3,))


def test_a_certain_start_is_described_as_one_state_and_draws_nothing():
    mdp = balance_beam(2)
    assert (mdp.start_state, mdp.start_certain) == (1, True)
    assert mdp.start_states.tolist() == [1] and mdp.start_cdf.tolist() == [1.0]
    mdp.reset(seed=3)
    before = mdp.rng.bit_generator.state
    mdp.reset()
    assert mdp.rng.bit_generator.state == before


def test_a_start_distribution_is_drawn_with_one_double_per_reset():
    mdp = _two_starts({2: 0.75, 1: 0.25})
    assert (mdp.start_state, mdp.start_certain) == (-1, False)
    assert mdp.start_states.tolist() == [1, 2] and mdp.start_cdf.tolist() == [0.25, 1.0]
    mdp.reset(seed=7)
    starts = [mdp.reset()[0] for _ in range(4000)]
    assert abs(np.mean(np.array(starts) == 2) - 0.75) < 0.03
    twin = np.random.default_rng(7)
    twin.random()  # the draw of reset(seed=7)
    mdp.reset(seed=7)
    assert [mdp.reset()[0] for _ in range(50)] == [
        1 if twin.random() < 0.25 else 2 for _ in range(50)]


def test_compiled_and_python_start_draws_agree():
    import numba
    from tlearn_core.models import draw_start

    @numba.njit
    def starts(states, cdf, rng, k):
        out = np.empty(k, dtype=np.int64)
        for i in range(k):
            out[i] = draw_start(states, cdf, rng)
        return out

    mdp = _two_starts({1: 0.4, 2: 0.6})
    mdp.rng = np.random.default_rng(11)
    compiled = starts(mdp.start_states, mdp.start_cdf, np.random.default_rng(11), 30)
    assert compiled.tolist() == [mdp.reset()[0] for _ in range(30)]


@pytest.mark.parametrize("start, words", [
    ({1: 0.5}, "sum to 0.5"), ({1: 0.5, 2: 0.5, 4: 0.0}, "probability 0.0"),
    ({3: 1.0}, "start state 3 is terminal"), ({}, "empty"), ("1", "state number"),
    ({1: 0.5, 7: 0.5}, "state 7 is not in 1..3")])
def test_a_bad_start_distribution_is_refused_by_name(start, words):
    with pytest.raises(ValueError, match=words):
        _two_starts(start)


def test_max_episode_steps_must_be_a_positive_whole_number():
    P = _two_starts(1).P
    assert TabularMDP("t", P, 1, (3,), max_episode_steps=5).max_episode_steps == 5
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="max_episode_steps"):
            TabularMDP("t", P, 1, (3,), max_episode_steps=bad)


def test_max_successors_counts_distinct_next_states():
    assert balance_beam(3).max_successors == 2
    assert two_path(3).max_successors == 2
    assert _two_starts(1).max_successors == 1
