"""The bench's cross-process measurements: pairs of processes (the ping-pong's two sides, or
env_node and a learner), each in a namespace of its own, their rate read from the
``env_stats`` reports of the first; measured interleaved (``interleaved``), or one pair alone
(``measure_pair``, the batched loop)."""

from __future__ import annotations

import itertools
import os
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.signals import SignalHandlerOptions
from tlearn_msgs.msg import EnvStats
from tlearn_ros import qos, spinning

from bench import children
from bench.pingpong import STATS_PERIOD

#: Steps (round trips, rounds) every pair makes before anything is measured, and the
#: seconds it may take: a node's first steps compile numba's code or load it from the
#: cache, and with the cache cold (a fresh clone, a changed kernel) and ten processes
#: compiling at once on two CPUs, a learner's first compiled step took seconds here; the
#: first step alone was no sign that a pair was ready.
READY_STEPS, READY_SECONDS = 1_000, 180.0

#: The measured pairs, in the order of a round: the ceiling spun as the nodes spin, plain
#: rclpy's, env + T, env + T with a goal_state listener, env + Q, the three-process ring
#: (the hand-off's ceiling) and the goal-state hand-off (env + T-learner with act:=false +
#: skill controller). A "pair" of three processes is still called a pair here.
PAIRS = ("pingpong", "pingpong_raw_rclpy", "t", "t_goal", "q", "ring3", "handoff",
         "composed", "composed_handoff")
#: The pairs of one process: env + T, and the hand-off's three nodes, composed (``ros2 run
#: tlearn_agent composed``), on the driver's CPU alone.
COMPOSED = {"composed": ("env_node", "t_learner"),
            "composed_handoff": ("env_node", "t_learner", "skill_controller")}
#: The three-process pairs' third process (the ring's relay_action, the skill controller):
#: the CPU of the driver (the ping, the env) or of the other (the relay_goal, the T-learner).
#: On the driver's: the controller takes its observation and keeps its books while the env
#: keeps its own, both off the critical path, and the T-learner, the hand-off's middle hop,
#: has a CPU to itself.
THIRD_ON = "driver"
THIRD_PLACES = ("driver", "other", "free")
#: The busy_wait of the two processes of the ring and of the hand-off that share a CPU (the
#: third and the one it is pinned beside): they block at once. A process polling on a shared
#: CPU takes it from the other's work and from the middleware threads that deliver the
#: messages; the one with a CPU to itself polls as the nodes do by default.
SHARED_BUSY_WAIT = 0.0
#: Whether the third process of the ring and of the hand-off runs under the SCHED_BATCH
#: scheduling policy where it shares a CPU (pinned, beside the driver or the other). The
#: env's observation goes to the T-learner and to the controller one after the other, in
#: the order the middleware matched them; woken first, the controller would preempt the env
#: before its send to the T-learner, whose goal is the critical path. A SCHED_BATCH process
#: woken does not preempt the one running (docs/performance.md, "The controller's wake-up").
THIRD_BATCH = True
#: The pairs measured only when asked for (``--pairs``): env + T with a recorder of its
#: default topics (episode_stats, env_stats), and with the step topics too.
RECORDING = ("t_record", "t_record_steps")
#: The ring whose ping also goes to its third process, measured only when asked for: the
#: hand-off's four deliveries a step (the env's observation goes to the T-learner and to
#: the skill controller; the plain ring has three).
FANOUT = ("ring3_fanout",)
#: Every pair there is.
ALL_PAIRS = PAIRS + FANOUT + RECORDING

#: Copies of the env in the batched loop.
BATCH = 50

#: The batched loop's two nodes: (package, executable, parameters) of the env, then of the
#: learner. The one place that names them.
BATCH_NODES = (("tlearn_env", "batch_env", {"batch": BATCH}),
               ("tlearn_agent", "batch_learner", {"algorithm": "t", "batch": BATCH}))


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


def two_cpus() -> tuple[int, int] | None:
    """The first two CPUs this process may use (a pair's driver goes on the first, the
    other on the second), or None with fewer than two."""
    cpus = sorted(os.sched_getaffinity(0))
    return (cpus[0], cpus[1]) if len(cpus) >= 2 else None


def _monitor(name: str) -> tuple[rclpy.Context, Node]:
    """The bench's own node, in a context of its own. rclpy's signal handlers stay off: a
    Ctrl-C is the bench's to handle (it stops every process it started)."""
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    return context, Node(name, context=context)


