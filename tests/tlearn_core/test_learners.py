"""The learners (``tlearn_core.learners``): the learning rules and Algorithm 1's action
selection, one backup at a time, by hand; T-values converging to T# under a random policy;
the compiled step's look-up.

Defaults: alpha = 0.5, gamma = 0.85, kappa = 0.75 (section 4)."""

from __future__ import annotations

import numpy as np
import pytest
from core_helpers import CHI2_999, chi_square, drive
from hypothesis import given, settings
from hypothesis import strategies as st
from tlearn_core import (
    DynaQConfig,
    DynaQLearner,
    QConfig,
    QLearner,
    SkillConfig,
    SkillController,
    TConfig,
    TD0Learner,
    TLearner,
    sizes,
)
from tlearn_core import kernels as k
from tlearn_core.models import balance_beam, solve, two_path
from tlearn_core.trial import ALGORITHMS

A, G, KAPPA = 0.5, 0.85, 0.75


def t_learner(n_states=6, n_actions=5, **cfg):
    return TLearner(n_states, n_actions, TConfig(**cfg), rng=np.random.default_rng(0))


def slot(L, s, s2):
    """The slot of s2 in the row of s (ValueError if s -> s2 was not seen)."""
    return list(L.succ[s, :L.n_succ[s]]).index(s2)


def count(L, s, a, s2):
    """C_sas' of the transition s --a--> s2 (0 if never seen)."""
    return int(L.c_sas[s, a, slot(L, s, s2)]) if L.seen(s, s2) else 0


def seen_matrix(L):
    """Which transitions s -> s2 were seen, as a dense (n_states + 1)^2 boolean array."""
    out = np.zeros((L.n_states + 1, L.n_states + 1), dtype=bool)
    for s in range(1, L.n_states + 1):
        out[s, L.succ[s, :L.n_succ[s]]] = True
    return out


# -- T-learning, off-policy (section 3.2) --------------------------------------------------


def test_t_backup_by_hand_terminal_then_predecessor():
    L = t_learner()
    L.observe(3, 0, 5, 2.0, True)
    assert L.t_value(3, 5) == pytest.approx(1.0)  # 0 + 0.5 * (2 - 0)
    L.observe(1, 2, 3, 0.0, False)
    assert L.t_value(1, 3) == pytest.approx(0.425)  # 0 + 0.5 * (0 + 0.85 * 1.0 - 0)
    L.observe(1, 2, 3, 0.0, False)
    assert L.t_value(1, 3) == pytest.approx(0.6375)  # 0.425 + 0.5 * (0.85 - 0.425)
    L.observe(3, 1, 5, 2.0, True)
    assert L.t_value(3, 5) == pytest.approx(1.5)  # 1 + 0.5 * (2 - 1)
    assert L.seen(3, 5) and L.seen(1, 3) and not L.seen(3, 6)
    # counts (Algorithm 1, line 2)
    assert count(L, 1, 2, 3) == 2 and L.c_sa[1, 2] == 2
    assert count(L, 3, 0, 5) == 1 and count(L, 3, 1, 5) == 1 and L.c_sa[3].sum() == 2


def test_t_terminal_target_is_reward_alone():
    L = t_learner()
    # something "after" 5 with a large value must not leak into a terminal backup
    L.observe(5, 0, 6, 10.0, True)  # T(5, 6) = 5
    L.observe(3, 0, 5, 2.0, True)
    assert L.t_value(3, 5) == pytest.approx(1.0)  # 0.5 * 2, not 0.5 * (2 + 0.85 * 5)


def test_t_max_is_over_observed_successors_only():
    L = t_learner(n_states=4, n_actions=2)
    L.observe(2, 0, 3, -1.0, True)  # T(2, 3) = 0.5 * (-1) = -0.5, the only successor of 2
    L.observe(1, 0, 2, 0.0, False)
    # target = 0 + 0.85 * max over observed {T(2,3) = -0.5} = -0.425; T(1,2) = 0.5 * -0.425
    # (an unobserved T(2, 4) = 0 taken into the max would leave T(1, 2) at 0)
    assert L.t_value(1, 2) == pytest.approx(-0.2125)


def test_t_max_with_no_observed_successor_is_zero():
    L = t_learner()
    L.observe(1, 0, 2, 0.3, False)
    assert L.t_value(1, 2) == pytest.approx(0.15)  # 0.5 * (0.3 + 0.85 * 0)


def test_t_max_takes_the_best_of_several_successors():
    L = t_learner()
    L.observe(3, 0, 5, 2.0, True)   # T(3,5) = 1.0
    L.observe(3, 0, 6, 0.0, True)   # T(3,6) = 0.0
    L.observe(1, 3, 3, 0.0, False)  # 0.5 * 0.85 * max(1.0, 0.0)
    assert L.t_value(1, 3) == pytest.approx(0.425)


