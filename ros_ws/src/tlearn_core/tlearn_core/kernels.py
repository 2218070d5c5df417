"""The learning rules and action selection, compiled with numba. No ROS in here.

These are the only implementations of each rule. The learner classes in ``learners.py`` call
them one transition at a time (as the ROS nodes do), and the compiled trial loop in
``trial.py`` calls the very same functions millions of times. States are numbered
``1 .. n_states`` (row 0 of every state-indexed array is unused); actions ``0 .. n_actions-1``.
Random numbers come from a ``np.random.Generator`` passed in; nothing uses global state.
"""

from __future__ import annotations

import numba
import numpy as np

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
def sample_model(c_sas, c_sa, s, a, rng):
    """A successor of (s, a) drawn in proportion to the counts C_sas'."""
    k = rng.integers(0, c_sa[s, a])
    for s2 in range(1, c_sas.shape[2]):
        k -= c_sas[s, a, s2]
        if k < 0:
            return s2
    return c_sas.shape[2] - 1  # unreachable


@_jit
def dyna_plan(q_values, c_sas, c_sa, r_sas, terminal_seen, pairs, n_pairs, k, alpha, gamma,
              rng):
    """Dyna-Q's planning: k Q-learning backups of (s, a) pairs drawn uniformly from those
    tried, with outcomes drawn from the learned model."""
    if n_pairs[0] == 0:
        return
    for _ in range(k):
        i = rng.integers(0, n_pairs[0])
        s = pairs[i, 0]
        a = pairs[i, 1]
        s2 = sample_model(c_sas, c_sa, s, a, rng)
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
