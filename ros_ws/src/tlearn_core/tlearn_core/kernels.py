"""The learning rules and action selection, compiled with numba. No ROS in here.

These are the only implementations of each rule. The learner classes in ``learners.py`` call
them one transition at a time (as the ROS nodes do), the batched learner of ``batch.py`` once
a round for every copy, and the compiled trial loop in ``trial.py`` millions of times: all
through the same functions at the end of this file (``learn``, ``action_values``,
``epsilon_greedy``, ``converged``, ``prefers``), which take a learner's tables as one
``Tables`` and its hyperparameters as one ``Params``. States are numbered ``1 .. n_states``
(row 0 of every state-indexed array is unused); actions ``0 .. n_actions-1``. Random numbers
come from the ``draws`` passed in (a ``np.random.Generator`` or its ``draws.Draws``);
nothing uses global state.
"""

from __future__ import annotations

from collections import namedtuple

import numba
import numpy as np

from .draws import integer, integer_in_loop, uniform

_jit = numba.njit(cache=True, nogil=True)
#: For the small pieces the compiled loops call every step: inlined there (numba does not
#: inline one compiled function into another by itself), still callable from Python.
_jit_inline = numba.njit(cache=True, nogil=True, inline="always")


# -- shared pieces ------------------------------------------------------------------------

@_jit_inline
def best_and_ties(values):
    """(index of the first maximum of ``values``, how many entries equal that maximum)."""
    best = values[0]
    first = 0
    ties = 1
    for i in range(1, values.shape[0]):
        if values[i] > best:
            best = values[i]
            first = i
            ties = 1
        elif values[i] == best:
            ties += 1
    return first, ties


@_jit_inline
def nth_best(values, first, pick):
    """Index of the ``pick``-th (from 0) entry equal to the maximum ``values[first]``."""
    best = values[first]
    for i in range(first, values.shape[0]):
        if values[i] == best:
            if pick == 0:
                return i
            pick -= 1
    return first  # unreachable


@_jit
def greedy_within(values, allowed):
    """True if every tied-best action of ``values`` is ``allowed`` (a boolean mask)."""
    best = values.max()
    for a in range(values.shape[0]):
        if values[a] == best and not allowed[a]:
            return False
    return True


@_jit
def count_transition(c_sas, c_sa, s, a, s2):
    """Algorithm 1, line 2: increment the counters C_sas' and C_sa."""
    c_sas[s, a, s2] += 1
    c_sa[s, a] += 1


# -- T-learning (section 3) ----------------------------------------------------------------

@_jit
def max_successor_value(t_values, seen, s):
    """max_{s''} T(s, s'') over the successors s'' observed from s; 0 if none yet."""
    found = False
    best = 0.0
    for s2 in range(1, t_values.shape[1]):
        if seen[s, s2] and (not found or t_values[s, s2] > best):
            best = t_values[s, s2]
            found = True
    return best


@_jit
def t_learn(t_values, seen, pending, pending_reward, s, s2, r, terminal, alpha, gamma,
            on_policy):
    """One T-learning backup for the observed transition s -> s2 with reward r.

    Off-policy (section 3.2, T-learning proper):
        T(s, s') <- T(s, s') + alpha [r + gamma max_s'' T(s', s'') - T(s, s')]
    On-policy (section 3.1): T(s, s') <- T(s, s') + alpha [r + gamma T(s', s'') - T(s, s')],
    which needs the next transition s' -> s'': the backup of s -> s' waits in ``pending``
    (``[has_pending, s, s']``, reward in ``pending_reward[0]``) until it is seen. After a
    terminal state the target is r alone (T is zero after a terminal).
    """
    seen[s, s2] = True
    if on_policy:
        if pending[0] == 1 and pending[2] == s:
            ps, ps2 = pending[1], pending[2]
            target = pending_reward[0] + gamma * t_values[s, s2]
            t_values[ps, ps2] += alpha * (target - t_values[ps, ps2])
        pending[0] = 0
        if terminal:
            t_values[s, s2] += alpha * (r - t_values[s, s2])
        else:
            pending[0] = 1
            pending[1] = s
            pending[2] = s2
            pending_reward[0] = r
        return
    if terminal:
        target = r
    else:
        target = r + gamma * max_successor_value(t_values, seen, s2)
    t_values[s, s2] += alpha * (target - t_values[s, s2])