def test_report_walkthrough_figure_1a_t_prefers_3_before_a_star_is_tried():
    """Section 3.2: the first time 3 -> 5 is made, with any action, a later backup of 1 -> 3
    makes T(1, 3) > T(1, 2), even though 1 -> 2 -> 4 was seen (twice) before, and before
    a* was ever taken in state 3."""
    n = 2
    mdp = two_path(n)
    a_star = mdp.a_star
    L = TLearner(mdp.n_states, mdp.n_actions, rng=np.random.default_rng(0))
    for _ in range(2):  # two episodes 1 -> 2 -> 4 with action a_1
        L.observe(1, 0, 2, 0.0, False)
        L.observe(2, 0, 4, 1.1, True)
    # T(2,4): 0.55, then 0.825; T(1,2): 0.5*0.85*0 = 0, then 0.5*(0.85*0.55) = 0.23375
    assert L.t_value(2, 4) == pytest.approx(0.825)
    assert L.t_value(1, 2) == pytest.approx(0.23375)
    # one episode 1 -> 3 -> 5 with the unskilled action a_{n+1} = 2 (lucky coin flip)
    L.observe(1, n, 3, 0.0, False)   # 3 has no observed successor yet: T(1,3) = 0
    L.observe(3, n, 5, 2.0, True)    # T(3,5) = 1.0
    assert L.t_value(1, 3) == 0.0 and L.t_value(1, 3) < L.t_value(1, 2)
    # the next backup of 1 -> 3 flips the preference
    L.observe(1, n, 3, 0.0, False)   # T(1,3) = 0.5 * 0.85 * 1.0 = 0.425
    assert L.t_value(1, 3) == pytest.approx(0.425)
    assert L.t_value(1, 3) > L.t_value(1, 2)
    assert L.prefers(1, 3, 2)
    assert L.c_sa[3, a_star] == 0  # a* never taken in state 3
    # and the policy now heads for 3: lookahead values at state 1
    #   a_1 (tried, 1 -> 2 twice): T(1,2) = 0.23375
    #   a_{n+1} (tried, 1 -> 3 twice): T(1,3) = 0.425
    #   untried: 0.75 * 0.425 + 0.25 / 2 * 0.23375 = 0.34796875
    values = L.action_values(1)
    assert values[0] == pytest.approx(0.23375)
    assert values[n] == pytest.approx(0.425)
    assert values[[1, 3, 4]] == pytest.approx([0.34796875] * 3)
    assert list(np.flatnonzero(L.greedy_actions(1))) == [n]
    assert L.goal_state(1) == 3


# -- the on-policy rule (section 3.1) ------------------------------------------------------


def test_on_policy_backs_up_with_the_next_observed_transition_not_the_max():
    L = t_learner(on_policy=True)
    L.observe(3, 0, 5, 2.0, True)   # terminal: T(3,5) = 0.5 * 2 = 1.0 at once
    L.observe(3, 0, 6, 0.0, True)   # T(3,6) = 0
    assert L.t_value(3, 5) == pytest.approx(1.0)
    L.observe(1, 2, 3, 0.0, False)  # waits for the next transition
    assert L.t_value(1, 3) == 0.0
    L.observe(3, 0, 6, 0.0, True)   # next observed is 3 -> 6: target 0 + 0.85 * T(3,6) = 0
    assert L.t_value(1, 3) == 0.0  # (T-learning proper would give 0.5 * 0.85 * 1.0 = 0.425)
    L.end_episode()
    L.observe(1, 2, 3, 0.0, False)
    L.observe(3, 0, 5, 2.0, True)
    # target uses T(3,5) *before* its own update: 0 + 0.85 * 1.0; T(1,3) = 0.5 * 0.85 = 0.425
    assert L.t_value(1, 3) == pytest.approx(0.425)
    assert L.t_value(3, 5) == pytest.approx(1.5)  # then 1 + 0.5 * (2 - 1)


def test_on_policy_non_terminal_chain_by_hand():
    L = t_learner(n_states=16, n_actions=3, on_policy=True)
    L.observe(12, 0, 14, 1.0, True)  # T(12,14) = 0.5
    L.observe(10, 0, 12, 0.0, False)
    L.observe(12, 0, 14, 1.0, True)  # T(10,12) = 0.5 * 0.85 * 0.5 = 0.2125; T(12,14) = 0.75
    assert L.t_value(10, 12) == pytest.approx(0.2125)
    assert L.t_value(12, 14) == pytest.approx(0.75)
    # a pending backup is done with the reward of *its own* transition
    L.observe(8, 0, 10, 0.4, False)
    L.observe(10, 0, 12, 0.0, False)  # T(8,10) = 0.5 * (0.4 + 0.85 * 0.2125) = 0.2903125
    assert L.t_value(8, 10) == pytest.approx(0.2903125)
    assert L.t_value(10, 12) == pytest.approx(0.2125)  # still waiting for its successor


def test_on_policy_pending_backup_is_dropped_at_end_episode():
    L = t_learner(on_policy=True)
    L.observe(3, 0, 5, 2.0, True)  # T(3,5) = 1
    L.observe(1, 2, 3, 0.0, False)
    L.end_episode()                # e.g. the episode was cut short
    L.observe(3, 0, 5, 2.0, True)
    assert L.t_value(1, 3) == 0.0


def test_on_policy_pending_backup_needs_a_connected_transition():
    L = t_learner(on_policy=True)
    L.observe(3, 0, 5, 2.0, True)  # T(3,5) = 1
    L.observe(1, 2, 3, 0.0, False)
    L.observe(2, 0, 4, 1.1, True)  # does not start at 3: 1 -> 3's backup is dropped
    assert L.t_value(1, 3) == 0.0
    assert L.t_value(2, 4) == pytest.approx(0.55)


# -- Algorithm 1: the one-step lookahead ----------------------------------------------------


def loaded_t_learner(t_entries, counts, n_states=6, n_actions=5, kappa=KAPPA):
    """A TLearner whose tables are set by load_tables: ``t_entries`` {(s, s2): T} (all seen),
    ``counts`` {(s, a, s2): C}, written into the rows of successors seen as a learner keeps
    them (``kernels.Tables``)."""
    L = TLearner(n_states, n_actions, TConfig(kappa=kappa), rng=np.random.default_rng(0))
    rows = {}
    for s, s2 in list(t_entries) + [(s, s2) for s, _, s2 in counts]:
        rows.setdefault(s, set()).add(s2)
    slots = max([1] + [len(row) for row in rows.values()])
    s1 = n_states + 1
    tables = {"succ": np.zeros((s1, slots), dtype=np.int64),
              "n_succ": np.zeros(s1, dtype=np.int64), "t_values": np.zeros((s1, slots)),
              "c_sas": np.zeros((s1, n_actions, slots), dtype=np.int64)}
    for s, row in rows.items():
        tables["succ"][s, :len(row)] = sorted(row)
        tables["n_succ"][s] = len(row)
    for (s, s2), value in t_entries.items():
        tables["t_values"][s, sorted(rows[s]).index(s2)] = value
    for (s, a, s2), c in counts.items():
        tables["c_sas"][s, a, sorted(rows[s]).index(s2)] = c
    tables["c_sa"] = tables["c_sas"].sum(axis=2)
    L.load_tables(tables)
    return L


