"""A width x height gridworld as a ``TabularMDP``: the large model of the tests (10,000 states
at the defaults), given as the entry point ``gridworld:gridworld`` (tests/support is on the
tests' path): ``make_model("gridworld:gridworld", {"width": 20, "height": 20})``.

States: cell (row, col) is state ``row * width + col + 1``; the start is the top-left corner
(state 1), the goal the bottom-right one (state width * height), terminal. Actions: 0 up,
1 right, 2 down, 3 left; a move into the border stays. With ``slip`` > 0 an action goes to
each of the two perpendicular directions with probability slip / 2. Reward: ``goal_reward``
for entering the goal, ``step_reward`` for every other step.
"""

from __future__ import annotations

import numpy as np
from tlearn_core.models import TabularMDP

MOVES = ((-1, 0), (0, 1), (1, 0), (0, -1))  # up, right, down, left


def gridworld(width: int = 100, height: int = 100, slip: float = 0.0, goal_reward: float = 1.0,
              step_reward: float = 0.0, max_episode_steps: int = 2000,
              rng: np.random.Generator | None = None) -> TabularMDP:
    """The gridworld of the module's docstring."""
    if width < 1 or height < 1 or width * height < 2:
        raise ValueError(f"gridworld needs at least 2 cells, got {width} x {height}")
    if not 0.0 <= slip < 1.0:
        raise ValueError(f"slip must be in [0, 1), got {slip}")
    n = width * height
    goal = n
    rows, cols = np.divmod(np.arange(n), width)
    # nxt[d, i]: the state reached from cell i moving in direction d (1-based)
    nxt = np.empty((4, n), dtype=np.int64)
    for d, (dr, dc) in enumerate(MOVES):
        r2 = np.clip(rows + dr, 0, height - 1)
        c2 = np.clip(cols + dc, 0, width - 1)
        nxt[d] = r2 * width + c2 + 1
    nxt_l = nxt.tolist()
    done = (goal, float(goal_reward), True)
    P = {}
    for i in range(n):
        s = i + 1
        if s == goal:
            P[s] = {a: [(1.0, s, 0.0, True)] for a in range(4)}
            continue
        row = {}
        for a in range(4):
            spread = ((a, 1.0 - slip), ((a + 1) % 4, slip / 2), ((a + 3) % 4, slip / 2)) \
                if slip > 0 else ((a, 1.0),)
            merged: dict[int, float] = {}
            for d, p in spread:
                s2 = nxt_l[d][i]
                merged[s2] = merged.get(s2, 0.0) + p
            row[a] = [(p, *done) if s2 == goal else (p, s2, float(step_reward), False)
                      for s2, p in merged.items()]
        P[s] = row
    return TabularMDP(name=f"gridworld_{width}x{height}", P=P, start_state=1,
                      terminal_states=(goal,), max_episode_steps=max_episode_steps,
                      rng=rng if rng is not None else np.random.default_rng())