@_jit
def goal_row(t_values, seen, s):
    """The goal of s, argmax_{s'} T(s, s') over the successors observed from s (lowest
    state on a tie; -1 if none has been observed yet), its T value (0 if none), and the
    row: the observed successors in ascending order (int32) and their T values."""
    n = 0
    for s2 in range(1, t_values.shape[1]):
        if seen[s, s2]:
            n += 1
    states = np.empty(n, dtype=np.int32)
    values = np.empty(n)
    goal, goal_value, i = -1, 0.0, 0
    for s2 in range(1, t_values.shape[1]):
        if seen[s, s2]:
            states[i], values[i] = s2, t_values[s, s2]
            i += 1
            if goal == -1 or t_values[s, s2] > goal_value:
                goal, goal_value = s2, t_values[s, s2]
    return goal, goal_value, states, values


@_jit
def t_action_values(t_values, seen, c_sas, c_sa, s, kappa, out):
    """Algorithm 1's one-step lookahead: ``out[a] = sum_s' P^(s'|s, a) T(s, s')``.

    For a tried action P^ = C_sas' / C_sa. For an untried one (C_sa = 0), with n successors
    of s seen so far: P^(s') = kappa if T(s, s') is the maximum, (1 - kappa) / n for the other
    seen successors, 0 otherwise; with none seen yet the value is 0.
    """
    n_states1 = t_values.shape[1]
    n_seen = 0
    best = 0.0
    for s2 in range(1, n_states1):
        if seen[s, s2]:
            if n_seen == 0 or t_values[s, s2] > best:
                best = t_values[s, s2]
            n_seen += 1
    untried = 0.0
    if n_seen > 0:
        for s2 in range(1, n_states1):
            if seen[s, s2]:
                if t_values[s, s2] == best:
                    untried += kappa * t_values[s, s2]
                else:
                    untried += (1.0 - kappa) / n_seen * t_values[s, s2]
    for a in range(out.shape[0]):
        n = c_sa[s, a]
        if n == 0:
            out[a] = untried
        else:
            acc = 0.0
            for s2 in range(1, n_states1):
                c = c_sas[s, a, s2]
                if c != 0:
                    acc += c * t_values[s, s2]
            out[a] = acc / n


# -- Q-learning and Dyna-Q (section 6) -------------------------------------------------------

@_jit
def q_learn(q_values, s, a, s2, r, terminal, alpha, gamma):
    """Q(s, a) <- Q(s, a) + alpha [r + gamma max_a' Q(s', a') - Q(s, a)]; target r at a
    terminal state."""
    target = r if terminal else r + gamma * q_values[s2].max()
    q_values[s, a] += alpha * (target - q_values[s, a])


@_jit
def model_record(c_sas, c_sa, r_sas, terminal_seen, pairs, n_pairs, s, a, s2, r, terminal):
    """Record (s, a, s2, r) in a learned model: counts, last reward of (s, a, s2), which
    states ended an episode, and the list of (s, a) pairs tried so far."""
    if c_sa[s, a] == 0:
        pairs[n_pairs[0], 0] = s
        pairs[n_pairs[0], 1] = a
        n_pairs[0] += 1
    count_transition(c_sas, c_sa, s, a, s2)
    r_sas[s, a, s2] = r
    if terminal:
        terminal_seen[s2] = True


@_jit
def sample_model(c_sas, c_sa, s, a, draws):
    """A successor of (s, a) drawn in proportion to the counts C_sas'."""
    k = integer_in_loop(draws, c_sa[s, a])
    for s2 in range(1, c_sas.shape[2]):
        k -= c_sas[s, a, s2]
        if k < 0:
            return s2
    return c_sas.shape[2] - 1  # unreachable


@_jit
def dyna_plan(q_values, c_sas, c_sa, r_sas, terminal_seen, pairs, n_pairs, k, alpha, gamma,
              draws):
    """Dyna-Q's planning: k Q-learning backups of (s, a) pairs drawn uniformly from those
    tried, with outcomes drawn from the learned model."""
    if n_pairs[0] == 0:
        return
    for _ in range(k):
        i = integer_in_loop(draws, n_pairs[0])
        s = pairs[i, 0]
        a = pairs[i, 1]
        s2 = sample_model(c_sas, c_sa, s, a, draws)
        q_learn(q_values, s, a, s2, r_sas[s, a, s2], terminal_seen[s2], alpha, gamma)


# -- TD(0) with a one-step lookahead over a learned model (section 6) -----------------------

@_jit
def td0_learn(v_values, s, s2, r, terminal, alpha, gamma):
    """V(s) <- V(s) + alpha [r + gamma V(s') - V(s)]; target r at a terminal state."""
    target = r if terminal else r + gamma * v_values[s2]
    v_values[s] += alpha * (target - v_values[s])