def test_algorithm_1_untried_and_tried_values_by_hand():
    L = loaded_t_learner({(1, 2): 0.4, (1, 3): 1.2},
                         {(1, 0, 2): 3, (1, 1, 3): 1, (1, 1, 2): 1})
    v = L.action_values(1)
    assert v[0] == pytest.approx(0.4)                 # 3/3 * T(1,2)
    assert v[1] == pytest.approx((1.2 + 0.4) / 2)     # 1/2 * 1.2 + 1/2 * 0.4 = 0.8
    # untried (a = 2, 3, 4): kappa * max T + (1 - kappa) / n * others, n = 2 seen successors
    untried = 0.75 * 1.2 + 0.25 / 2 * 0.4              # = 0.95
    assert v[2:] == pytest.approx([untried] * 3)
    g = L.greedy_actions(1)
    assert list(np.flatnonzero(g)) == [2, 3, 4]        # the three untried tie for best


def test_algorithm_1_untried_value_with_three_seen_successors():
    L = loaded_t_learner({(1, 2): 0.4, (1, 3): 1.2, (1, 4): -1.0}, {})
    # n = 3: 0.75 * 1.2 + 0.25 / 3 * (0.4 - 1.0) = 0.9 - 0.05 = 0.85
    assert L.action_values(1) == pytest.approx([0.85] * 5)


def test_algorithm_1_uses_the_configured_kappa():
    L = loaded_t_learner({(1, 2): 0.4, (1, 3): 1.2}, {}, kappa=0.6)
    # 0.6 * 1.2 + 0.4 / 2 * 0.4 = 0.72 + 0.08 = 0.8
    assert L.action_values(1) == pytest.approx([0.8] * 5)


def test_algorithm_1_no_successor_seen_gives_zero_for_all():
    L = t_learner()
    assert np.array_equal(L.action_values(1), np.zeros(5))
    assert L.greedy_actions(1).all()


def test_algorithm_1_reliable_tried_action_beats_untried_once_it_is_the_best():
    # the beam after a* was found at 3: C(3, a*, 5) = 2 -> value T(3,5) = 1.7 > untried
    # 0.75 * 1.7 + 0.125 * 0 = 1.275; an unskilled tried action: (1 * 1.7 + 1 * 0) / 2 = 0.85
    L = loaded_t_learner({(3, 5): 1.7, (3, 6): 0.0}, {(3, 4, 5): 2, (3, 0, 5): 1, (3, 0, 6): 1})
    v = L.action_values(3)
    assert v[4] == pytest.approx(1.7) and v[0] == pytest.approx(0.85)
    assert v[1:4] == pytest.approx([1.275] * 3)
    assert list(np.flatnonzero(L.greedy_actions(3))) == [4]


def test_greedy_actions_reports_every_tie():
    L = loaded_t_learner({(1, 2): 0.5, (1, 3): 0.5}, {(1, 0, 2): 1, (1, 2, 3): 1})
    v = L.action_values(1)
    assert v[0] == v[2] == 0.5
    g = L.greedy_actions(1)
    assert g.dtype == np.bool_ and np.array_equal(g, v == v.max())


def test_action_values_returns_a_copy():
    L = loaded_t_learner({(1, 2): 0.5}, {(1, 0, 2): 1})
    v = L.action_values(1)
    v[:] = 99.0
    assert L.action_values(1)[0] == 0.5


def test_goal_state_is_argmax_over_observed_successors():
    L = t_learner()
    assert L.goal_state(1) == -1  # nothing observed
    L.observe(3, 0, 6, 0.0, True)
    assert L.goal_state(3) == 6   # the only observed successor, even with T = 0
    L.observe(3, 0, 5, 2.0, True)
    assert L.goal_state(3) == 5
    states, values = L.successors(3)
    assert list(states) == [5, 6] and values == pytest.approx([1.0, 0.0])


def test_goal_state_ignores_unobserved_zero_and_breaks_ties_low():
    L = loaded_t_learner({(1, 3): -0.5, (1, 2): -0.7}, {})
    assert L.goal_state(1) == 3  # not 4, 5 or 6 whose unobserved T is 0
    L2 = loaded_t_learner({(1, 3): 0.5, (1, 2): 0.5}, {})
    assert L2.goal_state(1) == 2


# -- a pure-Python reference of T-learning and Algorithm 1 (property tests) -----------------

transition = st.tuples(st.integers(1, 4), st.integers(0, 2), st.integers(1, 4),
                       st.sampled_from([-1.0, 0.0, 0.5, 2.0]), st.booleans())


