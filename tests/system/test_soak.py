"""A soak test: env_node + t_learner as processes for 20,000 lock-step steps. No step lost or
applied twice (every env_stats report agrees exactly with the learner's EpisodeStats), and the
resident memory of both processes stays flat.

Marked ``soak`` (deselect with ``-m "not soak"``), but part of the normal suite, and no
longer than the 20,000 steps take: measured here (2 cores, n = 4, default executors) at
1,200 to 2,000 steps/s, 11 to 18 s from process start to 20,000 steps, before the step
waiter and the first-action answer, 3,500 steps/s and 7 s after (resident memory flat to
the 0.5 MiB, about 180 MiB each); the bound is about 3x the slower figure, for a loaded
machine.
"""

from __future__ import annotations

import time

import psutil
import pytest
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from ros_helpers import collect, wait_for_the_last_report
from tlearn_msgs.msg import EnvStats, EpisodeStats

STEPS = 20_000
WARM_UP = 5_000
#: Seconds for the 20,000 steps, about 3x the time measured (see the module docstring).
BOUND = 50.0
#: Resident memory may change by this fraction between warm-up and the end.
MEMORY_SLACK = 0.10

DEEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def rss(proc) -> int:
    return psutil.Process(proc.pid).memory_info().rss


@pytest.mark.soak
@pytest.mark.timeout(BOUND + 60)
def test_soak_20000_steps_lose_nothing_and_memory_stays_flat(ros, procs, record_property):
    probe = ros.node("watcher")
    env_stats = collect(probe, EnvStats, "env_stats", DEEP_QOS)
    stats = collect(probe, EpisodeStats, "episode_stats", DEEP_QOS)
    learner = procs.start("tlearn_agent", "t_learner", params={"seed": 11})
    ros.wait_matched(stats.subscription)  # so that episode 1's EpisodeStats is seen too
    env = procs.start("tlearn_env", "env_node", params={"n": 4, "seed": 11})
    started = time.monotonic()

    def reached(steps):
        for proc in (env, learner):
            assert proc.running(), f"{proc.label} died:\n{proc.log()}"
        return stats and stats[-1].total_steps >= steps

    ros.spin_until(lambda: reached(WARM_UP), BOUND, f"{WARM_UP} steps")
    warm = {"env": rss(env), "learner": rss(learner)}
    warm_at = (time.monotonic(), stats[-1].total_steps)
    ros.spin_until(lambda: reached(STEPS), BOUND - (time.monotonic() - started),
                   f"{STEPS} steps (bound {BOUND:g} s)")
    end = {"env": rss(env), "learner": rss(learner)}
    elapsed = time.monotonic() - started
    rate = (stats[-1].total_steps - warm_at[1]) / (time.monotonic() - warm_at[0])
    seen = len(env_stats)
    ros.spin_until(lambda: len(env_stats) > seen, 5.0, "an env_stats report at the end")
    wait_for_the_last_report(ros, stats, env_stats)

    print(f"\nsoak: {stats[-1].total_steps} steps, {stats[-1].episode} episodes in "
          f"{elapsed:.1f} s ({rate:.0f} steps/s after warm-up); RSS warm-up -> end: "
          + ", ".join(f"{k} {warm[k] / 2**20:.1f} -> {end[k] / 2**20:.1f} MiB" for k in warm))
    record_property("soak_seconds", round(elapsed, 1))
    record_property("soak_steps_per_second", round(rate))

    # every episode reported once, in order; steps add up to total_steps
    episodes = [m.episode for m in stats]
    assert episodes == list(range(1, len(episodes) + 1)), \
        f"EpisodeStats missing or repeated: {len(episodes)} for episodes 1..{episodes[-1]}"
    total = 0
    totals = {0: 0}
    for m in stats:
        total += m.steps
        assert m.total_steps == total, (m.episode, m.total_steps, total)
        totals[m.episode] = total
    assert all(m.ignored_observations == 0 for m in stats), stats[-1]

    # every env_stats report: applied_steps at (E, s) = total_steps(E - 1) + s
    checked = 0
    for report in env_stats:
        assert report.episodes_started == report.episode, report
        if report.episode - 1 in totals:
            assert report.applied_steps == totals[report.episode - 1] + report.step, \
                f"env at episode {report.episode} step {report.step} applied " \
                f"{report.applied_steps}; the learner took {totals[report.episode - 1]} + " \
                f"{report.step}"
            checked += 1
    last = env_stats[-1]
    # env_stats comes once a second and the run takes a few seconds: some reports to check
    assert checked >= 3 and last.episode - 1 in totals and last.applied_steps >= STEPS
    ignored = dict(zip(last.ignored_kinds, last.ignored_counts))
    assert set(ignored) <= {"stale"}, ignored

    for name in warm:
        change = (end[name] - warm[name]) / warm[name]
        assert abs(change) <= MEMORY_SLACK, \
            f"{name} RSS went from {warm[name] / 2**20:.1f} to {end[name] / 2**20:.1f} MiB " \
            f"({change:+.1%}) between {WARM_UP} and {STEPS} steps"
