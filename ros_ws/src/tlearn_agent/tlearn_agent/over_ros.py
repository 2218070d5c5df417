"""``scripts/reproduce --over-ros``: the same experiment through the real nodes.

For each (algorithm, number of actions) it starts ``batch_env`` and ``batch_learner`` with
``batch:=K`` (K = trials) as separate processes, and reads ``episode_stats_batch``: copy k of
the env with learner k is trial k. A trial's ``steps`` and ``episodes`` are those at the end
of the first episode after which its policy had converged (the same test as in-process), its
``shift_episode`` the first episode after which it preferred 1 -> 3. The K copies of a node
share one random generator (seeded from the base seed), so a single trial cannot be re-run
alone; the group can.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np
from tlearn_core.experiment.runner import n_from_actions, trial_seed
from tlearn_core.trial import ALGORITHMS, TrialResult


def run_group(algorithm: str, n_actions: int, trials: int, base_seed: int, max_steps: int,
              executor: str = "single", timeout: float = 3600.0, logs: Path | None = None,
              on_progress=None) -> list[TrialResult]:
    """Run ``trials`` copies of one (algorithm, n_actions) group over ROS."""
    import rclpy
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions
    from tlearn_msgs.msg import BatchEpisodeStats, EpisodeStats
    from tlearn_ros import processes, qos

    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; allowed: {', '.join(ALGORITHMS)}")
    n = n_from_actions(n_actions)
    seed = trial_seed(base_seed, algorithm, n_actions, 0) % 2**31  # within the nodes' range
    logs = logs or Path(tempfile.mkdtemp(prefix="tlearn-over-ros-"))
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ns = f"/reproduce_{algorithm}_{n_actions}"
    common = {"batch": trials, "executor": executor}
    steps = np.full(trials, -1, dtype=np.int64)
    episodes = np.full(trials, -1, dtype=np.int64)
    shift = np.full(trials, -1, dtype=np.int64)
    latest = np.zeros(trials, dtype=np.int64)
    last_episode = np.zeros(trials, dtype=np.int64)
    started = time.monotonic()

    def on_stats(msg):
        c = np.asarray(msg.copy, dtype=np.int64)
        if c.size == 0 or c.max() >= trials:
            return
        ep = np.asarray(msg.episode, dtype=np.int64)
        total = np.asarray(msg.total_steps, dtype=np.int64)
        conv = np.array([c == EpisodeStats.CONVERGED for c in msg.policy_converged], dtype=bool)
        pref = np.asarray(msg.prefers_shift, dtype=bool)
        for i in range(c.size):  # in order: the first event of each copy wins
            k = c[i]
            if ep[i] != last_episode[k] + 1:
                raise RuntimeError(
                    f"episode_stats_batch skipped episodes of copy {k} (got {ep[i]} after "
                    f"{last_episode[k]}): the trial's numbers would be wrong")
            latest[k], last_episode[k] = total[i], ep[i]
            if pref[i] and shift[k] < 0:
                shift[k] = ep[i]
            if conv[i] and steps[k] < 0:
                steps[k], episodes[k] = total[i], ep[i]

    # Subscribe first, keeping every report (no report may be lost: a lost first
    # convergence would quietly give a later episode's numbers), then start the learner,
    # wait until its episode_stats_batch publisher is matched, and only then the env. That
    # match is this side's: the learner's writer can match this reader later, after its
    # first reports, which its history (STATS_KEPT) then replays to this transient-local
    # reader.
    # rclpy's signal handlers stay off: a signal is the driver's (scripts/reproduce ends
    # through this function's finally, which stops the nodes)
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = Node("tlearn_reproduce", context=context)
    sub = node.create_subscription(BatchEpisodeStats, f"{ns}/episode_stats_batch", on_stats,
                                   qos.ALL_REPORTS_QOS)
    executor_ = rclpy.executors.SingleThreadedExecutor(context=context)
    executor_.add_node(node)
    shown = 0.0
    procs = []
    try:
        procs.append(processes.start(
            "tlearn_agent", "batch_learner", namespace=ns, env=env,
            log_path=logs / f"{algorithm}_{n_actions}_learner.log",
            params={"algorithm": algorithm, "seed": seed + 1, **common}))
        deadline = time.monotonic() + 60.0
        while sub.get_publisher_count() == 0:
            executor_.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline or procs[0].poll() is not None:
                raise RuntimeError(f"the learner did not come up; logs in {logs}")
        procs.append(processes.start(
            "tlearn_env", "batch_env", namespace=ns, env=env,
            log_path=logs / f"{algorithm}_{n_actions}_env.log",
            params={"model": "balance_beam", "n": n, "seed": seed, **common}))
        while True:
            executor_.spin_once(timeout_sec=0.1)
            done = (steps >= 0) | (latest >= max_steps)
            if on_progress and time.monotonic() - shown >= 0.5:
                shown = time.monotonic()
                on_progress(int(done.sum()), int(latest.sum()))
            if done.all():
                break
            dead = [p for p in procs if p.poll() is not None]
            if dead:
                raise RuntimeError(f"a node exited early (status {dead[0].returncode}); "
                                   f"logs in {logs}")
            if time.monotonic() - started > timeout:
                break
    finally:
        executor_.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        for p in procs:
            processes.stop(p)
    seconds = time.monotonic() - started
    empty = np.zeros((0, 3), dtype=np.int64)
    results = []
    for k in range(trials):
        converged = steps[k] >= 0
        results.append(TrialResult(
            algorithm=algorithm, n_actions=n_actions, trial=k, seed=seed,
            steps=int(steps[k] if converged else latest[k]),
            episodes=int(episodes[k] if converged else last_episode[k]),
            shift_episode=int(shift[k]), converged=bool(converged), seconds=seconds,
            visits=empty, model="balance_beam"))
    return results
