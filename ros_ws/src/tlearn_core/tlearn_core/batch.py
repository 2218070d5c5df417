"""K independent learners of one algorithm, stepped together: what a learner node with
``batch:=K`` holds. No ROS in here.

Each copy has its own tables (stacked on a leading axis of length K); one compiled call per
round learns from every copy's transition and picks every copy's action with the same
``learn`` / ``epsilon_greedy`` / ``converged`` / ``prefers`` of ``kernels.py`` the trial loop
and the learner objects use, so a batched learner and a trial compute the same thing (the
copies share one random generator).
"""

from __future__ import annotations

import numba
import numpy as np

from .kernels import (
    ALGORITHMS,
    TABLES_OF,
    Tables,
    borrowed,
    converged,
    end_episode,
    epsilon_greedy,
    learn,
    new_tables,
    params_of,
    prefers,
    view,
    widen,
)
from .sizes import INITIAL_SUCCESSORS
from .trial import CONFIGS

END_OF_EPISODE = -1


@numba.njit(cache=True, nogil=True, inline="always")
def _copy(tables, c):
    """Copy c's tables (views into the stacked ones)."""
    return Tables(tables.succ[c], tables.n_succ[c], tables.t_values[c], tables.c_sas[c],
                  tables.c_sa[c], tables.pending[c], tables.pending_reward[c],
                  tables.q_values[c], tables.v_values[c], tables.r_sas[c],
                  tables.terminal_seen[c], tables.pairs[c], tables.n_pairs[c],
                  tables.goals[c])


#: What ``_round`` returns when a copy's row is full: nothing of that copy (nor of the copies
#: after it) was learned or drawn; ``resume[0]`` says which copy. Widen and call again from it.
ROW_FULL = -1


@numba.njit(cache=True, nogil=True)
def _round(algo, n_states, tables, params, step, previous_state, action, state, reward, terminal,
           truncated, rng, values, check_states, optimal, shift_s, shift_to, shift_alt,
           to_actions, alt_actions, out_action, out_converged, out_prefers, resume):
    """The round: every copy checked first (a code > 0 names the first kind of fault, in
    the order of ``_FAULTS``, and nothing is learned or drawn), then learned and answered,
    from copy ``resume[0]`` on. A truncated copy (its episode cut by a time limit) learns
    its transition as a non-terminal one, then is answered and ended as a terminal one.
    Returns 0, a fault code, or ``ROW_FULL`` (with ``resume[0]`` the copy whose row of its
    previous state was full)."""
    # the tables and the answer's arrays as views (``kernels.view``: no reference counting;
    # the caller holds them), each copy's slices views too
    tables = borrowed(tables)
    values, out_action = view(values), view(out_action)
    check_states, optimal = view(check_states), view(optimal)
    n_actions = values.shape[0]
    epsilon, kappa, gamma = params.epsilon, params.kappa, params.gamma
    k = state.shape[0]
    for c in range(k):
        if not 1 <= state[c] <= n_states:
            return 1
    for c in range(k):
        if step[c] > 0 and not (1 <= previous_state[c] <= n_states
                                and 0 <= action[c] < n_actions):
            return 2
    for c in range(k):
        if not np.isfinite(reward[c]):
            return 3
    for c in range(resume[0], k):
        one = _copy(tables, c)
        has_transition = step[c] > 0
        if has_transition and not learn(algo, one, params, previous_state[c], action[c],
                                        state[c], reward[c], terminal[c], rng):
            resume[0] = c
            return ROW_FULL
        if terminal[c] or truncated[c]:
            end_episode(one)  # (truncated: learned as non-terminal, the waiting backup dropped)
            out_action[c] = END_OF_EPISODE
            out_converged[c] = check_states.shape[0] > 0 and converged(
                algo, one, check_states, optimal, kappa, gamma, values)
            out_prefers[c] = shift_s > 0 and prefers(
                algo, one, shift_s, shift_to, shift_alt, to_actions, alt_actions, kappa, gamma,
                values)
        else:
            if not has_transition:
                end_episode(one)  # a fresh episode: nothing waits for a backup
            out_action[c] = epsilon_greedy(algo, one, state[c], epsilon, kappa, gamma, values,
                                           rng)
    resume[0] = 0
    return 0


#: What ``_round``'s fault codes 1, 2, 3 mean.
_FAULTS = ("", "a state is out of range 1..{n_states}",
           "a previous_state or action is out of range", "a reward is NaN or infinite")