def _close(context: rclpy.Context, node: Node) -> None:
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def start_pairs(executor_name: str, n: int | dict, logs: Path,
                cpus: tuple[int, int] | None = None, keys: tuple[str, ...] = PAIRS,
                step_times: Path | None = None, busy_wait: float | None = None,
                third_on: str = THIRD_ON,
                shared_busy_wait: float = SHARED_BUSY_WAIT,
                third_batch: bool = THIRD_BATCH) -> list[Pair]:
    """The pairs ``keys`` names, started (each in its own namespace), the envs on the
    balance beam of size ``n``, or on the model the env parameters ``n`` give (a dict:
    ``model``, ``model_kwargs``); with ``cpus``, each
    pair's driver (ping, env) pinned to the first, the other (pong, learner) to the second.
    The goal_state listener and the recorders, third processes, are left to the scheduler;
    the ring's and the hand-off's third process (relay_action, skill_controller) goes on
    the CPU ``third_on`` names ("driver", "other", or "free": left to the scheduler).
    ``busy_wait``: the seconds every process spun as the nodes spin polls for its next
    message (None: the nodes' default); ``shared_busy_wait``: the busy_wait of the ring's and
    the hand-off's two processes that share a CPU (pinned, and ``third_on`` "driver" or
    "other"; ``SHARED_BUSY_WAIT``); ``third_batch``: whether their third process then runs
    under SCHED_BATCH (``THIRD_BATCH``). The composed pairs (``COMPOSED``), one process each,
    go on the driver's CPU, and are not timed with ``step_times``. With ``step_times``
    (a directory) every process but plain rclpy's ping-pong and the listener times its
    steps and writes the medians there as it stops."""
    unknown = set(keys) - set(ALL_PAIRS)
    if unknown:
        raise ValueError(f"no pair {sorted(unknown)}: the pairs are {', '.join(ALL_PAIRS)}")
    if third_on not in THIRD_PLACES:
        raise ValueError(f"third_on must be one of {', '.join(THIRD_PLACES)}, got {third_on!r}")
    driver_cpu, other_cpu = cpus or (None, None)
    third_cpu = {"driver": driver_cpu, "other": other_cpu, "free": None}[third_on]
    # the busy_wait of the three-process pairs' processes, by their place (None: default)
    shared = third_cpu is not None
    waits = {place: shared_busy_wait if shared and place in ("third", third_on) else busy_wait
             for place in ("driver", "other", "third")}
    batch = shared and third_batch  # the third process's scheduling policy

    def child(role: str, key: str, like_nodes: bool = False, cpu: int | None = None,
              extra: tuple[str, ...] = (), wait: float | None = busy_wait,
              batched: bool = False):
        args = [role, "--executor", executor_name, *extra]
        if like_nodes:
            args.append("--like-nodes")
            if step_times is not None:
                args += ["--step-times", str(step_times)]
            if wait is not None:
                args += ["--busy-wait", repr(wait)]
        return children.start_module("bench.pingpong", args, f"/bench_{key}",
                                     logs / f"{role}_{key}.log", cpu, batched)

    model = n if isinstance(n, dict) else {"n": n}

    common = {"executor": executor_name, "seed": 1}
    if busy_wait is not None:
        common["busy_wait"] = busy_wait

    def learner_node(key: str, learner: str, cpu: int | None, log: str, batched: bool = False,
                     **params):
        # env_timeout: a learner paused with its env is not to report it silent
        return children.start_node("tlearn_agent", learner, f"/bench_{key}",
                                   {**common, "env_timeout": 3600.0, **params},
                                   logs / log, cpu, step_times, batched)

    def nodes(key: str, learner: str, env_params: dict | None = None, **params):
        return [children.start_node("tlearn_env", "env_node", f"/bench_{key}",
                                    {**common, **model, "stats_period": STATS_PERIOD,
                                     **(env_params or {})},
                                    logs / f"env_{key}.log", driver_cpu, step_times),
                learner_node(key, learner, other_cpu, f"{key}.log", **params)]

    def waiting(place: str) -> dict:
        return {} if waits[place] is None else {"busy_wait": waits[place]}

    pairs = []
    for key, like_nodes in (("pingpong", True), ("pingpong_raw_rclpy", False)):
        if key in keys:
            pairs.append(Pair(key, [child("ping", key, like_nodes, driver_cpu),
                                    child("pong", key, like_nodes, other_cpu)], "bench_ping"))
    if "t" in keys:
        pairs.append(Pair("t", nodes("t", "t_learner"), "env"))
    if "t_goal" in keys:
        pairs.append(Pair("t_goal", [*nodes("t_goal", "t_learner"),
                                     child("listen", "t_goal")], "env"))
    if "q" in keys:
        pairs.append(Pair("q", nodes("q", "q_learner"), "env"))
    for key, extra in (("ring3", ()), ("ring3_fanout", ("--takes-ping",))):
        if key in keys:
            pairs.append(Pair(key, [
                child("ping", key, True, driver_cpu, wait=waits["driver"]),
                child("relay_goal", key, True, other_cpu, wait=waits["other"]),
                child("relay_action", key, True, third_cpu, extra, wait=waits["third"],
                      batched=batch)],
                "bench_ping"))
    if "handoff" in keys:  # the decomposition: the T-learner names goals, the controller acts
        pairs.append(Pair("handoff", [
            *nodes("handoff", "t_learner", waiting("driver"), act=False, **waiting("other")),
            learner_node("handoff", "skill_controller", third_cpu, "skill_handoff.log",
                         batch, **waiting("third"))],
            "env"))
    for key, executables in COMPOSED.items():
        if key in keys:
            params = {**common, **model, "stats_period": STATS_PERIOD, "env_timeout": 3600.0}
            if "skill_controller" in executables:
                params["t_learner:act"] = False
            pairs.append(Pair(key, [children.start_composed(
                list(executables), f"/bench_{key}", params, logs / f"{key}.log",
                driver_cpu)], "env"))
    for key in RECORDING:  # a recorder, a third process, left to the scheduler
        if key in keys:
            bag = next(logs / f"bag_{key}_{i}" for i in itertools.count()
                       if not (logs / f"bag_{key}_{i}").exists())
            recorder = children.start_node(
                "tlearn_ros", "recorder", f"/bench_{key}",
                {"output": str(bag), "steps": key == "t_record_steps",
                 "executor": executor_name}, logs / f"recorder_{key}.log")
            pairs.append(Pair(key, [*nodes(key, "t_learner"), recorder], "env"))
    return pairs


