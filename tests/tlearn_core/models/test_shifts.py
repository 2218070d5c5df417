"""Skills that change, in the core: ``skill_shift`` permutes a model's actions and keeps its
transitions, ``unskilled_success`` changes the beam's unskilled actions, ``count_window``
forgets stale counts (and changes nothing when off), and trials start from carried tables,
go on past convergence and record the policy's correctness."""

from __future__ import annotations

import numpy as np
import pytest
from tlearn_core import QConfig, TConfig, TLearner, run_trial
from tlearn_core import kernels as k
from tlearn_core.config import SkillConfig
from tlearn_core.learners import SkillController
from tlearn_core.models import (
    ModelError,
    TabularMDP,
    balance_beam,
    make_model,
    reference,
    skill_shift,
    two_path,
)
from tlearn_core.models.shifts import MAX_SEED, permutation

# -- the permuted world -------------------------------------------------------------------


@pytest.mark.parametrize("seed", [1, 7, 12345])
def test_a_skill_shift_makes_the_same_transitions_with_other_actions(seed):
    mdp = balance_beam(3)
    shifted = skill_shift(mdp, seed)
    perm = permutation(mdp.n_actions, seed, mdp.a_star)
    assert sorted(perm) == list(range(mdp.n_actions))
    for s in mdp.states:
        for a in range(mdp.n_actions):
            assert shifted.P[s][int(perm[a])] == mdp.P[s][a]
    assert shifted.a_star == int(perm[mdp.a_star]) != mdp.a_star
    assert (shifted.n_states, shifted.terminal_states, shifted.start_state) == (
        mdp.n_states, mdp.terminal_states, mdp.start_state)
    assert shifted.rng is mdp.rng  # the env's draws go on from the same generator


def test_the_shifted_world_s_reference_names_the_new_a_star():
    mdp = balance_beam(4)
    shifted = skill_shift(mdp, 7)
    old, new = reference(mdp), reference(shifted)
    assert list(new.check_states) == list(old.check_states)
    for s in (3, 5, 7, 9, 11, 13):
        assert np.flatnonzero(new.optimal[s]).tolist() == [shifted.a_star]
        assert np.flatnonzero(old.optimal[s]).tolist() == [mdp.a_star]


def test_seed_0_is_no_shift_and_the_same_seed_the_same_permutation():
    mdp = two_path(3)
    assert skill_shift(mdp, 0) is mdp
    assert skill_shift(mdp, 5).P == skill_shift(two_path(3), 5).P


def test_any_model_takes_a_shift():
    taxi = make_model("gymnasium:Taxi-v4")
    shifted = skill_shift(taxi, 3)
    assert shifted.n_actions == taxi.n_actions and shifted.P != taxi.P


@pytest.mark.parametrize("bad", [-1, MAX_SEED + 1, 1.5, True, "7", None])
def test_a_bad_seed_is_refused_naming_skill_shift(bad):
    with pytest.raises(ModelError, match=r"skill_shift must be a whole number in 0\.\."):
        skill_shift(balance_beam(2), bad)


def test_a_model_that_cannot_take_a_shift_is_refused():
    same = TabularMDP(name="same", P={1: {0: [(1.0, 2, 1.0, True)], 1: [(1.0, 2, 1.0, True)]},
                                      2: {0: [(1.0, 2, 0.0, True)], 1: [(1.0, 2, 0.0, True)]}},
                      start_state=1, terminal_states=(2,))
    with pytest.raises(ModelError, match="leaves same unchanged"):
        skill_shift(same, 3)
    single = TabularMDP(name="single", P={1: {0: [(1.0, 2, 1.0, True)]},
                                          2: {0: [(1.0, 2, 0.0, True)]}},
                        start_state=1, terminal_states=(2,))
    with pytest.raises(ModelError, match="single has 1 action; a shift permutes"):
        skill_shift(single, 1)


# -- the milder change --------------------------------------------------------------------


def test_unskilled_success_changes_only_the_unskilled_actions_on_the_beam():
    mdp = balance_beam(2, unskilled_success=0.25)
    assert mdp.P[3][0] == [(0.25, 5, 0.0, False), (0.75, 16, 0.0, True)]
    assert mdp.P[3][mdp.a_star] == [(1.0, 5, 0.0, False)]
    assert mdp.P[1] == balance_beam(2).P[1]
    assert balance_beam(2, unskilled_success=1.0).P[13][0] == [(1.0, 15, 2.0, True)]
    assert two_path(2, unskilled_success=0.75).P[3][0] == [(0.75, 5, 2.0, True),
                                                           (0.25, 6, 0.0, True)]
    assert balance_beam(2).P == balance_beam(2, unskilled_success=0.5).P


