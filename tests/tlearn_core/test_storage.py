"""Learner.load_tables is all or nothing: every bad input is rejected with a clear message and
leaves the learner's tables exactly as they were."""

from __future__ import annotations

import numpy as np
import pytest
from core_helpers import drive
from tlearn_core import (
    DynaQConfig,
    DynaQLearner,
    QLearner,
    TConfig,
    TD0Learner,
    TLearner,
)
from tlearn_core.models import two_path

CLASSES = [TLearner, QLearner, DynaQLearner, TD0Learner]
SHORTCUTS = {TLearner: ["t_values", "seen", "c_sas", "c_sa"], QLearner: ["q_values"],
             DynaQLearner: ["q_values", "c_sas", "c_sa", "r_sas", "terminal_seen", "pairs",
                            "n_pairs"],
             TD0Learner: ["v_values", "c_sas", "c_sa", "r_sas", "terminal_seen", "pairs",
                          "n_pairs"]}


def trained(cls, seed=0, steps=300, config=None):
    g = np.random.default_rng(seed)
    mdp = two_path(2, rng=g)
    if config is None and cls is DynaQLearner:
        config = DynaQConfig(planning_steps=2)
    L = cls(mdp.n_states, mdp.n_actions, config, rng=g)
    drive(L, mdp, steps)
    return L


def copy_tables(L):
    return {name: v.copy() for name, v in L.tables.items()}


def assert_unchanged(L, before):
    assert set(L.tables) == set(before)
    for name, v in before.items():
        assert L.tables[name].dtype == v.dtype and np.array_equal(L.tables[name], v), name
    for name in SHORTCUTS[type(L)]:
        assert getattr(L, name) is L.tables[name], f"shortcut {name} no longer bound"


def first_float(tables):
    return next(n for n, v in tables.items() if v.dtype.kind == "f")


def _missing(t):
    del t[next(iter(t))]
    return "tables must be"


def _extra(t):
    t["extra"] = np.zeros(1)
    return "tables must be"


def _renamed(t):
    name = next(iter(t))
    t[name + "_x"] = t.pop(name)
    return "tables must be"


def _shape(t):
    name = first_float(t)
    t[name] = np.concatenate([t[name], t[name][:1]])
    return f"table {name} has shape"


def _float32(t):
    name = first_float(t)
    t[name] = t[name].astype(np.float32)
    return f"table {name} has dtype float32; expected float64"


def _nan(t):
    name = first_float(t)
    t[name].flat[-1] = np.nan
    return f"table {name} holds NaN or infinite values"


def _inf(t):
    name = first_float(t)
    t[name].flat[0] = np.inf
    return f"table {name} holds NaN or infinite values"


GENERIC = {"missing_name": _missing, "extra_name": _extra, "renamed": _renamed,
           "wrong_shape": _shape, "wrong_dtype": _float32, "nan": _nan, "inf": _inf}


@pytest.mark.parametrize("case", sorted(GENERIC))
@pytest.mark.parametrize("cls", CLASSES)
def test_load_tables_rejects_bad_input_and_changes_nothing(cls, case):
    L = trained(cls)
    before = copy_tables(L)
    bad = copy_tables(L)
    match = GENERIC[case](bad)
    with pytest.raises(ValueError, match=match):
        L.load_tables(bad)
    assert_unchanged(L, before)


@pytest.mark.parametrize("cls", [TLearner, DynaQLearner, TD0Learner])
def test_load_tables_rejects_int32_counts(cls):
    L = trained(cls)
    before = copy_tables(L)
    bad = copy_tables(L)
    bad["c_sa"] = bad["c_sa"].astype(np.int32)
    with pytest.raises(ValueError, match="table c_sa has dtype int32; expected int64"):
        L.load_tables(bad)
    assert_unchanged(L, before)


@pytest.mark.parametrize("cls", [TLearner, DynaQLearner, TD0Learner])
def test_load_tables_rejects_negative_counts(cls):
    L = trained(cls)
    before = copy_tables(L)
    bad = copy_tables(L)
    bad["c_sas"][1, 0, 2] = -3
    bad["c_sa"] = bad["c_sas"].sum(axis=2)  # consistent sums, but a negative count
    with pytest.raises(ValueError, match="table c_sas holds negative counts"):
        L.load_tables(bad)
    assert_unchanged(L, before)


