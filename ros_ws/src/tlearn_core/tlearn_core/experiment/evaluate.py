"""The expected return of a greedy policy, computed exactly on the model. No ROS in here.

A trial ends with a learner's greedy policy: in each state the tied-best actions of its
action values (``TrialResult.greedy``), taken uniformly at random, as the learner takes them
without exploration. Its return here is the expected undiscounted sum of rewards of one
episode from the start distribution, cut at the model's step limit (``max_episode_steps``,
or ``DEFAULT_HORIZON`` steps for a model without one), by backward induction over the
compiled table: no sampling, so two policies compare without noise.
"""

from __future__ import annotations

import numpy as np

from ..models import TabularMDP

#: The horizon of a model that has no step limit of its own.
DEFAULT_HORIZON = 1000


def greedy_return(mdp: TabularMDP, greedy: np.ndarray, horizon: int | None = None) -> float:
    """Expected undiscounted return of the policy that picks uniformly among the actions
    ``greedy[s]`` (a boolean mask per state; rows of terminal states are not used), over
    at most ``horizon`` steps (default: ``mdp.max_episode_steps``, else ``DEFAULT_HORIZON``)."""
    greedy = np.asarray(greedy, dtype=bool)
    want = (mdp.n_states + 1, mdp.n_actions)
    if greedy.shape != want:
        raise ValueError(f"greedy must have shape {want}, got {greedy.shape}")
    horizon = horizon or mdp.max_episode_steps or DEFAULT_HORIZON
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    t = mdp.table
    picks = greedy.sum(axis=1, keepdims=True)
    policy = np.where(picks > 0, greedy / np.maximum(picks, 1), 1.0 / mdp.n_actions)
    terminal = np.zeros(mdp.n_states + 1, dtype=bool)
    terminal[list(mdp.terminal_states)] = True
    policy[terminal] = 0.0
    policy[0] = 0.0
    alive = ~t.out_terminal
    # expected one-step reward of each (s, a), and the outcome weights of the rest
    reward = np.sum(t.out_prob * t.out_reward, axis=2)
    step_reward = np.sum(policy * reward, axis=1)
    weight = policy[:, :, None] * t.out_prob * alive  # (s, a, k)
    value = np.zeros(mdp.n_states + 1)
    for _ in range(horizon):
        value = step_reward + np.sum(weight * value[t.out_next], axis=(1, 2))
    return float(np.dot(mdp.start_probabilities, value[mdp.start_states]))
