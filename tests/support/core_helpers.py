"""Helpers shared by the tests of the ROS-free core (a plain module, so that a conftest.py
elsewhere in tests/ cannot shadow it)."""

from __future__ import annotations

import numpy as np


def chi_square(counts, probs) -> float:
    """Pearson's chi-square statistic of observed ``counts`` against ``probs``."""
    counts = np.asarray(counts, dtype=float)
    expected = counts.sum() * np.asarray(probs, dtype=float)
    return float(np.sum((counts - expected) ** 2 / expected))


#: Upper 0.1% points of the chi-square distribution, by degrees of freedom (tables).
CHI2_999 = {1: 10.83, 2: 13.82, 3: 16.27, 4: 18.47, 5: 20.52, 6: 22.46, 10: 29.59}


def drive(learner, mdp, steps: int, *, on_episode_end=None) -> int:
    """Run ``learner`` on ``mdp`` for exactly ``steps`` actions, in the order of the compiled
    trial loop: select_action(s), mdp.step(a), observe(s, a, s2, r, terminal); at a terminal
    state mdp.reset() (no seed) and learner.end_episode(), then ``on_episode_end(steps_so_far)``.
    Returns the number of episodes completed."""
    s, _ = mdp.reset()
    episodes = 0
    for i in range(steps):
        a = learner.select_action(s)
        s2, r, terminal, _, _ = mdp.step(a)
        learner.observe(s, a, s2, r, terminal)
        if terminal:
            episodes += 1
            s, _ = mdp.reset()
            learner.end_episode()
            if on_episode_end is not None:
                on_episode_end(i + 1)
        else:
            s = s2
    return episodes


def run_to_terminal(env, action: int = 0):
    """Answer ``env`` (a LockStepEnv) with ``action`` until its current observation is
    terminal; returns that observation."""
    while not env.current.terminal:
        cur = env.current
        assert env.answer(cur.episode, cur.step, action, "a")[0] == "applied"
    return env.current
