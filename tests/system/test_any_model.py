"""Any discrete MDP through the same nodes (issue 16), the installed executables as separate
processes: ``env_node -p model:=gymnasium:...`` with a t_learner and a q_learner in two
namespaces learns until ``episode_stats`` say policy_converged "true", judged against the
env's own convergence_reference (the learners know no model); the gridworld of 10,000
states from an entry point of the tests (tests/support/gridworld.py) runs with the
t_learner's resident memory under 300 MB.

Seeds are fixed on every node, so each run takes the same episodes to converge; only the
wall time varies. The bounds are generous (several times the times measured on the 2-core
development machine, printed by each test); each test stops every process it started.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from ros_helpers import assert_judged_once_referenced, collect
from tlearn_core.learners import TLearner
from tlearn_msgs.msg import EnvSpec, EpisodeStats
from tlearn_ros import qos

SUPPORT = Path(__file__).resolve().parents[1] / "support"
FROZEN_8X8 = {"map_name": "8x8", "is_slippery": False}
#: The t_learner's resident memory on the gridworld stays under this (the issue's bound).
MAX_RSS = 300 * 2**20


def start_pair(procs, namespace: str, learner: str, model: str, model_kwargs: dict | None,
               seed: int, env: dict | None = None, **learner_params):
    """env_node with ``model`` and a learner in ``/namespace``."""
    params = {"model": model, "seed": seed}
    if model_kwargs:
        params["model_kwargs"] = json.dumps(model_kwargs)  # -p model_kwargs:={...}
    procs.start("tlearn_env", "env_node", namespace=f"/{namespace}", params=params, env=env)
    return procs.start("tlearn_agent", learner, namespace=f"/{namespace}",
                       params={"seed": seed, **learner_params}, env=env)


def converge_both(ros, procs, model: str, model_kwargs: dict | None, bound: float,
                  record_property, learners: dict) -> dict[str, EpisodeStats]:
    """A t_learner and a q_learner (``learners``: namespace -> (executable, seed, params)),
    each with its own env (of the same seed) in its own namespace, until both report
    policy_converged "true" (within ``bound`` seconds); returns their first such report.
    Prints how long each took."""
    probe = ros.node("watcher")
    stats = {ns: collect(probe, EpisodeStats, f"/{ns}/episode_stats", qos.RECORD_QOS)
             for ns in learners}
    started = time.monotonic()
    for ns, (executable, seed, params) in learners.items():
        start_pair(procs, ns, executable, model, model_kwargs, seed, **params)
    first: dict[str, EpisodeStats] = {}
    took: dict[str, float] = {}

    def both():
        for proc in procs.started:
            assert proc.running(), f"{proc.label} died:\n{proc.log()}"
        for ns, received in stats.items():
            if ns not in first:
                hit = next((m for m in received
                            if m.policy_converged == EpisodeStats.CONVERGED), None)
                if hit is not None:
                    first[ns], took[ns] = hit, time.monotonic() - started
        return len(first) == len(learners)

    ros.spin_until(both, bound, f"t_learner and q_learner on {model} to report "
                                f"policy_converged 'true' (bound {bound:g} s)")
    for ns, m in first.items():
        print(f"\n{model} {json.dumps(model_kwargs or {})}: {learners[ns][0]} converged after "
              f"{took[ns]:.1f} s, episode {m.episode}, {m.total_steps} steps")
        record_property(f"{ns}_seconds_to_converge", round(took[ns], 1))
        record_property(f"{ns}_steps_to_converge", m.total_steps)
        # judged from when the latched reference came (the first short episodes may end
        # before it does: "unknown" then), and never "unknown" after
        assert_judged_once_referenced(stats[ns])
    return first


#: The learners' settings for the sparse rewards of FrozenLake (reward 1 at the goal, 0
#: elsewhere) and Taxi. With the defaults neither T nor Q converged within 2,000,000 steps on
#: the 8x8 map (in-process, seed 1): every state on every shortest path is a check state,
#: and epsilon 0.1 with Q starting at 0 rarely explores them all. Greedy T-learning explores
#: more with epsilon 0.5 and, the map being deterministic, learns at once with alpha 1;
#: Q-learning explores by an optimistic start. Seeds picked in-process (the lock-step run is
#: the same over ROS): FrozenLake t seed 5 about 150,000 steps, q seed 1 about 4,600; Taxi
#: t seed 3 about 82,000, q seed 1 about 78,000.
FROZEN_LEARNERS = {"t": ("t_learner", 5, {"epsilon": 0.5, "alpha": 1.0}),
                   "q": ("q_learner", 1, {"q_init": 1.0})}
TAXI_LEARNERS = {"t": ("t_learner", 3, {"epsilon": 0.5, "alpha": 1.0}),
                 "q": ("q_learner", 1, {"q_init": 20.0, "alpha": 1.0})}


@pytest.mark.timeout(600)
def test_frozen_lake_8x8_t_and_q_converge_per_the_envs_reference(ros, procs, record_property):
    probe = ros.node("spec_probe")
    specs = collect(probe, EnvSpec, "/t/env_spec", qos.LATCHED_QOS)
    converge_both(ros, procs, "gymnasium:FrozenLake-v1", FROZEN_8X8, 500.0, record_property,
                  FROZEN_LEARNERS)
    spec = ros.spin_until(lambda: specs and specs[-1], 10.0, "the env_spec")
    assert (spec.n_states, spec.n_actions, spec.start_state) == (64, 4, 1)
    assert spec.max_episode_steps == 100 and spec.accepts_first_action
    assert spec.state_labels[0].endswith("S") and spec.state_labels[63].endswith("G")


@pytest.mark.timeout(900)
def test_taxi_t_and_q_converge_per_the_envs_reference(ros, procs, record_property):
    probe = ros.node("spec_probe")
    specs = collect(probe, EnvSpec, "/q/env_spec", qos.LATCHED_QOS)
    converge_both(ros, procs, "gymnasium:Taxi-v4", None, 800.0, record_property,
                  TAXI_LEARNERS)
    spec = ros.spin_until(lambda: specs and specs[-1], 10.0, "the env_spec")
    assert (spec.n_states, spec.n_actions) == (500, 6)
    assert spec.start_state == -1 and not spec.accepts_first_action
    assert len(spec.start_states) == len(spec.start_probabilities) > 1
    assert abs(sum(spec.start_probabilities) - 1.0) < 1e-9
    assert spec.max_episode_steps == 200


def _warm_learner_code() -> None:
    """The t_learner's compiled functions, compiled here first into numba's on-disk cache
    (the argument types do not depend on the sizes), so the node's memory measured below is
    the learner's, not the compiler's: compiling on a cold cache holds some 150 MB more."""
    learner = TLearner(4, 4)
    learner.step(1, 0, 2, 0.0, False)
    learner.end_and_start(2, 0, 3, 1.0, 1)
    learner.goal_row(1)
    learner.converged_on(np.zeros((5, 4), dtype=bool), np.array([1]))


@pytest.mark.timeout(300)
def test_gridworld_over_ros_learns_within_300_mb(ros, procs):
    """model:=gridworld:gridworld (an entry point on the env's PYTHONPATH): 100 x 100 cells,
    10,000 states, episodes cut after 2,000 steps. The t_learner learns from every step
    (its episode_stats count them, cut episodes reported truncated) and its resident memory
    stays under 300 MB after thousands of steps (dense T-tables would take 800 MB)."""
    _warm_learner_code()
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(SUPPORT), env.get("PYTHONPATH")) if p)
    probe = ros.node("watcher")
    stats = collect(probe, EpisodeStats, "/grid/episode_stats", qos.RECORD_QOS)
    specs = collect(probe, EnvSpec, "/grid/env_spec", qos.LATCHED_QOS)
    learner = start_pair(procs, "grid", "t_learner", "gridworld:gridworld", None, 1, env=env)
    spec = ros.spin_until(lambda: specs and specs[-1], 120.0, "the gridworld's env_spec")
    assert (spec.n_states, spec.n_actions, spec.max_episode_steps) == (10_000, 4, 2000)
    rss = psutil.Process(learner.pid)
    peak = 0

    def far_enough():
        nonlocal peak
        for proc in procs.started:
            assert proc.running(), f"{proc.label} died:\n{proc.log()}"
        peak = max(peak, rss.memory_info().rss)
        return len(stats) >= 3 and stats[-1].total_steps >= 6000

    ros.spin_until(far_enough, 240.0, "3 episodes and 6,000 steps")
    last = stats[-1]
    print(f"\ngridworld over ROS: {last.total_steps} steps, {last.episode} episodes; "
          f"t_learner peak RSS {peak / 2**20:.0f} MB")
    assert peak < MAX_RSS, f"t_learner took {peak / 2**20:.0f} MB"
    for m in stats:
        assert m.truncated == (m.final_state != 10_000), m
        assert m.steps == 2000 if m.truncated else 1 <= m.steps <= 2000, m
        assert m.policy_converged in (EpisodeStats.CONVERGED, EpisodeStats.NOT_CONVERGED)
