"""One learning trial on a tabular MDP, compiled end to end. No ROS in here.

The loop calls ``epsilon_greedy``, ``learn``, ``converged`` and ``prefers`` of ``kernels.py``
(the same functions the learner classes and the batched learner call), and the environment
sampler of ``tlearn_core.models`` (the same one ``TabularMDP.step`` uses), all drawing from the
trial's generator, so a trial here and a trial through the learner objects (or the ROS nodes)
are the same computation with the same random draws.

Convergence, as this project defines the report's "until the policy converged": checked at the
end of every episode, every tied-best greedy action (no exploration) is optimal (in Q*) in every
state where not all actions are optimal. On the balance beam that means: at state 1 every
tied-best action leads to state 3 for sure, and at each beam state 3, 5, ..., 13 the tied-best
set is exactly {a*}. ``steps`` counts the actions executed from the trial's start to the end of
that episode.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numba
import numpy as np

from .config import DynaQConfig, QConfig, TConfig, TD0Config
from .kernels import (
    ALGORITHMS,
    TABLES_OF,
    Tables,
    action_values,
    borrowed,
    converged,
    correct_states,
    end_episode,
    epsilon_greedy,
    learn,
    new_tables,
    params_of,
    prefers,
    view,
    widen,
)
from .draws import draws_of
from .learners import compact
from .models import TabularMDP, draw_start, sample_outcome

__all__ = ["ALGORITHMS", "CONFIGS", "TrialResult", "run_trial"]

CONFIGS = {"t": TConfig, "q": QConfig, "dyna": DynaQConfig, "td0": TD0Config}


@numba.njit(cache=True, nogil=True)
def _run(algo, out_prob, out_next, out_reward, out_terminal, n_out, start_states, start_cdf,
         params, tables, rng, max_steps, max_episode_steps, check_states, optimal,
         shift_s, shift_to, shift_alt, to_actions, alt_actions, window, visit_states,
         after, record, values, visited):
    # every array the loop reads or writes at each step as a view (``kernels.view``: no
    # reference counting; the caller holds them): the same loop, more than twice as fast
    tables = borrowed(tables)
    out_prob, out_next, out_reward = view(out_prob), view(out_next), view(out_reward)
    out_terminal, n_out = view(out_terminal), view(n_out)
    start_states, start_cdf = view(start_states), view(start_cdf)
    check_states, optimal = view(check_states), view(optimal)
    to_actions, alt_actions, visit_states = view(to_actions), view(alt_actions), view(visit_states)
    values, visited = view(values), view(visited)
    n_actions = n_out.shape[1]
    epsilon, kappa, gamma = params.epsilon, params.kappa, params.gamma
    n_visit = visit_states.shape[0]
    visits = np.zeros((64, n_visit), dtype=np.int64)
    n_check = check_states.shape[0]
    right = np.zeros(64 if record else 0, dtype=np.float32)

    steps = 0
    episodes = 0
    shift_episode = -1
    is_converged = False
    converged_steps, converged_episodes = -1, -1
    row_full = False
    s = draw_start(start_states, start_cdf, rng)  # the environment: TabularMDP.reset
    episode_steps = 0
    while steps < max_steps:
        a = epsilon_greedy(algo, tables, s, epsilon, kappa, gamma, values, rng)
        # the environment: TabularMDP.step
        o = sample_outcome(out_prob, n_out, s, a, rng)
        s2 = out_next[s, a, o]
        terminal = out_terminal[s, a, o]
        if not learn(algo, tables, params, s, a, s2, out_reward[s, a, o], terminal, rng):
            row_full = True  # more successors than ``successors``: not counted
            break
        steps += 1
        episode_steps += 1
        for i in range(n_visit):
            if s2 == visit_states[i]:
                visited[i] = True
        if not terminal:
            if episode_steps != max_episode_steps:  # (0: no limit)
                s = s2
                continue
            end_episode(tables)  # cut by the time limit: learned as non-terminal, ended

        # the end of an episode: record, then check the behaviour shift and convergence
        w = episodes // window
        if w >= visits.shape[0]:
            grown = np.zeros((visits.shape[0] * 2, n_visit), dtype=np.int64)
            grown[:visits.shape[0]] = visits
            visits = grown
        for i in range(n_visit):
            if visited[i]:
                visits[w, i] += 1
            visited[i] = False
        episodes += 1
        if shift_episode < 0 and shift_s > 0 and prefers(
                algo, tables, shift_s, shift_to, shift_alt, to_actions, alt_actions, kappa,
                gamma, values):
            shift_episode = episodes
        if record:
            if episodes > right.shape[0]:
                more = np.zeros(right.shape[0] * 2, dtype=np.float32)
                more[:right.shape[0]] = right
                right = more
            n_right = correct_states(algo, tables, check_states, optimal, kappa, gamma,
                                     values)
            right[episodes - 1] = n_right / n_check if n_check else 1.0
            is_converged = n_right == n_check
        else:
            is_converged = converged(algo, tables, check_states, optimal, kappa, gamma,
                                     values)
        if is_converged and converged_steps < 0:
            converged_steps, converged_episodes = steps, episodes
        if converged_steps >= 0 and episodes - converged_episodes >= after:
            break
        s = draw_start(start_states, start_cdf, rng)
        episode_steps = 0
    # the final greedy policy: the tied-best actions of every state
    greedy = np.zeros((n_out.shape[0], n_actions), dtype=np.bool_)
    for g in range(1, n_out.shape[0]):
        action_values(algo, tables, g, kappa, gamma, values)
        best = values.max()
        for b in range(n_actions):
            greedy[g, b] = values[b] == best
    n_windows = (episodes + window - 1) // window
    return (steps, episodes, shift_episode, converged_steps, converged_episodes, row_full,
            visits[:n_windows].copy(), greedy, right[:episodes].copy())


@dataclass
class TrialResult:
    """What one trial measured (``steps`` and ``episodes`` up to convergence, or to the
    budget if ``converged`` is false), and the learner's final tables and greedy policy."""

    algorithm: str
    n_actions: int
    trial: int
    seed: int
    steps: int
    episodes: int
    shift_episode: int  # first episode after which 1 -> 3 is preferred to 1 -> 2; -1 never
    converged: bool
    seconds: float
    visits: np.ndarray  # (windows, len(visit_states)): episodes per window visiting each
    #: The learner's tables at the end, as the learner of ``algorithm`` holds them
    #: (``LEARNERS[algorithm](...).load_tables(tables)`` takes them; rows cut to the most
    #: successors seen, ``learners.compact``).
    tables: dict = field(default_factory=dict)
    #: (n_states + 1, n_actions) bool: the tied-best actions of the final greedy policy in
    #: each state (row 0 unused; terminal states: every action).
    greedy: np.ndarray | None = None
    model: str = ""  # the model: its reference (``mdp.source``), else its name
    final_return: float = math.nan  # of the greedy policy (set by the experiment runner)
    #: Steps and episodes run in all (more than ``steps`` when the trial went on ``after``
    #: episodes past convergence).
    total_steps: int = 0
    total_episodes: int = 0
    #: With ``record``: per episode, the share of check states where the greedy policy is
    #: optimal after it (float32; 1.0 in every check state: converged).
    correct: np.ndarray | None = None

    def row(self) -> dict:
        """The scalar fields, for a CSV row."""
        d = asdict(self)
        for name in ("visits", "tables", "greedy", "correct"):
            d.pop(name)
        return d


