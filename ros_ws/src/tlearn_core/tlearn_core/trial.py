"""One learning trial on a tabular MDP, compiled end to end. No ROS in here.

The loop calls the kernels of ``kernels.py`` (the same functions the learner classes call),
the environment sampler of ``tlearn_core.models`` (the same one ``TabularMDP.step`` uses), and
draws random numbers in the same order as a ``Learner`` driven step by step, so a trial here
and a trial through the learner objects (or the ROS nodes) are the same computation.

Convergence, as this project defines the report's "until the policy converged": checked at the
end of every episode, every tied-best greedy action (no exploration) is optimal (in Q*) in every
state where not all actions are optimal. On the balance beam that means: at state 1 every
tied-best action leads to state 3 for sure, and at each beam state 3, 5, ..., 13 the tied-best
set is exactly {a*}. ``steps`` counts the actions executed from the trial's start to the end of
that episode.
"""

from __future__ import annotations

import time
from collections import namedtuple
from dataclasses import asdict, dataclass

import numba
import numpy as np

from . import kernels as k
from .config import DynaQConfig, QConfig, TConfig, TD0Config
from .draws import integer_below, next_double
from .models import Solution, TabularMDP, sample_outcome

#: Algorithm codes of the compiled loop, by the names ``scripts/reproduce`` takes.
ALGORITHMS = {"t": 0, "q": 1, "dyna": 2, "td0": 3}
CONFIGS = {"t": TConfig, "q": QConfig, "dyna": DynaQConfig, "td0": TD0Config}
_T, _Q, _DYNA, _TD0 = 0, 1, 2, 3


#: Every learner's tables for the compiled code (a few kB); each algorithm uses its own.
Tables = namedtuple("Tables", "t_values seen c_sas c_sa pending pending_reward q_values "
                              "v_values r_sas terminal_seen pairs n_pairs")


@numba.njit(cache=True, nogil=True)
def new_tables(n_states1, n_actions, q_init):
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


@numba.njit(cache=True, nogil=True, inline="always")
def fill_values(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values,
                r_sas, terminal_seen, pairs, n_pairs, s, kappa, gamma, out):
    """``Learner.action_values`` of each algorithm."""
    if algo == _T:
        k.t_action_values(t_values, seen, c_sas, c_sa, s, kappa, out)
    elif algo == _TD0:
        k.td0_action_values(v_values, c_sas, c_sa, r_sas, terminal_seen, s,
                            gamma, out)
    else:
        out[:] = q_values[s]


@numba.njit(cache=True, nogil=True, inline="always")
def choice(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values,
           r_sas, terminal_seen, pairs, n_pairs, s, epsilon, kappa, gamma, values, u):
    """The epsilon-greedy choice in s as far as it goes without the generator: ``u`` is the
    first draw, ``rng.random()``, made only if epsilon > 0. Returns (first, ties): ties -1,
    explore (next draw ``integers(0, n_actions)``); 1, the action is ``first``; above 1,
    ``integers(0, ties)`` picks one of the tied-best (``k.nth_best(values, first, .)``)."""
    if epsilon > 0.0 and u < epsilon:
        return 0, -1
    fill_values(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values,
                r_sas, terminal_seen, pairs, n_pairs, s, kappa, gamma, values)
    return k.best_and_ties(values)


@numba.njit(cache=True, nogil=True, inline="always")
def act(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values, r_sas,
        terminal_seen, pairs, n_pairs, s, epsilon, kappa, gamma, values, rng):
    """``Learner.select_action``: epsilon-greedy, ties broken at random (``choice`` with
    its draws from ``rng``)."""
    first, ties = choice(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values,
                         v_values, r_sas, terminal_seen, pairs, n_pairs, s, epsilon, kappa,
                         gamma, values, rng.random() if epsilon > 0.0 else 1.0)
    if ties == 1:  # the common case, first
        return first
    if ties == -1:
        return rng.integers(0, values.shape[0])
    return k.nth_best(values, first, rng.integers(0, ties))


