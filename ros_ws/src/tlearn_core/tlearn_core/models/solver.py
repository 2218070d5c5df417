"""Exact solutions of a ``TabularMDP``: V*, Q* by value iteration, and T#, the fixed point of
the T-learning rule, with the report's precision property (section 3.2.1).

T#(s, s') = R(s, s') + gamma * max_{s''} T#(s', s''), the max over the s'' that some action
reaches from s' with nonzero probability, and zero after a terminal state. T-learning assumes
that rewards depend on the transition only; ``transition_rewards`` checks that.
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
    t_sharp: np.ndarray  # (n_states + 1, n_states + 1); NaN where s -> s' is impossible
    optimal: np.ndarray  # (n_states + 1, n_actions) bool: a is optimal in s
    t_greedy: np.ndarray  # (n_states + 1, n_actions) bool: a maximises sum_s' P T#(s, s')
    check_states: np.ndarray  # non-terminal states whose optimal set is not every action
    precision: bool  # t_greedy == optimal in every non-terminal state
    precision_failures: tuple[int, ...]  # the states where it does not hold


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
    terminal = np.array(mdp.terminal_states)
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


def _argmax_mask(values: np.ndarray) -> np.ndarray:
    best = values.max(axis=1, keepdims=True)
    return np.isclose(values, best, rtol=1e-9, atol=1e-12)


def solve(mdp: TabularMDP, gamma: float = 0.85) -> Solution:
    """V*, Q*, T#, the optimal actions and the precision property of ``mdp``."""
    v_star, q_star = value_iteration(mdp, gamma)
    t_s = t_sharp(mdp, gamma)
    lookahead = np.einsum("sap,sp->sa", mdp.probs, np.nan_to_num(t_s))
    optimal = _argmax_mask(q_star)
    t_greedy = _argmax_mask(lookahead)
    nonterminal = [s for s in mdp.states if not mdp.is_terminal(s)]
    failures = tuple(s for s in nonterminal if not np.array_equal(t_greedy[s], optimal[s]))
    check = np.array([s for s in nonterminal if not optimal[s].all()], dtype=np.int64)
    return Solution(gamma=gamma, v_star=v_star, q_star=q_star, t_sharp=t_s, optimal=optimal,
                    t_greedy=t_greedy, check_states=check, precision=not failures,
                    precision_failures=failures)
