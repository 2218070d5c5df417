"""A Gymnasium env with discrete spaces and a P table (toy_text's FrozenLake, CliffWalking,
Taxi) as a ``TabularMDP``.

- States: Gymnasium's 0-based state s is state s + 1 here; labels say which is which
  (FrozenLake ``"r{row}c{col} {letter}"``, CliffWalking ``"r{row}c{col}"`` with ``start``,
  ``goal`` or ``cliff``, Taxi its decoded taxi row and column, passenger and destination,
  any other env ``"gym state {s}"``). Actions are Gymnasium's, 0 .. n - 1.
- Start: the env's ``initial_state_distrib`` (Taxi: 300 states), or, for an env without one,
  the frequencies of 1,000 seeded ``reset()`` draws.
- Terminal states: those every transition into which (from the states reachable from the
  start) says ``terminated``; a state entered both ways is refused. Their P rows, arbitrary in
  Gymnasium, become self-loops. Repeated outcomes of one (s, a) (slippery FrozenLake lists
  the same next state twice at a wall) are merged, zero-probability ones dropped (the rules
  of ``files.table_to_mdp``).
- ``max_episode_steps``: ``gymnasium.spec(id).max_episode_steps`` (the TimeLimit of
  ``gymnasium.make``); ``n`` is None.

Gymnasium is imported only when a ``gymnasium:`` reference or an env is converted.
"""

from __future__ import annotations

import warnings
from functools import lru_cache

import numpy as np

from .files import table_to_mdp
from .mdp import TabularMDP
from .sources import ModelError, check_arguments, check_size

#: reset() draws used to estimate the start distribution of an env without
#: ``initial_state_distrib``
RESET_DRAWS = 1000
TAXI_PLACES = ("R", "G", "Y", "B")  # Taxi's locs (0,0), (0,4), (4,0), (4,3), by colour


def _gymnasium():
    try:
        import gymnasium
    except ImportError:
        raise ModelError("gymnasium: references need the gymnasium package (pinned in "
                         "requirements/python.txt); run scripts/setup") from None
    return gymnasium


@lru_cache(maxsize=1)
def toy_text_ids() -> tuple[str, ...]:
    """The registered toy_text ids that convert (discrete spaces and a P table)."""
    gymnasium = _gymnasium()
    ids = []
    for env_id, spec in sorted(gymnasium.registry.items()):
        if "toy_text" not in str(spec.entry_point):
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                env = gymnasium.make(env_id)
            _check_discrete(env.unwrapped, env_id)
        except Exception:  # an id that does not convert is not listed
            continue
        ids.append(env_id)
    return tuple(ids)


def _check_discrete(u, name: str) -> None:
    from gymnasium import spaces

    obs, act = u.observation_space, u.action_space
    P = getattr(u, "P", None)
    if not (isinstance(obs, spaces.Discrete) and isinstance(act, spaces.Discrete)
            and isinstance(P, dict)):
        raise ModelError(
            f"{name}: needs discrete spaces and a P table (observation space {obs}, action "
            f"space {act}, {'a P table' if isinstance(P, dict) else 'no P table'})")
    if int(obs.start) != 0 or int(act.start) != 0:
        raise ModelError(f"{name}: needs discrete spaces starting at 0 (observation space "
                         f"{obs}, action space {act})")


def _env_creator(spec):
    from gymnasium.envs.registration import load_env_creator

    ep = spec.entry_point
    return load_env_creator(ep) if isinstance(ep, str) else ep


def make_gym(env_id: str, kwargs: dict | None = None, rng=None) -> TabularMDP:
    """``gymnasium.make(env_id, **kwargs)`` as a ``TabularMDP`` (see the module's docstring)."""
    gymnasium = _gymnasium()
    kwargs = dict(kwargs or {})
    reference = f"gymnasium:{env_id}"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            spec = gymnasium.spec(env_id)
    except gymnasium.error.Error as err:
        raise ModelError(f"unknown Gymnasium id {env_id!r} ({err}); the toy_text ids that "
                         f"work: {', '.join(toy_text_ids())}") from None
    try:
        creator = _env_creator(spec)
    except Exception as err:
        raise ModelError(f"{reference}: cannot load its entry point ({err})") from None
    check_arguments(reference, creator, kwargs)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = gymnasium.make(env_id, **kwargs)
    except Exception as err:
        raise ModelError(f"{reference}: gymnasium.make failed: {type(err).__name__}: "
                         f"{err}") from None
    try:
        return from_env(env, name=env_id, max_episode_steps=spec.max_episode_steps, rng=rng)
    finally:
        env.close()