def interleaved(executor_name: str, seconds: float, n: int | dict, logs: Path, repeat: int,
                settle: float = 1.0, cpus: tuple[int, int] | None = None,
                keys: tuple[str, ...] = PAIRS,
                step_times: Path | None = None, busy_wait: float | None = None,
                third_on: str = THIRD_ON, shared_busy_wait: float = SHARED_BUSY_WAIT,
                third_batch: bool = THIRD_BATCH
                ) -> tuple[list[dict], dict[str, int]]:
    """The ping-pongs and the lock-step loops, measured in turn, ``repeat`` rounds of
    ``seconds`` each. Every pair runs as its own processes from the start; all but the one
    measured are paused (their ``paused`` parameter: both processes then wait, blocked), so
    each round measures all of them within a few seconds of each other and the ratios within
    a round see the same machine: on a small VM the speed drifts by a fifth over a minute,
    more than the differences measured. After its pause a pair runs ``settle`` seconds before
    it is measured; a window in which it made no steps is measured again, and counted.
    With ``cpus`` each pair runs on those two CPUs, one process on each: left to the
    scheduler, a round's ratios vary more on a 2-CPU VM (see the README's Speed section).
    With ``step_times`` (a directory) the processes time their steps; ``busy_wait``,
    ``third_on``, ``shared_busy_wait`` and ``third_batch`` as in ``start_pairs``.
    Returns the rates by round and pair, and those counts. (Pausing the processes with
    SIGSTOP instead left Fast DDS's shared-memory links stalled for seconds, some for good.)"""
    pairs = []
    try:
        pairs = start_pairs(executor_name, n, logs, cpus, keys, step_times, busy_wait,
                            third_on, shared_busy_wait, third_batch)
        return _measure_in_turn(pairs, seconds, logs, repeat, settle)
    finally:
        children.stop([p for pair in pairs for p in pair.procs])


