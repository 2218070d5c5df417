"""Draws in compiled code are the generator's own (``tlearn_core.draws``), with numba on
and off, and ``compiled_for`` gives the dispatcher's machine code."""

from __future__ import annotations

import numpy as np
import pytest
from tlearn_core.models import balance_beam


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
