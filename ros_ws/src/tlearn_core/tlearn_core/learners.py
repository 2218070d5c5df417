"""Learners that take one transition at a time: what a ROS node holds. No ROS in here.

Every learner has ``observe(s, a, s2, r, terminal)``, ``select_action(s)``,
``action_values(s)``, ``greedy_actions(s)``, ``end_episode()`` and its tables as a dict of
arrays for saving. Each of them is one call of a compiled function of ``kernels.py``
(``learn``, ``epsilon_greedy``, ``action_values``, ``converged``), the very functions the
compiled trial loop of ``trial.py`` calls, on the learner's tables as one ``kernels.Tables``;
``step`` and ``end_and_start`` (a node's answer to an observation) are one compiled call each
too (``kernels.learn_and_choose``). Every random draw is made in compiled code, from the
learner's generator through its ``draws.Draws``, in the order of the trial loop, so a learner
driven step by step reproduces a compiled trial exactly (a test checks it).

The tables of transitions s -> s' keep, per state, only the successors seen (``kernels.Tables``
says how): memory and a step's cost grow with the transitions seen, not with the number of
states squared. Rows start with room for ``sizes.INITIAL_SUCCESSORS`` successors (or the
``successors`` a caller that knows the bound gives) and every row is widened to twice that
when one is full (at most ``n_states``; within ``max_bytes`` if given): the compiled step
reports a full row before it changes or draws anything, and is called again on the wider
tables.
"""

from __future__ import annotations

import math
import sys

import numba
import numpy as np

from . import kernels as k
from . import sizes
from .config import DynaQConfig, QConfig, SkillConfig, TConfig, TD0Config
from .draws import compiled_for, draws_of

#: Stand-ins for the tables a learner does not have, in its ``kernels.Tables`` (one entry per
#: axis: the same types as the real ones).
_ABSENT = k.new_tables(k.Q_LEARNING, 1, 1, 0.0, 1)._asdict()


#: Said once in a process before a learner's code is compiled because numba's on-disk cache
#: does not hold it (a fresh install, or sources changed since): that takes tens of seconds,
#: in which a node would otherwise fall silent (the env warning it has not answered).
COMPILING_NOTICE = ("compiling the learning code (first run on this machine, cached after; "
                    "this takes up to a minute)")
_notice = {"say": lambda line: print(line, file=sys.stderr, flush=True), "said": False}


def say_compiling_with(say) -> None:
    """Where ``COMPILING_NOTICE`` goes (default: stderr); a node passes its logger's info."""
    _notice["say"] = say


def cached(dispatcher, *example) -> bool | None:
    """Whether ``dispatcher`` (a numba function) has machine code for arguments of the types
    of ``example`` without compiling: in this process already, or in numba's on-disk cache.
    None when that cannot be told (compilation off, no cache, numba's internals changed)."""
    try:
        sig = tuple(numba.typeof(value) for value in example)
        if sig in dispatcher.overloads:
            return True
        cache = dispatcher._cache
        key = cache._index_key(sig, dispatcher.targetctx.codegen())
        return key in cache._cache_file._load_index()
    except Exception:  # noqa: BLE001 (numba's internals, pinned; a notice is no reason to fail)
        return None


def _notice_if_compiling(examples) -> None:
    if _notice["said"]:
        return
    if any(cached(dispatcher, *example) is False for dispatcher, *example in examples):
        _notice["said"] = True
        _notice["say"](COMPILING_NOTICE)


