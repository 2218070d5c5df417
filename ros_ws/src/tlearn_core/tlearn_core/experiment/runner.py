"""Run many trials of an experiment in parallel: the report's balance beam, or any model
``make_model`` builds. No ROS in here.

Each trial is seeded from (base seed, algorithm, number of actions, trial number, and for a
model other than the balance beam the model and its arguments) through a
``np.random.SeedSequence``; the seed is recorded, so any single trial can be re-run alone with
``run_trial(algorithm, make_model(model, kwargs), reference(...), seed=seed)``.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import zlib
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

import numpy as np

from ..models import make_model, reference
from ..trial import ALGORITHMS, CONFIGS, TrialResult, run_trial
from .evaluate import greedy_return

#: The models whose size ``--actions`` gives (2n + 1 actions): the report's two.
SIZED_BY_ACTIONS = ("balance_beam", "two_path")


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
    model: str = "balance_beam"
    model_kwargs: str = "{}"  # canonical JSON (sorted keys), without the size --actions gives


def canonical_kwargs(kwargs: dict | None) -> str:
    """``kwargs`` as the JSON text a ``TrialSpec`` keeps (sorted keys: one text per value)."""
    return json.dumps(kwargs or {}, sort_keys=True)


def trial_seed(base_seed: int, algorithm: str, n_actions: int, trial: int,
               model: str = "balance_beam", model_kwargs: str = "{}") -> int:
    """A reproducible 63-bit seed for one trial (on the balance beam the seed it always had)."""
    words = [base_seed, ALGORITHMS[algorithm], n_actions, trial]
    if (model, model_kwargs) != ("balance_beam", "{}"):
        words.append(zlib.crc32(f"{model} {model_kwargs}".encode()))
    seq = np.random.SeedSequence(words)
    return int(seq.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


def n_from_actions(n_actions: int) -> int:
    if n_actions < 3 or n_actions % 2 == 0:
        raise ValueError(f"the balance beam has 2n + 1 actions (odd, >= 3); got {n_actions}")
    return (n_actions - 1) // 2


def build(model: str, model_kwargs: str, n_actions: int | None):
    """The model of a trial: ``make_model(model, kwargs)``, sized by ``n_actions`` (2n + 1)
    for the report's models."""
    kwargs = json.loads(model_kwargs)
    if model in SIZED_BY_ACTIONS and n_actions is not None:
        kwargs["n"] = n_from_actions(n_actions)
    return make_model(model, kwargs)


def plan(algorithms: Iterable[str], action_counts: Iterable[int] | None, trials: int,
         base_seed: int, configs: dict[str, object] | None = None,
         max_steps: int = 20_000_000, window: int = 100, model: str = "balance_beam",
         model_kwargs: dict | None = None) -> list[TrialSpec]:
    """The trial specs of an experiment, in the order they are listed in ``trials.csv``.
    ``action_counts`` sizes the report's models (None: the model's own size, one group)."""
    configs = configs or {}
    kwargs = canonical_kwargs(model_kwargs)
    if action_counts is None or model not in SIZED_BY_ACTIONS:
        action_counts = [build(model, kwargs, None).n_actions]
    specs = []
    for n_actions in action_counts:
        if model in SIZED_BY_ACTIONS:
            n_from_actions(n_actions)
        for algorithm in algorithms:
            if algorithm not in ALGORITHMS:
                raise ValueError(f"unknown algorithm {algorithm!r}; "
                                 f"allowed: {', '.join(ALGORITHMS)}")
            config = configs.get(algorithm) or CONFIGS[algorithm]()
            for trial in range(trials):
                specs.append(TrialSpec(algorithm, n_actions, trial,
                                       trial_seed(base_seed, algorithm, n_actions, trial,
                                                  model, kwargs),
                                       config, max_steps, window, model, kwargs))
    return specs


_SOLVED: dict[tuple, tuple] = {}


def run_spec(spec: TrialSpec) -> TrialResult:
    """Run one trial (in a worker process; models and references are cached per process),
    and the expected return of its final greedy policy."""
    key = (spec.model, spec.model_kwargs, spec.n_actions, spec.config.gamma)
    if key not in _SOLVED:
        mdp = build(spec.model, spec.model_kwargs, spec.n_actions)
        _SOLVED[key] = (mdp, reference(mdp, gamma=spec.config.gamma))
    mdp, ref = _SOLVED[key]
    visit = (2, 3, 16) if spec.model == "balance_beam" else ()  # the report's figure 3a
    result = run_trial(spec.algorithm, mdp, ref, spec.config, seed=spec.seed,
                       max_steps=spec.max_steps, window=spec.window, trial=spec.trial,
                       visit_states=visit)
    result.model = spec.model
    result.final_return = greedy_return(mdp, result.greedy)
    return result


def run_all(specs: list[TrialSpec], workers: int | None = None) -> Iterator[TrialResult]:
    """Run the trials over ``workers`` processes (default: every core), longest-expected
    first, yielding results as they finish."""
    order = sorted(specs, key=lambda s: (s.algorithm == "t", -s.n_actions))
    return pooled(run_spec, order, workers)


def _worker_signals() -> None:
    """A worker's signals: SIGINT ignored (a Ctrl-C reaches the terminal's whole process
    group; the driver stops the workers), SIGTERM the default (it ends the worker at once,
    not through the driver's handler it was forked with)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def pooled(work, items: list, workers: int | None = None) -> Iterator:
    """``work(item)`` for each of ``items`` over ``workers`` processes (default: every core;
    1: in this process), started in that order, yielding each result as it finishes.

    Left early (a signal's exception, a trial's error, the caller closing the iterator), no
    work stays queued and no worker stays running: the queue is cancelled and the workers
    are terminated, so a driver stopped by SIGTERM or SIGINT ends at once, not after every
    queued trial, and leaves no process behind."""
    workers = workers or os.cpu_count() or 1
    if workers == 1:
        for item in items:
            yield work(item)
        return
    before = set(multiprocessing.active_children())
    pool = ProcessPoolExecutor(max_workers=workers, initializer=_worker_signals)
    finished = False
    try:
        futures = [pool.submit(work, item) for item in items]
        for future in as_completed(futures):
            yield future.result()
        finished = True
    finally:
        started = set(multiprocessing.active_children()) - before
        if not finished:
            pool.shutdown(wait=False, cancel_futures=True)
            for worker in started:
                worker.terminate()  # SIGTERM, the default action in a worker
        pool.shutdown(wait=True)
        for worker in started:
            worker.join()  # until it is gone (the pool's thread may have reaped it first)