def initial_tables(algorithm: str, mdp: TabularMDP, config, successors: int,
                   tables: dict | None = None) -> Tables:
    """The ``kernels.Tables`` a trial starts from: fresh, or ``tables`` (a learner's, as
    ``TrialResult.tables`` holds them: checked by the learner's ``load_tables`` first, all
    or nothing) with rows widened to ``successors`` slots."""
    from .learners import LEARNERS

    code = ALGORITHMS[algorithm]
    fresh = new_tables(code, mdp.n_states + 1, mdp.n_actions,
                       float(getattr(config, "q_init", 0.0)), successors)
    if tables is None:
        return fresh
    learner = LEARNERS[algorithm](mdp.n_states, mdp.n_actions, config)
    learner.load_tables(tables)  # raises ValueError naming the table, nothing used
    own = learner.tables
    if "n_succ" in own and own["succ"].shape[1] > successors:
        raise ValueError(f"the tables have rows of {own['succ'].shape[1]} successors; "
                         f"the trial has room for {successors}")
    own = widen(own, successors) if "n_succ" in own else own
    return fresh._replace(**own)


def run_trial(algorithm: str, mdp: TabularMDP, solution, config=None, seed: int = 0,
              max_steps: int = 20_000_000, window: int = 100,
              visit_states: tuple[int, ...] = (2, 3, 16), trial: int = 0,
              max_episode_steps: int | None = None,
              successors: int | None = None, tables: dict | None = None, after: int = 0,
              record: bool = False) -> TrialResult:
    """Run one trial of ``algorithm`` ("t", "q", "dyna", "td0") on ``mdp`` from a fresh
    ``np.random.default_rng(seed)`` until its policy converges or ``max_steps`` is spent.

    ``solution`` (``tlearn_core.models.reference`` or ``solve``) supplies the optimal actions
    that the convergence check compares against. Each episode starts in a state drawn from
    the model's start distribution (no draw when it is certain) and is cut after
    ``max_episode_steps`` steps (default: the model's own limit; 0: none): the cut
    transition is learned as a non-terminal one (the learner bootstraps from it), a backup
    waiting for its successor is dropped, and the episode ends there as at a terminal state
    (visits recorded, convergence checked, the next episode started). ``successors``: room
    for this many successors per state in the tables (default ``mdp.max_successors``,
    enough for any run).

    ``tables``: start from these (a learner's tables, e.g. ``TrialResult.tables`` of a trial
    in another world; checked first) instead of fresh ones. ``after``: go on this many
    episodes past convergence before stopping (``steps`` and ``episodes`` still count to
    convergence; ``total_steps`` everything). ``record``: keep the share of check states
    with an optimal greedy choice after every episode (``TrialResult.correct``).
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; allowed: {', '.join(ALGORITHMS)}")
    config = config if config is not None else CONFIGS[algorithm]()
    if not isinstance(config, CONFIGS[algorithm]):
        raise TypeError(f"{algorithm} takes a {CONFIGS[algorithm].__name__}")
    if max_steps < 1 or window < 1:
        raise ValueError("max_steps and window must be >= 1")
    if max_episode_steps is None:
        max_episode_steps = mdp.max_episode_steps or 0
    if max_episode_steps < 0:
        raise ValueError(f"max_episode_steps must be >= 0 (0: no limit), got "
                         f"{max_episode_steps}")
    if successors is None:
        successors = mdp.max_successors
    if successors < 1:
        raise ValueError(f"successors must be >= 1, got {successors}")
    if isinstance(after, bool) or not isinstance(after, (int, np.integer)) or after < 0:
        raise ValueError(f"after must be a whole number >= 0, got {after!r}")
    successors = int(min(successors, mdp.n_states))
    start = initial_tables(algorithm, mdp, config, successors, tables)
    if mdp.shift is not None:
        shift_s, shift_to, shift_alt = mdp.shift
        to_actions = np.flatnonzero(mdp.actions_reaching(shift_s, shift_to))
        alt_actions = np.flatnonzero(mdp.actions_reaching(shift_s, shift_alt))
    else:
        shift_s = shift_to = shift_alt = 0
        to_actions = alt_actions = np.zeros(1, dtype=np.int64)
    visit = np.array([s for s in visit_states if 1 <= s <= mdp.n_states], dtype=np.int64)
    t = mdp.table
    code = ALGORITHMS[algorithm]
    rng = np.random.default_rng(seed)
    # the draws through the addresses of rng's bit generator: the same draws as rng's own
    # random() and integers(0, n), cheaper in compiled code than numba's generator methods
    draws = draws_of(rng)
    started = time.perf_counter()
    (total_steps, total_episodes, shift, steps, episodes, row_full, visits, greedy,
     correct) = _run(
        code, t.out_prob, t.out_next, t.out_reward, t.out_terminal, t.n_out,
        mdp.start_states, mdp.start_cdf, params_of(config), start, draws,
        int(max_steps), int(max_episode_steps), solution.check_states, solution.optimal,
        shift_s, shift_to, shift_alt, to_actions, alt_actions, int(window), visit,
        int(after), bool(record), np.zeros(mdp.n_actions), np.zeros(visit.size, dtype=np.bool_))
    seconds = time.perf_counter() - started
    converged = steps >= 0
    if not converged:
        steps, episodes = total_steps, total_episodes
    if row_full:
        raise ValueError(f"a state of {mdp.name} had more than successors={successors} "
                         "distinct successors; give at least mdp.max_successors")
    return TrialResult(algorithm=algorithm, n_actions=mdp.n_actions, trial=trial, seed=seed,
                       steps=int(steps), episodes=int(episodes), shift_episode=int(shift),
                       converged=bool(converged), seconds=seconds, visits=visits,
                       tables=compact({name: getattr(start, name)
                                       for name in TABLES_OF[code]}),
                       greedy=greedy, model=getattr(mdp, "source", "") or mdp.name,
                       total_steps=int(total_steps), total_episodes=int(total_episodes),
                       correct=correct if record else None)
