"""Run many trials of the report's balance-beam experiment in parallel. No ROS in here.

Each trial is seeded from (base seed, algorithm, number of actions, trial number) through a
``np.random.SeedSequence``; the seed is recorded, so any single trial can be re-run alone with
``run_trial(algorithm, balance_beam(n), solve(...), seed=seed)``.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

import numpy as np

from ..models import balance_beam, solve
from ..trial import ALGORITHMS, CONFIGS, TrialResult, run_trial


@dataclass(frozen=True)
class TrialSpec:
    """Everything that determines one trial."""

    algorithm: str
    n_actions: int
    trial: int
    seed: int
    config: object
    max_steps: int
    window: int


def trial_seed(base_seed: int, algorithm: str, n_actions: int, trial: int) -> int:
    """A reproducible 63-bit seed for one trial."""
    seq = np.random.SeedSequence([base_seed, ALGORITHMS[algorithm], n_actions, trial])
    return int(seq.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


def n_from_actions(n_actions: int) -> int:
    if n_actions < 3 or n_actions % 2 == 0:
        raise ValueError(f"the balance beam has 2n + 1 actions (odd, >= 3); got {n_actions}")
    return (n_actions - 1) // 2


def plan(algorithms: Iterable[str], action_counts: Iterable[int], trials: int, base_seed: int,
         configs: dict[str, object] | None = None, max_steps: int = 20_000_000,
         window: int = 100) -> list[TrialSpec]:
    """The trial specs of an experiment, in the order they are listed in ``trials.csv``."""
    configs = configs or {}
    specs = []
    for n_actions in action_counts:
        n_from_actions(n_actions)
        for algorithm in algorithms:
            if algorithm not in ALGORITHMS:
                raise ValueError(f"unknown algorithm {algorithm!r}; "
                                 f"allowed: {', '.join(ALGORITHMS)}")
            config = configs.get(algorithm) or CONFIGS[algorithm]()
            for trial in range(trials):
                specs.append(TrialSpec(algorithm, n_actions, trial,
                                       trial_seed(base_seed, algorithm, n_actions, trial),
                                       config, max_steps, window))
    return specs


_SOLVED: dict[tuple[int, float], tuple] = {}


def run_spec(spec: TrialSpec) -> TrialResult:
    """Run one trial (in a worker process; models and solutions are cached per process)."""
    key = (spec.n_actions, spec.config.gamma)
    if key not in _SOLVED:
        mdp = balance_beam(n_from_actions(spec.n_actions))
        _SOLVED[key] = (mdp, solve(mdp, gamma=spec.config.gamma))
    mdp, solution = _SOLVED[key]
    return run_trial(spec.algorithm, mdp, solution, spec.config, seed=spec.seed,
                     max_steps=spec.max_steps, window=spec.window, trial=spec.trial)


def run_all(specs: list[TrialSpec], workers: int | None = None) -> Iterator[TrialResult]:
    """Run the trials over ``workers`` processes (default: every core), longest-expected
    first, yielding results as they finish."""
    workers = workers or os.cpu_count() or 1
    order = sorted(specs, key=lambda s: (s.algorithm == "t", -s.n_actions))
    if workers == 1:
        for spec in order:
            yield run_spec(spec)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(run_spec, spec) for spec in order]
        for future in as_completed(futures):
            yield future.result()
