"""Exact solutions of a ``TabularMDP``: V*, Q* by value iteration, and T#, the fixed point of
the T-learning rule, with the report's precision property (section 3.2.1).

T#(s, s') = R(s, s') + gamma * max_{s''} T#(s', s''), the max over the s'' that some action
reaches from s' with nonzero probability, and zero after a terminal state. T-learning assumes
that rewards depend on the transition only; ``transition_rewards`` checks that (and raises),
``check_precision`` and ``solve`` report where it fails (``reward_conflicts``; T# is then not
defined).

Three entry points:

- ``reference(mdp, gamma)``: what convergence means (the optimal action sets at the states
  that matter); from the compiled table only, so it scales to 10,000 states and more.
- ``check_precision(mdp, gamma)``: V*, Q*, T# on the possible transitions only (sparse) and
  the precision property; also scales (no n_states^2 array).
- ``solve(mdp, gamma)``: all of it with T# as a dense (n_states + 1)^2 array, for models of at
  most ``DENSE_MAX_STATES`` states.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mdp import TabularMDP


@dataclass(frozen=True)
class Solution:
    """What the solver found for one MDP and discount factor (arrays indexed by state number)."""

    gamma: float
    v_star: np.ndarray  # (n_states + 1,)
    q_star: np.ndarray  # (n_states + 1, n_actions)
    t_sharp: np.ndarray | None  # (n_states + 1, n_states + 1); NaN where s -> s' is impossible
    optimal: np.ndarray  # (n_states + 1, n_actions) bool: a is optimal in s
    t_greedy: np.ndarray | None  # (n_states + 1, n_actions) bool: a maximises sum_s' P T#(s, s')
    check_states: np.ndarray  # non-terminal states whose optimal set is not every action
    precision: bool  # t_greedy == optimal in every non-terminal state
    precision_failures: tuple[int, ...]  # the states where it does not hold
    #: (s, s', rewards) for every transition whose reward depends on the action; when not
    #: empty, T# is not defined: ``t_sharp`` and ``t_greedy`` are None, ``precision`` False
    reward_conflicts: tuple[tuple[int, int, tuple[float, ...]], ...] = ()
    reason: str = ""  # why ``precision`` is False ("" when it holds)


def transition_rewards(mdp: TabularMDP) -> np.ndarray:
    """R(s, s') as an array; raises if some (s, s') has rewards that depend on the action."""
    rewards = np.full((mdp.n_states + 1, mdp.n_states + 1), np.nan)
    for s, row in mdp.P.items():
        if mdp.is_terminal(s):
            continue
        for a, outcomes in row.items():
            for _, s2, reward, _ in outcomes:
                if np.isnan(rewards[s, s2]):
                    rewards[s, s2] = reward
                elif not np.isclose(rewards[s, s2], reward):
                    raise ValueError(
                        f"{mdp.name}: the reward of {s} -> {s2} depends on the action "
                        f"({rewards[s, s2]} and {reward} under action {a}); T-learning needs "
                        "rewards R(s, s') of the transition alone")
    return rewards


def value_iteration(mdp: TabularMDP, gamma: float, tol: float = 1e-12,
                    max_sweeps: int = 100_000) -> tuple[np.ndarray, np.ndarray]:
    """V* and Q* of ``mdp`` (zero at terminal states)."""
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    t = mdp.table
    alive = ~t.out_terminal
    v = np.zeros(mdp.n_states + 1)
    terminal = np.array(mdp.terminal_states, dtype=np.int64)
    for _ in range(max_sweeps):
        q = np.sum(t.out_prob * (t.out_reward + gamma * alive * v[t.out_next]), axis=2)
        q[0] = 0.0
        q[terminal] = 0.0
        v_new = q.max(axis=1)
        if np.max(np.abs(v_new - v)) < tol:
            return v_new, q
        v = v_new
    raise RuntimeError(f"{mdp.name}: value iteration did not converge in {max_sweeps} sweeps")


def t_sharp(mdp: TabularMDP, gamma: float, tol: float = 1e-12,
            max_sweeps: int = 100_000) -> np.ndarray:
    """T#, the fixed point of the T-learning rule; NaN where s' cannot follow s."""
    rewards = transition_rewards(mdp)
    possible = ~np.isnan(rewards)
    terminal = np.zeros(mdp.n_states + 1, dtype=bool)
    terminal[list(mdp.terminal_states)] = True
    t = np.where(possible, 0.0, -np.inf)
    for _ in range(max_sweeps):
        best_next = np.max(t, axis=1)  # max over the successors of each state
        best_next[~np.isfinite(best_next) | terminal] = 0.0
        t_new = np.where(possible, np.nan_to_num(rewards) + gamma * best_next[None, :], -np.inf)
        if np.max(np.abs(t_new[possible] - t[possible])) < tol:
            return np.where(possible, t_new, np.nan)
        t = t_new
    raise RuntimeError(f"{mdp.name}: the T# iteration did not converge in {max_sweeps} sweeps")


