"""A finite MDP given as an explicit transition table, in Gymnasium's toy_text format.

No ROS in here: the env node, the experiments and the benchmarks all use this module.

States are numbered ``1 .. n_states`` as the T-learning report numbers them (state 1 is the
start of every episode in its examples; other models may start from a distribution); actions
are ``0 .. n_actions - 1``. Arrays indexed by state therefore have ``n_states + 1`` rows and
row 0 is never used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from ..draws import compiled_for, draw_addresses, next_double, uniform

#: One outcome of taking an action: (probability, next_state, reward, terminated).
Outcome = tuple[float, int, float, bool]


@numba.njit(cache=True, nogil=True, inline="always")
def outcome_at(out_prob, n_out, s, a, u):
    """Index k of the outcome of action ``a`` in state ``s`` that the uniform draw ``u`` in
    [0, 1) selects.

    The one sampler of the environment dynamics: ``TabularMDP.step`` and the compiled trial
    loop (through ``sample_outcome``) both call it with one ``rng.random()`` draw for a
    stochastic outcome and none for a sure one, so an experiment and a ROS env node draw the
    same trajectories from the same seed.
    """
    m = n_out[s, a]
    acc = 0.0
    for k in range(m - 1):
        acc += out_prob[s, a, k]
        if u < acc:
            return k
    return m - 1


@numba.njit(cache=True, nogil=True, inline="always")
def sample_outcome(out_prob, n_out, s, a, rng):
    """Index k of the outcome of action ``a`` in state ``s``, drawn from ``rng`` (a
    generator or its ``draws.Draws``)."""
    if n_out[s, a] == 1:
        return 0
    return outcome_at(out_prob, n_out, s, a, uniform(rng))


@numba.njit(cache=True, nogil=True, inline="always")
def start_at(start_states, start_cdf, u):
    """The start state that the uniform draw ``u`` in [0, 1) selects from the start
    distribution (``start_states`` ascending, ``start_cdf`` their cumulative probabilities)."""
    m = start_states.shape[0]
    for k in range(m - 1):
        if u < start_cdf[k]:
            return start_states[k]
    return start_states[m - 1]


@numba.njit(cache=True, nogil=True, inline="always")
def draw_start(start_states, start_cdf, rng):
    """A start state drawn from ``rng``: no draw when the start is certain, else one
    ``rng.random()`` (as ``TabularMDP.reset`` draws it)."""
    if start_states.shape[0] == 1:
        return start_states[0]
    return start_at(start_states, start_cdf, uniform(rng))


@numba.njit(cache=True, nogil=True)
def outcome_drawn(out_prob, n_out, s, a, fn_address, state_address):
    """``outcome_at`` with its draw made here, from the generator of ``draw_addresses``."""
    return outcome_at(out_prob, n_out, s, a, next_double(fn_address, state_address))


@dataclass
class CompiledTable:
    """The table ``P`` as dense arrays for compiled code (outcome k of (s, a) in slot k)."""

    out_prob: np.ndarray  # (n_states + 1, n_actions, max_outcomes) float64
    out_next: np.ndarray  # (n_states + 1, n_actions, max_outcomes) int64
    out_reward: np.ndarray  # (n_states + 1, n_actions, max_outcomes) float64
    out_terminal: np.ndarray  # (n_states + 1, n_actions, max_outcomes) bool
    n_out: np.ndarray  # (n_states + 1, n_actions) int64


@dataclass
class TabularMDP:
    """A finite MDP with an explicit table ``P[s][a] = [(prob, next_state, reward, terminated)]``.

    Arguments:
        name: model name, e.g. ``"balance_beam"``.
        P: the transition table, with a row for every state ``1 .. n_states`` (terminal states
            included, as self-loops, as in Gymnasium's toy_text) and the same number of actions
            in every row.
        start_state: where every episode begins, or a start distribution ``{state:
            probability}`` (Taxi's). Afterwards ``start_states`` (ascending), ``start_cdf``
            (their cumulative probabilities) and ``start_certain`` describe it, and
            ``start_state`` is the one start state, or -1 if the start is not certain.
        terminal_states: states that end an episode.
        state_labels: one text label per state (default: the state numbers).
        a_star: the skilled action of the report's examples, or ``None``.
        n: the size parameter the model was built with, for display (None: it has none).
        max_episode_steps: the time limit the model comes with (Gymnasium's spec), or None.
        source: the model reference it was made from (see ``sources.make_model``).
        shift: ``(state, preferred, alternative)``: the transition preference whose change the
            report calls the behaviour shift (``(1, 3, 2)`` in its examples), or ``None``.

    ``reset(seed)`` and ``step(action)`` follow Gymnasium's API and sample from a
    ``np.random.Generator`` owned by the model (``rng`` may also be injected).
    """

    name: str
    P: dict[int, dict[int, list[Outcome]]]
    start_state: int | dict[int, float]
    terminal_states: tuple[int, ...]
    state_labels: tuple[str, ...] = ()
    a_star: int | None = None
    n: int | None = None
    shift: tuple[int, int, int] | None = None
    rng: np.random.Generator = field(default_factory=np.random.default_rng, repr=False)
    max_episode_steps: int | None = None
    source: str = ""

    def __post_init__(self) -> None:
        self.terminal_states = tuple(int(s) for s in self.terminal_states)
        self._start_distribution()
        self._validate()
        # outcomes as plain Python numbers: step reads them from here (cheaper than
        # indexing the compiled table, and the same values)
        self.P = {int(s): {int(a): [(float(p), int(s2), float(r), bool(t))
                                    for p, s2, r, t in outcomes]
                           for a, outcomes in row.items()}
                  for s, row in self.P.items()}
        if not self.state_labels:
            self.state_labels = tuple(str(s) for s in range(1, self.n_states + 1))
        self.table = self._compile()
        self._probs: np.ndarray | None = None
        self.state: int | None = None

    # -- construction ---------------------------------------------------------------------

    @property
    def n_states(self) -> int:
        return len(self.P)

    @property
    def n_actions(self) -> int:
        return len(self.P[1])

    @property
    def states(self) -> range:
        return range(1, self.n_states + 1)

    def _validate(self) -> None:
        if not self.P:
            raise ValueError(f"{self.name}: P has no states")
        if sorted(self.P) != list(range(1, len(self.P) + 1)):
            raise ValueError(
                f"{self.name}: P must have a row for every state 1..{len(self.P)}, "
                f"got states {sorted(self.P)}")
        n_states = len(self.P)
        n_actions = len(self.P[1])
        if n_actions < 1:
            raise ValueError(f"{self.name}: state 1 has no actions")
        for s in (*self.start_states.tolist(), *self.terminal_states):
            if not 1 <= s <= n_states:
                raise ValueError(f"{self.name}: state {s} is not in 1..{n_states}")
        if self.max_episode_steps is not None and (
                isinstance(self.max_episode_steps, bool)
                or not isinstance(self.max_episode_steps, (int, np.integer))
                or self.max_episode_steps < 1):
            raise ValueError(f"{self.name}: max_episode_steps must be a whole number >= 1 or "
                             f"None, got {self.max_episode_steps!r}")
        for s, row in self.P.items():
            if sorted(row) != list(range(n_actions)):
                raise ValueError(
                    f"{self.name}: state {s} must have actions 0..{n_actions - 1}, "
                    f"got {sorted(row)}")
            for a, outcomes in row.items():
                if not outcomes:
                    raise ValueError(f"{self.name}: P[{s}][{a}] has no outcomes")
                total = 0.0
                for prob, s2, reward, terminated in outcomes:
                    if not (0.0 < prob <= 1.0):
                        raise ValueError(
                            f"{self.name}: P[{s}][{a}] has probability {prob}; "
                            "allowed: 0 < p <= 1")
                    if not 1 <= s2 <= n_states:
                        raise ValueError(
                            f"{self.name}: P[{s}][{a}] leads to state {s2}; "
                            f"allowed: 1..{n_states}")
                    if not math.isfinite(reward):
                        raise ValueError(f"{self.name}: P[{s}][{a}] has reward {reward}")
                    if bool(terminated) != (s2 in self.terminal_states):
                        raise ValueError(
                            f"{self.name}: P[{s}][{a}] says terminated={terminated} for state "
                            f"{s2}, but the terminal states are {self.terminal_states}")
                    total += prob
                if abs(total - 1.0) > 1e-9:
                    raise ValueError(
                        f"{self.name}: probabilities of P[{s}][{a}] sum to {total}, not 1")
        for s in self.start_states.tolist():
            if s in self.terminal_states:
                raise ValueError(f"{self.name}: the start state {s} is terminal")
        if self.a_star is not None and not 0 <= self.a_star < n_actions:
            raise ValueError(f"{self.name}: a_star {self.a_star} is not in 0..{n_actions - 1}")

    def _start_distribution(self) -> None:
        """``start_states``, ``start_cdf`` and ``start_certain`` from ``start_state``."""
        start = self.start_state
        if isinstance(start, dict):
            if not start:
                raise ValueError(f"{self.name}: the start distribution is empty")
            items = sorted((int(s), float(p)) for s, p in start.items())
            for s, p in items:
                if not (0.0 < p <= 1.0):
                    raise ValueError(f"{self.name}: start state {s} has probability {p}; "
                                     "allowed: 0 < p <= 1")
            total = math.fsum(p for _, p in items)
            if abs(total - 1.0) > 1e-9:
                raise ValueError(
                    f"{self.name}: the start probabilities sum to {total}, not 1")
        elif isinstance(start, bool) or not isinstance(start, (int, np.integer)):
            raise ValueError(f"{self.name}: start_state must be a state number or a "
                             f"{{state: probability}} dict, got {start!r}")
        else:
            items = [(int(start), 1.0)]
        self.start_states = np.array([s for s, _ in items], dtype=np.int64)
        self.start_cdf = np.cumsum([p for _, p in items])
        self.start_cdf[-1] = 1.0
        self.start_certain = len(items) == 1
        self.start_probabilities = np.array([p for _, p in items])
        self.start_state = items[0][0] if self.start_certain else -1

    def _compile(self) -> CompiledTable:
        width = max(len(outs) for row in self.P.values() for outs in row.values())
        shape = (self.n_states + 1, self.n_actions, width)
        table = CompiledTable(
            out_prob=np.zeros(shape), out_next=np.zeros(shape, dtype=np.int64),
            out_reward=np.zeros(shape), out_terminal=np.zeros(shape, dtype=np.bool_),
            n_out=np.zeros(shape[:2], dtype=np.int64))
        for s, row in self.P.items():
            for a, outcomes in row.items():
                table.n_out[s, a] = len(outcomes)
                for k, (prob, s2, reward, terminated) in enumerate(outcomes):
                    table.out_prob[s, a, k] = prob
                    table.out_next[s, a, k] = s2
                    table.out_reward[s, a, k] = reward
                    table.out_terminal[s, a, k] = terminated
        return table

    def _dense_probs(self) -> np.ndarray:
        """P(s' | s, a) as an array of shape (n_states + 1, n_actions, n_states + 1)."""
        probs = np.zeros((self.n_states + 1, self.n_actions, self.n_states + 1))
        for s, row in self.P.items():
            for a, outcomes in row.items():
                for prob, s2, _, _ in outcomes:
                    probs[s, a, s2] += prob
        return probs

    # -- derived facts --------------------------------------------------------------------

    @property
    def probs(self) -> np.ndarray:
        """P(s' | s, a), dense, (n_states + 1, n_actions, n_states + 1): made on first use,
        for small models (it grows with n_states squared)."""
        if self._probs is None:
            self._probs = self._dense_probs()
        return self._probs

    @property
    def max_successors(self) -> int:
        """The most distinct next states of any state, over all its actions."""
        t = self.table
        most = 1
        for s in self.states:
            row = t.out_next[s]
            most = max(most, len(np.unique(row[t.n_out[s][:, None] > np.arange(row.shape[1])])))
        return most

    def actions_reaching(self, s: int, s2: int) -> np.ndarray:
        """Boolean mask of the actions that take ``s`` to ``s2`` with probability 1."""
        return np.isclose(self.probs[s, :, s2], 1.0)

    def is_terminal(self, s: int) -> bool:
        return s in self.terminal_states

    # -- Gymnasium-style interaction ------------------------------------------------------

    def reset(self, seed: int | None = None) -> tuple[int, dict]:
        """Start an episode; ``seed`` re-seeds the model's generator. Returns (state, info)."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        if self.start_certain:
            self.state = int(self.start_states[0])
        else:
            self.state = int(start_at(self.start_states, self.start_cdf, self.rng.random()))
        return self.state, {}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict]:
        """Apply ``action``; returns (next_state, reward, terminated, truncated, info)."""
        if self.state is None:
            raise RuntimeError(f"{self.name}: call reset() before step()")
        if self.state in self.terminal_states:
            raise RuntimeError(f"{self.name}: the episode has ended; call reset()")
        if isinstance(action, bool) or not isinstance(action, (int, np.integer)) \
                or not 0 <= action < self.n_actions:
            raise ValueError(
                f"{self.name}: action {action} is out of range; allowed: 0..{self.n_actions - 1}")
        s2, reward, terminated, prob = self.advance(int(action))
        return s2, reward, terminated, False, {"prob": prob}

    _outcome_code = None
    _draws_from = None  # the generator _draw_addresses are of

    def _outcome_drawn(self):
        """``outcome_drawn``'s compiled code for this model's table (see ``compiled_for``)."""
        if self._outcome_code is None:
            self._outcome_code = compiled_for(outcome_drawn, self.table.out_prob,
                                              self.table.n_out, 1, 0, 1, 1)
        if self._draws_from is not self.rng:  # a generator of its own after reset(seed)
            self._draw_addresses = draw_addresses(self.rng)
            self._draws_from = self.rng
        return self._outcome_code

    def advance(self, action: int) -> tuple[int, float, bool, float]:
        """``step`` without its checks, for a caller that made them (the lock-step env):
        apply ``action`` (an int in range) in the current, non-terminal state; returns
        (next_state, reward, terminated, probability of that outcome)."""
        s = self.state
        outcomes = self.P[s][action]
        # the draw of sample_outcome, from the same generator state, made in compiled code:
        # the call gets the addresses of the bit generator's next_double and state rather
        # than the generator, which numba would unbox in Python at every call
        k = 0 if len(outcomes) == 1 else self._outcome_drawn()(
            self.table.out_prob, self.table.n_out, s, action, *self._draw_addresses)
        prob, s2, reward, terminated = outcomes[k]
        self.state = s2
        return s2, reward, terminated, prob
