"""What a size costs, in bytes, worked out from table shapes without building anything: a
report model of size ``n`` (``model_bytes``), a learner's tables (``table_bytes``, which grow
with the successors seen per state: see ``learners``), and the
largest ``n`` that stays under a limit (``largest_n``). No ROS in here: the env and learner
nodes call it to refuse at start what would not fit.

The estimates are of the memory the tables take, not of the whole process (the interpreter
and the libraries it loads come on top). The Python part of a model (its table ``P``, a dict
of dicts of lists of tuples) is costed per (state, action) pair and per outcome with figures
measured on this implementation (``tracemalloc``), rounded up; the arrays are costed exactly
from their shapes and dtypes.
"""

from __future__ import annotations

from typing import NamedTuple

#: Bytes per (state, action) pair and per outcome of a model's table ``P`` at the peak of its
#: construction, when the builder's table and the model's own copy of it are both alive.
PAIR_BYTES = 160
OUTCOME_BYTES = 200


class ModelShape(NamedTuple):
    """The table sizes of a model: states, actions, the most outcomes of one (state,
    action), and the outcomes in all."""

    n_states: int
    n_actions: int
    max_outcomes: int
    outcomes: int


def _balance_beam(n: int) -> ModelShape:
    a = 2 * n + 1
    # state 1: 2n sure moves and a*'s two outcomes; the safe chain (6 states) and the three
    # terminal states: one outcome each; the beam (6 states): two outcomes but for a*
    return ModelShape(16, a, 2, (2 * n + 2) + 6 * a + 3 * a + 6 * (4 * n + 1))


def _two_path(n: int, with_a_star: bool = True) -> ModelShape:
    a = 2 * n + 1 if with_a_star else 2 * n
    # state 1: 2n sure moves (+ a*'s two); state 2: one each; state 3: two each (a*: one);
    # three terminal states: one each
    star = 3 if with_a_star else 0
    return ModelShape(6, a, 2, 2 * n + a + 4 * n + 3 * a + star)


#: The shape of each model of ``tlearn_core.models.MODELS`` as a function of ``n``.
SHAPES = {
    "balance_beam": _balance_beam,
    "two_path": _two_path,
    "two_path_no_a_star": lambda n: _two_path(n, with_a_star=False),
}


def model_shape(model: str, n: int) -> ModelShape:
    """The table sizes of ``model`` of size ``n`` (ValueError naming the models known)."""
    try:
        shape = SHAPES[model]
    except KeyError:
        raise ValueError(
            f"unknown model {model!r}; allowed: {', '.join(sorted(SHAPES))}") from None
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n must be a whole number >= 1, got {n!r}")
    return shape(n)


def mdp_bytes(shape: ModelShape) -> int:
    """Peak bytes of building a ``TabularMDP`` of this shape: its dense transition
    probabilities (float64, states+1 x actions x states+1), its compiled table (outcome
    probability, next state, reward: 8 bytes each, terminal flag: 1, per outcome slot; an
    outcome count per pair) and its table ``P``."""
    rows, pairs = shape.n_states + 1, (shape.n_states + 1) * shape.n_actions
    dense = pairs * rows * 8
    compiled = pairs * shape.max_outcomes * (8 + 8 + 8 + 1) + pairs * 8
    python = shape.n_states * shape.n_actions * PAIR_BYTES + shape.outcomes * OUTCOME_BYTES
    return dense + compiled + python


def model_bytes(model: str, n: int) -> int:
    """Estimated peak bytes of building ``model`` of size ``n`` (see ``mdp_bytes``)."""
    return mdp_bytes(model_shape(model, n))


#: Successors per state a learner's rows have room for at the start (``learners``), unless
#: the caller gives another number.
INITIAL_SUCCESSORS = 4

#: Bytes of each learner's tables, by algorithm (the layout of ``kernels.Tables``): (per
#: state + 1, per (state + 1, action) pair, per row slot, per (state + 1, action, slot), and
#: once).
_TABLES = {
    "t": (8, 8, 8 + 8, 8, 0),  # n_succ; c_sa; succ, t_values; c_sas
    "skill": (8 + 8, 8, 8, 8, 0),  # n_succ, goals; c_sa; succ; c_sas
    "q": (0, 8, 0, 0, 0),  # q_values
    # n_succ, terminal_seen; q_values, c_sa, pairs; succ; c_sas, r_sas; n_pairs
    "dyna": (8 + 1, 8 + 8 + 16, 8, 8 + 8, 8),
    # n_succ, v_values, terminal_seen; c_sa, pairs; succ; c_sas, r_sas; n_pairs
    "td0": (8 + 8 + 1, 8 + 16, 8, 8 + 8, 8),
}


def table_bytes(n_states: int, n_actions: int, algorithm: str | None = None,
                successors: int | None = None) -> int:
    """Bytes of a learner's tables for ``n_states`` states and ``n_actions`` actions with
    rows of ``successors`` slots (default: ``INITIAL_SUCCESSORS``, what a learner starts with;
    at most ``n_states``), for ``algorithm`` (t, q, dyna, td0, skill), or the most any of
    them takes (None)."""
    rows = n_states + 1
    slots = min(n_states, INITIAL_SUCCESSORS if successors is None else successors)
    kinds = _TABLES.values() if algorithm is None else [_TABLES[algorithm]]
    return max(state * rows + pair * rows * n_actions + slot * rows * slots
               + triple * rows * n_actions * slots + once
               for state, pair, slot, triple, once in kinds)


def largest_n(model: str, limit: int, high: int) -> int:
    """The largest ``n`` in 1 .. ``high`` whose ``model_bytes`` is at most ``limit`` (0 if
    none is): the cost grows with ``n``, so a bisection finds it."""
    if model_bytes(model, 1) > limit:
        return 0
    low = 1
    while low < high:
        mid = (low + high + 1) // 2
        if model_bytes(model, mid) <= limit:
            low = mid
        else:
            high = mid - 1
    return low


def describe(n_bytes: int) -> str:
    """``n_bytes`` for a person: ``1.2 GB (1,234,567,890 bytes)``."""
    for unit, size in (("GB", 10**9), ("MB", 10**6), ("kB", 10**3)):
        if n_bytes >= size:
            return f"{n_bytes / size:.1f} {unit} ({n_bytes:,} bytes)"
    return f"{n_bytes:,} bytes"