@settings(max_examples=80, deadline=None)
@given(st.lists(transition, max_size=30), transition, st.booleans())
def test_learning_keeps_goal_row_says_when_a_transition_leaves_a_goal_row_as_it_was(
        history, last, on_policy):
    """``learning_keeps_goal_row(s, s2)`` is true exactly where learning s -> s2 (not
    terminal) cannot change ``goal_row(s2)`` (the T-learner then names that goal before
    it learns); off- and on-policy (where a waiting backup writes another row). Where it
    says true, the row is the same after the learning, every time."""
    L = TLearner(4, 3, TConfig(on_policy=on_policy, alpha=0.5, gamma=0.9),
                 rng=np.random.default_rng(0))
    for s, a, s2, r, terminal in history:
        L.observe(s, a, s2, r, terminal)
    s, a, s2, r, _ = last
    before = L.goal_row(s2)
    keeps = L.learning_keeps_goal_row(s, s2)
    waiting = L._pending.copy()
    L.observe(s, a, s2, r, False)
    after = L.goal_row(s2)
    same = (before[:2] == after[:2] and np.array_equal(before[2], after[2])
            and np.array_equal(before[3], after[3]))
    if keeps:
        assert same
    # where it says false, the learning writes the row of s2: itself (s == s2), or the
    # waiting backup's source
    wrote_s2 = s == s2 or (on_policy and waiting[0] == 1 and waiting[2] == s
                           and waiting[1] == s2)
    assert keeps == (not wrote_s2)


def test_learning_keeps_goal_row_on_policy_where_the_waiting_backup_writes_it():
    """On-policy, the backup of 2 -> 3 waits for the next transition; learning 3 -> 2
    writes it, into the row of 2: so the goal row of 2 is not kept, and changes."""
    L = t_learner(4, 3, on_policy=True, alpha=0.5, gamma=0.9)
    L.observe(2, 0, 4, 1.0, True)   # T(2, 4) = 0.5: the goal of 2 is 4
    L.observe(3, 0, 2, 0.0, True)   # T(3, 2) = 0
    L.observe(1, 0, 2, 0.0, False)  # its backup waits (a row other than 3's: kept)
    assert L.learning_keeps_goal_row(2, 3)
    L.observe(2, 0, 3, 4.0, False)  # waits for 3 -> 2
    assert not L.learning_keeps_goal_row(3, 2)
    before = L.goal_row(2)
    L.observe(3, 0, 2, 0.0, False)  # T(2, 3) = 0.5 * 4 = 2 now: the goal of 2 is 3
    assert (before[0], L.goal_row(2)[0]) == (4, 3)
    assert not L.learning_keeps_goal_row(2, 2)
    assert t_learner().learning_keeps_goal_row(3, 2)  # off-policy: only the row of 3


def reference_t(transitions, alpha, gamma):
    T, seen = {}, set()
    for s, _, s2, r, terminal in transitions:
        seen.add((s, s2))
        if terminal:
            target = r
        else:
            succ = [T.get((x, y), 0.0) for (x, y) in seen if x == s2]
            target = r + gamma * (max(succ) if succ else 0.0)
        old = T.get((s, s2), 0.0)
        T[(s, s2)] = old + alpha * (target - old)
    return T, seen


@settings(max_examples=60, deadline=None)
@given(st.lists(transition, max_size=30), st.sampled_from([0.1, 0.5, 1.0]),
       st.sampled_from([0.0, 0.85, 0.99]))
def test_t_learning_matches_a_python_reference(transitions, alpha, gamma):
    L = TLearner(4, 3, TConfig(alpha=alpha, gamma=gamma), rng=np.random.default_rng(0))
    for s, a, s2, r, terminal in transitions:
        L.observe(s, a, s2, r, terminal)
    T, seen = reference_t(transitions, alpha, gamma)
    want = np.zeros((5, 5))
    for key, value in T.items():
        want[key] = value
    assert np.allclose(L.dense_t_values(), want, rtol=1e-12, atol=1e-12)
    assert {tuple(x) for x in np.argwhere(seen_matrix(L))} == seen


def reference_algorithm_1(T, seen, counts, s, n_actions, kappa):
    succ = [y for (x, y) in seen if x == s]
    n = len(succ)
    out = []
    for a in range(n_actions):
        c_sa = sum(c for (x, b, _), c in counts.items() if x == s and b == a)
        if c_sa == 0:
            if n == 0:
                out.append(0.0)
                continue
            best = max(T[(s, y)] for y in succ)
            # Algorithm 1: p = kappa where T(s, s') is the maximum, (1 - kappa) / n elsewhere
            out.append(sum((kappa if T[(s, y)] == best else (1 - kappa) / n) * T[(s, y)]
                           for y in succ))
        else:
            out.append(sum(c * T[(s, y)] for (x, b, y), c in counts.items()
                           if x == s and b == a) / c_sa)
    return out


@settings(max_examples=60, deadline=None)
@given(st.dictionaries(st.integers(2, 5), st.sampled_from([-1.0, -0.3, 0.0, 0.4, 1.2, 2.0]),
                       max_size=4),
       st.lists(st.tuples(st.integers(0, 3), st.integers(1, 4)), max_size=8),
       st.sampled_from([0.0, 0.5, 0.75, 1.0]))
def test_algorithm_1_matches_a_python_reference(row, tries, kappa):
    succ = sorted(row)
    t_entries = {(1, y): v for y, v in row.items()}
    counts = {}
    if succ:
        for a, c in tries:
            key = (1, a, succ[c % len(succ)])
            counts[key] = counts.get(key, 0) + c
    L = loaded_t_learner(t_entries, counts, kappa=kappa, n_actions=4)
    want = reference_algorithm_1({k: v for k, v in t_entries.items()},
                                 set(t_entries), counts, 1, 4, kappa)
    assert L.action_values(1) == pytest.approx(want, rel=1e-12, abs=1e-12)


# -- Q-learning, Dyna-Q, TD(0) ---------------------------------------------------------------