#: ``solve`` makes T# as a dense (n_states + 1)^2 array: refused above this many states (8 bytes
#: an entry: 5,000 states are 200 MB). ``check_precision`` and ``reference`` have no such limit.
DENSE_MAX_STATES = 5_000


def _argmax_mask(values: np.ndarray) -> np.ndarray:
    best = values.max(axis=1, keepdims=True)
    return np.isclose(values, best, rtol=1e-9, atol=1e-12)


def _terminal_mask(mdp: TabularMDP) -> np.ndarray:
    terminal = np.zeros(mdp.n_states + 1, dtype=bool)
    terminal[list(mdp.terminal_states)] = True
    return terminal


@dataclass(frozen=True)
class _Transitions:
    """The possible transitions s -> s' from non-terminal states, from the compiled table."""

    src: np.ndarray  # (n_edges,) int64, ascending (then dst ascending)
    dst: np.ndarray  # (n_edges,) int64
    reward: np.ndarray  # (n_edges,) the reward of the first outcome making s -> s'
    slots: np.ndarray  # (n_states + 1, n_actions, max_outcomes) bool: table slots in use
    slot_edge: np.ndarray  # (n_slots in use,) the edge of each slot in use, in C order
    conflicts: tuple  # ((s, s', rewards), ...) where the reward depends on the action


