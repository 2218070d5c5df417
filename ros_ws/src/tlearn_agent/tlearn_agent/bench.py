"""``scripts/bench``: how fast the loop runs, measured in one run on one machine.

- the ceiling: an rclpy ping-pong between two processes (Observation out, Action back,
  the loop's QoS and executor), in round trips a second: spun as the nodes spin (the
  StepWaiter with the default busy_wait, for the single-threaded executor), and with the
  executor alone (plain rclpy);
- the env <-> learner lock-step loop for T and for Q as separate processes, as they run by
  default (steps a second), its ratio to both ceilings, and T with a goal_state subscriber
  (its share of T's speed without one);
- the batched loop (env and T-learner with batch:=50, 101 actions), transitions a second;
- our own code per step: the env's and the learners' callbacks in one process, no transport;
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
                              "--executor", executor_name,
                              *(["--like-nodes"] if like_nodes else [])],
                             start_new_session=True)
    context, node = _context_node("bench_ping")
    try:
        pub = node.create_publisher(Observation, "ping", ros_io.STEP_QOS)
        count = [0]
        template = ros_io.obs_to_msg(Obs(1, 0, 1), node)

        def on_pong(msg: Action) -> None:
            if msg.step != template.step:
                return  # the answer to a re-sent ping
            count[0] += 1
            template.step = count[0]
            pub.publish(template)

        seen = [-1]

        def resend_if_stalled() -> None:
            # the first ping can be lost while discovery completes on the other side
            if seen[0] == count[0]:
                pub.publish(template)
            seen[0] = count[0]

        node.create_timer(0.5, resend_if_stalled)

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


def _measure(seconds: float, procs, listen: tuple = ()) -> np.ndarray:
    """Applied steps and episodes a second of the env in ``procs``, from its ``env_stats``
    reports (once a second: a monitor that wakes up for every episode would take CPU from
    the loop it measures), between the first report after a 1 s warm-up and the last one
    within ``seconds``, by the reports' stamps. Also subscribes to each (type, topic) in
    ``listen``, as a downstream user would."""
    from tlearn_env import ros_io
    from tlearn_msgs.msg import EnvStats

    context, node = _context_node("bench_monitor")
    reports: list[tuple[float, int, int]] = []

    def on_stats(m: EnvStats) -> None:
        stamp = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
        reports.append((stamp, m.applied_steps, m.episodes_started))

    node.create_subscription(EnvStats, "env_stats", on_stats, ros_io.STEP_QOS)
    for other_type, other_topic in listen:  # served like a skill controller's
        ros_io.step_subscription(node, node.create_subscription(
            other_type, other_topic, lambda m: None, ros_io.STEP_QOS))
    marks = []  # how many reports had come at the start and at the end of the measurement

    def mark() -> int:
        marks.append(len(reports))
        return 0

    try:
        if _rate(node, "single", mark, seconds,
                 ready=lambda: reports and reports[-1][1] > 0) is None:
            raise RuntimeError("no steps in env_stats within 30 s; see the node logs")
        dead = [p.returncode for p in procs if p.poll() is not None]
        if dead:
            raise RuntimeError(f"a node exited during the measurement: {dead}")
        window = reports[marks[0]:marks[1]]
        if len(window) < 2:
            raise RuntimeError(f"{len(window)} env_stats reports in {seconds:g} s; want 2 or "
                               "more (--seconds 3 or longer)")
        (t0, s0, e0), (t1, s1, e1) = window[0], window[-1]
        return np.array([(s1 - s0) / (t1 - t0), (e1 - e0) / (t1 - t0)])
    finally:
        node.destroy_node()
        import rclpy
        rclpy.try_shutdown(context=context)


def _pair(learner: str, executor_name: str, seconds: float, logs: Path, env_params: dict,
          learner_params: dict, listen: tuple = ()) -> np.ndarray:
    """Start env_node and ``learner`` as processes, ``_measure`` them, stop them."""
    from tlearn_env import processes

    common = {"executor": executor_name, "seed": 1}
    tag = "_".join(f"{k}{v}" for k, v in learner_params.items())
    procs = [processes.start("tlearn_env", "env_node", params={**common, **env_params},
                             log_path=logs / f"env_{learner}{tag}.log"),
             processes.start("tlearn_agent", learner, params={**common, **learner_params},
                             log_path=logs / f"{learner}{tag}.log")]
    try:
        return _measure(seconds, procs, listen)
    finally:
        for p in procs:
            processes.stop(p)


def lockstep(learner: str, executor_name: str, seconds: float, n: int, logs: Path,
             learner_params: dict | None = None, goals: bool = False) -> np.ndarray:
    """Steps and episodes a second of env_node + ``learner`` as two processes, with their
    default parameters (with a subscriber on ``goal_state`` if ``goals``: the T-learner
    publishes it only when someone listens)."""
    from tlearn_msgs.msg import GoalState

    return _pair(learner, executor_name, seconds, logs, {"n": n}, learner_params or {},
                 ((GoalState, "goal_state"),) if goals else ())


def batched(executor_name: str, seconds: float, logs: Path) -> float:
    """Transitions a second of env_node + t_learner with batch:=50 on 101 actions."""
    params = {"batch": BATCH}
    return float(_pair("t_learner", executor_name, seconds, logs, {"n": 50, **params},
                       params)[0])


def callback_costs(n: int, steps: int = 20_000) -> dict[str, float]:
    """Microseconds a step of our own code: the env node's answer callback and each
    learner node's observation callback, in one process with no transport between them
    (each message handed to the other's callback; publishing to topics nobody subscribes
    to). Medians of 5 blocks of ``steps // 5`` steps."""
    import rclpy
    from tlearn_env.env_node import EnvNode

    from .q_learner_node import QLearnerNode
    from .t_learner_node import TLearnerNode

    out = {}
    for name, learner_class in (("t_learner", TLearnerNode), ("q_learner", QLearnerNode)):
        context = rclpy.Context()
        rclpy.init(context=context, args=["--ros-args", "-p", f"n:={n}", "-p", "seed:=1",
                                          "--log-level", "warn"])
        env, learner = EnvNode(context=context), learner_class(context=context)
        try:
            learner._on_spec(env.spec)
            last = {}
            for key, pub in (("obs", env.obs_pub), ("action", learner.action_pub)):
                def keep(msg, key=key, publish=pub.publish):
                    last[key] = msg
                    publish(msg)
                pub.publish = keep
            env._publish(resend=True)
            blocks = {"env": [], name: []}
            for _ in range(5):
                spent = {"env": 0.0, name: 0.0}
                for _ in range(steps // 5):
                    t0 = time.perf_counter()
                    learner._on_observation(last["obs"])
                    t1 = time.perf_counter()
                    env._on_action(last["action"])
                    spent[name] += t1 - t0
                    spent["env"] += time.perf_counter() - t1
                for key, total in spent.items():
                    blocks[key].append(total / (steps // 5) * 1e6)
            out[name] = float(np.median(blocks[name]))
            out.setdefault("env", float(np.median(blocks["env"])))
        finally:
            learner.destroy_node()
            env.destroy_node()
            rclpy.try_shutdown(context=context)
    return out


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
        "t_learner", ex, sec, n, logs)
    one["lockstep_t_goal_steps_per_s"] = lockstep("t_learner", ex, sec, n, logs, goals=True)[0]
    one["lockstep_q_steps_per_s"] = lockstep("q_learner", ex, sec, n, logs)[0]
    for name in ("", "t_goal_", "q_"):
        for ceiling, suffix in (("pingpong_rt_per_s", ""),
                                ("pingpong_raw_rclpy_rt_per_s", "raw_rclpy_")):
            one[f"lockstep_{name}to_{suffix}pingpong_ratio"] = (
                one[f"lockstep_{name}steps_per_s"] / one[ceiling])
    one["goal_state_speed_ratio"] = (one["lockstep_t_goal_steps_per_s"]
                                     / one["lockstep_steps_per_s"])
    print(f"  round {number}: ping-pong {one['pingpong_rt_per_s']:,.0f} "
          f"(plain rclpy {one['pingpong_raw_rclpy_rt_per_s']:,.0f}) round trips/s; T "
          f"{one['lockstep_steps_per_s']:,.0f}, T with a goal_state subscriber "
          f"{one['lockstep_t_goal_steps_per_s']:,.0f}, Q {one['lockstep_q_steps_per_s']:,.0f} "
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
                       ("lockstep_t_goal_steps_per_s", "  T, goal_state listened"),
                       ("lockstep_q_steps_per_s", "lock-step env + Q")):
        name = key[len("lockstep_"):-len("steps_per_s")]
        print(f"  {label:<24} {r[key]:10,.0f} steps/s "
              f"({r[f'lockstep_{name}to_pingpong_ratio']:.2f} of the ceiling, "
              f"{r[f'lockstep_{name}to_raw_rclpy_pingpong_ratio']:.2f} of plain rclpy)",
              flush=True)
    print(f"  goal_state subscriber: T at {r['goal_state_speed_ratio']:.2f} of its speed without",
          flush=True)
    costs = callback_costs(args.n)
    for name, us in costs.items():
        r[f"callback_{name}_us_per_step"] = us
        print(f"  our code per step, {name:<10} {us:6.1f} us (in one process, no transport)",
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