@numba.njit(cache=True, nogil=True, inline="always")
def update(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values,
           r_sas, terminal_seen, pairs, n_pairs, s, a, s2, r, terminal, alpha, gamma,
           on_policy):
    """``Learner.observe`` of each algorithm without Dyna-Q's planning (no random draws)."""
    if algo == _T:
        k.count_transition(c_sas, c_sa, s, a, s2)
        k.t_learn(t_values, seen, pending, pending_reward, s, s2, r, terminal,
                  alpha, gamma, on_policy)
    elif algo == _Q:
        k.q_learn(q_values, s, a, s2, r, terminal, alpha, gamma)
    elif algo == _DYNA:
        k.q_learn(q_values, s, a, s2, r, terminal, alpha, gamma)
        k.model_record(c_sas, c_sa, r_sas, terminal_seen, pairs, n_pairs,
                       s, a, s2, r, terminal)
    else:
        k.td0_learn(v_values, s, s2, r, terminal, alpha, gamma)
        k.model_record(c_sas, c_sa, r_sas, terminal_seen, pairs, n_pairs,
                       s, a, s2, r, terminal)
    if terminal:
        pending[0] = 0  # Learner.end_episode


@numba.njit(cache=True, nogil=True, inline="always")
def learn(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values, r_sas,
          terminal_seen, pairs, n_pairs, s, a, s2, r, terminal, alpha, gamma, on_policy,
          planning_steps, rng):
    """``Learner.observe`` of each algorithm: ``update``, then Dyna-Q's planning."""
    update(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values,
           r_sas, terminal_seen, pairs, n_pairs, s, a, s2, r, terminal, alpha, gamma,
           on_policy)
    if algo == _DYNA:
        k.dyna_plan(q_values, c_sas, c_sa, r_sas, terminal_seen, pairs,
                    n_pairs, planning_steps, alpha, gamma, rng)


@numba.njit(cache=True, nogil=True)
def observe_act(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values,
                r_sas, terminal_seen, pairs, n_pairs, s, a, s2, r, terminal, alpha, gamma,
                on_policy, planning_steps, epsilon, kappa, values, rng, choose):
    """``Learner.step``: ``learn`` from s --a--> s2, then (``choose`` and not terminal)
    ``act`` in s2, in one compiled call (the learner nodes' per-step cost is mostly calls
    from Python); returns the action, or -1."""
    learn(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values,
          r_sas, terminal_seen, pairs, n_pairs, s, a, s2, r, terminal, alpha, gamma, on_policy,
          planning_steps, rng)
    if terminal or not choose:
        return -1
    return act(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values,
               r_sas, terminal_seen, pairs, n_pairs, s2, epsilon, kappa, gamma, values, rng)


@numba.njit(cache=True, nogil=True)
def observe_choose(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values,
                   v_values, r_sas, terminal_seen, pairs, n_pairs, s, a, s2, r, terminal, alpha,
                   gamma, on_policy, kappa, values, choose_at, epsilon, u):
    """``Learner.step`` for the algorithms that learn without random draws (all but Dyna-Q):
    ``update`` from s --a--> s2, then (``choose_at`` >= 0) ``choice`` in the state
    ``choose_at`` (s2; after a terminal s2, the next episode's start state) with the caller's
    first draw ``u`` (a generator passed into compiled code costs more than the rest of a
    step); the caller makes the rest of ``act``'s draws. Returns ``choice``'s (first, ties),
    or (0, 0) if there is no choice to make."""
    update(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values,
           r_sas, terminal_seen, pairs, n_pairs, s, a, s2, r, terminal, alpha, gamma,
           on_policy)
    if choose_at < 0:
        return 0, 0
    return choice(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values,
                  v_values, r_sas, terminal_seen, pairs, n_pairs, choose_at, epsilon, kappa,
                  gamma, values, u)


