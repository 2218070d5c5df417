"""Worlds whose skills change: the same transitions made by other actions (the report's
section 7, its "strong wind"). No ROS in here.

``skill_shift(mdp, seed)`` permutes the actions of any ``TabularMDP`` with a seeded
permutation: what action ``a`` did, action ``perm[a]`` does afterwards, in every state. The
states, the transitions between them, their rewards and probabilities stay as they were, so
T(s, s') stays right while Q(s, a) and Algorithm 1's counts C_sas' point at the old actions.
When the model names a skilled action ``a_star``, the permutation moves it (a* becomes
another action). Seed 0 is no shift.

The milder change of the report's examples, the unskilled actions' success probability, is
the ``unskilled_success`` argument of ``balance_beam`` and ``two_path`` (``model_kwargs``).
"""

from __future__ import annotations

import numpy as np

from .mdp import TabularMDP
from .sources import ModelError

#: The largest seed ``skill_shift`` takes (a ROS integer parameter holds it).
MAX_SEED = 2**31 - 1


def check_seed(seed) -> int:
    """``seed`` as an int in 0 .. ``MAX_SEED``, else ``ModelError`` naming ``skill_shift``."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) \
            or not 0 <= seed <= MAX_SEED:
        raise ModelError(f"skill_shift must be a whole number in 0..{MAX_SEED} (0: no shift), "
                         f"got {seed!r}")
    return int(seed)


def permutation(n_actions: int, seed: int, a_star: int | None = None) -> np.ndarray:
    """The action permutation of ``seed`` (>= 1) for ``n_actions`` actions: ``perm[a]`` is the
    action that does what ``a`` did. Drawn from ``np.random.default_rng(seed)``, again until
    it moves ``a_star`` (when given)."""
    rng = np.random.default_rng(seed)
    while True:
        perm = rng.permutation(n_actions)
        if a_star is None or perm[a_star] != a_star:
            return perm


def skill_shift(mdp: TabularMDP, seed: int) -> TabularMDP:
    """``mdp`` with its actions permuted by ``permutation(n_actions, seed, a_star)`` (seed 0:
    ``mdp`` itself). The result shares the model's generator, start, terminal states, labels
    and step limit; its ``a_star`` is the permuted a*. Raises ``ModelError`` with one line if
    the model cannot take it (one action, or the permuted table is the same)."""
    seed = check_seed(seed)
    if seed == 0:
        return mdp
    where = mdp.source or mdp.name
    if mdp.n_actions < 2:
        raise ModelError(f"skill_shift {seed}: {where} has {mdp.n_actions} action; a shift "
                         "permutes the actions and needs at least 2")
    perm = permutation(mdp.n_actions, seed, mdp.a_star)
    P = {s: {int(perm[a]): outcomes for a, outcomes in row.items()}
         for s, row in mdp.P.items()}
    P = {s: dict(sorted(row.items())) for s, row in P.items()}
    if P == mdp.P:
        raise ModelError(f"skill_shift {seed}: the permutation leaves {where} unchanged (the "
                         "actions it swaps do the same in every state); give another seed, "
                         "or a model whose actions differ")
    start = (mdp.start_state if mdp.start_certain else
             {int(s): float(p) for s, p in zip(mdp.start_states, mdp.start_probabilities)})
    shifted = TabularMDP(
        name=mdp.name, P=P, start_state=start, terminal_states=mdp.terminal_states,
        state_labels=mdp.state_labels,
        a_star=None if mdp.a_star is None else int(perm[mdp.a_star]), n=mdp.n,
        shift=mdp.shift, rng=mdp.rng, max_episode_steps=mdp.max_episode_steps)
    shifted.source = mdp.source
    return shifted
