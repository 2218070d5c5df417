"""``scripts/bench``: how fast the loop runs, measured in one run on one machine.

- the ceiling: an rclpy ping-pong between two processes (Observation out, Action back,
  the loop's QoS and executor), in round trips a second: spun as the nodes spin (the
  StepWaiter with the default busy_wait, for the single-threaded executor), and with the
  executor alone (plain rclpy);
- the env <-> learner lock-step loop for T (with a goal_state subscriber) and for Q as
  separate processes (steps a second), its ratio to both ceilings, and T without goal_state;
- the batched loop (env and T-learner with batch:=50, 101 actions), transitions a second;
- the in-process core: steps a second of the compiled trial loop per learner, and the wall
  time of ``scripts/reproduce --actions 101 --trials 50``.

A benchmark, not a test: it asserts nothing. Discovery stays on this host.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

BATCH = 50


def _context_node(name: str):
    import rclpy
    from rclpy.node import Node

    context = rclpy.Context()
    rclpy.init(context=context)
    return context, Node(name, context=context)


def _rate(node, executor_name: str, count, seconds: float, ready=lambda: True,
          on_ready=lambda: None, busy_wait: float = 0.0, patience: float = 30.0):
    """Spin ``node`` once, as the nodes spin (``ros_io.spin``), through three phases: until
    ``ready()`` (then ``on_ready()``; at most ``patience`` s), a 1 s warm-up, ``seconds`` of
    measurement. Returns the rate of the running total ``count()``, or None if never ready.
    (One spin throughout: an EventsExecutor misses what arrives while no node is added.)"""
    from tlearn_env import ros_io

    phase = {"name": "ready", "until": time.monotonic() + patience}
    marks = {}

    def stopping() -> bool:
        now = time.monotonic()
        if phase["name"] == "ready":
            if ready():
                on_ready()
                phase.update(name="warm", until=now + 1.0)
            return now > phase["until"]
        if now < phase["until"]:
            return False
        if phase["name"] == "warm":
            marks["start"] = (now, count())
            phase.update(name="measure", until=now + seconds)
            return False
        marks["end"] = (now, count())
        return True

    ros_io.spin(node, executor_name, stopping, busy_wait)
    if "end" not in marks:
        return None
    (t0, n0), (t1, n1) = marks["start"], marks["end"]
    return (n1 - n0) / (t1 - t0)


def _busy_wait(like_nodes: bool) -> float:
    from tlearn_env import ros_io

    return ros_io.BUSY_WAIT_DEFAULT if like_nodes else 0.0


def pong(executor_name: str, like_nodes: bool) -> int:
    """The child of the ping-pong: answers each ``ping`` Observation with a ``pong`` Action."""
    import rclpy
    from tlearn_env import ros_io
    from tlearn_msgs.msg import Action, Observation

    rclpy.init()
    node = rclpy.create_node("bench_pong")
    pub = node.create_publisher(Action, "pong", ros_io.STEP_QOS)

    def on_ping(msg: Observation) -> None:
        answer = Action()
        answer.episode, answer.step, answer.action = msg.episode, msg.step, 0
        answer.agent = "bench_pong"
        pub.publish(answer)

    sub = node.create_subscription(Observation, "ping", on_ping, ros_io.STEP_QOS)
    if like_nodes:
        ros_io.step_subscription(node, sub)
    try:
        ros_io.spin(node, executor_name, busy_wait=_busy_wait(like_nodes))
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def pingpong(executor_name: str, seconds: float, like_nodes: bool = True) -> float:
    """Round trips a second between this process and a ``pong`` child. ``like_nodes``: both
    spun as the nodes are, by ``ros_io.spin`` with their subscriptions served by the
    StepWaiter (single-threaded executor) with the nodes' default ``busy_wait``; else by
    the executor alone, plain rclpy."""
    from tlearn_env import ros_io
    from tlearn_env.lockstep import Obs
    from tlearn_msgs.msg import Action, Observation

    child = subprocess.Popen([sys.executable, "-m", "tlearn_agent.bench", "--pong",
                              "--executor", executor_name, *(["--like-nodes"] if like_nodes else [])],
                             start_new_session=True)
    context, node = _context_node("bench_ping")
    try:
        pub = node.create_publisher(Observation, "ping", ros_io.STEP_QOS)
        count = [0]
        template = ros_io.obs_to_msg(Obs(1, 0, 1), node)

        def on_pong(msg: Action) -> None:
            count[0] += 1
            template.step = count[0]
            pub.publish(template)

        sub = node.create_subscription(Action, "pong", on_pong, ros_io.STEP_QOS)
        if like_nodes:
            ros_io.step_subscription(node, sub)
        busy = _busy_wait(like_nodes)

        rate = _rate(node, executor_name, lambda: count[0], seconds,
                     ready=lambda: pub.get_subscription_count() and sub.get_publisher_count(),
                     on_ready=lambda: pub.publish(template), busy_wait=busy)
        if rate is None:
            raise RuntimeError("the ping-pong child did not answer within 30 s")
        return rate
    finally:
        node.destroy_node()
        import rclpy
        rclpy.try_shutdown(context=context)
        child.terminate()
        child.wait(10)


def _measure(topic_type, topic: str, count_of, seconds: float, procs,
             listen: tuple = ()) -> float:
    """Rates of the counters ``count_of(msg)`` (running totals: steps, episodes) on ``topic``;
    also subscribes
    to each (type, topic) in ``listen``, as a downstream user would."""
    from tlearn_env import ros_io

    context, node = _context_node("bench_monitor")
    latest = [np.zeros(2)]
    ros_io.step_subscription(node, node.create_subscription(
        topic_type, topic, lambda m: latest.__setitem__(0, np.asarray(count_of(m), dtype=float)),
        ros_io.STEP_QOS))
    for other_type, other_topic in listen:  # served like a skill controller's
        ros_io.step_subscription(node, node.create_subscription(
            other_type, other_topic, lambda m: None, ros_io.STEP_QOS))
    try:
        rate = _rate(node, "single", lambda: latest[0], seconds, ready=lambda: latest[0][0] > 0)
        if rate is None:
            raise RuntimeError(f"nothing on {topic} within 30 s; see the node logs")
        dead = [p.returncode for p in procs if p.poll() is not None]
        if dead:
            raise RuntimeError(f"a node exited during the measurement: {dead}")
        return rate
    finally:
        node.destroy_node()
        import rclpy
        rclpy.try_shutdown(context=context)


def lockstep(learner: str, executor_name: str, seconds: float, n: int, logs: Path,
             learner_params: dict | None = None, goals: bool = False) -> np.ndarray:
    """Steps and episodes a second of env_node + ``learner`` as two processes, with their
    default parameters (with a subscriber on ``goal_state`` if ``goals``: the T-learner
    publishes it only when someone listens)."""
    from tlearn_env import processes
    from tlearn_msgs.msg import EpisodeStats, GoalState

    common = {"executor": executor_name, "seed": 1}
    procs = [processes.start("tlearn_env", "env_node", params={"n": n, **common},
                             log_path=logs / f"env_{learner}.log"),
             processes.start("tlearn_agent", learner, params={**common, **(learner_params or {})},
                             log_path=logs / f"{learner}.log")]
    try:
        return _measure(EpisodeStats, "episode_stats", lambda m: (m.total_steps, m.episode),
                        seconds, procs,
                        ((GoalState, "goal_state"),) if goals else ())
    finally:
        for p in procs:
            processes.stop(p)


def batched(executor_name: str, seconds: float, logs: Path) -> float:
    """Transitions a second of env_node + t_learner with batch:=50 on 101 actions."""
    from tlearn_env import processes
    from tlearn_msgs.msg import BatchEpisodeStats

    common = {"executor": executor_name, "seed": 1, "batch": BATCH}
    procs = [processes.start("tlearn_env", "env_node", params={"n": 50, **common},
                             log_path=logs / "env_batch.log"),
             processes.start("tlearn_agent", "t_learner", params=common,
                             log_path=logs / "t_learner_batch.log")]
    totals = np.zeros(BATCH, dtype=np.int64)

    def running_total(msg) -> int:
        totals[np.asarray(msg.copy, dtype=np.int64)] = np.asarray(msg.total_steps)
        return int(totals.sum()), 0

    try:
        return _measure(BatchEpisodeStats, "episode_stats_batch", running_total, seconds,
                        procs)[0]
    finally:
        for p in procs:
            processes.stop(p)


def core_speed(seconds: float) -> dict[str, float]:
    """Steps a second of the compiled trial loop, per learner, on 101 actions."""
    from tlearn_env.models import balance_beam, solve

    from .core import run_trial

    mdp = balance_beam(50)
    solution = solve(mdp)
    out = {}
    for algorithm in ("t", "q", "dyna", "td0"):
        run_trial(algorithm, mdp, solution, seed=0, max_steps=10)  # compile
        steps, spent, seed = 0, 0.0, 0
        while spent < seconds / 4:
            r = run_trial(algorithm, mdp, solution, seed=seed, max_steps=200_000)
            steps, spent, seed = steps + r.steps, spent + r.seconds, seed + 1
        out[algorithm] = steps / spent
    return out


def reproduce_seconds() -> float:
    from .experiment import reproduce

    with tempfile.TemporaryDirectory() as out:
        start = time.monotonic()
        reproduce.main(["--actions", "101", "--trials", "50", "--out", out, "--no-figures"])
        return time.monotonic() - start


def loop_round(ex: str, sec: float, n: int, logs: Path, number: int) -> dict:
    """One round of the cross-process measurements, back to back, with the ratios within
    the round (the machine's speed drifts between rounds)."""
    one = {"pingpong_rt_per_s": pingpong(ex, sec),
           "pingpong_raw_rclpy_rt_per_s": pingpong(ex, sec, like_nodes=False)}
    one["lockstep_steps_per_s"], one["lockstep_episodes_per_s"] = lockstep(
        "t_learner", ex, sec, n, logs, goals=True)
    one["lockstep_t_no_goal_steps_per_s"] = lockstep("t_learner", ex, sec, n, logs,
                                                     {"publish_goals": False})[0]
    one["lockstep_q_steps_per_s"] = lockstep("q_learner", ex, sec, n, logs)[0]
    for name in ("", "t_no_goal_", "q_"):
        for ceiling, suffix in (("pingpong_rt_per_s", ""),
                                ("pingpong_raw_rclpy_rt_per_s", "raw_rclpy_")):
            one[f"lockstep_{name}to_{suffix}pingpong_ratio"] = (
                one[f"lockstep_{name}steps_per_s"] / one[ceiling])
    one["goal_state_speed_ratio"] = (one["lockstep_steps_per_s"]
                                     / one["lockstep_t_no_goal_steps_per_s"])
    print(f"  round {number}: ping-pong {one['pingpong_rt_per_s']:,.0f} "
          f"(plain rclpy {one['pingpong_raw_rclpy_rt_per_s']:,.0f}) round trips/s; T "
          f"{one['lockstep_steps_per_s']:,.0f}, T without goal_state "
          f"{one['lockstep_t_no_goal_steps_per_s']:,.0f}, Q {one['lockstep_q_steps_per_s']:,.0f} "
          "steps/s", flush=True)
    return one


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="scripts/bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", type=Path, help="write the figures to this file")
    p.add_argument("--executor", default="single", choices=("single", "events"))
    p.add_argument("--seconds", type=float, default=5.0, help="length of each measurement")
    p.add_argument("--n", type=int, default=4, help="balance beam size of the lock-step runs")
    p.add_argument("--repeat", type=int, default=3,
                   help="rounds of the cross-process measurements (medians are reported)")
    p.add_argument("--skip-reproduce", action="store_true",
                   help="do not time the 101-action reproduction")
    p.add_argument("--pong", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--like-nodes", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.repeat < 1 or args.seconds <= 0:
        p.error("--repeat must be >= 1 and --seconds > 0")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if args.pong:
        return pong(args.executor, args.like_nodes)
    from tlearn_env import ros_io

    logs = Path(tempfile.mkdtemp(prefix="tlearn-bench-"))
    ex, sec = args.executor, args.seconds
    print(f"measuring with the {ex} executor, {sec:g} s each (node logs in {logs})", flush=True)
    r: dict = {"executor": ex, "seconds_per_measurement": sec,
               "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                           "processor": platform.processor() or platform.machine()}}
    r["busy_wait"] = ros_io.BUSY_WAIT_DEFAULT if ex == "single" else 0.0
    r["repeats"] = args.repeat
    rounds = [loop_round(ex, sec, args.n, logs, i + 1) for i in range(args.repeat)]
    r["rounds"] = rounds
    for key in rounds[0]:  # medians over the rounds; ratios within each round first
        r[key] = float(np.median([one[key] for one in rounds]))
    print(f"  medians of {args.repeat} rounds:")
    print(f"  ping-pong ceiling        {r['pingpong_rt_per_s']:10,.0f} round trips/s "
          "(spun as the nodes spin)", flush=True)
    print(f"  ping-pong, plain rclpy   {r['pingpong_raw_rclpy_rt_per_s']:10,.0f} round trips/s "
          "(the executor alone)", flush=True)
    for key, label in (("lockstep_steps_per_s", "lock-step env + T"),
                       ("lockstep_t_no_goal_steps_per_s", "  T without goal_state"),
                       ("lockstep_q_steps_per_s", "lock-step env + Q")):
        name = key[len("lockstep_"):-len("steps_per_s")]
        print(f"  {label:<24} {r[key]:10,.0f} steps/s "
              f"({r[f'lockstep_{name}to_pingpong_ratio']:.2f} of the ceiling, "
              f"{r[f'lockstep_{name}to_raw_rclpy_pingpong_ratio']:.2f} of plain rclpy)",
              flush=True)
    print(f"  goal_state subscriber: T at {r['goal_state_speed_ratio']:.2f} of its speed without",
          flush=True)
    r["batched_transitions_per_s"] = batched(ex, sec, logs)
    print(f"  batched, K={BATCH}, 101 actions {r['batched_transitions_per_s']:8,.0f} "
          "transitions/s", flush=True)
    core = core_speed(sec)
    for algorithm, rate in core.items():
        r[f"core_{algorithm}_steps_per_s"] = rate
        print(f"  core {algorithm:<19} {rate:10,.0f} steps/s (compiled trial loop)", flush=True)
    if not args.skip_reproduce:
        r["reproduce_101_seconds"] = reproduce_seconds()
        print(f"  reproduce 101 x 50 (T+Q)  {r['reproduce_101_seconds']:9.1f} s", flush=True)
    if args.json:
        from .core.storage import write_text

        write_text(args.json, json.dumps(r, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