@numba.njit(cache=True, nogil=True)
def observe_draw_choose(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values,
                        v_values, r_sas, terminal_seen, pairs, n_pairs, s, a, s2, r, terminal,
                        alpha, gamma, on_policy, kappa, values, choose_at, epsilon, fn_address,
                        state_address, fn32_address):
    """``observe_choose`` with all of ``act``'s draws made here: the action chosen in
    ``choose_at``, or -1 if it is -1. The draws come from the generator whose
    ``draw_addresses`` and ``integer_address`` are given, the same draws from the same
    state as ``rng.random()`` and ``rng.integers``, without their Python."""
    u = next_double(fn_address, state_address) if choose_at >= 0 and epsilon > 0.0 else 1.0
    first, ties = observe_choose(algo, t_values, seen, c_sas, c_sa, pending, pending_reward,
                                 q_values, v_values, r_sas, terminal_seen, pairs, n_pairs, s, a,
                                 s2, r, terminal, alpha, gamma, on_policy, kappa, values,
                                 choose_at, epsilon, u)
    if ties == 1:  # the common case, first
        return first
    if ties == 0:
        return -1
    if ties == -1:
        return integer_below(values.shape[0], fn32_address, state_address)
    return k.nth_best(values, first, integer_below(ties, fn32_address, state_address))


@numba.njit(cache=True, nogil=True, inline="always")
def converged(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values,
              r_sas, terminal_seen, pairs, n_pairs, check_states, optimal, kappa, gamma, values):
    """The convergence test: in every check state every tied-best action is optimal."""
    for i in range(check_states.shape[0]):
        cs = check_states[i]
        fill_values(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values,
                    r_sas, terminal_seen, pairs, n_pairs, cs, kappa, gamma, values)
        if not k.greedy_within(values, optimal[cs]):
            return False
    return True


@numba.njit(cache=True, nogil=True, inline="always")
def prefers(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values, r_sas,
            terminal_seen, pairs, n_pairs, shift_s, shift_to, shift_alt, to_actions, alt_actions,
            kappa, gamma,
            values):
    """The behaviour shift: T(1, 3) > T(1, 2); for the others the best 1 -> 3 action value
    above the best 1 -> 2 one."""
    if algo == _T:
        return t_values[shift_s, shift_to] > t_values[shift_s, shift_alt]
    fill_values(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values,
                r_sas, terminal_seen, pairs, n_pairs, shift_s, kappa, gamma, values)
    return values[to_actions].max() > values[alt_actions].max()


@numba.njit(cache=True, nogil=True)
def _run(algo, out_prob, out_next, out_reward, out_terminal, n_out, start,
         alpha, gamma, epsilon, kappa, q_init, planning_steps, on_policy,
         rng, max_steps, check_states, optimal, shift_s, shift_to, shift_alt,
         to_actions, alt_actions, window, visit_states):
    n_actions = n_out.shape[1]
    (t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values, r_sas,
     terminal_seen, pairs, n_pairs) = new_tables(n_out.shape[0], n_actions, q_init)
    values = np.zeros(n_actions)
    n_visit = visit_states.shape[0]
    visits = np.zeros((64, n_visit), dtype=np.int64)
    visited = np.zeros(n_visit, dtype=np.bool_)

    steps = 0
    episodes = 0
    shift_episode = -1
    is_converged = False
    s = start
    while steps < max_steps:
        a = act(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values,
                r_sas, terminal_seen, pairs, n_pairs, s, epsilon, kappa, gamma, values, rng)
        # the environment: TabularMDP.step
        o = sample_outcome(out_prob, n_out, s, a, rng)
        s2 = out_next[s, a, o]
        terminal = out_terminal[s, a, o]
        learn(algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values,
              r_sas, terminal_seen, pairs, n_pairs, s, a, s2, out_reward[s, a, o], terminal,
              alpha, gamma, on_policy, planning_steps, rng)
        steps += 1
        for i in range(n_visit):
            if s2 == visit_states[i]:
                visited[i] = True
        if not terminal:
            s = s2
            continue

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
                algo, t_values, seen, c_sas, c_sa, pending, pending_reward, q_values, v_values,
                    r_sas, terminal_seen, pairs, n_pairs, shift_s, shift_to, shift_alt, to_actions,
                    alt_actions, kappa, gamma,
                values):
            shift_episode = episodes
        is_converged = converged(algo, t_values, seen, c_sas, c_sa, pending, pending_reward,
                                 q_values, v_values, r_sas, terminal_seen, pairs, n_pairs,
                                 check_states, optimal, kappa, gamma, values)
        if is_converged:
            break
        s = start
    n_windows = (episodes + window - 1) // window
    return (steps, episodes, shift_episode, is_converged, visits[:n_windows].copy(),
            t_values, q_values, v_values)


