"""The report's MDPs (section 2 and 4, figure 1) and TabularMDP's checks and dynamics."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from tlearn_core.models import MODELS, TabularMDP, balance_beam, make, two_path

# -- helpers ------------------------------------------------------------------------------


def outcome_sets(mdp):
    """{(s, a): sorted [(prob, next, reward, terminated)]} straight from the table P."""
    return {(s, a): sorted(outs) for s, row in mdp.P.items() for a, outs in row.items()}


def small_table():
    """A valid copy of two_path(n=1)'s table (6 states, 3 actions) to break on purpose."""
    return copy.deepcopy(two_path(1).P)


def build(P, **kw):
    args = dict(name="toy", P=P, start_state=1, terminal_states=(4, 5, 6))
    args.update(kw)
    return TabularMDP(**args)


# -- balance beam (section 4, figure 1b) ------------------------------------------------------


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


# -- two path (figure 1a) ------------------------------------------------------------------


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


# -- make() and the size argument ----------------------------------------------------------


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


# -- TabularMDP validation -------------------------------------------------------------------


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


# -- reset / step -------------------------------------------------------------------------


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


def test_compiled_for_is_the_dispatchers_code_for_those_types():
    from tlearn_core.draws import compiled_for
    from tlearn_core.models.mdp import outcome_at

    t = balance_beam(3).table
    direct = compiled_for(outcome_at, t.out_prob, t.n_out, 1, 0, 0.5)
    assert direct is not outcome_at
    for s in range(1, t.n_out.shape[0]):
        for a in range(t.n_out.shape[1]):
            for u in (0.0, 0.3, 0.5, 0.7, 0.999):
                assert direct(t.out_prob, t.n_out, s, a, u) == outcome_at(t.out_prob, t.n_out,
                                                                          s, a, u)

    def plain(x):  # not compiled (as every numba function is with NUMBA_DISABLE_JIT)
        return x

    assert compiled_for(plain, 1) is plain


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


@pytest.mark.parametrize("bit_generator", [np.random.PCG64, np.random.MT19937,
                                           np.random.Philox, np.random.SFC64])
def test_a_draw_in_compiled_code_is_the_generators_own_next_draw(bit_generator):
    """``next_double`` from ``draw_addresses(rng)`` draws what ``rng.random()`` would and
    moves the same state: interleaved with the generator's own draws, the same stream."""
    import numba
    from tlearn_core.draws import draw_addresses, next_double

    draw = numba.njit(lambda fn, state: next_double(fn, state))
    ours, reference = (np.random.Generator(bit_generator(11)) for _ in range(2))
    addresses = draw_addresses(ours)
    drawn = [draw(*addresses) if i % 3 else float(ours.integers(0, 7)) for i in range(600)]
    assert drawn == [reference.random() if i % 3 else float(reference.integers(0, 7))
                     for i in range(600)]


@pytest.mark.parametrize("bit_generator", [np.random.PCG64, np.random.MT19937,
                                           np.random.Philox, np.random.SFC64])
def test_an_integer_drawn_in_compiled_code_is_the_generators_own(bit_generator):
    """``integer_below(n, ...)`` draws what ``rng.integers(0, n)`` would (n = 1 draws
    nothing; a bound of 3 * 2**29 rejects a quarter of the draws) and moves the same state,
    interleaved with the generator's own draws of both kinds."""
    import numba
    from tlearn_core.draws import draw_addresses, integer_address, integer_below

    draw = numba.njit(lambda n, fn32, state: integer_below(n, fn32, state))
    bounds = [1, 2, 3, 9, 101, 1000, 3 * 2**29, 2**31 - 1, 2**31]
    ours, reference = (np.random.Generator(bit_generator(12)) for _ in range(2))
    addresses = integer_address(ours), draw_addresses(ours)[1]
    drawn, expected = [], []
    for i in range(3000):
        n = bounds[i % len(bounds)]
        if i % 7 == 3:  # the generator's own draws in between
            drawn.append(float(ours.random()) + int(ours.integers(0, n)))
            expected.append(float(reference.random()) + int(reference.integers(0, n)))
        else:
            drawn.append(draw(n, *addresses))
            expected.append(int(reference.integers(0, n)))
    assert drawn == expected
    # the same state after (a half-used 32-bit draw included): the same draws to come
    assert [ours.integers(0, 7), ours.random()] == [reference.integers(0, 7), reference.random()]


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


def test_the_draws_work_with_numbas_compilation_turned_off(tmp_path):
    """With ``NUMBA_DISABLE_JIT`` (for debugging) ``next_double`` is a ctypes call: the env
    and a learner draw the same as compiled."""
    import os
    import subprocess
    import sys

    script = tmp_path / "draws.py"
    script.write_text(
        "import numpy as np\n"
        "from tlearn_core.models import balance_beam\n"
        "from tlearn_core import TLearner\n"
        "mdp = balance_beam(2, rng=np.random.default_rng(3))\n"
        "learner = TLearner(mdp.n_states, mdp.n_actions, rng=np.random.default_rng(4))\n"
        "s, a, out = mdp.reset()[0], 0, []\n"
        "for _ in range(200):\n"
        "    s2, r, done, _ = mdp.advance(a)\n"
        "    a = learner.step(s, a, s2, r, done)\n"
        "    out.append((s2, a))\n"
        "    s = s2\n"
        "    if done:\n"
        "        s, a = mdp.reset()[0], 0\n"
        "print(out)\n")
    runs = [subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                           env={**os.environ, "NUMBA_DISABLE_JIT": flag}, check=True).stdout
            for flag in ("0", "1")]
    assert runs[0] == runs[1] and runs[0].count("(") == 200
