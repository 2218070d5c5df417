"""The two skill-based environments of the T-learning report (Graziano et al., IDSIA 2011).

Both have ``2n + 1`` actions; ``a_star`` (the report's a* = a_{2n+1}) is the last action,
``2n`` in our 0-based action numbering. States are numbered as in the report's figure 1.
"""

from __future__ import annotations

import numpy as np

from .mdp import Outcome, TabularMDP


def _check_n(n: int) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a whole number >= 1 (2n + 1 actions), got {n!r}")
    return int(n)


def _check_success(p) -> float:
    if isinstance(p, bool) or not isinstance(p, (int, float, np.integer, np.floating)) \
            or not 0.0 < p <= 1.0:
        raise ValueError(f"unskilled_success must be a probability in (0, 1], got {p!r}")
    return float(p)


def _risky(p: float, step: tuple, fall: tuple) -> list[Outcome]:
    """The outcomes of an unskilled action: ``step`` with probability p, else ``fall``."""
    return [(1.0, *step)] if p == 1.0 else [(p, *step), (1.0 - p, *fall)]


def _terminal_rows(P: dict, states, n_actions: int) -> None:
    for s in states:
        P[s] = {a: [(1.0, s, 0.0, True)] for a in range(n_actions)}


def balance_beam(n: int = 50, rng: np.random.Generator | None = None,
                 unskilled_success: float = 0.5) -> TabularMDP:
    """The balance beam of the report's section 5 (figure 1b): 16 states, 2n + 1 actions.

    Description:
        From state 1, actions ``0 .. n-1`` go to state 2, actions ``n .. 2n-1`` go to state 3,
        and a* = ``2n`` goes to 2 or 3 with equal probability. The even states are a safe
        chain 2 -> 4 -> ... -> 14 that every action follows. The odd states are the beam
        3 -> 5 -> ... -> 13 -> 15: a* makes each step for sure; every other action makes it
        with probability ``unskilled_success`` (the report's 1/2) and otherwise falls off to
        state 16.
    Action space: ``2n + 1`` discrete actions; a* = ``2n``.
    Observation space: states 1 .. 16; episodes start in 1.
    Reward: +1 for reaching 14, +2 for reaching 15, 0 for reaching 16 (and for every other
        transition).
    Episode end: on reaching 14, 15 or 16.
    Arguments: ``n`` (number of actions is 2n + 1, the report uses n = 50), ``rng``,
        ``unskilled_success`` (in (0, 1]; default 0.5, the report's).
    """
    n = _check_n(n)
    p = _check_success(unskilled_success)
    n_actions = 2 * n + 1
    a_star = 2 * n
    P: dict[int, dict[int, list[Outcome]]] = {}
    P[1] = {a: [(1.0, 2 if a < n else 3, 0.0, False)] for a in range(2 * n)}
    P[1][a_star] = [(0.5, 2, 0.0, False), (0.5, 3, 0.0, False)]
    for s in range(2, 13, 2):  # the safe chain 2 -> 4 -> ... -> 14
        s2 = s + 2
        P[s] = {a: [(1.0, s2, 1.0 if s2 == 14 else 0.0, s2 == 14)] for a in range(n_actions)}
    for s in range(3, 14, 2):  # the beam 3 -> 5 -> ... -> 15
        s2 = s + 2
        step = (s2, 2.0 if s2 == 15 else 0.0, s2 == 15)
        P[s] = {a: _risky(p, step, (16, 0.0, True)) for a in range(2 * n)}
        P[s][a_star] = [(1.0, *step)]
    _terminal_rows(P, (14, 15, 16), n_actions)
    return TabularMDP(
        name="balance_beam", P=P, start_state=1, terminal_states=(14, 15, 16),
        a_star=a_star, n=n, shift=(1, 3, 2), rng=rng or np.random.default_rng())


def two_path(n: int = 50, with_a_star: bool = True,
             rng: np.random.Generator | None = None,
             unskilled_success: float = 0.5) -> TabularMDP:
    """The basic example of the report's figure 1a: states 1 .. 6, 2n + 1 actions.

    Description:
        From state 1, actions ``0 .. n-1`` go to state 2, actions ``n .. 2n-1`` go to state 3,
        a* = ``2n`` goes to 2 or 3 with equal probability. Every action takes 2 to 4. From
        3, a* goes to 5 for sure; the other actions go to 5 with probability
        ``unskilled_success`` (the report's 1/2), else to 6.
    Action space: ``2n + 1`` actions (``2n`` with ``with_a_star=False``: the report's failure
        case, where the precision property does not hold).
    Observation space: states 1 .. 6; episodes start in 1.
    Reward: 1.1 for reaching 4, 2 for reaching 5, 0 for reaching 6.
    Episode end: on reaching 4, 5 or 6.
    Arguments: ``n``, ``with_a_star``, ``rng``, ``unskilled_success`` (in (0, 1]; 0.5).
    """
    n = _check_n(n)
    p = _check_success(unskilled_success)
    n_actions = 2 * n + 1 if with_a_star else 2 * n
    a_star = 2 * n if with_a_star else None
    P: dict[int, dict[int, list[Outcome]]] = {}
    P[1] = {a: [(1.0, 2 if a < n else 3, 0.0, False)] for a in range(2 * n)}
    P[2] = {a: [(1.0, 4, 1.1, True)] for a in range(n_actions)}
    P[3] = {a: _risky(p, (5, 2.0, True), (6, 0.0, True)) for a in range(2 * n)}
    if with_a_star:
        P[1][a_star] = [(0.5, 2, 0.0, False), (0.5, 3, 0.0, False)]
        P[3][a_star] = [(1.0, 5, 2.0, True)]
    _terminal_rows(P, (4, 5, 6), n_actions)
    return TabularMDP(
        name="two_path" if with_a_star else "two_path_no_a_star", P=P, start_state=1,
        terminal_states=(4, 5, 6), a_star=a_star, n=n, shift=(1, 3, 2),
        rng=rng or np.random.default_rng())


def two_path_no_a_star(n: int = 50, rng: np.random.Generator | None = None,
                       unskilled_success: float = 0.5) -> TabularMDP:
    """``two_path`` without a* (2n actions): the report's case where the precision property
    fails at state 1."""
    return two_path(n, with_a_star=False, rng=rng, unskilled_success=unskilled_success)


#: Builders by model name, as ``sources.make_model`` and the env node's ``model`` name them.
MODELS = {
    "balance_beam": balance_beam,
    "two_path": two_path,
    "two_path_no_a_star": two_path_no_a_star,
}


def make(model: str, n: int, rng: np.random.Generator | None = None) -> TabularMDP:
    """A built-in model by name with size ``n`` (``make_model(model, {"n": n}, rng)``, for old
    callers); a clear error lists the names allowed."""
    from .sources import make_model  # sources imports this module

    if model not in MODELS:
        raise ValueError(
            f"unknown model {model!r}; allowed: {', '.join(sorted(MODELS))}")
    return make_model(model, {"n": n}, rng=rng)