def _labels(u, n: int) -> list[str]:
    from gymnasium.envs.toy_text import CliffWalkingEnv, FrozenLakeEnv, TaxiEnv

    if isinstance(u, FrozenLakeEnv):
        desc = np.asarray(u.desc)
        ncol = desc.shape[1]
        return [f"r{s // ncol}c{s % ncol} {desc[s // ncol, s % ncol].decode()}"
                for s in range(n)]
    if isinstance(u, CliffWalkingEnv):
        nrow, ncol = u.shape
        goal = nrow * ncol - 1
        cliff = np.asarray(getattr(u, "_cliff", np.zeros(u.shape, dtype=bool)))
        out = []
        for s in range(n):
            r, c = divmod(s, ncol)
            extra = (" start" if s == u.start_state_index else " goal" if s == goal
                     else " cliff" if cliff[r, c] else "")
            out.append(f"r{r}c{c}{extra}")
        return out
    if isinstance(u, TaxiEnv):
        out = []
        for s in range(n):
            row, col, passenger, dest = u.decode(s)
            where = "in taxi" if passenger == 4 else f"at {TAXI_PLACES[passenger]}"
            out.append(f"taxi r{row}c{col}, passenger {where}, destination "
                       f"{TAXI_PLACES[dest]}")
        return out
    return [f"gym state {s}" for s in range(n)]


def _start(env, u, n: int, name: str) -> dict[int, float] | int:
    isd = getattr(u, "initial_state_distrib", None)
    if isd is not None:
        isd = np.asarray(isd, dtype=np.float64)
        if isd.shape != (n,) or not np.all(np.isfinite(isd)) or np.any(isd < 0) \
                or abs(isd.sum() - 1.0) > 1e-9:
            raise ModelError(f"{name}: initial_state_distrib is not {n} probabilities "
                             "summing to 1")
        dist = {int(s) + 1: float(isd[s]) for s in np.flatnonzero(isd)}
    else:  # no distribution given: estimate it from seeded resets
        counts: dict[int, int] = {}
        for seed in range(RESET_DRAWS):
            s, _ = env.reset(seed=seed)
            counts[int(s) + 1] = counts.get(int(s) + 1, 0) + 1
        dist = {s: c / RESET_DRAWS for s, c in sorted(counts.items())}
    return next(iter(dist)) if len(dist) == 1 else dist


def from_env(env, name: str | None = None, max_episode_steps: int | None = None,
             rng=None) -> TabularMDP:
    """A Gymnasium env (its ``unwrapped`` P table and spaces) as a ``TabularMDP``."""
    u = env.unwrapped
    name = name or type(u).__name__
    _check_discrete(u, name)
    if getattr(u, "fickle_passenger", False):
        raise ModelError(f"{name}: fickle_passenger changes the destination outside the P "
                         "table; only fickle_passenger=false can be a TabularMDP")
    n, n_actions = int(u.observation_space.n), int(u.action_space.n)
    check_size(name, n, n_actions)
    P = {}
    width = 1
    for s in range(n):
        row = u.P.get(s)
        if not isinstance(row, dict) or sorted(row) != list(range(n_actions)):
            got = sorted(row) if isinstance(row, dict) else repr(row)
            raise ModelError(f"{name}: P[{s + 1}] (gym P[{s}]) must have actions "
                             f"0..{n_actions - 1}, got {got}")
        out = {}
        for a in range(n_actions):
            outcomes = []
            for o in row[a]:
                if len(o) != 4:
                    raise ModelError(f"{name}: P[{s + 1}][{a}] (gym P[{s}][{a}]) has an "
                                     f"outcome {o!r}; "
                                     "allowed: (probability, next_state, reward, terminated)")
                p, s2, r, t = o
                s2 = int(s2) + 1 if isinstance(s2, (int, np.integer)) \
                    and not isinstance(s2, bool) else s2
                outcomes.append((p, s2, r, bool(t) if isinstance(t, (bool, np.bool_)) else t))
            out[a] = outcomes
            width = max(width, len(outcomes))
        P[s + 1] = out
    check_size(name, n, n_actions, width)
    steps = int(max_episode_steps) if max_episode_steps else None
    return table_to_mdp(name, P, _start(env, u, n, name), labels=_labels(u, n),
                        max_episode_steps=steps, rng=rng,
                        where=lambda s, a: f"P[{s}][{a}] (gym P[{s - 1}][{a}])")