def test_q_backup_by_hand():
    L = QLearner(6, 5, rng=np.random.default_rng(0))
    L.observe(3, 4, 5, 2.0, True)
    assert L.q_values[3, 4] == pytest.approx(1.0)     # 0.5 * (2 - 0)
    L.observe(1, 2, 3, 0.0, False)
    assert L.q_values[1, 2] == pytest.approx(0.425)   # 0.5 * (0 + 0.85 * max Q(3,.) = 1)
    L.observe(3, 0, 6, 0.0, True)
    assert L.q_values[3, 0] == 0.0
    L.observe(1, 2, 3, 0.0, False)
    assert L.q_values[1, 2] == pytest.approx(0.6375)  # 0.425 + 0.5 * (0.85 - 0.425)
    assert np.count_nonzero(L.q_values) == 2


def test_q_terminal_target_is_reward_and_q_init_is_the_start():
    L = QLearner(6, 5, QConfig(q_init=1.0), rng=np.random.default_rng(0))
    assert np.all(L.q_values == 1.0)
    L.observe(3, 0, 6, 0.0, True)
    # target r = 0, not 0 + 0.85 * max Q(6, .) = 0.85: Q = 1 + 0.5 * (0 - 1) = 0.5
    assert L.q_values[3, 0] == pytest.approx(0.5)
    L.observe(3, 4, 5, 2.0, True)
    assert L.q_values[3, 4] == pytest.approx(1.5)   # 1 + 0.5 * (2 - 1)
    L.observe(1, 0, 2, 0.0, False)
    assert L.q_values[1, 0] == pytest.approx(0.925)  # 1 + 0.5 * (0 + 0.85 * 1 - 1)
    assert list(np.flatnonzero(L.greedy_actions(3))) == [4]
    # the optimistic start makes the untried actions at 1 look better than the tried one
    assert list(np.flatnonzero(L.greedy_actions(1))) == [1, 2, 3, 4]


def test_dyna_planning_backups_by_hand():
    L = DynaQLearner(6, 5, DynaQConfig(planning_steps=3), rng=np.random.default_rng(0))
    L.observe(3, 4, 5, 2.0, True)
    # real backup 0 -> 1.0, then 3 planning backups of the only tried pair (3, a*) -> 5:
    # 1.5, 1.75, 1.875
    assert L.q_values[3, 4] == pytest.approx(1.875)
    assert L.n_pairs[0] == 1 and list(L.pairs[0]) == [3, 4]
    assert L.terminal_seen[5] and L.r_sas[3, 4, slot(L, 3, 5)] == 2.0


def test_dyna_with_zero_planning_steps_equals_q_learning_exactly():
    seed, steps = 31, 3000
    runs = []
    for learner_cls, cfg in ((QLearner, QConfig()), (DynaQLearner, DynaQConfig(planning_steps=0))):
        g = np.random.default_rng(seed)
        mdp = balance_beam(2, rng=g)
        L = learner_cls(mdp.n_states, mdp.n_actions, cfg, rng=g)
        actions = []
        s, _ = mdp.reset()
        for _ in range(steps):
            a = L.select_action(s)
            actions.append(a)
            s2, r, terminal, _, _ = mdp.step(a)
            L.observe(s, a, s2, r, terminal)
            s = mdp.reset()[0] if terminal else s2
        runs.append((actions, L.q_values.copy()))
    assert runs[0][0] == runs[1][0]
    assert np.array_equal(runs[0][1], runs[1][1])


def test_td0_backup_and_lookahead_by_hand():
    L = TD0Learner(6, 5, rng=np.random.default_rng(0))
    L.observe(3, 0, 5, 2.0, True)
    assert L.v_values[3] == pytest.approx(1.0)      # 0.5 * (2 - 0)
    L.observe(1, 1, 3, 0.0, False)
    assert L.v_values[1] == pytest.approx(0.425)    # 0.5 * (0 + 0.85 * 1.0)
    v1 = L.action_values(1)
    assert v1[1] == pytest.approx(0.85)             # R^ = 0, + 0.85 * V(3)
    assert v1[[0, 2, 3, 4]] == pytest.approx([0.0] * 4)  # untried: 0
    assert L.action_values(3)[0] == pytest.approx(2.0)   # R^ = 2, 5 ended an episode: no V(5)
    L.observe(3, 0, 6, 0.0, True)
    assert L.v_values[3] == pytest.approx(0.5)      # 1 + 0.5 * (0 - 1)
    assert L.action_values(3)[0] == pytest.approx(1.0)   # (1 * 2 + 1 * 0) / 2
    assert L.action_values(1)[1] == pytest.approx(0.425)  # 0.85 * V(3) = 0.85 * 0.5


def test_td0_terminal_target_is_reward_alone():
    L = TD0Learner(6, 5, rng=np.random.default_rng(0))
    L.v_values[5] = 3.0  # never updated in practice; must not leak into a terminal backup
    L.observe(3, 0, 5, 2.0, True)
    assert L.v_values[3] == pytest.approx(1.0)


# -- observe() input checks --------------------------------------------------------------------


@pytest.mark.parametrize("args,match", [
    ((0, 0, 2, 0.0, False), "state 0 is out of range; allowed: 1..6"),
    ((1, 0, 7, 0.0, False), "state 7 is out of range"),
    ((1, 5, 2, 0.0, False), "action 5 is out of range; allowed: 0..4"),
    ((1, -1, 2, 0.0, False), "action -1 is out of range"),
    ((1, True, 2, 0.0, False), "action True is out of range"),
    ((1, 0, 2, float("nan"), False), "reward must be a finite number"),
])
@pytest.mark.parametrize("cls", [TLearner, QLearner, DynaQLearner, TD0Learner])
def test_observe_rejects_bad_input(cls, args, match):
    L = cls(6, 5, rng=np.random.default_rng(0))
    before = {name: v.copy() for name, v in L.tables.items()}
    with pytest.raises(ValueError, match=match):
        L.observe(*args)
    for name, v in before.items():
        assert np.array_equal(L.tables[name], v)


