"""What a size costs (issue 17, case 9): estimates from table shapes, without building."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from tlearn_core import sizes
from tlearn_core.learners import (
    DynaQLearner,
    QLearner,
    SkillController,
    TD0Learner,
    TLearner,
)
from tlearn_core.models import MODELS, make


@pytest.mark.parametrize("model", sorted(MODELS))
@pytest.mark.parametrize("n", [1, 2, 7, 50])
def test_the_shape_is_that_of_the_built_model(model, n):
    mdp = make(model, n)
    outcomes = sum(len(outs) for row in mdp.P.values() for outs in row.values())
    assert sizes.model_shape(model, n) == (mdp.n_states, mdp.n_actions,
                                           mdp.table.out_prob.shape[2], outcomes)


def test_every_model_has_a_shape():
    assert set(sizes.SHAPES) == set(MODELS)


@pytest.mark.parametrize("model", sorted(MODELS))
def test_the_estimate_covers_the_measured_peak_of_building_the_model(model):
    make(model, 2)  # compiled code and caches out of the way
    n = 4000  # (8001 actions: under make's limit of 10,000)
    tracemalloc.start()
    try:
        make(model, n)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    estimate = sizes.model_bytes(model, n)
    # (the estimate includes the dense probabilities, made on first use only since they
    # became lazy: the beam's peak is about 0.77 of it, two_path's 0.86)
    assert 0.7 * estimate <= peak <= estimate, (peak, estimate)


def test_the_estimate_needs_no_model_built():
    # balance_beam n = 10^9 would take far more memory than there is: the estimate is instant
    assert sizes.model_bytes("balance_beam", 10**9) > 10**12


@pytest.mark.parametrize("learner_class,algorithm", [
    (TLearner, "t"), (QLearner, "q"), (DynaQLearner, "dyna"), (TD0Learner, "td0"),
    (SkillController, "skill")])
def test_table_bytes_are_those_of_the_learner_tables(learner_class, algorithm):
    for successors in (None, 1, 7, 16, 40):
        learner = learner_class(16, 9, rng=np.random.default_rng(0), successors=successors)
        real = sum(a.nbytes for a in learner.tables.values())
        assert sizes.table_bytes(16, 9, algorithm, successors) == real, successors
        assert sizes.table_bytes(16, 9, None, successors) >= real
    assert sizes.table_bytes(16, 9, algorithm) == sizes.table_bytes(
        16, 9, algorithm, sizes.INITIAL_SUCCESSORS)


def test_table_bytes_grow_with_the_successors_not_with_the_states_squared():
    """The issue's 100 x 100 gridworld (4 actions, at most 4 successors a state): a few MB
    where the dense tables took 4.1 GB."""
    assert sizes.table_bytes(10_000, 4, "t", 4) < 3 * 10**6
    assert sizes.table_bytes(10_000, 4, "td0", 4) < 5 * 10**6
    assert sizes.table_bytes(10_000, 4, "t", 10_000) > 4 * 10**9  # rows of every state


def test_largest_n_is_the_largest_that_fits():
    limit = 50_000_000
    n = sizes.largest_n("balance_beam", limit, 100_000)
    assert sizes.model_bytes("balance_beam", n) <= limit < sizes.model_bytes("balance_beam",
                                                                             n + 1)
    assert sizes.largest_n("balance_beam", 10, 100_000) == 0
    assert sizes.largest_n("two_path", 10**15, 100_000) == 100_000


def test_unknown_model_and_bad_n_are_refused():
    with pytest.raises(ValueError, match="allowed: balance_beam"):
        sizes.model_shape("nope", 3)
    with pytest.raises(ValueError, match="n must be"):
        sizes.model_shape("two_path", 0)


def test_describe():
    assert sizes.describe(2_150_000_000) == "2.1 GB (2,150,000,000 bytes)"
    assert sizes.describe(12) == "12 bytes"