def _whole(value, name: str, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be a whole number >= {low}, got {value!r}")
    return int(value)


def compact(tables: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``tables`` (a learner's) with its rows cut to the most successors any row holds (at
    least one slot): copies, the same values; tables without rows as they are."""
    if "n_succ" not in tables:
        return dict(tables)
    used = max(1, int(tables["n_succ"].max()))
    return {name: (np.ascontiguousarray(table[..., :used]) if name in k.SLOT_TABLES
                   else table.copy()) for name, table in tables.items()}


def dense_t_values(tables: dict[str, np.ndarray], n_states: int) -> np.ndarray:
    """The T-table of a T-learner's ``tables`` as a dense (n_states + 1) x (n_states + 1)
    array, 0 where s -> s' was not seen (for small models: tests, printing)."""
    dense = np.zeros((n_states + 1, n_states + 1))
    succ, n_succ = tables["succ"], tables["n_succ"]
    for s in np.flatnonzero(n_succ):
        n = n_succ[s]
        dense[s, succ[s, :n]] = tables["t_values"][s, :n]
    return dense


class Learner:
    """What every learner shares: sizes, config, generator, tables and action selection."""

    #: Short algorithm name, as ``scripts/reproduce --algorithms`` and saved tables call it.
    algorithm = ""
    #: The algorithm code of the compiled functions (``kernels.T_LEARNING``, ...).
    code = -1
    config_class: type = object

    def __init__(self, n_states: int, n_actions: int, config=None,
                 rng: np.random.Generator | None = None, successors: int | None = None,
                 max_bytes: int | None = None):
        """``successors``: room for this many successors per state at the start (the most
        any state has, if the caller knows it; default ``sizes.INITIAL_SUCCESSORS``; at most
        ``n_states``); rows are widened as needed either way. ``max_bytes``: the tables may
        not grow past this many bytes (``sizes.table_bytes``; None: no limit): the step that
        would widen them past it raises ``ValueError``."""
        self.n_states = _whole(n_states, "n_states")
        self.n_actions = _whole(n_actions, "n_actions")
        self.config = config if config is not None else self.config_class()
        if not isinstance(self.config, self.config_class):
            raise TypeError(f"config must be a {self.config_class.__name__}, "
                            f"got {type(self.config).__name__}")
        self.rng = rng if rng is not None else np.random.default_rng()
        self.max_bytes = None if max_bytes is None else _whole(max_bytes, "max_bytes")
        #: Slots per row (the successors a row has room for).
        self.slots = min(self.n_states, sizes.INITIAL_SUCCESSORS if successors is None
                         else _whole(successors, "successors"))
        self._check_bytes(self.slots, "would take")
        self._values = np.zeros(self.n_actions)
        # the on-policy T backup waiting for its successor (not saved: an episode's state)
        self._pending = np.zeros(3, dtype=np.int64)
        self._pending_reward = np.zeros(1)
        self.tables: dict[str, np.ndarray] = self._new_tables()
        self._bind()

    def _new_tables(self, slots: int | None = None) -> dict[str, np.ndarray]:
        """Fresh tables (``kernels.new_tables``) with rows of ``slots`` (default: the
        learner's)."""
        tables = k.new_tables(self.code, self.n_states + 1, self.n_actions,
                              float(getattr(self.config, "q_init", 0.0)),
                              self.slots if slots is None else slots)
        return {name: getattr(tables, name) for name in k.TABLES_OF[self.code]}

    def _check_bytes(self, slots: int, verb: str) -> None:
        if self.max_bytes is None:
            return
        need = sizes.table_bytes(self.n_states, self.n_actions, self.algorithm, slots)
        if need > self.max_bytes:
            raise ValueError(
                f"the {self.algorithm!r} tables for {self.n_states} states and "
                f"{self.n_actions} actions with room for {slots} successors per state "
                f"{verb} {sizes.describe(need)}, more than max_bytes "
                f"{sizes.describe(self.max_bytes)}")

    def _grow(self) -> None:
        """Widen every row to twice its slots (at most ``n_states``): a row was full."""
        slots = min(2 * self.slots, self.n_states)
        self._check_bytes(slots, "would grow to")
        self.tables = k.widen(self.tables, slots)
        self.slots = slots
        self._bind()

    # -- the interface ---------------------------------------------------------------------

    def check_state(self, s) -> int:
        if type(s) is int and 1 <= s <= self.n_states:  # the common case, first
            return s
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) \
                or not 1 <= s <= self.n_states:
            raise ValueError(f"state {s!r} is out of range; allowed: 1..{self.n_states}")
        return int(s)

    def check_action(self, a) -> int:
        if type(a) is int and 0 <= a < self.n_actions:  # the common case, first
            return a
        if isinstance(a, bool) or not isinstance(a, (int, np.integer)) \
                or not 0 <= a < self.n_actions:
            raise ValueError(f"action {a!r} is out of range; allowed: 0..{self.n_actions - 1}")
        return int(a)

    def check_transition(self, s, a, s2, r) -> tuple[int, int, int, float]:
        n = self.n_states
        if type(s) is int and type(a) is int and type(s2) is int and type(r) is float \
                and 1 <= s <= n and 1 <= s2 <= n and 0 <= a < self.n_actions \
                and -math.inf < r < math.inf:  # the common case, first
            return s, a, s2, r
        s, a, s2 = self.check_state(s), self.check_action(a), self.check_state(s2)
        r = float(r)
        if not math.isfinite(r):
            raise ValueError(f"reward must be a finite number, got {r!r}")
        return s, a, s2, r

    def observe(self, s: int, a: int, s2: int, r: float, terminal: bool) -> None:
        """Learn from the transition s --a--> s2 with reward r (terminal: s2 ends the episode):
        ``kernels.learn``."""
        s, a, s2, r = self.check_transition(s, a, s2, r)
        compiled = self._compiled()
        while not compiled.learn(self.code, self._tables, self._params, s, a, s2, r,
                                 bool(terminal), self._draws):
            self._grow()  # the row of s was full: nothing learned yet
            compiled = self._compiled()

    def step(self, s: int, a: int, s2: int, r: float, terminal: bool,
             choose: bool = True) -> int:
        """``observe(s, a, s2, r, terminal)``, then ``select_action(s2)`` if ``choose`` and
        s2 is not terminal, else -1: what a learner node does with each observation, in one
        compiled call (``kernels.learn_and_choose``)."""
        # called for every step of a learner node: kept lean (its cost is mostly the
        # interpreter's, and on a lock-step link the env waits for it)
        s, a, s2, r = self.check_transition(s, a, s2, r)
        compiled = self._compiled()
        terminal = bool(terminal)
        action = compiled.step(self.code, self._tables, self._params, s, a, s2, r, terminal,
                               s2 if choose and not terminal else -1, self._values,
                               self._draws)
        if action < -1:  # k.ROW_FULL: nothing learned or drawn yet
            self._grow()
            return self.step(s, a, s2, r, terminal, choose)
        return action

    def end_and_start(self, s: int, a: int, s2: int, r: float, start: int) -> int:
        """Learn from the transition s --a--> s2 that ended the episode, end it and choose
        the first action of the next one, in its start state ``start``: ``observe(s, a,
        s2, r, True)``, ``end_episode()``, ``select_action(start)`` in one compiled call,
        what a learner node does with a terminal observation when the env takes that action
        as its answer."""
        s, a, s2, r = self.check_transition(s, a, s2, r)
        start = self.check_state(start)
        compiled = self._compiled()
        action = compiled.step(self.code, self._tables, self._params, s, a, s2, r, True, start,
                               self._values, self._draws)
        while action < -1:  # k.ROW_FULL: nothing learned or drawn yet
            self._grow()
            action = self._compiled().step(self.code, self._tables, self._params, s, a, s2, r,
                                           True, start, self._values, self._draws)
        self.end_episode()  # (the compiled learn has ended it already)
        return action

    def action_values(self, s: int) -> np.ndarray:
        """The values the greedy policy compares in state s, one per action (a copy):
        ``kernels.action_values``."""
        s = self.check_state(s)
        p = self._compiled_params()
        self._compiled().action_values(self.code, self._tables, s, p.kappa, p.gamma,
                                       self._values)
        return self._values.copy()

    def select_action(self, s: int, explore: bool = True) -> int:
        """Epsilon-greedy over ``action_values(s)``, ties broken uniformly at random
        (``kernels.epsilon_greedy``, its draws from this learner's generator); without
        ``explore`` the greedy choice (epsilon 0)."""
        s = self.check_state(s)
        compiled = self._compiled()
        p = self._params
        return int(compiled.epsilon_greedy(self.code, self._tables, s,
                                           p.epsilon if explore else 0.0, p.kappa, p.gamma,
                                           self._values, self._draws))

    def greedy_actions(self, s: int) -> np.ndarray:
        """Boolean mask of the tied-best actions in s (what the policy picks without
        exploration)."""
        values = self.action_values(s)
        return values == values.max()

    def converged_on(self, optimal: np.ndarray, check_states: np.ndarray) -> bool:
        """``policy_converged`` in one compiled call (``kernels.converged``)."""
        p = self._compiled_params()
        return bool(self._compiled().converged(self.code, self._tables, check_states, optimal,
                                               p.kappa, p.gamma, self._values))

    def end_episode(self) -> None:
        """Called when an episode ends or is cut short (a reset): no backup waits any
        longer."""
        self._pending[0] = 0

    def with_config(self, config) -> None:
        """Use a new config from the next step on (a ROS parameter change)."""
        if not isinstance(config, self.config_class):
            raise TypeError(f"config must be a {self.config_class.__name__}")
        self.config = config

    def load_tables(self, tables: dict[str, np.ndarray]) -> None:
        """Replace the tables, all or nothing: every array is checked first (names, shape,
        dtype, finite values, the rows: successors in range and ascending, nothing beyond a
        row's count, counts consistent) and nothing changes if one is wrong. The rows may
        have any number of slots from 1 to ``n_states`` (within ``max_bytes``); the learner
        then grows from there."""
        expected = self._new_tables(1)
        if set(tables) != set(expected):
            raise ValueError(f"tables must be {sorted(expected)}, got {sorted(tables)}")
        got = {name: np.asarray(tables[name]) for name in expected}
        slots = {got[name].shape[-1] for name in k.SLOT_TABLES
                 if name in got and got[name].ndim == expected[name].ndim}
        slots = slots.pop() if len(slots) == 1 else self.slots
        if not 1 <= slots <= self.n_states:
            raise ValueError(f"the rows have {slots} slots; allowed: 1..{self.n_states} "
                             f"(one per state at most)")
        checked = {}
        for name, want in expected.items():
            table = got[name]
            shape = want.shape[:-1] + (slots,) if name in k.SLOT_TABLES else want.shape
            if table.shape != shape:
                raise ValueError(f"table {name} has shape {table.shape}; expected {shape} "
                                 f"for {self.n_states} states and {self.n_actions} actions")
            if table.dtype != want.dtype:
                raise ValueError(f"table {name} has dtype {table.dtype}; expected "
                                 f"{want.dtype}")
            if table.dtype.kind == "f" and not np.all(np.isfinite(table)):
                raise ValueError(f"table {name} holds NaN or infinite values")
            if table.dtype.kind == "i" and name not in ("succ", "goals") and np.any(table < 0):
                raise ValueError(f"table {name} holds negative counts")
            checked[name] = np.array(table, copy=True)
        self._check_bytes(slots, "would take")
        if "n_succ" in checked:
            self._check_rows(checked)
        self._check_loaded(checked)
        self.tables = checked
        self.slots = slots
        self._bind()
        self.end_episode()

    def _check_rows(self, tables: dict[str, np.ndarray]) -> None:
        """The rows: each state's count of successors, its successors in range and in
        ascending order, nothing in the slots beyond the count, C_sa the sums of C_sas'."""
        succ, n_succ = tables["succ"], tables["n_succ"]
        if n_succ[0] != 0 or np.any(n_succ > succ.shape[1]):
            raise ValueError(f"table n_succ holds counts outside 0..{succ.shape[1]} (the "
                             "slots of a row) or a row for state 0")
        used = np.arange(succ.shape[1])[None, :] < n_succ[:, None]
        if np.any((succ < 1) & used) or np.any((succ > self.n_states) & used):
            raise ValueError(f"table succ names successors outside 1..{self.n_states}")
        if np.any((succ[:, 1:] <= succ[:, :-1]) & used[:, 1:]):
            raise ValueError("table succ is not in ascending order within a row")
        for name in k.SLOT_TABLES:
            if name in tables:
                table = tables[name]
                beyond = ~used if table.ndim == 2 else ~used[:, None, :]
                if np.any((table != 0) & beyond):
                    raise ValueError(f"table {name} holds entries in slots beyond n_succ")
        if np.any(tables["c_sa"] != tables["c_sas"].sum(axis=2)):
            raise ValueError("table c_sa does not match the sums of c_sas")

    def _check_loaded(self, tables: dict[str, np.ndarray]) -> None:
        """Consistency checks between tables (subclasses add theirs)."""

    def _bind(self) -> None:
        """Each table as an attribute of its name (``self.t_values``, ...) and all of them
        as one ``kernels.Tables`` (``self._tables``), again after a load."""
        for name, table in self.tables.items():
            setattr(self, name, table)
        own = dict(self.tables, pending=self._pending, pending_reward=self._pending_reward)
        self._tables = k.Tables(**{name: own.get(name, absent)
                                   for name, absent in _ABSENT.items()})
        self._compiled_for = None  # the compiled code is looked up again for these tables

    def _compiled_arrays(self) -> tuple:
        """The tables argument of the compiled functions for this learner: ``(Tables,)``."""
        return (self._tables,)

    def _compiled_params(self) -> k.Params:
        if self._compiled_for is not self.config:
            self._compiled()
        return self._params

    def _compiled(self) -> _Compiled:
        """The compiled functions for this learner's tables, config and generator, each
        looked up once for the types it is called with (``draws.compiled_for``)."""
        if self._compiled_for is self.config and self._draws_from is self.rng:
            return self._code
        if self._draws_from is not self.rng:  # a first call, or a generator assigned
            self._draws = draws_of(self.rng)
            self._draws_from = self.rng
        if self._compiled_for is not self.config:  # a new config, or tables bound anew
            self._params = k.params_of(self.config)
            self._code = _Compiled(self._tables, self._params, self._values, self._draws)
            self._compiled_for = self.config
        return self._code

    _compiled_for = None  # the config self._code and self._params are of
    _draws_from = None  # the generator self._draws are of


class _Compiled:
    """``kernels.learn_and_choose``, ``learn``, ``epsilon_greedy``, ``action_values`` and
    ``converged``, each the machine code for the argument types a learner calls it with:
    a call then skips numba's matching of every argument (each field of the tables) to the
    compiled signatures, which a node would otherwise pay at every step."""

    __slots__ = ("step", "learn", "epsilon_greedy", "action_values", "converged")

    def __init__(self, tables: k.Tables, params: k.Params, values: np.ndarray, draws):
        examples = (
            (k.learn_and_choose, 0, tables, params, 1, 0, 1, 0.0, False, 1, values, draws),
            (k.learn, 0, tables, params, 1, 0, 1, 0.0, False, draws),
            (k.epsilon_greedy, 0, tables, 1, 0.0, 0.0, 0.0, values, draws),
            (k.action_values, 0, tables, 1, 0.0, 0.0, values),
            (k.converged, 0, tables, np.zeros(1, dtype=np.int64),
             np.zeros((1, 1), dtype=np.bool_), 0.0, 0.0, values))
        _notice_if_compiling(examples)
        self.step, self.learn, self.epsilon_greedy, self.action_values, self.converged = (
            compiled_for(*example) for example in examples)


class TLearner(Learner):
    """T-learning (section 3.2; the on-policy rule of 3.1 with ``on_policy=True``) with the
    action selection of Algorithm 1.

    Tables (see ``kernels.Tables``): the rows ``succ`` / ``n_succ`` (the successors seen from
    each state), ``t_values`` T(s, s') and ``c_sas`` C_sas' by slot, ``c_sa``.
    """

    algorithm = "t"
    code = k.T_LEARNING
    config_class = TConfig

    def goal_state(self, s: int) -> int:
        """argmax_{s'} T(s, s') over the observed successors of s (lowest on a tie), -1 if
        none observed yet: the state a downstream skill controller should make for."""
        return int(self.goal_row(s)[0])

    def successors(self, s: int) -> tuple[np.ndarray, np.ndarray]:
        """The observed successors of s and their T values (the row T(s, .))."""
        return self.goal_row(s)[2:]

    def goal_row(self, s: int) -> tuple[int, float, np.ndarray, np.ndarray]:
        """``goal_state(s)``, its T value (0 if none) and ``successors(s)``, from one
        compiled call (what the T-learner node publishes for every step)."""
        if self._goal_row is None:
            self._goal_row = compiled_for(k.goal_row, self.t_values, self.succ, self.n_succ, 1)
        return self._goal_row(self.t_values, self.succ, self.n_succ, self.check_state(s))

    def learning_keeps_goal_row(self, s: int, s2: int) -> bool:
        """Whether learning the transition s -> s2 (that does not end the episode) leaves
        ``goal_row(s2)`` as it is, so that the goal of s2 may be named before it: the
        learning writes the row of s (T(s, .), its successors, its counts) and, on-policy,
        the row of the backup that waits for this transition (``pending``), nothing else
        ``goal_row`` reads."""
        if s == s2:
            return False
        pending = self._pending
        return not (self.config.on_policy and pending[0] == 1 and pending[2] == s
                    and pending[1] == s2)

    def t_value(self, s: int, s2: int) -> float:
        """T(s, s2); 0 if s -> s2 has not been seen."""
        s, s2 = self.check_state(s), self.check_state(s2)
        return float(k.slot_value(self.succ, self.n_succ, self.t_values, s, s2))

    def seen(self, s: int, s2: int) -> bool:
        """Whether s -> s2 has been observed."""
        s, s2 = self.check_state(s), self.check_state(s2)
        return bool(s2 in self.succ[s, :self.n_succ[s]])

    def dense_t_values(self) -> np.ndarray:
        """T as a dense (n_states + 1) x (n_states + 1) array, 0 where not seen: for small
        models (tests, printing)."""
        return dense_t_values(self.tables, self.n_states)

    def _bind(self) -> None:
        super()._bind()
        self._goal_row = None  # looked up again for the tables now bound

    def prefers(self, s: int, preferred: int, alternative: int) -> bool:
        """T(s, preferred) > T(s, alternative): the report's behaviour shift when (1, 3, 2)."""
        return self.t_value(s, preferred) > self.t_value(s, alternative)


class QLearner(Learner):
    """Epsilon-greedy Q-learning with random tie-breaking and an optional optimistic start.

    Tables: ``q_values`` Q(s, a).
    """

    algorithm = "q"
    code = k.Q_LEARNING
    config_class = QConfig

    def prefers(self, s: int, preferred_actions: np.ndarray, alternative_actions: np.ndarray):
        """max Q over ``preferred_actions`` > max Q over ``alternative_actions`` (masks)."""
        return bool(self.q_values[s, preferred_actions].max()
                    > self.q_values[s, alternative_actions].max())


class _ModelTables:
    """The learned model shared by Dyna-Q and TD(0): the rows (``succ`` / ``n_succ``), counts
    and rewards by slot, terminal states, and the (s, a) pairs tried in the order first
    tried."""

    def _check_loaded(self, tables):
        n = int(tables["n_pairs"][0])
        pairs = tables["pairs"]
        if n != np.count_nonzero(tables["c_sa"]):
            raise ValueError("table n_pairs does not match the tried pairs in c_sa")
        listed = {(int(s), int(a)) for s, a in pairs[:n]}
        tried = {(int(s), int(a)) for s, a in zip(*np.nonzero(tables["c_sa"]))}
        if len(listed) != n or listed != tried:
            raise ValueError("table pairs does not list exactly the (s, a) pairs tried in c_sa")


class DynaQLearner(_ModelTables, Learner):
    """Dyna-Q: Q-learning from each real step, then ``planning_steps`` backups of tried
    (s, a) pairs with outcomes drawn from the learned model."""

    algorithm = "dyna"
    code = k.DYNA_Q
    config_class = DynaQConfig


class TD0Learner(_ModelTables, Learner):
    """TD(0) state values V(s); actions by a one-step lookahead over the learned model,
    ``argmax_a sum_s' P^(s'|s, a) (R^ + gamma V(s'))``."""

    algorithm = "td0"
    code = k.TD0
    config_class = TD0Config


#: Learner classes by algorithm name.
LEARNERS: dict[str, type[Learner]] = {
    cls.algorithm: cls for cls in (TLearner, QLearner, DynaQLearner, TD0Learner)}


class SkillController(Learner):
    """The skill half of the report's decomposition: learn which action makes which
    transition (Algorithm 1's counts) and pick actions that make the goal transition
    s -> goal_state(s) that a T-learner names.

    Its action values are Algorithm 1's with T(s, .) replaced by the indicator of the goal:
    a tried action is worth P^(goal | s, a) = C_s,a,goal / C_sa, an untried one kappa (if the
    goal has been seen from s). So it searches untried actions first and settles on one that
    makes the goal transition reliably; with no goal known it acts uniformly at random.

    Tables: the rows ``succ`` / ``n_succ``, ``c_sas``, ``c_sa``, and ``goals`` (the goal of
    each state, -1: none; a goal is not a successor seen: it takes no slot of a row).
    """

    algorithm = "skill"
    code = k.SKILL
    config_class = SkillConfig

    def set_goal(self, s: int, goal: int) -> None:
        """The goal state for s (-1: none known, act at random)."""
        s = self.check_state(s)
        self.goals[s] = -1 if goal == -1 else self.check_state(goal)

    def goal_of(self, s: int) -> int:
        return int(self.goals[self.check_state(s)])

    def _check_loaded(self, tables):
        goals = tables["goals"]
        if np.any((goals < -1) | (goals == 0) | (goals > self.n_states)):
            raise ValueError(f"table goals holds states outside 1..{self.n_states} (or -1: "
                             "none)")


LEARNERS[SkillController.algorithm] = SkillController


def policy_converged(learner: Learner, optimal: np.ndarray, check_states) -> bool:
    """The project's convergence test (see ``trial.py``): in every check state, every
    tied-best greedy action of ``learner`` is optimal."""
    return learner.converged_on(np.asarray(optimal, dtype=np.bool_),
                                np.asarray(check_states, dtype=np.int64))