@pytest.mark.parametrize("n_states,n_actions", [(0, 3), (3, 0), (True, 3), (2.0, 3)])
def test_learner_rejects_bad_sizes(n_states, n_actions):
    with pytest.raises(ValueError, match="must be a whole number >= 1"):
        TLearner(n_states, n_actions)


def test_learner_rejects_config_of_another_learner():
    with pytest.raises(TypeError, match="config must be a TConfig"):
        TLearner(6, 5, QConfig())


# -- action selection: ties and epsilon ---------------------------------------------------------


def act(learner, s, epsilon):
    """The compiled loop's epsilon-greedy choice (``kernels.epsilon_greedy``, with the
    generator as the trial loop passes it) on ``learner``'s tables."""
    return int(k.epsilon_greedy(ALGORITHMS[learner.algorithm], *learner._compiled_arrays(), s,
                                epsilon, 0.0, 0.9, learner._values, learner.rng))


def test_a_tie_is_broken_uniformly_over_the_tied_best():
    # best_and_ties, then nth_best with one draw integers(0, ties): the compiled act's way
    g = np.random.default_rng(2011)
    values = np.array([1.0, 0.0, 1.0, 1.0, 0.5, 1.0])
    first, ties = k.best_and_ties(values)
    counts = np.zeros(6, dtype=int)
    for _ in range(4000):
        counts[k.nth_best(values, first, g.integers(0, ties))] += 1
    assert counts[1] == 0 and counts[4] == 0  # never a non-best index
    assert chi_square(counts[[0, 2, 3, 5]], [0.25] * 4) < CHI2_999[3]


@pytest.mark.parametrize("compiled", [False, True])
def test_a_single_best_draws_nothing(compiled):
    L = QLearner(6, 3, QConfig(epsilon=0.0), rng=np.random.default_rng(5))
    L.q_values[1] = [0.0, 3.0, 1.0]
    state = L.rng.bit_generator.state
    chosen = act(L, 1, 0.0) if compiled else L.select_action(1)
    assert chosen == 1
    assert L.rng.bit_generator.state == state


def test_select_action_without_exploration_is_uniform_over_ties():
    L = QLearner(6, 5, QConfig(epsilon=0.0), rng=np.random.default_rng(17))
    L.q_values[1] = [0.2, 0.7, 0.7, 0.1, 0.7]
    counts = np.zeros(5, dtype=int)
    for _ in range(3000):
        counts[L.select_action(1)] += 1
    assert counts[0] == counts[3] == 0
    assert chi_square(counts[[1, 2, 4]], [1 / 3] * 3) < CHI2_999[2]


def test_epsilon_zero_never_explores():
    L = QLearner(6, 5, QConfig(epsilon=0.0), rng=np.random.default_rng(3))
    L.q_values[1, 2] = 1.0
    assert {L.select_action(1) for _ in range(2000)} == {2}


def test_explore_false_is_greedy_even_with_epsilon_one():
    L = QLearner(6, 5, QConfig(epsilon=1.0), rng=np.random.default_rng(3))
    L.q_values[1, 2] = 1.0
    assert {L.select_action(1, explore=False) for _ in range(2000)} == {2}


def test_epsilon_one_is_uniform_over_all_actions():
    L = QLearner(6, 5, QConfig(epsilon=1.0), rng=np.random.default_rng(4))
    L.q_values[1, 2] = 1.0
    counts = np.zeros(5, dtype=int)
    for _ in range(5000):
        counts[L.select_action(1)] += 1
    assert chi_square(counts, [0.2] * 5) < CHI2_999[4]


def test_epsilon_point_one_explores_about_a_tenth_of_the_time():
    L = QLearner(6, 5, rng=np.random.default_rng(6))  # default epsilon 0.1
    L.q_values[1, 2] = 1.0
    draws = 10000
    other = sum(L.select_action(1) != 2 for _ in range(draws))
    # P(non-greedy) = 0.1 * 4/5 = 0.08; sd = sqrt(0.08 * 0.92 / 10000) ~ 0.0027
    assert abs(other / draws - 0.08) < 0.015


def test_compiled_act_epsilon_zero_and_one():
    L = QLearner(6, 3, rng=np.random.default_rng(8))
    L.q_values[1] = [0.0, 0.0, 5.0]
    assert {act(L, 1, 0.0) for _ in range(500)} == {2}
    counts = np.zeros(3, dtype=int)
    for _ in range(3000):
        counts[act(L, 1, 1.0)] += 1
    assert chi_square(counts, [1 / 3] * 3) < CHI2_999[2]


def test_greedy_within_checks_every_tied_best():
    allowed = np.array([False, True, True])
    assert k.greedy_within(np.array([0.0, 1.0, 1.0]), allowed)
    assert not k.greedy_within(np.array([1.0, 1.0, 0.0]), allowed)
    assert k.greedy_within(np.array([0.0, 0.5, 1.0]), allowed)


# -- T-values converge to T# under a random policy ----------------------------------------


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
    assert np.array_equal(seen_matrix(L), possible)  # every possible transition, nothing else
    # T#(1,2) = 0.935, T#(1,3) = 1.7, T#(2,4) = 1.1, T#(3,5) = 2, T#(3,6) = 0
    assert L.t_value(1, 3) == pytest.approx(0.85 * 2, abs=1e-9)
    assert L.t_value(1, 2) == pytest.approx(0.85 * 1.1, abs=1e-9)
    assert np.allclose(L.dense_t_values()[possible], T_sharp[possible], rtol=0, atol=1e-9)
    assert np.all(L.dense_t_values()[~possible] == 0.0)
    # the lookahead at state 1 now prefers the actions that reach 3 for sure
    assert L.goal_state(1) == 3 and L.goal_state(3) == 5


