"""The report's section 7, measured: T-values carried to a changed world (``transfer``) and a
world that changes under a running learner (``shift``). No ROS in here.

transfer: each learner learns world A (the balance beam) from scratch to convergence; its
tables are carried to world B and it learns B to convergence, under several conditions:

- ``t_scratch``: T-learning from scratch in B (the baseline of the T conditions);
- ``t_carry_t``: A's T-values, counts fresh (the rows of successors kept, every C zero);
- ``t_carry_all``: A's T-values and counts; ``t_carry_all_wW``: the same with
  ``count_window`` W (forgetting stale counts; one condition per window);
- ``q_scratch`` / ``q_carry``: Q-learning from scratch / with A's Q-values;
- ``dyna_scratch`` / ``dyna_carry``: Dyna-Q from scratch / with A's Q-values and model.

B is A with its actions permuted (``permuted``: ``models.skill_shift`` with seed trial + 1, so
a* is another action in each trial) or with the unskilled actions' success probability
changed (``unskilled``: ``unskilled_success``, default 1/4 instead of the report's 1/2).

shift: one run per trial: the learner converges in A, goes on ``shift_after`` episodes, then
the world becomes B (``permuted``) and the run goes on, the same tables and generator, until
the policy converges in B and ``shift_after`` episodes more; the share of check states with an
optimal greedy choice is recorded after every episode (the figure), and the steps from the
shift to re-convergence counted.

Every trial's seed comes from (base seed, experiment, learner, actions, trial) through a
``np.random.SeedSequence`` and is written to ``trials.csv``; the conditions of one learner
share A's run and B's seed, so they differ only in what was carried.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from ..config import TConfig
from ..models import make_model, reference, skill_shift
from ..storage import ALL, PARTS, select_tables
from ..trial import CONFIGS, run_trial
from .runner import pooled

EXPERIMENTS = ("transfer", "shift")
WORLDS = ("permuted", "unskilled")
#: The learners each experiment runs by default (T always; ``--algorithms`` picks).
FAMILIES = ("t", "q", "dyna")
_CODES = {"transfer": 1, "shift": 2}


@dataclass(frozen=True)
class Setup:
    """Everything an experiment's trials share."""

    experiment: str
    base_seed: int = 0
    max_steps: int = 20_000_000
    count_windows: tuple[int, ...] = (2, 5, 20)
    unskilled_success: float = 0.25
    shift_after: int = 500  # shift: episodes past convergence in A (and in B, recorded)
    worlds: tuple[str, ...] = WORLDS


@dataclass(frozen=True)
class Job:
    """One learner's trial: its run in A, then every condition of it in B."""

    family: str
    n_actions: int
    trial: int


@dataclass
class Outcome:
    """One condition of one trial in B (a row of ``trials.csv``)."""

    experiment: str
    world: str
    condition: str
    algorithm: str
    n_actions: int
    trial: int
    seed_a: int
    seed_b: int
    shift_seed: int
    steps_a: int  # steps to convergence in A (-1: not converged)
    steps: int  # steps to convergence in B from the carry (or the shift)
    episodes: int
    converged: bool
    seconds: float
    #: shift only: the share of check states right after each episode, from ``shift_after``
    #: episodes before the shift to the end of the run (not in the CSV).
    correct: np.ndarray | None = field(default=None, repr=False)

    def row(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "correct"}