@pytest.mark.parametrize("bad", [0, 0.0, -0.1, 1.5, "x", True])
def test_a_bad_unskilled_success_is_refused(bad):
    with pytest.raises(ModelError, match=r"unskilled_success must be a probability in \(0, 1\]"):
        make_model("balance_beam", {"n": 2, "unskilled_success": bad})


# -- forgetting stale counts --------------------------------------------------------------


def test_the_count_window_halves_the_counts_of_an_action_once_they_pass_it():
    learner = TLearner(16, 5, TConfig(count_window=4, epsilon=0.0))
    for outcome in (5, 5, 16, 5, 16):  # the fifth count passes the window of 4
        learner.observe(3, 0, outcome, 0.0, outcome == 16)
    row = learner.succ[3, :learner.n_succ[3]].tolist()
    counts = dict(zip(row, learner.c_sas[3, 0, :len(row)].tolist()))
    assert counts == {5: 1, 16: 1} and learner.c_sa[3, 0] == 2  # (3 // 2, 2 // 2)
    assert learner.c_sa[3, 1] == 0  # the other actions untouched


def test_counts_that_all_round_to_zero_leave_the_action_untried():
    c_sas = np.zeros((2, 1, 3), dtype=np.int64)
    c_sa = np.zeros((2, 1), dtype=np.int64)
    n_succ = np.array([0, 3])
    c_sas[1, 0] = [1, 1, 1]
    c_sa[1, 0] = 3
    k.forget_counts(c_sas, c_sa, n_succ, 1, 0, 2)
    assert c_sas[1, 0].tolist() == [0, 0, 0] and c_sa[1, 0] == 0
    c_sas[1, 0] = [2, 0, 0]
    c_sa[1, 0] = 2
    k.forget_counts(c_sas, c_sa, n_succ, 1, 0, 2)  # not past the window: as it was
    assert c_sas[1, 0].tolist() == [2, 0, 0] and c_sa[1, 0] == 2


def test_the_skill_controller_forgets_likewise():
    skill = SkillController(16, 3, SkillConfig(count_window=2))
    for _ in range(3):
        skill.observe(3, 1, 5, 0.0, False)
    assert skill.c_sa[3, 1] == 1


@pytest.mark.parametrize("bad", [-1, 1.5, 10**10])
def test_a_bad_count_window_is_refused(bad):
    with pytest.raises(ValueError, match="count_window"):
        TConfig(count_window=bad)


def test_count_window_0_changes_nothing():
    mdp = balance_beam(4)
    sol = reference(mdp)
    a = run_trial("t", mdp, sol, seed=3)
    b = run_trial("t", mdp, sol, TConfig(count_window=0), seed=3)
    assert (a.steps, a.episodes, a.shift_episode) == (b.steps, b.episodes, b.shift_episode)


# -- trials from carried tables, past convergence, recorded -------------------------------


def test_a_trial_starts_from_carried_tables_and_learns_the_shifted_world():
    a = balance_beam(4)
    b = skill_shift(a, 7)
    first = run_trial("t", a, reference(a), seed=1)
    assert first.converged
    again = run_trial("t", a, reference(a), seed=2, tables=first.tables)
    assert again.converged and again.episodes == 1  # already right in A
    moved = run_trial("t", b, reference(b), seed=2, tables=first.tables)
    assert moved.converged and moved.episodes > 1
    assert first.tables["c_sa"].sum() < moved.tables["c_sa"].sum()


def test_carried_tables_are_checked_before_a_trial_uses_them():
    a = balance_beam(2)
    first = run_trial("q", a, reference(a), seed=1)
    bad = dict(first.tables, q_values=first.tables["q_values"][:, :3])
    with pytest.raises(ValueError, match="table q_values has shape"):
        run_trial("q", a, reference(a), seed=1, tables=bad)
    with pytest.raises(ValueError, match=r"tables must be \['q_values'\]"):
        run_trial("q", a, reference(a), seed=1, tables={"t_values": np.zeros(3)})
    assert first.tables["q_values"].shape == (17, 5)  # the caller's tables as they were


def test_after_goes_on_past_convergence_and_record_keeps_each_episode():
    mdp = balance_beam(3)
    sol = reference(mdp)
    plain = run_trial("t", mdp, sol, seed=5)
    more = run_trial("t", mdp, sol, seed=5, after=50, record=True)
    assert (more.steps, more.episodes) == (plain.steps, plain.episodes)
    assert more.total_episodes == plain.episodes + 50 and more.total_steps > plain.steps
    assert more.correct.shape == (more.total_episodes,)
    assert more.correct[plain.episodes - 1] == 1.0
    assert np.all(more.correct[:plain.episodes - 1] < 1.0)
    assert np.all((more.correct >= 0) & (more.correct <= 1))
    assert plain.correct is None


def test_after_must_be_a_whole_number():
    mdp = balance_beam(2)
    with pytest.raises(ValueError, match="after must be a whole number >= 0"):
        run_trial("q", mdp, reference(mdp), QConfig(), after=-1)