def test_t_values_converge_to_t_sharp_on_the_balance_beam():
    mdp, L = random_policy_t(lambda g: balance_beam(2, rng=g), seed=1, episodes=6000)
    T_sharp = solve(mdp).t_sharp
    possible = ~np.isnan(T_sharp)
    assert np.array_equal(seen_matrix(L), possible)
    assert L.t_value(1, 3) == pytest.approx(0.85 ** 6 * 2, abs=1e-9)
    assert L.t_value(1, 2) == pytest.approx(0.85 ** 6, abs=1e-9)
    assert np.allclose(L.dense_t_values()[possible], T_sharp[possible], rtol=0, atol=1e-9)


def test_t_values_without_a_star_still_prefer_3_the_reports_failure_case():
    # section 3.2.1: without a*, T-learning still values 1 -> 3 above 1 -> 2 (1.7 > 0.935)
    # although Q*(1, ->3) = 0.85 < Q*(1, ->2) = 0.935
    mdp, L = random_policy_t(lambda g: two_path(2, with_a_star=False, rng=g), seed=2,
                             episodes=2000)
    assert L.t_value(1, 3) == pytest.approx(1.7, abs=1e-9)
    assert L.t_value(1, 2) == pytest.approx(0.935, abs=1e-9)
    assert L.prefers(1, 3, 2)


def test_the_learners_compiled_step_is_looked_up_again_after_a_load():
    from tlearn_core import TLearner

    learner = TLearner(5, 3, rng=np.random.default_rng(0))
    learner.step(1, 0, 2, 0.0, False)
    before = learner._code.step
    learner.load_tables({name: table.copy() for name, table in learner.tables.items()})
    assert learner._compiled_for is None
    learner.step(2, 1, 3, 1.0, False)
    assert learner._code.step is not None and learner._compiled_for is learner.config
    assert before is learner._code.step  # the same types: the same compiled code


# -- the rows of successors seen: growth, its limit, the goals of the skill controller ------


def random_transitions(seed, n, n_states=9, n_actions=3):
    g = np.random.default_rng(seed)
    return [(int(g.integers(1, n_states + 1)), int(g.integers(n_actions)),
             int(g.integers(1, n_states + 1)), float(g.normal()), bool(g.random() < 0.1))
            for _ in range(n)]


@pytest.mark.parametrize("cls", [TLearner, DynaQLearner, TD0Learner, SkillController])
def test_rows_grow_past_their_slots_and_learn_what_rows_of_every_state_learn(cls):
    """A learner that starts with room for 1 successor per state widens its rows (1, 2, 4,
    8, then 9 = n_states slots) and picks the same actions, with the same draws, and learns
    the same tables as one with room for every state from the start."""
    config = DynaQConfig(planning_steps=3) if cls is DynaQLearner else None
    small, wide = (cls(9, 3, config, rng=np.random.default_rng(4), successors=n)
                   for n in (1, 9))
    assert (small.slots, wide.slots) == (1, 9)
    widths = set()
    for s, a, s2, r, terminal in random_transitions(1, 2000):
        if cls is SkillController and s2 % 4 == 0:
            for learner in (small, wide):
                learner.set_goal(s, s2)
        assert small.step(s, a, s2, r, terminal) == wide.step(s, a, s2, r, terminal)
        widths.add(small.slots)
    assert widths == {1, 2, 4, 8, 9} and small.n_succ.max() == 9
    assert small.rng.bit_generator.state == wide.rng.bit_generator.state
    for name, table in wide.tables.items():
        assert np.array_equal(small.tables[name], table), name
        assert getattr(small, name) is small.tables[name]  # rebound after each widening


def test_observe_and_end_and_start_grow_a_full_row_too():
    L = TLearner(5, 2, rng=np.random.default_rng(0), successors=1)
    L.observe(1, 0, 2, 1.0, False)
    L.observe(1, 0, 4, 1.0, False)
    assert L.slots == 2 and L.t_value(1, 4) == 0.5 and L.t_value(1, 2) == pytest.approx(0.5)
    assert L.end_and_start(1, 1, 3, 2.0, 1) in (0, 1)
    assert L.slots == 4 and list(L.successors(1)[0]) == [2, 3, 4]
    assert L.t_value(1, 3) == 1.0


def test_rows_do_not_grow_past_max_bytes_and_the_step_changes_nothing():
    limit = sizes.table_bytes(40, 3, "t", 2)
    L = TLearner(40, 3, rng=np.random.default_rng(0), successors=2, max_bytes=limit)
    L.step(1, 0, 2, 0.0, False)
    L.step(1, 0, 3, 0.0, False)
    before = {name: t.copy() for name, t in L.tables.items()}
    state = L.rng.bit_generator.state
    with pytest.raises(ValueError, match=r"room for 4 successors per state would grow to "
                                         r".* more than max_bytes .*\(" + f"{limit:,}"):
        L.step(1, 0, 4, 0.0, False)
    assert L.slots == 2 and L.rng.bit_generator.state == state
    for name, table in before.items():
        assert np.array_equal(L.tables[name], table), name
    with pytest.raises(ValueError, match="more than max_bytes"):
        TLearner(40, 3, successors=3, max_bytes=limit)


def test_learners_take_the_successors_they_are_told_and_refuse_nonsense():
    assert TLearner(100, 4).slots == sizes.INITIAL_SUCCESSORS
    assert TLearner(100, 4, successors=7).slots == 7
    assert TLearner(3, 4, successors=7).slots == 3  # a row holds n_states at most
    for bad, name in ((0, "successors"), (True, "successors"), (2.5, "successors")):
        with pytest.raises(ValueError, match=f"{name} must be a whole number >= 1"):
            TLearner(5, 2, successors=bad)
    with pytest.raises(ValueError, match="max_bytes must be a whole number >= 1"):
        TLearner(5, 2, max_bytes=0)


