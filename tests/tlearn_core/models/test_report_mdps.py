"""The report's MDPs (section 2 and 4, figure 1): the balance beam and two_path, by name."""

from __future__ import annotations

import numpy as np
import pytest
from tlearn_core.models import MODELS, balance_beam, make, two_path


def outcome_sets(mdp):
    """{(s, a): sorted [(prob, next, reward, terminated)]} straight from the table P."""
    return {(s, a): sorted(outs) for s, row in mdp.P.items() for a, outs in row.items()}


@pytest.mark.parametrize("n", [1, 2, 5])
def test_balance_beam_sizes_and_a_star(n):
    mdp = balance_beam(n)
    assert mdp.n_states == 16
    assert mdp.n_actions == 2 * n + 1
    assert mdp.a_star == 2 * n  # a* = a_{2n+1}, 0-based
    assert mdp.start_state == 1
    assert mdp.terminal_states == (14, 15, 16)
    assert mdp.shift == (1, 3, 2)
    assert mdp.n == n


@pytest.mark.parametrize("n", [1, 2, 5])
def test_balance_beam_transitions_are_exactly_those_of_section_4(n):
    mdp = balance_beam(n)
    a_star = 2 * n
    got = outcome_sets(mdp)
    want = {}
    # state 1: a_1..a_n -> 2, a_{n+1}..a_{2n} -> 3, a* -> 2 or 3 with 0.5 each, no reward
    for a in range(2 * n):
        want[(1, a)] = [(1.0, 2 if a < n else 3, 0.0, False)]
    want[(1, a_star)] = [(0.5, 2, 0.0, False), (0.5, 3, 0.0, False)]
    # even chain 2 -> 4 -> ... -> 14, every action, +1 on reaching 14 (terminal)
    for s in (2, 4, 6, 8, 10, 12):
        for a in range(2 * n + 1):
            want[(s, a)] = [(1.0, s + 2, 1.0 if s == 12 else 0.0, s == 12)]
    # the beam 3 -> 5 -> ... -> 15: a* for sure; others 0.5 next odd, 0.5 fall to 16
    for s in (3, 5, 7, 9, 11, 13):
        nxt = (s + 2, 2.0 if s == 13 else 0.0, s == 13)
        for a in range(2 * n):
            want[(s, a)] = sorted([(0.5, *nxt), (0.5, 16, 0.0, True)])
        want[(s, a_star)] = [(1.0, *nxt)]
    # terminal states 14, 15, 16 are absorbing self-loops (Gymnasium toy_text style)
    for s in (14, 15, 16):
        for a in range(2 * n + 1):
            want[(s, a)] = [(1.0, s, 0.0, True)]
    assert got == want


def test_balance_beam_dense_probabilities_sum_to_one_and_row_zero_unused():
    mdp = balance_beam(3)
    assert mdp.probs.shape == (17, 7, 17)
    assert np.all(mdp.probs[0] == 0.0)
    assert np.allclose(mdp.probs[1:].sum(axis=2), 1.0)
    # a* from state 1: 0.5 to 2 and 0.5 to 3
    assert mdp.probs[1, 6, 2] == 0.5 and mdp.probs[1, 6, 3] == 0.5
    # actions_reaching: deterministic 1 -> 3 only by a_{n+1}..a_{2n} = 3, 4, 5
    assert list(np.flatnonzero(mdp.actions_reaching(1, 3))) == [3, 4, 5]
    assert list(np.flatnonzero(mdp.actions_reaching(1, 2))) == [0, 1, 2]
    assert list(np.flatnonzero(mdp.actions_reaching(7, 9))) == [6]


@pytest.mark.parametrize("n", [1, 3])
def test_two_path_transitions_are_those_of_figure_1a(n):
    mdp = two_path(n)
    a_star = 2 * n
    assert (mdp.n_states, mdp.n_actions, mdp.a_star) == (6, 2 * n + 1, 2 * n)
    assert mdp.terminal_states == (4, 5, 6)
    got = outcome_sets(mdp)
    for a in range(2 * n):
        assert got[(1, a)] == [(1.0, 2 if a < n else 3, 0.0, False)]
        assert got[(3, a)] == [(0.5, 5, 2.0, True), (0.5, 6, 0.0, True)]
    assert got[(1, a_star)] == [(0.5, 2, 0.0, False), (0.5, 3, 0.0, False)]
    assert got[(3, a_star)] == [(1.0, 5, 2.0, True)]
    for a in range(2 * n + 1):
        assert got[(2, a)] == [(1.0, 4, 1.1, True)]  # reward 1.1 for reaching 4


def test_two_path_without_a_star_has_2n_actions_and_no_reliable_way_to_5():
    mdp = two_path(2, with_a_star=False)
    assert mdp.n_actions == 4 and mdp.a_star is None
    assert mdp.name == "two_path_no_a_star"
    assert not mdp.actions_reaching(3, 5).any()
    for a in range(4):
        assert sorted(mdp.P[3][a]) == [(0.5, 5, 2.0, True), (0.5, 6, 0.0, True)]
        assert mdp.P[1][a] == [(1.0, 2 if a < 2 else 3, 0.0, False)]


def test_make_builds_each_model_by_name():
    assert make("balance_beam", 2).n_states == 16
    assert make("two_path", 2).n_actions == 5
    assert make("two_path_no_a_star", 2).n_actions == 4
    assert sorted(MODELS) == ["balance_beam", "two_path", "two_path_no_a_star"]


def test_make_rejects_unknown_name_listing_the_allowed_ones():
    with pytest.raises(ValueError) as err:
        make("balance-beam", 2)
    msg = str(err.value)
    assert "balance-beam" in msg
    for name in ("balance_beam", "two_path", "two_path_no_a_star"):
        assert name in msg


@pytest.mark.parametrize("bad_n", [0, -1, 1.5, True, False, "3", None])
@pytest.mark.parametrize("model", ["balance_beam", "two_path", "two_path_no_a_star"])
def test_models_reject_bad_size_n(model, bad_n):
    with pytest.raises(ValueError, match="n must be a whole number >= 1"):
        make(model, bad_n)


def test_models_accept_numpy_integer_n():
    assert balance_beam(np.int64(2)).n_actions == 5


def test_a_star_at_state_1_goes_to_3_about_half_the_time():
    mdp = balance_beam(2)
    mdp.reset(seed=2024)
    n_draws = 4000
    to3 = 0
    for _ in range(n_draws):
        mdp.reset()
        s2 = mdp.step(4)[0]
        assert s2 in (2, 3)
        to3 += s2 == 3
    # sd of the fraction = sqrt(0.25 / 4000) ~ 0.0079; 0.04 is 5 sd
    assert abs(to3 / n_draws - 0.5) < 0.04


def test_beam_non_skilled_action_falls_to_16_about_half_the_time():
    mdp = balance_beam(2)
    mdp.reset(seed=99)
    falls = 0
    n_draws = 4000
    for _ in range(n_draws):
        mdp.reset()
        mdp.state = 3  # stand on the beam
        s2, r, terminated, _, _ = mdp.step(0)
        assert s2 in (5, 16)
        falls += s2 == 16
        assert terminated == (s2 == 16)
    assert abs(falls / n_draws - 0.5) < 0.04