@_jit
def td0_action_values(v_values, c_sas, c_sa, r_sas, terminal_seen, s, gamma, out):
    """``out[a] = sum_s' P^(s'|s, a) (R^(s, a, s') + gamma V(s'))`` with P^ = C_sas' / C_sa;
    0 for an untried action (as a Q-table starts at 0)."""
    for a in range(out.shape[0]):
        n = c_sa[s, a]
        if n == 0:
            out[a] = 0.0
            continue
        acc = 0.0
        for s2 in range(1, c_sas.shape[2]):
            c = c_sas[s, a, s2]
            if c != 0:
                future = 0.0 if terminal_seen[s2] else gamma * v_values[s2]
                acc += c * (r_sas[s, a, s2] + future)
        out[a] = acc / n


def empty_counts(n_states: int, n_actions: int) -> tuple[np.ndarray, np.ndarray]:
    """Zeroed counters C_sas' and C_sa."""
    return (np.zeros((n_states + 1, n_actions, n_states + 1), dtype=np.int64),
            np.zeros((n_states + 1, n_actions), dtype=np.int64))


# -- a learner's tables as one argument, and each algorithm's rules over them -------------

#: Algorithm codes of the functions below: the four of the trial loop (by the names
#: ``scripts/reproduce`` takes) and the skill controller's.
ALGORITHMS = {"t": 0, "q": 1, "dyna": 2, "td0": 3}
T_LEARNING, Q_LEARNING, DYNA_Q, TD0, SKILL = 0, 1, 2, 3, 4

#: Every learner's tables, as the compiled functions take them (numba passes a namedtuple of
#: arrays as its arrays). Each algorithm uses its own and leaves the others alone: T-learning
#: ``t_values``, ``seen``, the counts ``c_sas`` / ``c_sa`` and the on-policy backup waiting in
#: ``pending`` / ``pending_reward`` (see ``t_learn``); Q-learning ``q_values``; Dyna-Q
#: ``q_values`` and the learned model (the counts, ``r_sas``, ``terminal_seen``, ``pairs``,
#: ``n_pairs``: see ``model_record``); TD(0) ``v_values`` and the model; the skill controller
#: ``seen``, the counts, and its goal indicators in ``t_values``.
Tables = namedtuple("Tables", "t_values seen c_sas c_sa pending pending_reward q_values "
                              "v_values r_sas terminal_seen pairs n_pairs")

#: A learner's hyperparameters as the compiled functions take them (see ``params_of``).
Params = namedtuple("Params", "alpha gamma epsilon kappa on_policy planning_steps")


def params_of(config) -> Params:
    """The ``Params`` of a learner config; 0 (or False) for what it does not have."""
    return Params(float(getattr(config, "alpha", 0.0)), float(getattr(config, "gamma", 0.0)),
                  float(config.epsilon), float(getattr(config, "kappa", 0.0)),
                  bool(getattr(config, "on_policy", False)),
                  int(getattr(config, "planning_steps", 0)))


@_jit
def new_tables(n_states1, n_actions, q_init):
    """Zeroed ``Tables`` for ``n_states1 - 1`` states and ``n_actions`` actions (``q_values``
    at ``q_init``)."""
    return Tables(np.zeros((n_states1, n_states1)),
                  np.zeros((n_states1, n_states1), dtype=np.bool_),
                  np.zeros((n_states1, n_actions, n_states1), dtype=np.int64),
                  np.zeros((n_states1, n_actions), dtype=np.int64),
                  np.zeros(3, dtype=np.int64), np.zeros(1),
                  np.full((n_states1, n_actions), q_init), np.zeros(n_states1),
                  np.zeros((n_states1, n_actions, n_states1)),
                  np.zeros(n_states1, dtype=np.bool_),
                  np.zeros((n_states1 * n_actions, 2), dtype=np.int64),
                  np.zeros(1, dtype=np.int64))


@_jit_inline
def action_values(algo, tables, s, kappa, gamma, out):
    """The values the greedy policy of ``algo`` compares in state s, into ``out``: Algorithm
    1's lookahead over T (T-learning; the skill controller over its goal indicators), the
    lookahead over the model and V (TD(0)), or the row Q(s, .)."""
    if algo == T_LEARNING or algo == SKILL:
        t_action_values(tables.t_values, tables.seen, tables.c_sas, tables.c_sa, s, kappa, out)
    elif algo == TD0:
        td0_action_values(tables.v_values, tables.c_sas, tables.c_sa, tables.r_sas,
                          tables.terminal_seen, s, gamma, out)
    else:
        out[:] = tables.q_values[s]