@pytest.mark.parametrize("cls", [TLearner, DynaQLearner, TD0Learner])
def test_load_tables_rejects_c_sa_inconsistent_with_c_sas(cls):
    L = trained(cls)
    before = copy_tables(L)
    bad = copy_tables(L)
    bad["c_sa"][1, 0] += 1
    with pytest.raises(ValueError, match="c_sa does not match the sums of c_sas"):
        L.load_tables(bad)
    assert_unchanged(L, before)


def test_t_load_tables_rejects_seen_missing_a_counted_transition():
    L = trained(TLearner)
    assert L.seen[1, 2] and L.c_sas[1, :, 2].sum() > 0
    before = copy_tables(L)
    bad = copy_tables(L)
    bad["seen"][1, 2] = False
    with pytest.raises(ValueError, match="seen misses transitions that c_sas counts"):
        L.load_tables(bad)
    assert_unchanged(L, before)


@pytest.mark.parametrize("cls", [DynaQLearner, TD0Learner])
def test_model_load_tables_rejects_n_pairs_inconsistent_with_c_sa(cls):
    L = trained(cls)
    before = copy_tables(L)
    bad = copy_tables(L)
    bad["n_pairs"][0] += 1
    with pytest.raises(ValueError, match="n_pairs does not match"):
        L.load_tables(bad)
    assert_unchanged(L, before)


@pytest.mark.parametrize("cls", [DynaQLearner, TD0Learner])
def test_model_load_tables_rejects_pairs_that_are_not_the_tried_pairs(cls):
    # Only the *number* n_pairs is checked against c_sa, not the list `pairs` itself. A list
    # naming an untried (s, a) is accepted; Dyna-Q's planning then draws it and
    # sample_model falls through to its "unreachable" return (state n_states), backing up
    # Q(s, a) towards a transition never seen. A pair outside the table, e.g. (10**6, 3),
    # is accepted too and makes the compiled kernels index out of bounds (numba does not
    # check bounds).
    L = trained(cls)
    before = copy_tables(L)
    n = int(before["n_pairs"][0])
    tried = {tuple(p) for p in np.argwhere(before["c_sa"] > 0)}
    assert {tuple(p) for p in before["pairs"][:n]} == tried  # as recorded by the learner
    untried = next((s, a) for s in range(1, 7) for a in range(5) if (s, a) not in tried)
    for wrong in (untried, (10 ** 6, 3)):
        bad = copy_tables(L)
        bad["pairs"][0] = wrong
        with pytest.raises(ValueError):
            L.load_tables(bad)
        assert_unchanged(L, before)


@pytest.mark.parametrize("cls", CLASSES)
def test_load_tables_round_trip_copies_and_rebinds(cls):
    A = trained(cls, seed=1)
    B = cls(A.n_states, A.n_actions, A.config, rng=np.random.default_rng(9))
    B.rng.bit_generator.state = A.rng.bit_generator.state  # Dyna-Q plans with random draws
    source = copy_tables(A)
    B.load_tables(source)
    for name, v in A.tables.items():
        assert np.array_equal(B.tables[name], v)
        assert B.tables[name] is not source[name]  # copied, not aliased
    for name in SHORTCUTS[cls]:
        assert getattr(B, name) is B.tables[name]
    # mutating the source afterwards does not reach the learner
    name = first_float(source)
    source[name][...] = 123.0
    assert not np.any(B.tables[name] == 123.0)
    # and both learners now learn identically from the same transitions
    for L in (A, B):
        L.observe(1, 2, 3, 0.0, False)
        L.observe(3, 0, 5, 2.0, True)
    for name, v in A.tables.items():
        assert np.array_equal(B.tables[name], v), name


def test_load_tables_ends_a_pending_on_policy_backup():
    L = TLearner(6, 5, TConfig(on_policy=True), rng=np.random.default_rng(0))
    L.observe(3, 0, 5, 2.0, True)  # T(3,5) = 1
    L.observe(1, 2, 3, 0.0, False)  # pending 1 -> 3
    L.load_tables(copy_tables(L))
    L.observe(3, 0, 5, 2.0, True)
    assert L.t_values[1, 3] == 0.0  # the pending backup did not survive the load
