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

The tables of transitions keep per state only the successors seen, in ascending order (see
``Tables``): memory grows with the transitions seen, a backup or a lookahead scans the
successors of one state, and every sum and maximum runs in the order the dense
n_states x n_states layout of earlier versions ran it, so the results are the same to the
bit. A row's capacity is fixed: ``learn`` reports a full row before it changes or draws
anything, and the caller widens the tables (``widen``) and calls again.
"""

from __future__ import annotations

from collections import namedtuple

import numba
import numpy as np

from .draws import integer, integer_in_loop, uniform, voidptr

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


@_jit_inline
def row_max(table, s):
    """max of the row ``table[s]`` (a loop: numba's ``table[s].max()`` costs several times
    more on a row of a hundred values; the same value)."""
    best = table[s, 0]
    for a in range(1, table.shape[1]):
        if table[s, a] > best:
            best = table[s, a]
    return best


@_jit_inline
def max_at(values, indices):
    """max of ``values[indices]`` without making that array (-inf for no indices)."""
    if indices.shape[0] == 0:
        return -np.inf
    best = values[indices[0]]
    for i in range(1, indices.shape[0]):
        if values[indices[i]] > best:
            best = values[indices[i]]
    return best


@_jit
def greedy_within(values, allowed):
    """True if every tied-best action of ``values`` is ``allowed`` (a boolean mask)."""
    best = values[0]
    for a in range(1, values.shape[0]):
        if values[a] > best:
            best = values[a]
    for a in range(values.shape[0]):
        if values[a] == best and not allowed[a]:
            return False
    return True


# -- the successor rows: per state s, the successors seen from s in slots 0 .. n_succ[s]-1 --

#: What ``learn`` returns when the transition's successor is new to a row that is full (every
#: slot taken): nothing was changed or drawn; widen the tables (``widened``) and call again.
#: ``learn_and_choose`` returns ``ROW_FULL`` as its action then.
ROW_FULL = -2


@_jit_inline
def find_slot(succ, n_succ, s, s2):
    """The slot of s2 in the row of s (``succ[s, k] == s2``), or ``-1 - k`` where k is the
    slot it would be inserted at (the row is kept in ascending state order)."""
    n = n_succ[s]
    for k in range(n):
        x = succ[s, k]
        if x >= s2:
            if x == s2:
                return k
            return -1 - k
    return -1 - n


@_jit_inline
def slot_value(succ, n_succ, values, s, s2):
    """``values[s, k]`` at the slot k of s2 in the row of s (T(s, s2)); 0 if s2 has not been
    seen from s."""
    k = find_slot(succ, n_succ, s, s2)
    return values[s, k] if k >= 0 else 0.0


@_jit
def insert_successor(algo, tables, s, s2, at):
    """Make slot ``at`` of the row of s the successor s2: the slots from ``at`` on move up by
    one in every table with a slot axis that ``algo`` uses (``succ``, and ``t_values`` /
    ``c_sas`` / ``r_sas``), the new slot starts at 0. The row must have a free slot."""
    succ, n = tables.succ, tables.n_succ[s]
    for k in range(n, at, -1):
        succ[s, k] = succ[s, k - 1]
    succ[s, at] = s2
    c_sas = tables.c_sas
    for a in range(c_sas.shape[1]):
        for k in range(n, at, -1):
            c_sas[s, a, k] = c_sas[s, a, k - 1]
        c_sas[s, a, at] = 0
    if algo == T_LEARNING:
        t_values = tables.t_values
        for k in range(n, at, -1):
            t_values[s, k] = t_values[s, k - 1]
        t_values[s, at] = 0.0
    elif algo == DYNA_Q or algo == TD0:
        r_sas = tables.r_sas
        for a in range(r_sas.shape[1]):
            for k in range(n, at, -1):
                r_sas[s, a, k] = r_sas[s, a, k - 1]
            r_sas[s, a, at] = 0.0
    tables.n_succ[s] = n + 1


@_jit_inline
def successor_slot(algo, tables, s, s2):
    """The slot of s2 in the row of s, a new one (``insert_successor``) if s2 is new to it;
    -1 if it is new and the row is full (nothing changed)."""
    k = find_slot(tables.succ, tables.n_succ, s, s2)
    if k >= 0:  # the common case, first
        return k
    if tables.n_succ[s] == tables.succ.shape[1]:
        return -1
    k = -1 - k
    insert_successor(algo, tables, s, s2, k)
    return k


@_jit_inline
def count_transition(c_sas, c_sa, s, a, k):
    """Algorithm 1, line 2: increment the counters C_sas' (s' in slot k of s) and C_sa."""
    c_sas[s, a, k] += 1
    c_sa[s, a] += 1


@_jit
def forget_counts(c_sas, c_sa, n_succ, s, a, window):
    """The count window (``count_window`` > 0): once C_sa passes ``window``, every C_sas' of
    (s, a) is halved (rounded down) and C_sa is their sum again, so the counts of (s, a) hold
    about its last ``window`` outcomes and an outcome that stopped happening fades out. An
    (s, a) whose counts all round to 0 counts as untried again."""
    if c_sa[s, a] <= window:
        return
    total = 0
    for k in range(n_succ[s]):
        c_sas[s, a, k] //= 2
        total += c_sas[s, a, k]
    c_sa[s, a] = total


# -- T-learning (section 3) ----------------------------------------------------------------

@_jit_inline
def max_successor_value(t_values, n_succ, s):
    """max_{s''} T(s, s'') over the successors s'' observed from s; 0 if none yet."""
    n = n_succ[s]
    if n == 0:
        return 0.0
    best = t_values[s, 0]
    for k in range(1, n):
        if t_values[s, k] > best:
            best = t_values[s, k]
    return best


@_jit
def t_learn(t_values, succ, n_succ, pending, pending_reward, s, k, r, terminal, alpha, gamma,
            on_policy):
    """One T-learning backup for the observed transition s -> s2 (in slot k of s) with
    reward r.

    Off-policy (section 3.2, T-learning proper):
        T(s, s') <- T(s, s') + alpha [r + gamma max_s'' T(s', s'') - T(s, s')]
    On-policy (section 3.1): T(s, s') <- T(s, s') + alpha [r + gamma T(s', s'') - T(s, s')],
    which needs the next transition s' -> s'': the backup of s -> s' waits in ``pending``
    (``[has_pending, s, s']``, reward in ``pending_reward[0]``) until it is seen. After a
    terminal state the target is r alone (T is zero after a terminal).
    """
    s2 = succ[s, k]
    if on_policy:
        if pending[0] == 1 and pending[2] == s:
            ps = pending[1]
            pk = find_slot(succ, n_succ, ps, s)  # seen: it was counted when it was put here
            target = pending_reward[0] + gamma * t_values[s, k]
            t_values[ps, pk] += alpha * (target - t_values[ps, pk])
        pending[0] = 0
        if terminal:
            t_values[s, k] += alpha * (r - t_values[s, k])
        else:
            pending[0] = 1
            pending[1] = s
            pending[2] = s2
            pending_reward[0] = r
        return
    if terminal:
        target = r
    else:
        target = r + gamma * max_successor_value(t_values, n_succ, s2)
    t_values[s, k] += alpha * (target - t_values[s, k])


@_jit
def goal_row(t_values, succ, n_succ, s):
    """The goal of s, argmax_{s'} T(s, s') over the successors observed from s (lowest
    state on a tie; -1 if none has been observed yet), its T value (0 if none), and the
    row: the observed successors in ascending order (int32) and their T values."""
    n = n_succ[s]
    states = np.empty(n, dtype=np.int32)
    values = np.empty(n)
    goal, goal_value = -1, 0.0
    for k in range(n):
        states[k], values[k] = succ[s, k], t_values[s, k]
        if goal == -1 or t_values[s, k] > goal_value:
            goal, goal_value = succ[s, k], t_values[s, k]
    return goal, goal_value, states, values


@_jit
def t_action_values(t_values, n_succ, c_sas, c_sa, s, kappa, out):
    """Algorithm 1's one-step lookahead: ``out[a] = sum_s' P^(s'|s, a) T(s, s')``.

    For a tried action P^ = C_sas' / C_sa. For an untried one (C_sa = 0), with n successors
    of s seen so far: P^(s') = kappa if T(s, s') is the maximum, (1 - kappa) / n for the other
    seen successors, 0 otherwise; with none seen yet the value is 0. (Sums run over the
    slots, in ascending successor order.)
    """
    n_seen = n_succ[s]
    untried = 0.0
    if n_seen > 0:
        best = max_successor_value(t_values, n_succ, s)
        for k in range(n_seen):
            if t_values[s, k] == best:
                untried += kappa * t_values[s, k]
            else:
                untried += (1.0 - kappa) / n_seen * t_values[s, k]
    for a in range(out.shape[0]):
        n = c_sa[s, a]
        if n == 0:
            out[a] = untried
        else:
            acc = 0.0
            for k in range(n_seen):
                c = c_sas[s, a, k]
                if c != 0:
                    acc += c * t_values[s, k]
            out[a] = acc / n


@_jit
def skill_action_values(succ, n_succ, c_sas, c_sa, goals, s, kappa, out):
    """Algorithm 1's lookahead with T(s, .) the indicator of the goal of s (``goals[s]``,
    -1: none): a tried action is worth P^(goal | s, a) = C_s,a,goal / C_sa, an untried one
    kappa if the goal has been seen from s, else 0 (``t_action_values`` on that indicator,
    to the bit)."""
    goal = goals[s]
    k = find_slot(succ, n_succ, s, goal) if goal > 0 else -1
    untried = kappa if k >= 0 else 0.0
    for a in range(out.shape[0]):
        n = c_sa[s, a]
        if n == 0:
            out[a] = untried
        elif k >= 0:
            out[a] = c_sas[s, a, k] / n
        else:
            out[a] = 0.0


# -- Q-learning and Dyna-Q (section 6) -------------------------------------------------------

@_jit
def q_learn(q_values, s, a, s2, r, terminal, alpha, gamma):
    """Q(s, a) <- Q(s, a) + alpha [r + gamma max_a' Q(s', a') - Q(s, a)]; target r at a
    terminal state."""
    target = r if terminal else r + gamma * row_max(q_values, s2)
    q_values[s, a] += alpha * (target - q_values[s, a])


@_jit
def model_record(c_sas, c_sa, r_sas, terminal_seen, pairs, n_pairs, s, a, k, s2, r, terminal):
    """Record (s, a, s2, r) (s2 in slot k of s) in a learned model: counts, last reward of
    (s, a, s2), which states ended an episode, and the list of (s, a) pairs tried so far."""
    if c_sa[s, a] == 0:
        pairs[n_pairs[0], 0] = s
        pairs[n_pairs[0], 1] = a
        n_pairs[0] += 1
    count_transition(c_sas, c_sa, s, a, k)
    r_sas[s, a, k] = r
    if terminal:
        terminal_seen[s2] = True


@_jit
def sample_model(c_sas, c_sa, n_succ, s, a, draws):
    """The slot of a successor of (s, a) drawn in proportion to the counts C_sas'."""
    j = integer_in_loop(draws, c_sa[s, a])
    for k in range(n_succ[s]):
        j -= c_sas[s, a, k]
        if j < 0:
            return k
    return n_succ[s] - 1  # unreachable


@_jit
def dyna_plan(q_values, succ, n_succ, c_sas, c_sa, r_sas, terminal_seen, pairs, n_pairs, n,
              alpha, gamma, draws):
    """Dyna-Q's planning: n Q-learning backups of (s, a) pairs drawn uniformly from those
    tried, with outcomes drawn from the learned model."""
    if n_pairs[0] == 0:
        return
    for _ in range(n):
        i = integer_in_loop(draws, n_pairs[0])
        s = pairs[i, 0]
        a = pairs[i, 1]
        k = sample_model(c_sas, c_sa, n_succ, s, a, draws)
        s2 = succ[s, k]
        q_learn(q_values, s, a, s2, r_sas[s, a, k], terminal_seen[s2], alpha, gamma)


# -- TD(0) with a one-step lookahead over a learned model (section 6) -----------------------

@_jit
def td0_learn(v_values, s, s2, r, terminal, alpha, gamma):
    """V(s) <- V(s) + alpha [r + gamma V(s') - V(s)]; target r at a terminal state."""
    target = r if terminal else r + gamma * v_values[s2]
    v_values[s] += alpha * (target - v_values[s])


@_jit
def td0_action_values(v_values, succ, n_succ, c_sas, c_sa, r_sas, terminal_seen, s, gamma,
                      out):
    """``out[a] = sum_s' P^(s'|s, a) (R^(s, a, s') + gamma V(s'))`` with P^ = C_sas' / C_sa;
    0 for an untried action (as a Q-table starts at 0)."""
    for a in range(out.shape[0]):
        n = c_sa[s, a]
        if n == 0:
            out[a] = 0.0
            continue
        acc = 0.0
        for k in range(n_succ[s]):
            c = c_sas[s, a, k]
            if c != 0:
                s2 = succ[s, k]
                future = 0.0 if terminal_seen[s2] else gamma * v_values[s2]
                acc += c * (r_sas[s, a, k] + future)
        out[a] = acc / n


# -- a learner's tables as one argument, and each algorithm's rules over them -------------

#: Algorithm codes of the functions below: the four of the trial loop (by the names
#: ``scripts/reproduce`` takes) and the skill controller's.
ALGORITHMS = {"t": 0, "q": 1, "dyna": 2, "td0": 3}
T_LEARNING, Q_LEARNING, DYNA_Q, TD0, SKILL = 0, 1, 2, 3, 4

#: Every learner's tables, as the compiled functions take them (numba passes a namedtuple of
#: arrays as its arrays). Each algorithm uses its own (``TABLES_OF``) and leaves the others
#: alone. The successors seen from each state s are its row: ``succ[s, k]`` for the slots
#: ``k < n_succ[s]``, in ascending state order (so every sum and maximum over a row runs in
#: the order of the successor states), and the tables of transitions s -> s' are indexed by
#: that slot: ``t_values[s, k]`` T(s, s'), ``c_sas[s, a, k]`` C_sas', ``r_sas[s, a, k]`` the
#: model's last reward of (s, a, s'). Whether s -> s' has been seen is whether s' has a slot.
#: The slot axis is the last one of these four (``SLOT_TABLES``); its length, the row
#: capacity, is fixed for a table (``widen`` gives a wider copy). T-learning uses the rows,
#: ``t_values``, the counts ``c_sas`` / ``c_sa`` and the on-policy backup waiting in
#: ``pending`` / ``pending_reward`` (see ``t_learn``); Q-learning ``q_values``; Dyna-Q
#: ``q_values`` and the learned model (the rows, the counts, ``r_sas``, ``terminal_seen``,
#: ``pairs``, ``n_pairs``: see ``model_record``); TD(0) ``v_values`` and the model; the skill
#: controller the rows, the counts and the goal of each state in ``goals`` (-1: none).
Tables = namedtuple("Tables", "succ n_succ t_values c_sas c_sa pending pending_reward "
                              "q_values v_values r_sas terminal_seen pairs n_pairs goals")

#: The tables each algorithm learns in (what a learner saves), by algorithm code.
_MODEL = ("succ", "n_succ", "c_sas", "c_sa", "r_sas", "terminal_seen", "pairs", "n_pairs")
TABLES_OF = {T_LEARNING: ("succ", "n_succ", "t_values", "c_sas", "c_sa"),
             Q_LEARNING: ("q_values",),
             DYNA_Q: ("q_values",) + _MODEL,
             TD0: ("v_values",) + _MODEL,
             SKILL: ("succ", "n_succ", "c_sas", "c_sa", "goals")}
#: The tables whose last axis is the slot of a row.
SLOT_TABLES = ("succ", "t_values", "c_sas", "r_sas")

#: A learner's hyperparameters as the compiled functions take them (see ``params_of``).
Params = namedtuple("Params", "alpha gamma epsilon kappa on_policy planning_steps "
                               "count_window", defaults=(0,))


def params_of(config) -> Params:
    """The ``Params`` of a learner config; 0 (or False) for what it does not have."""
    return Params(float(getattr(config, "alpha", 0.0)), float(getattr(config, "gamma", 0.0)),
                  float(config.epsilon), float(getattr(config, "kappa", 0.0)),
                  bool(getattr(config, "on_policy", False)),
                  int(getattr(config, "planning_steps", 0)),
                  int(getattr(config, "count_window", 0)))


@_jit
def new_tables(algo, n_states1, n_actions, q_init, successors):
    """Zeroed ``Tables`` of ``algo`` for ``n_states1 - 1`` states, ``n_actions`` actions and
    rows of ``successors`` slots (``q_values`` at ``q_init``, no goals); the tables ``algo``
    does not use (``TABLES_OF``) have one entry per axis."""
    rows = 1 if algo == Q_LEARNING else n_states1
    slots = 1 if algo == Q_LEARNING else successors
    acts = 1 if algo == Q_LEARNING else n_actions
    t_rows = n_states1 if algo == T_LEARNING else 1
    t_slots = successors if algo == T_LEARNING else 1
    model = algo == DYNA_Q or algo == TD0
    m_rows, m_acts, m_slots = (n_states1, n_actions, successors) if model else (1, 1, 1)
    q_rows, q_acts = ((n_states1, n_actions) if algo == Q_LEARNING or algo == DYNA_Q
                      else (1, 1))
    return Tables(np.zeros((rows, slots), dtype=np.int64), np.zeros(rows, dtype=np.int64),
                  np.zeros((t_rows, t_slots)),
                  np.zeros((rows, acts, slots), dtype=np.int64),
                  np.zeros((rows, acts), dtype=np.int64),
                  np.zeros(3, dtype=np.int64), np.zeros(1),
                  np.full((q_rows, q_acts), q_init),
                  np.zeros(n_states1 if algo == TD0 else 1),
                  np.zeros((m_rows, m_acts, m_slots)),
                  np.zeros(m_rows, dtype=np.bool_),
                  np.zeros((m_rows * m_acts, 2), dtype=np.int64),
                  np.zeros(1, dtype=np.int64),
                  np.full(n_states1 if algo == SKILL else 1, -1, dtype=np.int64))


@_jit_inline
def _view(a):
    """``a`` as a view its caller owns: the same memory, shape and type, with no reference
    count of its own. Compiled code counts the references of every array it binds, with
    atomic increments that cost a step of the trial loop most of its time (perf, issue #20);
    a view skips them. Only for C-contiguous arrays (others are refused) that live, in the
    caller, as long as the view."""
    if not a.flags.c_contiguous:  # a view reads the memory in C order
        raise ValueError("kernels.view takes C-contiguous arrays only")
    return numba.carray(voidptr(a.ctypes.data), a.shape, a.dtype)


#: ``_view``; with compilation off (``NUMBA_DISABLE_JIT``) the array itself.
view = (lambda a: a) if numba.config.DISABLE_JIT else _view


@_jit
def borrowed(tables):
    """``tables`` as ``view``s (the caller keeps ``tables`` alive while they are used)."""
    return Tables(view(tables.succ), view(tables.n_succ), view(tables.t_values),
                  view(tables.c_sas), view(tables.c_sa), view(tables.pending),
                  view(tables.pending_reward), view(tables.q_values), view(tables.v_values),
                  view(tables.r_sas), view(tables.terminal_seen), view(tables.pairs),
                  view(tables.n_pairs), view(tables.goals))


def widen(tables: dict, successors: int) -> dict:
    """``tables`` (a dict of some of the ``Tables``, stacked on leading axes or not) with the
    rows of the ``SLOT_TABLES`` among them widened to ``successors`` slots (copies; the new
    slots empty), the others as they are."""
    out = dict(tables)
    for name in SLOT_TABLES:
        if name in out:
            table = out[name]
            wide = np.zeros(table.shape[:-1] + (successors,), dtype=table.dtype)
            wide[..., :table.shape[-1]] = table
            out[name] = wide
    return out


@_jit_inline
def action_values(algo, tables, s, kappa, gamma, out):
    """The values the greedy policy of ``algo`` compares in state s, into ``out``: Algorithm
    1's lookahead over T (T-learning; the skill controller over its goal indicators), the
    lookahead over the model and V (TD(0)), or the row Q(s, .)."""
    if algo == T_LEARNING:
        t_action_values(tables.t_values, tables.n_succ, tables.c_sas, tables.c_sa, s, kappa,
                        out)
    elif algo == TD0:
        td0_action_values(tables.v_values, tables.succ, tables.n_succ, tables.c_sas,
                          tables.c_sa, tables.r_sas, tables.terminal_seen, s, gamma, out)
    elif algo == SKILL:
        skill_action_values(tables.succ, tables.n_succ, tables.c_sas, tables.c_sa,
                            tables.goals, s, kappa, out)
    else:
        q_values = tables.q_values
        for a in range(out.shape[0]):
            out[a] = q_values[s, a]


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
def end_episode(tables):
    """The episode ended (at a terminal state, or cut by a time limit after its last
    transition was learned as a non-terminal one): no backup waits for a successor."""
    tables.pending[0] = 0


@_jit_inline
def learn(algo, tables, params, s, a, s2, r, terminal, draws):
    """What each algorithm learns from s --a--> s2 with reward r (terminal: s2 ends the
    episode, and no backup waits any longer): the T backup with Algorithm 1's counts; the
    Q backup; the Q backup, the model and Dyna-Q's planning (its draws from ``draws``); the
    TD(0) backup and the model; the skill controller's counts. Returns True; False, having
    changed and drawn nothing, if s2 is new to the row of s and that row is full (widen the
    tables and call again)."""
    if algo == Q_LEARNING:
        q_learn(tables.q_values, s, a, s2, r, terminal, params.alpha, params.gamma)
    else:
        k = successor_slot(algo, tables, s, s2)
        if k < 0:
            return False
        if algo == T_LEARNING:
            count_transition(tables.c_sas, tables.c_sa, s, a, k)
            if params.count_window > 0:
                forget_counts(tables.c_sas, tables.c_sa, tables.n_succ, s, a,
                              params.count_window)
            t_learn(tables.t_values, tables.succ, tables.n_succ, tables.pending,
                    tables.pending_reward, s, k, r, terminal, params.alpha, params.gamma,
                    params.on_policy)
        elif algo == DYNA_Q or algo == TD0:
            if algo == DYNA_Q:
                q_learn(tables.q_values, s, a, s2, r, terminal, params.alpha, params.gamma)
            else:
                td0_learn(tables.v_values, s, s2, r, terminal, params.alpha, params.gamma)
            model_record(tables.c_sas, tables.c_sa, tables.r_sas, tables.terminal_seen,
                         tables.pairs, tables.n_pairs, s, a, k, s2, r, terminal)
        else:
            count_transition(tables.c_sas, tables.c_sa, s, a, k)
            if params.count_window > 0:
                forget_counts(tables.c_sas, tables.c_sa, tables.n_succ, s, a,
                              params.count_window)
    if terminal:
        end_episode(tables)
    if algo == DYNA_Q:
        dyna_plan(tables.q_values, tables.succ, tables.n_succ, tables.c_sas, tables.c_sa,
                  tables.r_sas, tables.terminal_seen, tables.pairs, tables.n_pairs,
                  params.planning_steps, params.alpha, params.gamma, draws)
    return True


@_jit
def learn_and_choose(algo, tables, params, s, a, s2, r, terminal, choose_at, values, draws):
    """A learner's step in one call: ``learn`` from s --a--> s2, then (``choose_at`` >= 0)
    ``epsilon_greedy`` in the state ``choose_at`` (s2; after a terminal s2, the next
    episode's start state). Returns the action, -1 if ``choose_at`` is -1, or ``ROW_FULL``
    (nothing learned or drawn) if ``learn`` found the row of s full."""
    if not learn(algo, tables, params, s, a, s2, r, terminal, draws):
        return ROW_FULL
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
def correct_states(algo, tables, check_states, optimal, kappa, gamma, values):
    """How many check states have every tied-best action optimal (``converged`` is this
    being all of them)."""
    right = 0
    for i in range(check_states.shape[0]):
        cs = check_states[i]
        action_values(algo, tables, cs, kappa, gamma, values)
        if greedy_within(values, optimal[cs]):
            right += 1
    return right


@_jit_inline
def prefers(algo, tables, shift_s, shift_to, shift_alt, to_actions, alt_actions, kappa, gamma,
            values):
    """The behaviour shift: T(1, 3) > T(1, 2); for the others the best 1 -> 3 action value
    above the best 1 -> 2 one (``to_actions`` / ``alt_actions``: the actions making each)."""
    if algo == T_LEARNING:
        return (slot_value(tables.succ, tables.n_succ, tables.t_values, shift_s, shift_to)
                > slot_value(tables.succ, tables.n_succ, tables.t_values, shift_s, shift_alt))
    action_values(algo, tables, shift_s, kappa, gamma, values)
    return max_at(values, to_actions) > max_at(values, alt_actions)