@_jit_inline
def epsilon_greedy(algo, tables, s, epsilon, kappa, gamma, values, draws):
    """The action in s: with probability epsilon one drawn uniformly, else the best of
    ``action_values`` (into ``values``), a tie broken uniformly at random. The draws, in
    order: ``uniform`` (only if epsilon > 0); then ``integer(n_actions)`` to explore, or on
    a tie of k best actions ``integer(k)`` (none for a single best)."""
    if epsilon > 0.0 and uniform(draws) < epsilon:
        return integer(draws, values.shape[0])
    action_values(algo, tables, s, kappa, gamma, values)
    first, ties = best_and_ties(values)
    if ties == 1:  # the common case, first
        return first
    return nth_best(values, first, integer(draws, ties))


@_jit_inline
def learn(algo, tables, params, s, a, s2, r, terminal, draws):
    """What each algorithm learns from s --a--> s2 with reward r (terminal: s2 ends the
    episode, and no backup waits any longer): the T backup with Algorithm 1's counts; the
    Q backup; the Q backup, the model and Dyna-Q's planning (its draws from ``draws``); the
    TD(0) backup and the model; the skill controller's counts."""
    if algo == T_LEARNING:
        count_transition(tables.c_sas, tables.c_sa, s, a, s2)
        t_learn(tables.t_values, tables.seen, tables.pending, tables.pending_reward, s, s2, r,
                terminal, params.alpha, params.gamma, params.on_policy)
    elif algo == Q_LEARNING:
        q_learn(tables.q_values, s, a, s2, r, terminal, params.alpha, params.gamma)
    elif algo == DYNA_Q:
        q_learn(tables.q_values, s, a, s2, r, terminal, params.alpha, params.gamma)
        model_record(tables.c_sas, tables.c_sa, tables.r_sas, tables.terminal_seen,
                     tables.pairs, tables.n_pairs, s, a, s2, r, terminal)
    elif algo == TD0:
        td0_learn(tables.v_values, s, s2, r, terminal, params.alpha, params.gamma)
        model_record(tables.c_sas, tables.c_sa, tables.r_sas, tables.terminal_seen,
                     tables.pairs, tables.n_pairs, s, a, s2, r, terminal)
    else:
        count_transition(tables.c_sas, tables.c_sa, s, a, s2)
        tables.seen[s, s2] = True
    if terminal:
        tables.pending[0] = 0  # the episode's end
    if algo == DYNA_Q:
        dyna_plan(tables.q_values, tables.c_sas, tables.c_sa, tables.r_sas,
                  tables.terminal_seen, tables.pairs, tables.n_pairs, params.planning_steps,
                  params.alpha, params.gamma, draws)


@_jit
def learn_and_choose(algo, tables, params, s, a, s2, r, terminal, choose_at, values, draws):
    """A learner's step in one call: ``learn`` from s --a--> s2, then (``choose_at`` >= 0)
    ``epsilon_greedy`` in the state ``choose_at`` (s2; after a terminal s2, the next
    episode's start state). Returns the action, or -1 if ``choose_at`` is -1."""
    learn(algo, tables, params, s, a, s2, r, terminal, draws)
    if choose_at < 0:
        return -1
    return epsilon_greedy(algo, tables, choose_at, params.epsilon, params.kappa, params.gamma,
                          values, draws)


@_jit_inline
def converged(algo, tables, check_states, optimal, kappa, gamma, values):
    """The convergence check (see ``trial.py``): in every check state every tied-best action
    of ``action_values`` is optimal (``optimal[s]``, a boolean mask)."""
    for i in range(check_states.shape[0]):
        cs = check_states[i]
        action_values(algo, tables, cs, kappa, gamma, values)
        if not greedy_within(values, optimal[cs]):
            return False
    return True


@_jit_inline
def prefers(algo, tables, shift_s, shift_to, shift_alt, to_actions, alt_actions, kappa, gamma,
            values):
    """The behaviour shift: T(1, 3) > T(1, 2); for the others the best 1 -> 3 action value
    above the best 1 -> 2 one (``to_actions`` / ``alt_actions``: the actions making each)."""
    if algo == T_LEARNING:
        return tables.t_values[shift_s, shift_to] > tables.t_values[shift_s, shift_alt]
    action_values(algo, tables, shift_s, kappa, gamma, values)
    return values[to_actions].max() > values[alt_actions].max()
