"""Learners that take one transition at a time: what a ROS node holds. No ROS in here.

Every learner has ``observe(s, a, s2, r, terminal)``, ``select_action(s)``,
``action_values(s)``, ``greedy_actions(s)``, ``end_episode()`` and its tables as a dict of
arrays for saving. The rules themselves are in ``kernels.py``; the compiled trial loop in
``trial.py`` calls the same kernels, in the same order, with the same random draws, so a
learner driven step by step reproduces a compiled trial exactly (a test checks it).
"""

from __future__ import annotations

import math

import numpy as np

from . import kernels as k
from .config import DynaQConfig, QConfig, SkillConfig, TConfig, TD0Config
from .draws import compiled_for, draw_addresses, integer_address
from .trial import ALGORITHMS, converged, new_tables, observe_act, observe_draw_choose


class Learner:
    """What every learner shares: sizes, config, generator, tables and action selection."""

    #: Short algorithm name, as ``scripts/reproduce --algorithms`` and saved tables call it.
    algorithm = ""
    config_class: type = object

    def __init__(self, n_states: int, n_actions: int, config=None,
                 rng: np.random.Generator | None = None):
        for name, value in (("n_states", n_states), ("n_actions", n_actions)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be a whole number >= 1, got {value!r}")
        self.n_states = int(n_states)
        self.n_actions = int(n_actions)
        self.config = config if config is not None else self.config_class()
        if not isinstance(self.config, self.config_class):
            raise TypeError(f"config must be a {self.config_class.__name__}, "
                            f"got {type(self.config).__name__}")
        self.rng = rng if rng is not None else np.random.default_rng()
        self._values = np.zeros(self.n_actions)
        self.tables: dict[str, np.ndarray] = self._new_tables()
        self._bind()

    # -- to be provided by each learner ----------------------------------------------------

    def _new_tables(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def _learn(self, s: int, a: int, s2: int, r: float, terminal: bool) -> None:
        raise NotImplementedError

    def _fill_values(self, s: int, out: np.ndarray) -> None:
        raise NotImplementedError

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
        """Learn from the transition s --a--> s2 with reward r (terminal: s2 ends the episode)."""
        self._learn(*self.check_transition(s, a, s2, r), bool(terminal))

    def step(self, s: int, a: int, s2: int, r: float, terminal: bool,
             choose: bool = True) -> int:
        """``observe(s, a, s2, r, terminal)``, then ``select_action(s2)`` if ``choose`` and
        s2 is not terminal, else -1: what a learner node does with each observation."""
        self.observe(s, a, s2, r, terminal)
        return -1 if terminal or not choose else self.select_action(s2)

    def end_and_start(self, s: int, a: int, s2: int, r: float, start: int) -> int:
        """Learn from the transition s --a--> s2 that ended the episode, end it and choose
        the first action of the next one, in its start state ``start``: ``observe(s, a,
        s2, r, True)``, ``end_episode()``, ``select_action(start)``, what a learner node does
        with a terminal observation when the env takes that action as its answer."""
        self.observe(s, a, s2, r, True)
        self.end_episode()
        return self.select_action(start)

    def action_values(self, s: int) -> np.ndarray:
        """The values the greedy policy compares in state s, one per action (a copy)."""
        self._fill_values(self.check_state(s), self._values)
        return self._values.copy()

    def select_action(self, s: int, explore: bool = True) -> int:
        """Epsilon-greedy over ``action_values(s)``, ties broken uniformly at random: the
        draws of the compiled ``trial.act`` (``random()``, then ``integers(0, n_actions)``
        or, on a tie, ``integers(0, ties)``) from the same generator, made here: passing a
        generator into compiled code costs more than the rest of a learner's step."""
        self._fill_values(self.check_state(s), self._values)
        epsilon = self.config.epsilon if explore else 0.0
        if epsilon > 0.0 and self.rng.random() < epsilon:
            return int(self.rng.integers(0, self.n_actions))
        return self._pick(*k.best_and_ties(self._values))

    def _pick(self, first: int, ties: int) -> int:
        """The best action: ``first``, or on a tie of ``ties`` values in ``self._values`` one
        of them, drawn uniformly (``integers(0, ties)``)."""
        if ties == 1:
            return int(first)
        return int(k.nth_best(self._values, first, self.rng.integers(0, ties)))

    def greedy_actions(self, s: int) -> np.ndarray:
        """Boolean mask of the tied-best actions in s (what the policy picks without
        exploration)."""
        values = self.action_values(s)
        return values == values.max()

    def end_episode(self) -> None:
        """Called when an episode ends or is cut short (a reset)."""

    def with_config(self, config) -> None:
        """Use a new config from the next step on (a ROS parameter change)."""
        if not isinstance(config, self.config_class):
            raise TypeError(f"config must be a {self.config_class.__name__}")
        self.config = config

    def load_tables(self, tables: dict[str, np.ndarray]) -> None:
        """Replace the tables, all or nothing: every array is checked first (names, shape,
        dtype, finite values) and nothing changes if one is wrong."""
        expected = self._new_tables()
        if set(tables) != set(expected):
            raise ValueError(f"tables must be {sorted(expected)}, got {sorted(tables)}")
        checked = {}
        for name, want in expected.items():
            got = np.asarray(tables[name])
            if got.shape != want.shape:
                raise ValueError(f"table {name} has shape {got.shape}; expected {want.shape} "
                                 f"for {self.n_states} states and {self.n_actions} actions")
            if got.dtype != want.dtype:
                raise ValueError(f"table {name} has dtype {got.dtype}; expected {want.dtype}")
            if got.dtype.kind == "f" and not np.all(np.isfinite(got)):
                raise ValueError(f"table {name} holds NaN or infinite values")
            if got.dtype.kind == "i" and np.any(got < 0):
                raise ValueError(f"table {name} holds negative counts")
            checked[name] = np.array(got, copy=True)
        self._check_loaded(checked)
        self.tables = checked
        self._bind()
        self.end_episode()

    def _check_loaded(self, tables: dict[str, np.ndarray]) -> None:
        """Consistency checks between tables (subclasses add theirs)."""

    def _bind(self) -> None:
        """Each table as an attribute of its name (``self.t_values``, ...), again after a
        load."""
        for name, table in self.tables.items():
            setattr(self, name, table)
        self._arrays = None
        self._args_for = None  # the compiled step is looked up again for these tables


#: Stand-ins for the tables a learner does not have, in the compiled step's argument list
#: (the trial loop's tables for one state and one action: the same types).
_ABSENT = new_tables(1, 1, 0.0)._asdict()


class _CompiledStep:
    """``step`` as one compiled call (``trial.observe_draw_choose``, for Dyna-Q
    ``trial.observe_act``) and the epsilon-greedy draws: the same kernels and random draws
    as ``observe`` + ``select_action``, one call into compiled code instead of four or five
    (a test checks the two give the same tables and actions)."""

    _arrays = None
    _args_for = None
    _draws_from = None  # the generator _draw_addresses are of

    def _compiled_arrays(self) -> tuple:
        if self._arrays is None:
            own = {**self.tables, "pending": getattr(self, "_pending", None),
                   "pending_reward": getattr(self, "_pending_reward", None)}
            self._arrays = tuple(own[name] if own.get(name) is not None else absent
                                 for name, absent in _ABSENT.items())
            self._head = (ALGORITHMS[self.algorithm], *self._arrays)
        return self._arrays

    def converged_on(self, optimal: np.ndarray, check_states: np.ndarray) -> bool:
        """``policy_converged`` in one compiled call (``trial.converged``)."""
        c = self.config
        return bool(converged(ALGORITHMS[self.algorithm], *self._compiled_arrays(),
                              check_states, optimal, float(getattr(c, "kappa", 0.0)),
                              float(c.gamma), self._values))

    def _step_args(self) -> None:
        """The compiled step's arguments that change only with a load or a config."""
        self._compiled_arrays()
        c = self.config
        self._epsilon = float(c.epsilon)
        self._learn_args = (float(c.alpha), float(c.gamma), bool(getattr(c, "on_policy", False)))
        self._kappa = float(getattr(c, "kappa", 0.0))
        self._planning_steps = int(getattr(c, "planning_steps", 0))
        if self.algorithm != "dyna":  # the types step() calls it with, always
            self._observe_choose = compiled_for(
                observe_draw_choose, *self._head, 1, 0, 1, 0.0, False, *self._learn_args,
                self._kappa, self._values, 1, self._epsilon, 1, 1, 1)
        self._args_for = c

    def step(self, s, a, s2, r, terminal, choose=True):
        # called for every step of a learner node: kept lean (its cost is mostly the
        # interpreter's, and on a lock-step link the env waits for it)
        s, a, s2, r = self.check_transition(s, a, s2, r)
        if self._args_for is not self.config:  # a new config, or tables bound anew (_bind)
            self._step_args()
        terminal = bool(terminal)
        if self.algorithm == "dyna":  # its planning draws within the learning step
            return int(observe_act(*self._head, s, a, s2, r, terminal, *self._learn_args,
                                   self._planning_steps, self._epsilon, self._kappa,
                                   self._values, self.rng, bool(choose) and not terminal))
        return self._choose(s, a, s2, r, terminal, s2 if choose and not terminal else -1)

    def end_and_start(self, s, a, s2, r, start):
        # one compiled call, as step: the node's answer to a terminal observation
        if self.algorithm == "dyna":
            return super().end_and_start(s, a, s2, r, start)
        s, a, s2, r = self.check_transition(s, a, s2, r)
        start = self.check_state(start)
        if self._args_for is not self.config:
            self._step_args()
        action = self._choose(s, a, s2, r, True, start)
        self.end_episode()  # (the compiled update has ended it already: the same for T)
        return action

    def _choose(self, s, a, s2, r, terminal, choose_at):
        """The compiled step (``trial.observe_draw_choose``, all its draws made in there):
        the action chosen in ``choose_at``, or -1 if it is -1."""
        if self._draws_from is not self.rng:
            self._draw_addresses = (*draw_addresses(self.rng), integer_address(self.rng))
            self._draws_from = self.rng
        return self._observe_choose(*self._head, s, a, s2, r, terminal, *self._learn_args,
                                    self._kappa, self._values, choose_at, self._epsilon,
                                    *self._draw_addresses)


class TLearner(_CompiledStep, Learner):
    """T-learning (section 3.2; the on-policy rule of 3.1 with ``on_policy=True``) with the
    action selection of Algorithm 1.

    Tables: ``t_values`` T(s, s'), ``seen`` (s -> s' observed), ``c_sas`` C_sas', ``c_sa``.
    """

    algorithm = "t"
    config_class = TConfig

    def _new_tables(self):
        s1 = self.n_states + 1
        c_sas, c_sa = k.empty_counts(self.n_states, self.n_actions)
        return {"t_values": np.zeros((s1, s1)), "seen": np.zeros((s1, s1), dtype=np.bool_),
                "c_sas": c_sas, "c_sa": c_sa}

    def __init__(self, n_states, n_actions, config: TConfig | None = None, rng=None):
        super().__init__(n_states, n_actions, config, rng)
        self._pending = np.zeros(3, dtype=np.int64)
        self._pending_reward = np.zeros(1)

    def _check_loaded(self, tables):
        if np.any(tables["c_sa"] != tables["c_sas"].sum(axis=2)):
            raise ValueError("table c_sa does not match the sums of c_sas")
        if np.any((tables["c_sas"].sum(axis=1) > 0) & ~tables["seen"]):
            raise ValueError("table seen misses transitions that c_sas counts")

    def _learn(self, s, a, s2, r, terminal):
        c = self.config
        k.count_transition(self.c_sas, self.c_sa, s, a, s2)
        k.t_learn(self.t_values, self.seen, self._pending, self._pending_reward, s, s2, r,
                  terminal, c.alpha, c.gamma, c.on_policy)

    def _fill_values(self, s, out):
        k.t_action_values(self.t_values, self.seen, self.c_sas, self.c_sa, s, self.config.kappa,
                          out)

    def end_episode(self):
        self._pending[0] = 0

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
            self._goal_row = compiled_for(k.goal_row, self.t_values, self.seen, 1)
        return self._goal_row(self.t_values, self.seen, self.check_state(s))

    def _bind(self) -> None:
        super()._bind()
        self._goal_row = None  # looked up again for the tables now bound

    def prefers(self, s: int, preferred: int, alternative: int) -> bool:
        """T(s, preferred) > T(s, alternative): the report's behaviour shift when (1, 3, 2)."""
        return bool(self.t_values[s, preferred] > self.t_values[s, alternative])


class QLearner(_CompiledStep, Learner):
    """Epsilon-greedy Q-learning with random tie-breaking and an optional optimistic start.

    Tables: ``q_values`` Q(s, a).
    """

    algorithm = "q"
    config_class = QConfig

    def _new_tables(self):
        return {"q_values": np.full((self.n_states + 1, self.n_actions), self.config.q_init)}

    def _learn(self, s, a, s2, r, terminal):
        k.q_learn(self.q_values, s, a, s2, r, terminal, self.config.alpha, self.config.gamma)

    def _fill_values(self, s, out):
        out[:] = self.q_values[s]

    def prefers(self, s: int, preferred_actions: np.ndarray, alternative_actions: np.ndarray):
        """max Q over ``preferred_actions`` > max Q over ``alternative_actions`` (masks)."""
        return bool(self.q_values[s, preferred_actions].max()
                    > self.q_values[s, alternative_actions].max())


class _ModelTables:
    """The learned model shared by Dyna-Q and TD(0): counts, rewards, terminal states, and
    the (s, a) pairs tried in the order first tried."""

    def _model_tables(self) -> dict[str, np.ndarray]:
        s1 = self.n_states + 1
        c_sas, c_sa = k.empty_counts(self.n_states, self.n_actions)
        return {"c_sas": c_sas, "c_sa": c_sa, "r_sas": np.zeros((s1, self.n_actions, s1)),
                "terminal_seen": np.zeros(s1, dtype=np.bool_),
                "pairs": np.zeros((s1 * self.n_actions, 2), dtype=np.int64),
                "n_pairs": np.zeros(1, dtype=np.int64)}

    def _record(self, s, a, s2, r, terminal):
        k.model_record(self.c_sas, self.c_sa, self.r_sas, self.terminal_seen, self.pairs,
                       self.n_pairs, s, a, s2, r, terminal)

    def _check_loaded(self, tables):
        if np.any(tables["c_sa"] != tables["c_sas"].sum(axis=2)):
            raise ValueError("table c_sa does not match the sums of c_sas")
        n = int(tables["n_pairs"][0])
        pairs = tables["pairs"]
        if n != np.count_nonzero(tables["c_sa"]):
            raise ValueError("table n_pairs does not match the tried pairs in c_sa")
        listed = {(int(s), int(a)) for s, a in pairs[:n]}
        tried = {(int(s), int(a)) for s, a in zip(*np.nonzero(tables["c_sa"]))}
        if len(listed) != n or listed != tried:
            raise ValueError("table pairs does not list exactly the (s, a) pairs tried in c_sa")


class DynaQLearner(_CompiledStep, _ModelTables, Learner):
    """Dyna-Q: Q-learning from each real step, then ``planning_steps`` backups of tried
    (s, a) pairs with outcomes drawn from the learned model."""

    algorithm = "dyna"
    config_class = DynaQConfig

    def _new_tables(self):
        return {"q_values": np.full((self.n_states + 1, self.n_actions), self.config.q_init),
                **self._model_tables()}

    def _learn(self, s, a, s2, r, terminal):
        c = self.config
        k.q_learn(self.q_values, s, a, s2, r, terminal, c.alpha, c.gamma)
        self._record(s, a, s2, r, terminal)
        k.dyna_plan(self.q_values, self.c_sas, self.c_sa, self.r_sas, self.terminal_seen,
                    self.pairs, self.n_pairs, c.planning_steps, c.alpha, c.gamma, self.rng)

    def _fill_values(self, s, out):
        out[:] = self.q_values[s]


class TD0Learner(_CompiledStep, _ModelTables, Learner):
    """TD(0) state values V(s); actions by a one-step lookahead over the learned model,
    ``argmax_a sum_s' P^(s'|s, a) (R^ + gamma V(s'))``."""

    algorithm = "td0"
    config_class = TD0Config

    def _new_tables(self):
        return {"v_values": np.zeros(self.n_states + 1), **self._model_tables()}

    def _learn(self, s, a, s2, r, terminal):
        k.td0_learn(self.v_values, s, s2, r, terminal, self.config.alpha, self.config.gamma)
        self._record(s, a, s2, r, terminal)

    def _fill_values(self, s, out):
        k.td0_action_values(self.v_values, self.c_sas, self.c_sa, self.r_sas,
                            self.terminal_seen, s, self.config.gamma, out)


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

    Tables: ``seen``, ``c_sas``, ``c_sa``, and ``targets`` (row s: 1 at the goal of s).
    """

    algorithm = "skill"
    config_class = SkillConfig

    def _new_tables(self):
        s1 = self.n_states + 1
        c_sas, c_sa = k.empty_counts(self.n_states, self.n_actions)
        return {"targets": np.zeros((s1, s1)), "seen": np.zeros((s1, s1), dtype=np.bool_),
                "c_sas": c_sas, "c_sa": c_sa}

    def set_goal(self, s: int, goal: int) -> None:
        """The goal state for s (-1: none known, act at random)."""
        s = self.check_state(s)
        if goal != -1:
            goal = self.check_state(goal)
        self.targets[s] = 0.0
        if goal != -1:
            self.targets[s, goal] = 1.0

    def goal_of(self, s: int) -> int:
        row = self.targets[self.check_state(s)]
        return int(row.argmax()) if row.max() > 0 else -1

    def _learn(self, s, a, s2, r, terminal):
        k.count_transition(self.c_sas, self.c_sa, s, a, s2)
        self.seen[s, s2] = True

    def _fill_values(self, s, out):
        k.t_action_values(self.targets, self.seen, self.c_sas, self.c_sa, s, self.config.kappa,
                          out)


LEARNERS[SkillController.algorithm] = SkillController


def policy_converged(learner: Learner, optimal: np.ndarray, check_states) -> bool:
    """The project's convergence test (see ``trial.py``): in every check state, every
    tied-best greedy action of ``learner`` is optimal."""
    if isinstance(learner, _CompiledStep):
        return learner.converged_on(np.asarray(optimal, dtype=np.bool_),
                                    np.asarray(check_states, dtype=np.int64))
    for s in check_states:
        if not k.greedy_within(learner.action_values(int(s)), optimal[int(s)]):
            return False
    return True