def test_t_value_and_dense_t_values():
    L = t_learner()
    L.observe(3, 0, 5, 2.0, True)
    L.observe(3, 1, 4, -2.0, True)
    assert L.t_value(3, 5) == 1.0 and L.t_value(3, 4) == -1.0 and L.t_value(3, 6) == 0.0
    dense = L.dense_t_values()
    want = np.zeros((7, 7))
    want[3, 5], want[3, 4] = 1.0, -1.0
    assert np.array_equal(dense, want)
    with pytest.raises(ValueError, match="state 7 is out of range"):
        L.t_value(3, 7)


def test_a_goal_given_to_the_skill_controller_takes_no_slot_and_is_not_seen():
    """The goal of a state is kept apart from the successors seen: a goal that has not been
    seen from the state gives every action 0 (as before any goal), and takes no slot."""
    L = SkillController(6, 3, SkillConfig(kappa=0.75), rng=np.random.default_rng(0))
    L.set_goal(1, 5)
    assert L.goal_of(1) == 5 and L.n_succ[1] == 0
    assert np.array_equal(L.action_values(1), np.zeros(3))
    L.observe(1, 0, 2, 0.0, False)  # seen: 1 -> 2, not the goal
    assert L.n_succ[1] == 1 and np.array_equal(L.action_values(1), np.zeros(3))
    L.observe(1, 1, 5, 0.0, False)  # the goal seen: a tried action by its share, untried kappa
    assert list(L.action_values(1)) == [0.0, 1.0, 0.75]
    L.set_goal(1, -1)
    assert L.goal_of(1) == -1 and np.array_equal(L.action_values(1), np.zeros(3))


MEMORY_SCRIPT = """
import sys, numpy as np, psutil
from gridworld import gridworld
from tlearn_core import TLearner, run_trial
from tlearn_core.models import reference
mdp = gridworld(100, 100)
result = run_trial("t", mdp, reference(mdp), seed=0, max_steps=300_000)
learner = TLearner(mdp.n_states, mdp.n_actions, rng=np.random.default_rng(0))
s, _ = mdp.reset(seed=0)
a = learner.select_action(s)
for _ in range(50_000):
    s2, r, terminal, truncated, _ = mdp.step(a)
    a = learner.step(s, a, s2, r, terminal, choose=not truncated)
    if terminal or truncated:
        learner.end_episode()
        s, _ = mdp.reset()
        a = learner.select_action(s)
    else:
        s = s2
print(result.steps, result.episodes, int(learner.n_succ.sum()),
      psutil.Process().memory_info().rss)
"""


def test_t_learning_on_a_10000_state_gridworld_stays_under_300_mb():
    """The issue's large model in-process: a 300,000-step trial and a one-at-a-time learner
    on the 100 x 100 gridworld, in a fresh interpreter, whose resident memory stays under
    300 MB (dense T-tables of 10,001^2 entries alone would take 800 MB). The script runs
    twice: the first fills numba's on-disk cache, whose compiling holds its own memory (a
    run on a cold cache measured 342 MB, a warm one 194 MB), so the second measures the
    learner whatever ran before this test."""
    import os
    import pathlib
    import subprocess
    import sys

    support = str(pathlib.Path(__file__).parents[1] / "support")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [support] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    for _ in range(2):  # the first compiles what the cache lacks
        done = subprocess.run([sys.executable, "-c", MEMORY_SCRIPT], env=env,
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr
    steps, episodes, seen, rss = (int(x) for x in done.stdout.split())
    assert steps == 300_000 and episodes >= 100  # cut at the model's 2000 steps an episode
    assert seen > 1000  # the learner did spread over the grid
    assert rss < 300 * 10**6, f"resident memory {rss:,} bytes"


# -- the word before numba compiles ------------------------------------------------------


def fresh_notice(monkeypatch, cached_answer):
    from tlearn_core import learners as lm

    said = []
    monkeypatch.setitem(lm._notice, "said", False)
    monkeypatch.setitem(lm._notice, "say", said.append)
    monkeypatch.setattr(lm, "cached", lambda dispatcher, *example: cached_answer)
    return said


@pytest.mark.parametrize("algorithm", [TLearner, QLearner])
def test_a_learner_says_once_that_it_compiles_when_the_cache_lacks_its_code(monkeypatch,
                                                                            algorithm):
    from tlearn_core import learners as lm

    said = fresh_notice(monkeypatch, False)
    for seed in (1, 2):  # two learners, one process: said once
        learner = algorithm(16, 9, rng=np.random.default_rng(seed))
        learner.select_action(1)
    assert said == [lm.COMPILING_NOTICE]
    assert "compiling the learning code (first run on this machine, cached after" in said[0]


@pytest.mark.parametrize("answer", [True, None])
def test_no_word_when_the_code_is_cached_or_that_cannot_be_told(monkeypatch, answer):
    said = fresh_notice(monkeypatch, answer)
    TLearner(16, 9, rng=np.random.default_rng(1)).select_action(1)
    assert said == []


def test_cached_tells_compiled_code_from_missing_code():
    """On the pinned numba: a kernel a learner has run is cached (in the process, and on disk
    with numba's cache on), one for argument types never used is not."""
    from tlearn_core import learners as lm

    learner = TLearner(16, 9, rng=np.random.default_rng(1))
    learner.select_action(1)
    values = np.zeros(1)
    assert lm.cached(k.action_values, 0, learner._tables, 1, 0.0, 0.0, values) is True
    assert lm.cached(k.action_values, 0, learner._tables, 1, 0.0, 0.0,
                     np.zeros(1, dtype=np.float32)) is False