def _measure_in_turn(pairs: list[Pair], seconds: float, logs: Path, repeat: int,
                     settle: float) -> tuple[list[dict], dict[str, int]]:
    """``interleaved``'s measurement of the started ``pairs``."""
    context, node = _monitor("bench_monitor")
    for pair in pairs:
        node.create_subscription(EnvStats, f"{pair.namespace}/env_stats", pair.on_stats,
                                 qos.STEP_QOS)
    # the schedule: all pairs running, each paused once it has made READY_STEPS steps, then
    # in turn, in the other order every other round (so that no pair always comes after the
    # same one)
    schedule = [(pair, number) for number in range(repeat)
                for pair in (pairs if number % 2 == 0 else pairs[::-1])]
    state = {"phase": "ready", "until": time.monotonic() + READY_SECONDS, "at": 0,
             "tries": 0, "calls": [], "ready": set()}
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
            for pair in pairs:  # each paused once ready: the CPUs to those still starting
                if pair.key not in state["ready"] and pair.reports \
                        and pair.reports[-1][1] >= READY_STEPS:
                    state["ready"].add(pair.key)
                    state["calls"].append(pair.pause(node, True))
            slow = [pair for pair in pairs if pair.key not in state["ready"]]
            if not slow:
                state.update(phase="pausing")
            elif now > state["until"]:
                counts = ", ".join(f"{pair.key} {pair.reports[-1][1]:,}" if pair.reports
                                   else f"{pair.key} none reported" for pair in slow)
                raise RuntimeError(f"fewer than {READY_STEPS} steps from "
                                   f"{[pair.key for pair in slow]} within "
                                   f"{READY_SECONDS:g} s ({counts}); see {logs}")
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
        _close(context, node)
    for key, count in stalls.items():
        if count:
            print(f"  {key}: {count} window(s) without steps, measured again", flush=True)
    return results, stalls


def measure_pair(env: tuple[str, str, dict], learner: tuple[str, str, dict],
                 executor_name: str, seconds: float, logs: Path,
                 cpus: tuple[int, int] | None = None) -> np.ndarray:
    """Start an env and a learner, each given as (package, executable, parameters), as
    processes (with ``cpus``, pinned one to each), measure their steps and episodes a second
    from ``env_stats`` (after a 1 s warm-up), stop them."""
    common = {"executor": executor_name, "seed": 1}
    (env_package, env_exe, env_params), (package, exe, params) = env, learner
    tag = "_".join(f"{k}{v}" for k, v in params.items())
    env_cpu, learner_cpu = cpus or (None, None)
    procs = []
    try:
        procs.append(children.start_node(
            env_package, env_exe, "", {**common, **env_params, "stats_period": STATS_PERIOD},
            logs / f"env_{exe}{tag}.log", env_cpu))
        procs.append(children.start_node(package, exe, "", {**common, **params},
                                         logs / f"{exe}{tag}.log", learner_cpu))
        return _measure_alone(Pair(exe, procs), seconds, logs)
    finally:
        children.stop(procs)


def _measure_alone(pair: Pair, seconds: float, logs: Path) -> np.ndarray:
    """``measure_pair``'s measurement of the started ``pair`` (in no namespace)."""
    context, node = _monitor("bench_monitor")
    node.create_subscription(EnvStats, "env_stats", pair.on_stats, qos.STEP_QOS)
    # until READY_STEPS steps (at most READY_SECONDS), a 1 s warm-up, then the window
    phase = {"name": "ready", "until": time.monotonic() + READY_SECONDS}

    def stopping() -> bool:
        now = time.monotonic()
        dead = [p.returncode for p in pair.procs if p.poll() is not None]
        if dead:
            raise RuntimeError(f"a node exited during the measurement: {dead}; see {logs}")
        if phase["name"] == "ready" and pair.reports and pair.reports[-1][1] >= READY_STEPS:
            phase.update(name="warm", until=now + 1.0)
        elif phase["name"] == "warm" and now >= phase["until"]:
            phase.update(name="measure", until=now + seconds, since=len(pair.reports))
        return now >= phase["until"]

    try:
        spinning.spin(node, "single", stopping)
        if phase["name"] != "measure":
            raise RuntimeError(f"fewer than {READY_STEPS} steps in env_stats within "
                               f"{READY_SECONDS:g} s; see {logs}")
        rate = pair.rate(phase["since"])
        if rate is None:
            raise RuntimeError(f"too few env_stats reports in {seconds:g} s")
        return rate
    finally:
        _close(context, node)


def batched(executor_name: str, seconds: float, logs: Path,
            cpus: tuple[int, int] | None = None) -> float:
    """Transitions a second of the batched loop (``BATCH_NODES``) on 101 actions."""
    (env_package, env_exe, env_params), learner = BATCH_NODES
    env = (env_package, env_exe, {"n": 50, **env_params})
    return float(measure_pair(env, learner, executor_name, seconds, logs, cpus)[0])
