"""``scripts/bench``: how fast the loop runs, measured in one run on one machine.

- the ceiling: an rclpy ping-pong between two processes (Observation out, Action back,
  the loop's QoS and executor), in round trips a second: spun as the nodes spin (the
  StepWaiter with the default busy_wait, for the single-threaded executor), and with the
  executor alone (plain rclpy);
- the env <-> learner lock-step loop for T and for Q as separate processes, as they run by
  default (steps a second), its ratio to both ceilings, and T with a goal_state subscriber
  in a process of its own (T's speed with it, as a share of T's speed without);
- the batched loop (env and T-learner with batch:=50, 101 actions), transitions a second;
- our own code per step: the env's and the learners' callbacks in one process, no transport;
- the in-process core: steps a second of the compiled trial loop per learner, and the wall
  time of ``scripts/reproduce --actions 101 --trials 50``.

The ping-pongs and the loops are measured interleaved: all of their processes start at once,
each pair in its own namespace, and in each round every pair runs in turn while the others
are paused (the env's ``paused`` parameter; the bench's ping has one too). A round's ratios
thus come from measurements seconds apart; the medians over the rounds are reported. Each
pair's two processes are pinned to the first two CPUs, one each (``--no-pin``: not), so that
the ceiling and the loops run with the same placement.

A benchmark, not a test: it asserts nothing. Discovery stays on this host.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

BATCH = 50
#: Seconds of each measurement that runs alone (the batched loop, the in-process core).
ALONE_SECONDS = 5.0


def _context_node(name: str):
    import rclpy
    from rclpy.node import Node

    context = rclpy.Context()
    rclpy.init(context=context)
    return context, Node(name, context=context)


def _bench_node(name: str, executor_name: str, like_nodes: bool, work) -> int:
    """Main of a ping-pong child, run like the nodes (``node_main.run``): ``work(node)`` makes
    its topics."""
    from rclpy.node import Node
    from tlearn_ros import node_main, parameters

    def make() -> Node:
        node = Node(name)
        node.executor_name = executor_name
        node.busy_wait = parameters.BUSY_WAIT_DEFAULT if like_nodes else 0.0  # spun as nodes are
        work(node)
        return node

    return node_main.run(make)


def pong(executor_name: str, like_nodes: bool) -> int:
    """One side of the ping-pong: answers each ``ping`` Observation with a ``pong`` Action."""
    from tlearn_msgs.msg import Action, Observation
    from tlearn_ros import qos, spinning

    def work(node) -> None:
        pub = node.create_publisher(Action, "pong", qos.STEP_QOS)

        def on_ping(msg: Observation) -> None:
            answer = Action()
            answer.episode, answer.step, answer.action = msg.episode, msg.step, 0
            answer.agent = "bench_pong"
            pub.publish(answer)

        sub = node.create_subscription(Observation, "ping", on_ping, qos.STEP_QOS)
        if like_nodes:
            spinning.step_subscription(node, sub)

    return _bench_node("bench_pong", executor_name, like_nodes, work)


def ping(executor_name: str, like_nodes: bool) -> int:
    """The other side: sends the next ``ping`` on each ``pong`` and reports its round trips
    on ``env_stats`` (as ``applied_steps``) every ``STATS_PERIOD`` s, as an env reports its
    steps, so both kinds of pair are measured alike."""
    from tlearn_core.lockstep import Obs
    from tlearn_msgs.msg import Action, EnvStats, Observation
    from tlearn_ros import messages, qos, spinning

    def work(node) -> None:
        pub = node.create_publisher(Observation, "ping", qos.STEP_QOS)
        stats_pub = node.create_publisher(EnvStats, "env_stats", qos.STEP_QOS)
        count = [0]
        template = messages.obs_to_msg(Obs(1, 0, 1), node)

        paused = [False]  # the env's "paused": the next ping is held while true
        timers = []  # rest while paused, as the env's do

        def on_pong(msg: Action) -> None:
            if msg.step != template.step:
                return  # the answer to a re-sent ping
            count[0] += 1
            template.step = count[0]
            if not paused[0]:
                pub.publish(template)

        def after_set(params) -> None:
            for p in params:
                if p.name == "paused" and p.value != paused[0]:
                    paused[0] = p.value
                    if p.value:  # one report as it pauses, then its timers rest
                        report()
                        for timer in timers:
                            timer.cancel()
                    else:
                        for timer in timers:
                            timer.reset()
                        pub.publish(template)

        node.declare_parameter("paused", False)
        node.add_post_set_parameters_callback(after_set)
        seen = [-1]

        def resend_if_stalled() -> None:
            # the first ping can be lost while discovery completes on the other side
            if seen[0] == count[0] and not paused[0]:
                pub.publish(template)
            seen[0] = count[0]

        def report() -> None:
            stats_pub.publish(messages.env_stats_to_msg(1, 1, count[0], {"applied": count[0]},
                                                      (), node))

        timers[:] = (node.create_timer(0.5, resend_if_stalled),
                     node.create_timer(STATS_PERIOD, report))
        sub = node.create_subscription(Action, "pong", on_pong, qos.STEP_QOS)
        if like_nodes:
            spinning.step_subscription(node, sub)

    return _bench_node("bench_ping", executor_name, like_nodes, work)


def listen(executor_name: str) -> int:
    """A downstream user of ``goal_state``, in a process of its own as a skill controller or
    ``ros2 topic echo`` would be: takes every message (through the same wait set as the
    nodes' step topics) and does nothing with it. It blocks while it waits rather than
    polling: a third process polling on two cores slows the loop more than it listens."""
    from tlearn_msgs.msg import GoalState
    from tlearn_ros import qos, spinning

    def work(node) -> None:
        spinning.step_subscription(node, node.create_subscription(
            GoalState, "goal_state", lambda msg: None, qos.STEP_QOS))

    return _bench_node("bench_listener", executor_name, False, work)


#: Seconds between the ``env_stats`` reports of the measured pairs.
STATS_PERIOD = 0.1
#: Steps (round trips, rounds) every pair makes before anything is measured, and the
#: seconds it may take: a node's first steps compile numba's code or load it from the
#: cache, and with the cache cold (a fresh clone, a changed kernel) and ten processes
#: compiling at once on two CPUs, a learner's first compiled step took seconds here; the
#: first step alone was no sign that a pair was ready.
READY_STEPS, READY_SECONDS = 1_000, 180.0


class Pair:
    """Two processes that measure one thing (a ping-pong, or env_node and a learner), in a
    namespace of their own, with the rate read from their ``env_stats`` reports. The first
    (``driver``, the ping or the env) holds the loop while its ``paused`` parameter is true;
    the other then waits, blocked."""

    def __init__(self, key: str, procs: list, driver: str = ""):
        self.key = key
        self.namespace = f"/bench_{key}"
        self.procs = procs
        self.driver = f"{self.namespace}/{driver}"
        self.reports: list[tuple[float, int, int]] = []  # (stamp, applied, episodes)
        self.client = None

    def on_stats(self, m) -> None:
        """Keep one ``env_stats`` report."""
        self.reports.append((m.header.stamp.sec + m.header.stamp.nanosec * 1e-9,
                             m.applied_steps, m.episodes_started))

    def pause(self, node, paused: bool):
        """Ask the driver to pause or carry on; returns the future of the call."""
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        if self.client is None:
            self.client = AsyncParameterClient(node, self.driver)
        return self.client.set_parameters([Parameter("paused", value=paused)])

    def rate(self, since: int) -> np.ndarray | None:
        """Steps and episodes a second over the reports from index ``since`` on: the median
        of the rates between consecutive reports (a re-send after a pause, or any other
        hiccup shorter than half the window, does not count)."""
        window = np.array(self.reports[since:], dtype=float)
        if len(window) < 3:
            return None
        steps = np.diff(window, axis=0)
        return np.median(steps[:, 1:] / steps[:, :1], axis=0)


def pinned_envs(cpus: tuple[int, int] | None) -> tuple[dict | None, dict | None]:
    """The environments of a pair's two children, each pinned to one of ``cpus``
    (``profiling.CPUS_ENV``); (None, None), the caller's environment, without."""
    from bench import profiling

    if cpus is None:
        return None, None
    return tuple({**os.environ, profiling.CPUS_ENV: str(cpu)} for cpu in cpus)


def two_cpus() -> tuple[int, int] | None:
    """The first two CPUs this process may use (a pair's driver goes on the first, the
    other on the second), or None with fewer than two."""
    cpus = sorted(os.sched_getaffinity(0))
    return (cpus[0], cpus[1]) if len(cpus) >= 2 else None


#: The measured pairs, in the order of a round: the ceiling spun as the nodes spin, plain
#: rclpy's, env + T, env + T with a goal_state listener, env + Q.
PAIRS = ("pingpong", "pingpong_raw_rclpy", "t", "t_goal", "q")


def _start_pairs(executor_name: str, n: int, logs: Path,
                 cpus: tuple[int, int] | None = None,
                 keys: tuple[str, ...] = PAIRS) -> list[Pair]:
    """The pairs ``keys`` names, started (each in its own namespace); with ``cpus``, each
    pair's driver (ping, env) pinned to the first, the other (pong, learner) to the second.
    The goal_state listener, a third process, is left to the scheduler."""
    from tlearn_ros import processes

    driver_env, other_env = pinned_envs(cpus)

    def child(role: str, key: str, like_nodes: bool = False, env: dict | None = None):
        return subprocess.Popen(
            [sys.executable, "-m", "bench.bench", f"--{role}", "--executor",
             executor_name, *(["--like-nodes"] if like_nodes else []),
             "--ros-args", "-r", f"__ns:=/bench_{key}"],
            start_new_session=True, stdout=open(logs / f"{role}_{key}.log", "ab"),
            stderr=subprocess.STDOUT, env=env)

    def nodes(key: str, learner: str, learner_params: dict):
        common = {"executor": executor_name, "seed": 1}
        ns = f"/bench_{key}"
        # env_timeout: a learner paused with its env is not to report it silent
        return [processes.start("tlearn_env", "env_node", ns,
                                {**common, "n": n, "stats_period": STATS_PERIOD},
                                env=driver_env, log_path=logs / f"env_{key}.log"),
                processes.start("tlearn_agent", learner, ns,
                                {**common, "env_timeout": 3600.0, **learner_params},
                                env=other_env, log_path=logs / f"{key}.log")]

    unknown = set(keys) - set(PAIRS)
    if unknown:
        raise ValueError(f"no pair {sorted(unknown)}: the pairs are {', '.join(PAIRS)}")
    pairs = []
    for key, like_nodes in (("pingpong", True), ("pingpong_raw_rclpy", False)):
        if key in keys:
            pairs.append(Pair(key, [child("ping", key, like_nodes, driver_env),
                                    child("pong", key, like_nodes, other_env)], "bench_ping"))
    if "t" in keys:
        pairs.append(Pair("t", nodes("t", "t_learner", {}), "env"))
    if "t_goal" in keys:
        pairs.append(Pair("t_goal", [*nodes("t_goal", "t_learner", {}),
                                     child("listen", "t_goal")], "env"))
    if "q" in keys:
        pairs.append(Pair("q", nodes("q", "q_learner", {}), "env"))
    return pairs


def interleaved(executor_name: str, seconds: float, n: int, logs: Path, repeat: int,
                settle: float = 1.0, cpus: tuple[int, int] | None = None,
                keys: tuple[str, ...] = PAIRS) -> tuple[list[dict], dict[str, int]]:
    """The ping-pongs and the lock-step loops, measured in turn, ``repeat`` rounds of
    ``seconds`` each. Every pair runs as its own processes from the start; all but the one
    measured are paused (their ``paused`` parameter: both processes then wait, blocked), so
    each round measures all of them within a few seconds of each other and the ratios within
    a round see the same machine: on a small VM the speed drifts by a fifth over a minute,
    more than the differences measured. After its pause a pair runs ``settle`` seconds before
    it is measured; a window in which it made no steps is measured again, and counted.
    With ``cpus`` each pair runs on those two CPUs, one process on each: left to the
    scheduler, a round's ratios vary more on a 2-CPU VM (see the README's Speed section).
    Returns the rates by round and pair, and those counts. (Pausing the processes with
    SIGSTOP instead left Fast DDS's shared-memory links stalled for seconds, some for good.)"""
    from tlearn_msgs.msg import EnvStats
    from tlearn_ros import processes, qos, spinning

    pairs = _start_pairs(executor_name, n, logs, cpus, keys)
    context, node = _context_node("bench_monitor")
    for pair in pairs:
        node.create_subscription(EnvStats, f"{pair.namespace}/env_stats", pair.on_stats,
                                 qos.STEP_QOS)
    # the schedule: all pairs running until each has reported steps, then in turn, in the
    # other order every other round (so that no pair always comes after the same one)
    schedule = [(pair, number) for number in range(repeat)
                for pair in (pairs if number % 2 == 0 else pairs[::-1])]
    state = {"phase": "ready", "until": time.monotonic() + READY_SECONDS, "at": 0,
             "tries": 0, "calls": []}
    results: list[dict] = [{} for _ in range(repeat)]
    stalls = {pair.key: 0 for pair in pairs}

    def calls_done() -> bool:
        for future in state["calls"]:
            if future.done() and not all(r.successful for r in future.result().results):
                raise RuntimeError(f"a pair refused to pause or carry on; see {logs}")
        return all(future.done() for future in state["calls"])

    def stopping() -> bool:
        now = time.monotonic()
        dead = [(pair.key, p.returncode) for pair in pairs for p in pair.procs
                if p.poll() is not None]
        if dead:
            raise RuntimeError(f"a process exited during the measurement: {dead}; see {logs}")
        if now > state["until"] + 30.0:
            raise RuntimeError(f"the bench stalled ({state['phase']}); see {logs}")
        if state["phase"] == "ready":
            slow = [pair.key for pair in pairs
                    if not pair.reports or pair.reports[-1][1] < READY_STEPS]
            if not slow:
                state.update(phase="pausing", calls=[pair.pause(node, True) for pair in pairs])
            elif now > state["until"]:
                raise RuntimeError(f"fewer than {READY_STEPS} steps from {slow} within "
                                   f"{READY_SECONDS:g} s; see {logs}")
            return False
        if state["phase"] == "pausing":
            if not calls_done():
                return False
            if state["at"] == len(schedule):
                return True
            pair, _ = schedule[state["at"]]
            state.update(phase="settle", until=now + settle, calls=[pair.pause(node, False)])
            return False
        if now < state["until"] or not calls_done():
            return False
        pair, number = schedule[state["at"]]
        if state["phase"] == "settle":
            state.update(phase="measure", until=now + seconds, since=len(pair.reports))
            return False
        rate = pair.rate(state["since"])
        if rate is None or rate[0] == 0:  # stalled for most of the window: once more
            stalls[pair.key] += 1
            state["tries"] += 1
            if state["tries"] > 3:
                raise RuntimeError(f"{pair.key} made no steps in 4 windows of {seconds:g} s; "
                                   f"see {logs}")
            state.update(phase="settle", until=now + settle)
            return False
        results[number][pair.key] = rate
        state.update(phase="pausing", at=state["at"] + 1, tries=0,
                     calls=[pair.pause(node, True)])
        return False

    try:
        spinning.spin(node, "single", stopping)
    finally:
        node.destroy_node()
        import rclpy
        rclpy.try_shutdown(context=context)
        for pair in pairs:
            for p in pair.procs:
                processes.stop(p)
    for key, count in stalls.items():
        if count:
            print(f"  {key}: {count} window(s) without steps, measured again", flush=True)
    return results, stalls


def _pair(learner: str, executor_name: str, seconds: float, logs: Path, env_params: dict,
          learner_params: dict, cpus: tuple[int, int] | None = None) -> np.ndarray:
    """Start env_node and ``learner`` as processes (with ``cpus``, pinned one to each),
    measure their steps and episodes a second from ``env_stats`` (after a 1 s warm-up), stop
    them."""
    from tlearn_msgs.msg import EnvStats
    from tlearn_ros import processes, qos, spinning

    common = {"executor": executor_name, "seed": 1}
    tag = "_".join(f"{k}{v}" for k, v in learner_params.items())
    env_env, learner_env = pinned_envs(cpus)
    procs = [processes.start("tlearn_env", "env_node",
                             params={**common, **env_params, "stats_period": STATS_PERIOD},
                             env=env_env, log_path=logs / f"env_{learner}{tag}.log"),
             processes.start("tlearn_agent", learner, params={**common, **learner_params},
                             env=learner_env, log_path=logs / f"{learner}{tag}.log")]
    context, node = _context_node("bench_monitor")
    pair = Pair(learner, procs)
    node.create_subscription(EnvStats, "env_stats", pair.on_stats, qos.STEP_QOS)
    # until READY_STEPS steps (at most READY_SECONDS), a 1 s warm-up, then the window
    phase = {"name": "ready", "until": time.monotonic() + READY_SECONDS}

    def stopping() -> bool:
        now = time.monotonic()
        if phase["name"] == "ready" and pair.reports and pair.reports[-1][1] >= READY_STEPS:
            phase.update(name="warm", until=now + 1.0)
        elif phase["name"] == "warm" and now >= phase["until"]:
            phase.update(name="measure", until=now + seconds, since=len(pair.reports))
        return now >= phase["until"]

    try:
        spinning.spin(node, "single", stopping)
        if phase["name"] != "measure":
            raise RuntimeError(f"fewer than {READY_STEPS} steps in env_stats within "
                               f"{READY_SECONDS:g} s; see the node logs")
        dead = [p.returncode for p in procs if p.poll() is not None]
        if dead:
            raise RuntimeError(f"a node exited during the measurement: {dead}")
        rate = pair.rate(phase["since"])
        if rate is None:
            raise RuntimeError(f"too few env_stats reports in {seconds:g} s")
        return rate
    finally:
        node.destroy_node()
        import rclpy
        rclpy.try_shutdown(context=context)
        for p in procs:
            processes.stop(p)


def batched(executor_name: str, seconds: float, logs: Path,
            cpus: tuple[int, int] | None = None) -> float:
    """Transitions a second of env_node + t_learner with batch:=50 on 101 actions."""
    params = {"batch": BATCH}
    return float(_pair("t_learner", executor_name, seconds, logs, {"n": 50, **params},
                       params, cpus)[0])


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
    from tlearn_core import run_trial
    from tlearn_core.models import balance_beam, solve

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


def median_ci(values, level: float = 0.95, resamples: int = 10_000,
              seed: int = 0) -> tuple[float, float]:
    """A percentile bootstrap confidence interval for the median of ``values`` (the rounds of
    one ratio): how far the median of a run this long may be from the machine's, with the
    round-to-round noise seen in it. Seeded: the same rounds give the same interval."""
    values = np.asarray(values, dtype=float)
    if values.ndim != 1 or values.size == 0 or not np.all(np.isfinite(values)):
        raise ValueError(f"median_ci needs a non-empty list of finite numbers, got {values!r}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be between 0 and 1, got {level!r}")
    draws = np.random.default_rng(seed).integers(0, values.size, (resamples, values.size))
    medians = np.median(values[draws], axis=1)
    tail = (1.0 - level) / 2.0 * 100.0
    low, high = np.percentile(medians, [tail, 100.0 - tail])
    return float(low), float(high)


#: The per-round ratios whose medians get a confidence interval (``<key>_ci95``).
RATIO_KEYS = ("lockstep_to_pingpong_ratio", "lockstep_q_to_pingpong_ratio",
              "lockstep_t_goal_to_pingpong_ratio", "goal_state_speed_ratio")


#: What each pair's rate is called in the results, and how a round's line names it.
_RATE_KEYS = {"pingpong": ("pingpong_rt_per_s", "ping-pong {:,.0f} round trips/s"),
              "pingpong_raw_rclpy": ("pingpong_raw_rclpy_rt_per_s",
                                     "plain rclpy {:,.0f} round trips/s"),
              "t": ("lockstep_steps_per_s", "T {:,.0f} steps/s"),
              "t_goal": ("lockstep_t_goal_steps_per_s",
                         "T with a goal_state subscriber {:,.0f} steps/s"),
              "q": ("lockstep_q_steps_per_s", "Q {:,.0f} steps/s")}


def round_figures(rates: dict[str, np.ndarray]) -> dict[str, float]:
    """One round's rates (by pair) as the result keys, with the ratios taken within the
    round: each loop's to each ceiling measured, and T with a listener to T."""
    one = {_RATE_KEYS[key][0]: float(rate[0]) for key, rate in rates.items()}
    if "t" in rates:
        one["lockstep_episodes_per_s"] = float(rates["t"][1])
    for name, loop in (("", "t"), ("t_goal_", "t_goal"), ("q_", "q")):
        for ceiling, suffix in (("pingpong", ""), ("pingpong_raw_rclpy", "raw_rclpy_")):
            if loop in rates and ceiling in rates:
                one[f"lockstep_{name}to_{suffix}pingpong_ratio"] = (
                    one[_RATE_KEYS[loop][0]] / one[_RATE_KEYS[ceiling][0]])
    if "t" in rates and "t_goal" in rates:
        one["goal_state_speed_ratio"] = (one["lockstep_t_goal_steps_per_s"]
                                         / one["lockstep_steps_per_s"])
    return one


def loop_rounds(ex: str, sec: float, n: int, logs: Path, repeat: int,
                cpus: tuple[int, int] | None = None,
                keys: tuple[str, ...] = PAIRS) -> tuple[list[dict], dict[str, int]]:
    """The cross-process measurements of the pairs ``keys`` names, interleaved, with the
    ratios within each round; and the windows measured again (by pair)."""
    rounds = []
    results, stalls = interleaved(ex, sec, n, logs, repeat, cpus=cpus, keys=keys)
    for number, rates in enumerate(results, 1):
        one = round_figures(rates)
        print(f"  round {number}: " + "; ".join(
            _RATE_KEYS[key][1].format(one[_RATE_KEYS[key][0]]) for key in PAIRS
            if key in rates), flush=True)
        rounds.append(one)
    return rounds, stalls


def pool(paths: list[Path]) -> dict[str, tuple[float, float, float, int]]:
    """The rounds of several runs (their ``--json`` files) together: for each ratio, the
    median, its bootstrap 95% CI and the number of rounds; printed. A file that is not a
    bench result, or of runs with different executors, is refused."""
    rounds, executors = [], set()
    for path in paths:
        try:
            run = json.loads(Path(path).read_text())
            executors.add(run["executor"])
            rounds += [{key: float(one[key]) for key in RATIO_KEYS if key in one}
                       for one in run["rounds"]]
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ValueError(f"{path}: not a scripts/bench --json file with rounds ({err!r})")
    if len(executors) != 1:
        raise ValueError(f"runs of different executors ({', '.join(sorted(executors))}) "
                         "do not pool: give the runs of one executor")
    common = [key for key in RATIO_KEYS if rounds and all(key in one for one in rounds)]
    if not common:
        raise ValueError("these runs have no ratio in common (see their --pairs)")
    print(f"{len(rounds)} rounds of {len(paths)} runs, {executors.pop()} executor:")
    out = {}
    for key in common:
        values = [one[key] for one in rounds]
        low, high = median_ci(values)
        out[key] = (float(np.median(values)), low, high, len(values))
        print(f"  {key:<36} {out[key][0]:.2f} (95% CI {low:.2f}-{high:.2f})", flush=True)
    return out


def step_times(directory: Path) -> dict[str, dict]:
    """The step timings the processes of a ``--profile`` run wrote (``profiling.TimedStepWaiter``),
    by node, printed as a table: medians in microseconds."""
    from bench.profiling import STEP_PARTS

    found = (json.loads(path.read_text()) for path in sorted(directory.glob("*.json")))
    times = {one.pop("node"): one for one in found if one.get("steps")}
    print("  median microseconds of a step, inside the running processes:", flush=True)
    print(f"  {'node':<26}{'steps':>8}" + "".join(f"{part:>15}" for part in STEP_PARTS))
    for node, one in times.items():
        print(f"  {node:<26}{one['steps']:>8,}"
              + "".join(f"{one[part]:>15.1f}" for part in STEP_PARTS), flush=True)
    print("  mean microseconds (the slow steps too; the wait left out):", flush=True)
    for node, one in times.items():
        means = one.get("mean", {})
        print(f"  {node:<26}{one['steps']:>8,}{'':>15}"
              + "".join(f"{means.get(part, float('nan')):>15.1f}" for part in STEP_PARTS[1:]),
              flush=True)
    return times


def print_loop_medians(r: dict, repeat: int) -> None:
    """The table of the cross-process medians in ``r``, for the pairs it has."""
    print(f"  medians of {repeat} rounds:")
    print(f"  ping-pong ceiling        {r['pingpong_rt_per_s']:10,.0f} round trips/s "
          "(spun as the nodes spin)", flush=True)
    if "pingpong_raw_rclpy_rt_per_s" in r:
        print(f"  ping-pong, plain rclpy   {r['pingpong_raw_rclpy_rt_per_s']:10,.0f} round "
              "trips/s (the executor alone)", flush=True)
    for key, label in (("lockstep_steps_per_s", "lock-step env + T"),
                       ("lockstep_t_goal_steps_per_s", "  T, goal_state listened"),
                       ("lockstep_q_steps_per_s", "lock-step env + Q")):
        if key not in r:
            continue
        name = key[len("lockstep_"):-len("steps_per_s")]
        low, high = r[f"lockstep_{name}to_pingpong_ratio_ci95"]
        raw = r.get(f"lockstep_{name}to_raw_rclpy_pingpong_ratio")
        print(f"  {label:<24} {r[key]:10,.0f} steps/s "
              f"({r[f'lockstep_{name}to_pingpong_ratio']:.2f} of the ceiling, 95% CI "
              f"{low:.2f}-{high:.2f}" + ("" if raw is None else f"; {raw:.2f} of plain rclpy")
              + ")", flush=True)
    if "goal_state_speed_ratio" in r:
        low, high = r["goal_state_speed_ratio_ci95"]
        print(f"  goal_state subscriber: T at {r['goal_state_speed_ratio']:.2f} of its speed "
              f"without (95% CI {low:.2f}-{high:.2f})", flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="scripts/bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", type=Path, help="write the figures to this file")
    p.add_argument("--executor", default="single", choices=("single", "events"))
    p.add_argument("--seconds", type=float, default=2.0,
                   help="length of each cross-process measurement (one pair in one round)")
    p.add_argument("--n", type=int, default=4, help="balance beam size of the lock-step runs")
    p.add_argument("--repeat", type=int, default=15,
                   help="rounds of the cross-process measurements (medians are reported, the "
                        "ratios' with a bootstrap 95%% confidence interval)")
    p.add_argument("--skip-reproduce", action="store_true",
                   help="do not time the 101-action reproduction")
    p.add_argument("--profile", action="store_true",
                   help="also time the parts of every step inside the running processes "
                        "(wait, take, work before the answer's publish, the publish, work "
                        "after), single-threaded executor only; adds about a microsecond a "
                        "step")
    p.add_argument("--pairs", default=",".join(PAIRS),
                   help="the cross-process pairs to measure, comma-separated, the ceiling "
                        f"(pingpong) among them (default: all of {','.join(PAIRS)}); a pair "
                        "left out is not started, so the others run without its idle "
                        "processes")
    p.add_argument("--no-pin", action="store_true",
                   help="leave the measured processes to the scheduler; by default each "
                        "pair's two processes are pinned to the first two CPUs, one each, "
                        "the ceiling's and the loops' alike")
    p.add_argument("--pool", type=Path, nargs="+", metavar="JSON",
                   help="measure nothing: the median and 95%% CI of each ratio over the rounds "
                        "of these earlier runs together (their --json files)")
    p.add_argument("--ping", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--pong", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--like-nodes", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--listen", action="store_true", help=argparse.SUPPRESS)
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--ros-args" in argv:  # a child's namespace (ping, pong, listener): rclpy reads it
        argv = argv[:argv.index("--ros-args")]
    args = p.parse_args(argv)
    if args.repeat < 1 or args.seconds <= 0:
        p.error("--repeat must be >= 1 and --seconds > 0")
    keys = tuple(key.strip() for key in args.pairs.split(",") if key.strip())
    if not set(keys) <= set(PAIRS) or "pingpong" not in keys or len(set(keys)) != len(keys):
        p.error(f"--pairs {args.pairs!r}: name each pair once, pingpong (the ceiling) among "
                f"them, out of {', '.join(PAIRS)}")
    if args.profile and args.executor != "single":
        p.error("--profile times the steps the single-threaded executor's StepWaiter serves; "
                "with --executor events there is none")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if args.pool:
        try:
            pool(args.pool)
        except ValueError as err:
            p.error(str(err))
        return 0
    if args.listen:
        return listen(args.executor)
    if args.ping or args.pong:
        return (ping if args.ping else pong)(args.executor, args.like_nodes)
    # SIGTERM ends the bench as Ctrl-C does: through the finally blocks that stop its children
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    from tlearn_ros import parameters

    from bench import profiling

    logs = Path(tempfile.mkdtemp(prefix="tlearn-bench-"))
    ex, sec = args.executor, args.seconds
    cpus = None if args.no_pin else two_cpus()
    placed = (f"each pair pinned to CPUs {cpus[0]} and {cpus[1]}" if cpus else
              "not pinned" + ("" if args.no_pin else ": fewer than two CPUs"))
    print(f"measuring with the {ex} executor, {args.repeat} rounds of {sec:g} s for each "
          f"pair, {placed} (node logs in {logs})", flush=True)
    r: dict = {"executor": ex, "seconds_per_measurement": sec,
               "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                           "processor": platform.processor() or platform.machine()}}
    r["busy_wait"] = parameters.BUSY_WAIT_DEFAULT if ex == "single" else 0.0
    r["repeats"] = args.repeat
    r["pinned_cpus"] = list(cpus) if cpus else []
    r["pairs"] = [key for key in PAIRS if key in keys]
    r["profiled"] = args.profile
    if args.profile:  # the children time their steps and write the medians there
        os.environ[profiling.STEP_TIMES_ENV] = str(logs / "step_times")
        (logs / "step_times").mkdir()
    rounds, r["stalled_windows"] = loop_rounds(ex, sec, args.n, logs, args.repeat, cpus, keys)
    r["rounds"] = rounds
    if args.profile:
        os.environ.pop(profiling.STEP_TIMES_ENV)
        r["step_times_us"] = step_times(logs / "step_times")
    for key in rounds[0]:  # medians over the rounds; ratios within each round first
        r[key] = float(np.median([one[key] for one in rounds]))
    for key in RATIO_KEYS:
        if key in rounds[0]:
            r[f"{key}_ci95"] = median_ci([one[key] for one in rounds])
    print_loop_medians(r, args.repeat)
    costs = callback_costs(args.n)
    for name, us in costs.items():
        r[f"callback_{name}_us_per_step"] = us
        print(f"  our code per step, {name:<10} {us:6.1f} us (in one process, no transport)",
              flush=True)
    r["batched_transitions_per_s"] = batched(ex, ALONE_SECONDS, logs, cpus)
    print(f"  batched, K={BATCH}, 101 actions {r['batched_transitions_per_s']:8,.0f} "
          "transitions/s", flush=True)
    core = core_speed(ALONE_SECONDS)
    for algorithm, rate in core.items():
        r[f"core_{algorithm}_steps_per_s"] = rate
        print(f"  core {algorithm:<19} {rate:10,.0f} steps/s (compiled trial loop)", flush=True)
    if not args.skip_reproduce:
        r["reproduce_101_seconds"] = reproduce_seconds()
        print(f"  reproduce 101 x 50 (T+Q)  {r['reproduce_101_seconds']:9.1f} s", flush=True)
    if args.json:
        from tlearn_core.storage import write_text

        write_text(args.json, json.dumps(r, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