def _transitions(mdp: TabularMDP) -> _Transitions:
    t = mdp.table
    n1, _, width = t.out_next.shape
    alive = ~_terminal_mask(mdp)
    alive[0] = False
    slots = (np.arange(width)[None, None, :] < t.n_out[:, :, None]) & alive[:, None, None]
    src = np.broadcast_to(np.arange(n1, dtype=np.int64)[:, None, None], slots.shape)[slots]
    dst = t.out_next[slots]
    rewards = t.out_reward[slots]
    keys, first, inverse = np.unique(src * n1 + dst, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    reward = rewards[first]
    differs = ~np.isclose(reward[inverse], rewards)
    conflicts = []
    for e in np.unique(inverse[differs]):
        found = rewards[inverse == e]
        conflicts.append((int(keys[e] // n1), int(keys[e] % n1),
                          tuple(float(r) for r in np.unique(found))))
    return _Transitions(src=keys // n1, dst=keys % n1, reward=reward, slots=slots,
                        slot_edge=inverse, conflicts=tuple(conflicts))


def _t_sharp_edges(mdp: TabularMDP, tr: _Transitions, gamma: float, tol: float = 1e-12,
                   max_sweeps: int = 100_000) -> np.ndarray:
    """T# on the possible transitions (the iteration of ``t_sharp``, without its n^2 array:
    the same values)."""
    n1 = mdp.n_states + 1
    if tr.src.size == 0:
        return np.zeros(0)
    starts = np.flatnonzero(np.r_[True, tr.src[1:] != tr.src[:-1]])
    owners = tr.src[starts]
    keep = ~_terminal_mask(mdp)[owners]
    t = np.zeros(tr.src.size)
    best_next = np.zeros(n1)
    for _ in range(max_sweeps):
        best_next[:] = 0.0
        best_next[owners[keep]] = np.maximum.reduceat(t, starts)[keep]
        t_new = tr.reward + gamma * best_next[tr.dst]
        if np.max(np.abs(t_new - t)) < tol:
            return t_new
        t = t_new
    raise RuntimeError(f"{mdp.name}: the T# iteration did not converge in {max_sweeps} sweeps")


@dataclass(frozen=True)
class Precision:
    """V*, Q*, T# and the report's precision property (section 3.2.1) of one MDP and discount:
    in every non-terminal state the actions maximising the T# lookahead
    ``sum_s' P(s' | s, a) T#(s, s')`` are exactly the optimal ones. T# is kept on the possible
    transitions only (``transitions``), so this scales to large models."""

    gamma: float
    v_star: np.ndarray  # (n_states + 1,)
    q_star: np.ndarray  # (n_states + 1, n_actions)
    optimal: np.ndarray  # (n_states + 1, n_actions) bool
    transitions: tuple[np.ndarray, np.ndarray]  # (src, dst): the possible s -> s', ascending
    t_sharp: np.ndarray | None  # T# on ``transitions``; None when rewards depend on the action
    lookahead: np.ndarray | None  # (n_states + 1, n_actions) the T# lookahead, or None
    t_greedy: np.ndarray | None  # (n_states + 1, n_actions) bool, or None
    failures: tuple[int, ...]  # non-terminal states where the property does not hold
    reward_conflicts: tuple[tuple[int, int, tuple[float, ...]], ...]
    holds: bool
    reason: str  # why it does not hold ("" when it holds)

    def t_sharp_of(self, s: int) -> list[tuple[int, float]]:
        """[(s', T#(s, s'))] for the successors of ``s`` (empty if T# is not defined)."""
        if self.t_sharp is None:
            return []
        src, dst = self.transitions
        lo, hi = np.searchsorted(src, [s, s + 1])
        return [(int(dst[i]), float(self.t_sharp[i])) for i in range(lo, hi)]


def check_precision(mdp: TabularMDP, gamma: float = 0.85) -> Precision:
    """V*, Q*, T# (sparse) and the precision property of ``mdp``; never raises for rewards that
    depend on the action: reports them (``reward_conflicts``) and says T# is not defined."""
    v_star, q_star = value_iteration(mdp, gamma)
    optimal = _argmax_mask(q_star)
    tr = _transitions(mdp)
    nonterminal = [s for s in mdp.states if not mdp.is_terminal(s)]
    if tr.conflicts:
        s, s2, rewards = tr.conflicts[0]
        reason = (f"rewards depend on the action at {len(tr.conflicts)} transition(s), e.g. "
                  f"{s} -> {s2} pays {', '.join(f'{r:g}' for r in rewards)}: T-learning needs "
                  "rewards R(s, s') of the transition alone, and T# is not defined")
        return Precision(gamma=gamma, v_star=v_star, q_star=q_star, optimal=optimal,
                         transitions=(tr.src, tr.dst), t_sharp=None, lookahead=None,
                         t_greedy=None, failures=(), reward_conflicts=tr.conflicts,
                         holds=False, reason=reason)
    t_edges = _t_sharp_edges(mdp, tr, gamma)
    slot_values = np.zeros(tr.slots.shape)
    slot_values[tr.slots] = mdp.table.out_prob[tr.slots] * t_edges[tr.slot_edge]
    lookahead = slot_values.sum(axis=2)
    t_greedy = _argmax_mask(lookahead)
    failures = tuple(s for s in nonterminal if not np.array_equal(t_greedy[s], optimal[s]))
    reason = (f"the T#-greedy actions differ from the optimal ones at {len(failures)} of "
              f"{len(nonterminal)} non-terminal states" if failures else "")
    return Precision(gamma=gamma, v_star=v_star, q_star=q_star, optimal=optimal,
                     transitions=(tr.src, tr.dst), t_sharp=t_edges, lookahead=lookahead,
                     t_greedy=t_greedy, failures=failures, reward_conflicts=(),
                     holds=not failures, reason=reason)


def solve(mdp: TabularMDP, gamma: float = 0.85) -> Solution:
    """V*, Q*, T# (dense), the optimal actions and the precision property of ``mdp``, for
    models of at most ``DENSE_MAX_STATES`` states (``check_precision`` for larger ones).

    Rewards that depend on the action are reported, not raised: ``reward_conflicts`` lists
    them, ``t_sharp`` and ``t_greedy`` are None and ``precision`` is False with the reason."""
    if mdp.n_states > DENSE_MAX_STATES:
        raise ValueError(
            f"{mdp.name}: solve() makes T# as an (n_states + 1)^2 array and takes at most "
            f"DENSE_MAX_STATES={DENSE_MAX_STATES} states, got {mdp.n_states}; use "
            "check_precision() or reference(), which scale")
    p = check_precision(mdp, gamma)
    if p.t_sharp is None:
        t_s = None
    else:
        t_s = np.full((mdp.n_states + 1, mdp.n_states + 1), np.nan)
        t_s[p.transitions] = p.t_sharp
    nonterminal = [s for s in mdp.states if not mdp.is_terminal(s)]
    check = np.array([s for s in nonterminal if not p.optimal[s].all()], dtype=np.int64)
    return Solution(gamma=gamma, v_star=p.v_star, q_star=p.q_star, t_sharp=t_s,
                    optimal=p.optimal, t_greedy=p.t_greedy, check_states=check,
                    precision=p.holds, precision_failures=p.failures,
                    reward_conflicts=p.reward_conflicts, reason=p.reason)


# -- the convergence reference -----------------------------------------------------------


@dataclass(frozen=True)
class Reference:
    """What convergence means for one model and discount: a greedy policy has converged when
    in every check state each of its tied-best actions is optimal.

    ``check_states``: the non-terminal states reachable from the start distribution under
    optimal actions whose optimal set is not every action. ``optimal``: (n_states + 1,
    n_actions) bool. ``shift``: the model's (s, to, alternative) behaviour shift or None, with
    ``to_actions`` / ``alt_actions`` the actions making s -> to / s -> alternative for sure
    (all False without a shift)."""

    gamma: float
    check_states: np.ndarray
    optimal: np.ndarray
    shift: tuple[int, int, int] | None
    to_actions: np.ndarray
    alt_actions: np.ndarray


def sure_actions(mdp: TabularMDP, s: int, s2: int) -> np.ndarray:
    """Boolean mask of the actions that take ``s`` to ``s2`` with probability 1 (from the
    compiled table: ``mdp.actions_reaching`` without the dense probabilities)."""
    t = mdp.table
    used = np.arange(t.out_next.shape[2])[None, :] < t.n_out[s][:, None]
    prob = np.where(used & (t.out_next[s] == s2), t.out_prob[s], 0.0).sum(axis=1)
    return np.isclose(prob, 1.0)


def reference(mdp: TabularMDP, gamma: float = 0.85) -> Reference:
    """The convergence reference of ``mdp`` (see ``Reference``); from the compiled table, so
    it scales to 10,000 states and more."""
    _, q_star = value_iteration(mdp, gamma)
    optimal = _argmax_mask(q_star)
    t = mdp.table
    terminal = _terminal_mask(mdp)
    width = t.out_next.shape[2]
    seen = np.zeros(mdp.n_states + 1, dtype=bool)
    stack = [int(s) for s in mdp.start_states]
    seen[stack] = True
    while stack:
        s = stack.pop()
        if terminal[s]:
            continue
        used = (np.arange(width)[None, :] < t.n_out[s][:, None]) & optimal[s][:, None]
        for s2 in np.unique(t.out_next[s][used]).tolist():
            if not seen[s2]:
                seen[s2] = True
                stack.append(s2)
    check = np.flatnonzero(seen & ~terminal & ~optimal.all(axis=1)).astype(np.int64)
    if mdp.shift is not None:
        s, to, alt = mdp.shift
        to_actions, alt_actions = sure_actions(mdp, s, to), sure_actions(mdp, s, alt)
    else:
        to_actions = alt_actions = np.zeros(mdp.n_actions, dtype=bool)
    return Reference(gamma=gamma, check_states=check, optimal=optimal, shift=mdp.shift,
                     to_actions=to_actions, alt_actions=alt_actions)