def seed_of(setup: Setup, family: str, n_actions: int, trial: int, part: int) -> int:
    """A reproducible 63-bit seed (part 0: world A's run, 1: world B's)."""
    words = [setup.base_seed, _CODES[setup.experiment], "tqd".index(family[0]), n_actions,
             trial, part]
    seq = np.random.SeedSequence(words)
    return int(seq.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


def conditions(family: str, setup: Setup) -> list[tuple[str, str, object]]:
    """(condition, what is carried: None / "values" / "all", config) of one learner."""
    if family == "t":
        found = [("t_scratch", None, TConfig()), ("t_carry_t", "values", TConfig()),
                 ("t_carry_all", "all", TConfig())]
        found += [(f"t_carry_all_w{w}", "all", TConfig(count_window=w))
                  for w in setup.count_windows]
        return found
    config = CONFIGS[family]()
    return [(f"{family}_scratch", None, config), (f"{family}_carry", "all", config)]


def shift_conditions(family: str, setup: Setup) -> list[tuple[str, object]]:
    """(condition, config) of one learner in the shift experiment."""
    if family == "t":
        return [("t", TConfig())] + [(f"t_w{w}", TConfig(count_window=w))
                                     for w in setup.count_windows]
    return [(family, CONFIGS[family]())]


def carried(algorithm: str, tables: dict, what: str | None) -> dict | None:
    """What a condition starts B from: nothing, A's values alone (what loading a table's
    part installs, ``storage.select_tables``: for T the rows of successors and T kept, the
    counts fresh), or everything."""
    if what is None:
        return None
    return select_tables(algorithm, tables, PARTS[algorithm] if what == "values" else ALL)


def worlds(n_actions: int, setup: Setup, trial: int):
    """World A and each world B (name, model, its reference, shift seed) of a trial."""
    n = (n_actions - 1) // 2
    a = make_model("balance_beam", {"n": n})
    found = []
    for world in setup.worlds:
        if world == "permuted":
            b, seed = skill_shift(a, trial + 1), trial + 1
        else:
            b = make_model("balance_beam",
                           {"n": n, "unskilled_success": setup.unskilled_success})
            seed = 0
        found.append((world, b, seed))
    return a, found


_REFERENCES: dict = {}


def _reference(mdp, key):
    if key not in _REFERENCES:
        _REFERENCES[key] = reference(mdp)
    return _REFERENCES[key]


def run_transfer_job(job: Job, setup: Setup) -> list[Outcome]:
    a, bs = worlds(job.n_actions, setup, job.trial)
    seed_a = seed_of(setup, job.family, job.n_actions, job.trial, 0)
    seed_b = seed_of(setup, job.family, job.n_actions, job.trial, 1)
    base = CONFIGS[job.family]()
    first = run_trial(job.family, a, _reference(a, ("A", job.n_actions)), base, seed=seed_a,
                      max_steps=setup.max_steps, visit_states=())
    out = []
    for world, b, shift_seed in bs:
        ref = _reference(b, (world, job.n_actions, shift_seed))
        for condition, what, config in conditions(job.family, setup):
            if what is not None and not first.converged:
                continue  # nothing learned to carry
            r = run_trial(job.family, b, ref, config, seed=seed_b, max_steps=setup.max_steps,
                          visit_states=(), tables=carried(job.family, first.tables, what))
            out.append(Outcome("transfer", world, condition, job.family, job.n_actions,
                               job.trial, seed_a, seed_b, shift_seed,
                               first.steps if first.converged else -1, r.steps, r.episodes,
                               r.converged, first.seconds + r.seconds))
    return out


def run_shift_job(job: Job, setup: Setup) -> list[Outcome]:
    a, bs = worlds(job.n_actions, setup, job.trial)
    (world, b, shift_seed), = [w for w in bs if w[0] == "permuted"]
    ref_a = _reference(a, ("A", job.n_actions))
    ref_b = _reference(b, (world, job.n_actions, shift_seed))
    seed_a = seed_of(setup, job.family, job.n_actions, job.trial, 0)
    seed_b = seed_of(setup, job.family, job.n_actions, job.trial, 1)
    out = []
    for condition, config in shift_conditions(job.family, setup):
        first = run_trial(job.family, a, ref_a, config, seed=seed_a, max_steps=setup.max_steps,
                          visit_states=(), after=setup.shift_after, record=True)
        if not first.converged:
            out.append(Outcome("shift", world, condition, job.family, job.n_actions, job.trial,
                               seed_a, seed_b, shift_seed, -1, -1, -1, False, first.seconds))
            continue
        then = run_trial(job.family, b, ref_b, config, seed=seed_b, max_steps=setup.max_steps,
                         visit_states=(), tables=first.tables, after=setup.shift_after,
                         record=True)
        before = first.correct[-setup.shift_after:] if setup.shift_after else first.correct[:0]
        out.append(Outcome("shift", world, condition, job.family, job.n_actions, job.trial,
                           seed_a, seed_b, shift_seed, first.steps, then.steps, then.episodes,
                           then.converged, first.seconds + then.seconds,
                           correct=np.concatenate([before, then.correct])))
    return out


def _run_job(job: Job, setup: Setup) -> list[Outcome]:
    return (run_transfer_job if setup.experiment == "transfer" else run_shift_job)(job, setup)


def plan(families, action_counts, trials: int) -> list[Job]:
    return [Job(f, n, t) for n in action_counts for f in families for t in range(trials)]


def run_all(jobs: list[Job], setup: Setup, workers: int | None = None) -> Iterator[list[Outcome]]:
    """Each job's outcomes as it finishes, over ``workers`` processes (default: every core),
    the slow learners first."""
    order = sorted(jobs, key=lambda j: (j.family == "t", -j.n_actions))
    return pooled(functools.partial(_run_job, setup=setup), order, workers)