@dataclass
class TrialResult:
    """What one trial measured (``steps`` and ``episodes`` up to convergence, or to the
    budget if ``converged`` is false)."""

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
    t_values: np.ndarray
    q_values: np.ndarray
    v_values: np.ndarray

    def row(self) -> dict:
        """The scalar fields, for a CSV row."""
        d = asdict(self)
        for name in ("visits", "t_values", "q_values", "v_values"):
            d.pop(name)
        return d


def run_trial(algorithm: str, mdp: TabularMDP, solution: Solution, config=None, seed: int = 0,
              max_steps: int = 20_000_000, window: int = 100,
              visit_states: tuple[int, ...] = (2, 3, 16), trial: int = 0) -> TrialResult:
    """Run one trial of ``algorithm`` ("t", "q", "dyna", "td0") on ``mdp`` from a fresh
    ``np.random.default_rng(seed)`` until its policy converges or ``max_steps`` is spent.

    ``solution`` (from ``tlearn_core.models.solve``) supplies the optimal actions that the
    convergence check compares against.
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; allowed: {', '.join(ALGORITHMS)}")
    config = config if config is not None else CONFIGS[algorithm]()
    if not isinstance(config, CONFIGS[algorithm]):
        raise TypeError(f"{algorithm} takes a {CONFIGS[algorithm].__name__}")
    if max_steps < 1 or window < 1:
        raise ValueError("max_steps and window must be >= 1")
    if mdp.shift is not None:
        shift_s, shift_to, shift_alt = mdp.shift
        to_actions = np.flatnonzero(mdp.actions_reaching(shift_s, shift_to))
        alt_actions = np.flatnonzero(mdp.actions_reaching(shift_s, shift_alt))
    else:
        shift_s = shift_to = shift_alt = 0
        to_actions = alt_actions = np.zeros(1, dtype=np.int64)
    visit = np.array([s for s in visit_states if 1 <= s <= mdp.n_states], dtype=np.int64)
    t = mdp.table
    rng = np.random.default_rng(seed)
    started = time.perf_counter()
    steps, episodes, shift, converged, visits, t_values, q_values, v_values = _run(
        ALGORITHMS[algorithm], t.out_prob, t.out_next, t.out_reward, t.out_terminal, t.n_out,
        mdp.start_state, float(config.alpha), float(config.gamma), float(config.epsilon),
        float(getattr(config, "kappa", 0.0)), float(getattr(config, "q_init", 0.0)),
        int(getattr(config, "planning_steps", 0)), bool(getattr(config, "on_policy", False)),
        rng, int(max_steps), solution.check_states, solution.optimal, shift_s, shift_to,
        shift_alt, to_actions, alt_actions, int(window), visit)
    return TrialResult(algorithm=algorithm, n_actions=mdp.n_actions, trial=trial, seed=seed,
                       steps=int(steps), episodes=int(episodes), shift_episode=int(shift),
                       converged=bool(converged), seconds=time.perf_counter() - started,
                       visits=visits, t_values=t_values, q_values=q_values, v_values=v_values)