class BatchLearner:
    """K learners of ``algorithm`` ("t", "q", "dyna", "td0") on an MDP with ``n_states``
    states and ``n_actions`` actions.

    ``optimal`` / ``check_states`` (from ``solve``) enable the convergence flag; ``shift``
    ``(s, to, alt)`` with the masks of the actions reaching ``to`` and ``alt`` enables the
    behaviour-shift flag. ``successors``: room for this many successors per state (the
    model's ``max_successors`` if known; default ``sizes.INITIAL_SUCCESSORS``); the rows of
    every copy are widened (twice the slots, at most ``n_states``) when one is full.
    """

    def __init__(self, algorithm: str, n_states: int, n_actions: int, copies: int,
                 config=None, rng: np.random.Generator | None = None,
                 optimal: np.ndarray | None = None, check_states=None, shift=None,
                 successors: int | None = None):
        if algorithm not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {algorithm!r}; allowed: {', '.join(ALGORITHMS)}")
        if copies < 1:
            raise ValueError(f"copies must be >= 1, got {copies}")
        self.algorithm = algorithm
        self.code = ALGORITHMS[algorithm]
        self.n_states, self.n_actions, self.copies = n_states, n_actions, copies
        self.config = config if config is not None else CONFIGS[algorithm]()
        self.rng = rng if rng is not None else np.random.default_rng()
        if successors is not None and (isinstance(successors, bool) or successors < 1):
            raise ValueError(f"successors must be >= 1, got {successors!r}")
        self.slots = min(n_states, successors or INITIAL_SUCCESSORS)
        one = new_tables(self.code, n_states + 1, n_actions,
                         float(getattr(self.config, "q_init", 0.0)), self.slots)
        self.tables = Tables(*(np.stack([t] * copies) for t in one))
        self._resume = np.zeros(1, dtype=np.int64)
        self.values = np.zeros(n_actions)
        self.optimal = optimal if optimal is not None else np.zeros((n_states + 1, n_actions),
                                                                    dtype=bool)
        self.check_states = (np.asarray(check_states, dtype=np.int64) if check_states is not None
                             else np.zeros(0, dtype=np.int64))
        if shift is not None:
            (self.shift_s, self.shift_to, self.shift_alt), to_mask, alt_mask = shift
            self.to_actions = np.flatnonzero(to_mask)
            self.alt_actions = np.flatnonzero(alt_mask)
        else:
            self.shift_s = self.shift_to = self.shift_alt = 0
            self.to_actions = self.alt_actions = np.zeros(1, dtype=np.int64)
        self._params_for = None  # the config self._params are of
        self._out = (np.zeros(copies, dtype=np.int64), np.zeros(copies, dtype=bool),
                     np.zeros(copies, dtype=bool))

    def with_config(self, config) -> None:
        """Use a new config from the next round on (a ROS parameter change)."""
        if not isinstance(config, CONFIGS[self.algorithm]):
            raise TypeError(f"config must be a {CONFIGS[self.algorithm].__name__}")
        self.config = config

    def step(self, previous_state, action, state, reward, terminal, step, truncated=None):
        """One round: learn from each copy's transition (where ``step > 0``) and answer
        each copy. Returns (actions, converged, prefers) arrays of length K; the flags are
        set for copies at a terminal state. ``truncated`` (default: none) marks the copies
        whose episode the env cut by a time limit at this state: their transition is learned
        as non-terminal (bootstrapping), then they are answered ``END_OF_EPISODE`` with the
        flags, as a terminal copy is. Inputs are validated first."""
        k, n_states = self.copies, self.n_states
        ints = [np.asarray(x) for x in (previous_state, action, state, step)]
        reward, terminal = np.asarray(reward), np.asarray(terminal)
        truncated = (np.zeros(k, dtype=np.bool_) if truncated is None
                     else np.asarray(truncated))
        if any(x.shape != (k,) for x in (*ints, reward, terminal, truncated)):
            raise ValueError(f"every field must have {k} entries (one per copy)")
        # as the compiled round takes them (no copy where they are so already)
        previous_state, action, state, step = (np.asarray(x, dtype=np.int64) for x in ints)
        c = self.config
        out_action, out_conv, out_pref = self._out
        if self._params_for is not c:
            self._params, self._params_for = params_of(c), c
        reward = np.asarray(reward, dtype=np.float64)
        terminal = np.asarray(terminal, dtype=np.bool_)
        truncated = np.asarray(truncated, dtype=np.bool_)
        while True:
            fault = _round(self.code, self.n_states, self.tables, self._params, step,
                           previous_state, action, state, reward, terminal, truncated, self.rng,
                           self.values, self.check_states, self.optimal, self.shift_s,
                           self.shift_to, self.shift_alt, self.to_actions, self.alt_actions,
                           out_action, out_conv, out_pref, self._resume)
            if fault != ROW_FULL:
                break
            self._grow()  # and on from the copy whose row was full
        if fault:
            raise ValueError(_FAULTS[fault].format(n_states=n_states))
        return out_action.copy(), out_conv.copy(), out_pref.copy()

    def _grow(self) -> None:
        """Widen the rows of every copy to twice the slots (at most ``n_states``)."""
        self.slots = min(2 * self.slots, self.n_states)
        own = {name: getattr(self.tables, name) for name in TABLES_OF[self.code]}
        self.tables = self.tables._replace(**widen(own, self.slots))
