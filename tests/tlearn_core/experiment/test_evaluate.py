"""The exact expected return of a greedy policy."""

from __future__ import annotations

import numpy as np
import pytest
from tlearn_core.experiment.evaluate import greedy_return
from tlearn_core.models import TabularMDP, balance_beam


def _mask(mdp, choose):
    mask = np.zeros((mdp.n_states + 1, mdp.n_actions), dtype=bool)
    for s in mdp.states:
        mask[s, choose(s)] = True
    return mask


def test_the_beam_walked_with_a_star_returns_2_and_the_safe_chain_1():
    mdp = balance_beam(2)  # actions 0, 1 to state 2; 2, 3 to state 3; a* = 4
    a_star = mdp.a_star
    assert greedy_return(mdp, _mask(mdp, lambda s: 2 if s == 1 else a_star)) == 2.0
    assert greedy_return(mdp, _mask(mdp, lambda s: 0)) == 1.0


def test_an_unskilled_walk_on_the_beam_falls_off_as_often_as_the_rules_say():
    mdp = balance_beam(2)
    # to 3, then an action that makes each of the 6 beam steps with probability 1/2
    expected = 2.0 * 0.5 ** 6
    assert greedy_return(mdp, _mask(mdp, lambda s: 2)) == pytest.approx(expected)


def test_ties_are_taken_uniformly_and_the_start_distribution_weighs_the_starts():
    P = {1: {0: [(1.0, 3, 1.0, True)], 1: [(1.0, 3, 3.0, True)]},
         2: {0: [(1.0, 3, 5.0, True)], 1: [(1.0, 3, 5.0, True)]},
         3: {0: [(1.0, 3, 0.0, True)], 1: [(1.0, 3, 0.0, True)]}}
    mdp = TabularMDP("fork", P, {1: 0.5, 2: 0.5}, (3,))
    both = np.ones((4, 2), dtype=bool)
    assert greedy_return(mdp, both) == pytest.approx(0.5 * 2.0 + 0.5 * 5.0)


def test_a_loop_is_cut_at_the_step_limit():
    P = {1: {0: [(1.0, 1, -1.0, False)], 1: [(1.0, 2, 0.0, True)]},
         2: {0: [(1.0, 2, 0.0, True)], 1: [(1.0, 2, 0.0, True)]}}
    mdp = TabularMDP("loop", P, 1, (2,), max_episode_steps=7)
    stay = np.zeros((3, 2), dtype=bool)
    stay[1, 0] = True
    assert greedy_return(mdp, stay) == -7.0
    assert greedy_return(mdp, stay, horizon=3) == -3.0


def test_a_mask_of_the_wrong_shape_is_refused():
    with pytest.raises(ValueError, match="shape"):
        greedy_return(balance_beam(2), np.ones((3, 3), dtype=bool))
