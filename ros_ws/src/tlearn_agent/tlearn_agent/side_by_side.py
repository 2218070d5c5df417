"""``scripts/run``: T-learning and Q-learning side by side, each against its own env, as
separate processes of the installed executables (what ``ros2 run`` starts).

Starts ``env_node`` + ``t_learner`` in namespace ``/t_learning`` and ``env_node`` +
``q_learner`` in ``/q_learning``, shows live progress per agent from its ``episode_stats``,
stops when both policies have converged or the step budget is spent, then prints a
side-by-side table and writes ``learning_curve.png``, ``episodes.csv`` and the nodes' logs
into ``--out``. With ``--record``, a recorder per namespace (``ros2 run tlearn_ros recorder``)
writes a rosbag2 bag of the run into ``--out``/bags/<namespace>/ (docs/bags.md).

With ``--shift-at EPISODE``, each env's ``skill_shift`` is set to ``--shift-seed`` (a
parameter change through the env's parameter service, as ``ros2 param set /t_learning/env
skill_shift 7`` makes it; not a restart) once its learner has reported that episode: the
world's actions are permuted from the env's next episode on. A pair then runs until its
learner has re-converged after the shift (``--after`` episodes more), the figure marks the
shift and the table says the steps and episodes each learner took to re-converge.

The table's "goal" is the model's most rewarding terminal state (15 on the balance beam,
reward 2; the safe end 14 pays 1, falling off to 16 pays 0). Even a converged policy does
not reach it every time: the learners go on exploring (epsilon, a uniformly random action
at each step) and on the beam a random action falls off with probability 1/2. The table
gives the share a converged policy can expect, from the model, beside the measured one.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rclpy
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from tlearn_core.config import QConfig, TConfig
from tlearn_core.models import (
    MODELS,
    ModelError,
    make_model,
    parse_model_kwargs,
    reference,
    skill_shift,
)
from tlearn_core.models.sources import add_model_arguments
from tlearn_core.signals import SignalEnd
from tlearn_core.storage import atomic_write, write_text
from tlearn_msgs.msg import ConvergenceReference, EpisodeStats
from tlearn_ros import bags, parameters, processes, qos, recorder_node, spinning
from tqdm import tqdm

AGENTS = (("t_learning", "t_learner", "T-learning"), ("q_learning", "q_learner", "Q-learning"))
#: The learners' settings the table explains success by (the nodes' defaults: run sets none)
CONFIGS = {"t_learning": TConfig(), "q_learning": QConfig()}
#: The default model size: the README's ROS examples' (``-p n:=4``), 9 actions
N_DEFAULT = 4
#: What ``--record`` alone records (the recorder's default topics)
RECORD_DEFAULT = recorder_node.DEFAULT_TOPICS


@dataclass
class Progress:
    """What the monitor has seen of one agent."""

    label: str
    episodes: list = field(default_factory=list)  # (episode, total_steps, return, final)
    converged_at: tuple[int, int] | None = None  # (episode, total_steps)
    started: float = field(default_factory=time.monotonic)
    finished: float | None = None
    first_seen: tuple[float, int] | None = None  # (time, total_steps) of the first episode
    last_seen: float | None = None  # time of the latest episode
    #: the episode the env's skill_shift applied from (its convergence_reference says so)
    shift_from: int | None = None
    #: (episode, total_steps) at the end of the episode before it: where the shift is
    shifted_at: tuple[int, int] | None = None
    #: whether a report after the shift said "false" (the learner judged by the new world)
    unconverged_after_shift: bool = False
    reconverged_at: tuple[int, int] | None = None  # (episode, total_steps), after the shift

    def shift_applied(self, episode: int) -> None:
        """The env's world changed from ``episode`` on (reports up to it may be in)."""
        self.shift_from = episode
        self.shifted_at = next((tuple(e[:2]) for e in reversed(self.episodes)
                                if e[0] <= episode - 1), None)
        if self.shifted_at is None and episode <= 1:
            self.shifted_at = (0, 0)

    def judged(self, episode: int, total_steps: int, verdict: str) -> None:
        """Note a report's ``policy_converged``: the first convergence, and after the shift
        the first "true" that follows a "false"."""
        if verdict == EpisodeStats.CONVERGED and self.converged_at is None:
            self.converged_at = (episode, total_steps)
        if self.shift_from is None or episode < self.shift_from \
                or self.reconverged_at is not None:
            return
        if verdict == EpisodeStats.NOT_CONVERGED:
            self.unconverged_after_shift = True
        elif verdict == EpisodeStats.CONVERGED and self.unconverged_after_shift:
            self.reconverged_at = (episode, total_steps)

    def reconverged(self) -> tuple[int, int] | None:
        """(episodes, steps) from the shift to re-convergence, or None (not yet)."""
        if self.shifted_at is None or self.reconverged_at is None:
            return None
        return (self.reconverged_at[0] - self.shifted_at[0],
                self.reconverged_at[1] - self.shifted_at[1])

    def saw(self, episode: tuple, now: float) -> None:
        self.episodes.append(episode)
        if self.shift_from is not None and self.shifted_at is None \
                and episode[0] >= self.shift_from - 1:
            self.shifted_at = tuple(episode[:2])
        if self.first_seen is None:
            self.first_seen = (now, episode[1])
        self.last_seen = now

    def learning_rate(self) -> float | None:
        """Steps a second from the end of the first episode to the end of the latest: the
        loop's speed while learning, without the start-up (processes, discovery, numba)."""
        if self.first_seen is None or self.last_seen is None:
            return None
        wall = self.last_seen - self.first_seen[0]
        return (self.total_steps - self.first_seen[1]) / wall if wall > 0 else None

    @property
    def total_steps(self) -> int:
        return self.episodes[-1][1] if self.episodes else 0

    def success_rate(self, goal: int, last: int = 100) -> float:
        tail = self.episodes[-last:]
        return sum(e[3] == goal for e in tail) / len(tail) if tail else 0.0


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="scripts/run", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_model_arguments(p, "the envs' model")
    p.add_argument("--n", type=int, default=N_DEFAULT,
                   help=f"the size of the report's models: 2n + 1 actions (default "
                        f"{N_DEFAULT}: {2 * N_DEFAULT + 1} actions, as the README's ROS "
                        "examples); other models take their size from --model-kwargs")
    p.add_argument("--budget", type=int, default=100_000,
                   help="steps per agent before it is stopped unconverged")
    p.add_argument("--after", type=int, default=300,
                   help="episodes each agent goes on after its policy converged, to show "
                        "the payoff (default 300)")
    p.add_argument("--timeout", type=float, default=600.0, help="seconds for the whole run")
    p.add_argument("--seed", type=int, default=1, help="seed of the envs and learners")
    p.add_argument("--executor", default="single", choices=spinning.EXECUTORS)
    p.add_argument("--busy-wait", type=float, default=None, metavar="SECONDS",
                   help="the nodes' busy_wait; default: theirs if this machine has a core for "
                        "each of the 4 node processes, else 0 (polling would take the cores "
                        "the other pair needs)")
    p.add_argument("--out", type=Path, default=Path("results/run"), help="output folder")
    p.add_argument("--record", nargs="*", metavar="TOPIC",
                   help="record a rosbag2 bag (MCAP) of each pair into OUT/bags/<namespace>/ "
                        "(never written over): of the TOPICs given (relative names), or "
                        f"without any of {' and '.join(RECORD_DEFAULT)}; see docs/bags.md")
    p.add_argument("--record-steps", action="store_true",
                   help="--record, and the step topics too (observation and action: every "
                        "message of the loop; costs the loop some speed)")
    p.add_argument("--shift-at", type=int, default=None, metavar="EPISODE",
                   help="set each env's skill_shift to --shift-seed (a parameter change, as "
                        "`ros2 param set`) once its learner has reported this episode: the "
                        "actions are permuted from the env's next episode on; each pair then "
                        "runs until its learner has re-converged (plus --after episodes)")
    p.add_argument("--shift-seed", type=int, default=7, metavar="SEED",
                   help="the skill_shift --shift-at sets (a seed, >= 1; default 7)")
    p.add_argument("--count-window", type=int, default=0, metavar="W",
                   help="the T-learner's count_window: forget stale counts (0: off, the "
                        "report's; docs/skills.md measures 2, 5 and 20)")
    args = p.parse_args(argv)
    try:
        TConfig(count_window=args.count_window)
    except ValueError as err:
        p.error(f"--count-window: {err}")
    if args.n < 1 or args.budget < 1 or args.timeout <= 0 or args.after < 0:
        p.error("--n and --budget must be >= 1, --after >= 0 and --timeout > 0")
    if args.shift_at is not None and args.shift_at < 1:
        p.error(f"--shift-at must be an episode >= 1, got {args.shift_at}")
    low, high = parameters.BUSY_WAIT
    if args.busy_wait is None:
        args.busy_wait = parameters.BUSY_WAIT_DEFAULT if (os.cpu_count() or 1) >= 4 else 0.0
    elif not low <= args.busy_wait <= high:
        p.error(f"--busy-wait must be within {low:g} .. {high:g} seconds")
    if args.record_steps and args.record is None:
        args.record = []
    args.bags = {ns: args.out / "bags" / ns for ns, _, _ in AGENTS} \
        if args.record is not None else {}
    for bag in args.bags.values():
        if bag.exists() or bags.partial_path(bag).exists():
            p.error(f"--record: {bag} exists (bags are never written over): remove it or "
                    "give another --out")
    try:
        args.model_kwargs = parse_model_kwargs(args.model_kwargs)
        if args.model in MODELS:  # the report's models, sized by n
            args.model_kwargs.setdefault("n", args.n)
        args.mdp = make_model(args.model, args.model_kwargs)
    except ModelError as err:
        p.error(f"--model {args.model}: {err}")
    if args.shift_at is not None:
        try:
            if args.shift_seed < 1:
                raise ModelError(f"skill_shift must be >= 1 here (0 is no shift), got "
                                 f"{args.shift_seed}")
            skill_shift(args.mdp, args.shift_seed)
        except ModelError as err:
            p.error(f"--shift-seed: {err}")
    return args


def terminals_by_reward(mdp) -> list[int]:
    """Terminal states, the most rewarding first (15, 14, 16 on the balance beam)."""
    reward = {s2: r for s, row in mdp.P.items() if not mdp.is_terminal(s)
              for outs in row.values() for _, s2, r, term in outs if term}
    return sorted(reward, key=lambda s: -reward[s])


def terminal_rewards(mdp) -> dict[int, float]:
    """Terminal state -> the reward for reaching it (the first seen, if several)."""
    reward: dict[int, float] = {}
    for s, row in mdp.P.items():
        if not mdp.is_terminal(s):
            for outs in row.values():
                for _, s2, r, term in outs:
                    if term:
                        reward.setdefault(s2, r)
    return reward


def success_once_converged(mdp, goal: int, epsilon: float, gamma: float,
                           max_cells: int = 20_000_000) -> float | None:
    """The share of episodes ending in ``goal`` for a learner whose greedy choice is optimal
    (one of the optimal actions, uniformly) and that explores with probability ``epsilon``
    (a uniformly random action) at every step: what a converged learner can expect. None
    for a model too big to work it out here."""
    tbl = mdp.table
    if tbl.out_prob.size > max_cells:
        return None
    n_actions = mdp.n_actions
    optimal = reference(mdp, gamma).optimal
    n_optimal = optimal.sum(axis=1, keepdims=True)
    greedy = np.where(n_optimal > 0, optimal / np.maximum(n_optimal, 1), 1.0 / n_actions)
    policy = (1.0 - epsilon) * greedy + epsilon / n_actions
    used = np.arange(tbl.out_prob.shape[2])[None, None, :] < tbl.n_out[:, :, None]
    prob = np.where(used, tbl.out_prob, 0.0)
    hit = (tbl.out_terminal & (tbl.out_next == goal)).astype(float)
    reach = np.zeros(mdp.n_states + 1)
    for _ in range(100_000):
        new = (policy * (prob * np.where(tbl.out_terminal, hit, reach[tbl.out_next]))
               .sum(axis=2)).sum(axis=1)
        if np.max(np.abs(new - reach)) < 1e-12:
            reach = new
            break
        reach = new
    return float(mdp.start_probabilities @ reach[mdp.start_states])


def wait_in_graph(up, procs: dict, seconds: float = 60.0) -> None:
    """Spin a node until ``up(node, ns)`` holds for each namespace, a process of ``procs``
    has exited (its log says why; the monitor stops the run on it) or ``seconds`` pass."""
    node = Node("tlearn_run_start")
    deadline = time.monotonic() + seconds
    try:
        while time.monotonic() < deadline and not all(up(node, ns) for ns, _, _ in AGENTS):
            if any(proc.poll() is not None for proc in procs.values()):
                break
            rclpy.spin_once(node, timeout_sec=0.1)
    finally:
        node.destroy_node()


def start_recorders(args, logs: Path) -> dict:
    """With ``--record``, a recorder per namespace, up (in the graph, subscribed to the
    project's topics it records) when this returns."""
    recorders = {}
    topics = args.record or list(RECORD_DEFAULT)
    known = [t for t in topics if t in recorder_node.TOPICS]  # the others wait for a publisher
    for ns, bag in args.bags.items():
        bag.parent.mkdir(parents=True, exist_ok=True)
        recorders[f"{ns}/recorder"] = processes.start(
            "tlearn_ros", "recorder", namespace=f"/{ns}", log_path=logs / f"{ns}_recorder.log",
            params={"output": str(bag), "topics": f"[{', '.join(topics)}]",
                    "steps": args.record_steps, "executor": args.executor})
    if recorders:
        wait_in_graph(lambda node, ns: ("recorder", f"/{ns}") in
                      node.get_node_names_and_namespaces()
                      and all(node.count_subscribers(f"/{ns}/{t}") for t in known), recorders)
    return recorders


def start_pairs(args, logs: Path) -> dict:
    """The envs and learners, and with ``--record`` their recorders (started first), by name
    in the order they are stopped: env, learner, recorder. A recorder records a volatile
    topic from when it matched its publisher, so the learners start before the envs and,
    when recording, the envs only once the learners are in the graph: the recorders have
    matched both before the loop's first step."""
    started: dict = {}
    try:
        started.update(start_recorders(args, logs))
        for ns, learner, _ in AGENTS:
            own = {"count_window": args.count_window} if learner == "t_learner" else {}
            started[f"{ns}/{learner}"] = processes.start(
                "tlearn_agent", learner, namespace=f"/{ns}",
                log_path=logs / f"{ns}_{learner}.log", params={**common_params(args), **own})
        if args.bags:
            wait_in_graph(lambda node, ns: node.count_publishers(f"/{ns}/action"), started)
        for ns, _, _ in AGENTS:
            started[f"{ns}/env"] = processes.start(
                "tlearn_env", "env_node", namespace=f"/{ns}", log_path=logs / f"{ns}_env.log",
                params={"model": args.model, "model_kwargs": json.dumps(args.model_kwargs),
                        **common_params(args)})
    except BaseException:  # Ctrl-C while waiting, say: none of them is left running
        for proc in started.values():
            processes.stop(proc)
        raise
    order = [f"{ns}/{name}" for ns, learner, _ in AGENTS for name in ("env", learner)]
    return {name: started[name] for name in order + [n for n in started if n not in order]}


def common_params(args) -> dict:
    return {"seed": args.seed, "executor": args.executor, "busy_wait": args.busy_wait}


class Shifter:
    """Sets each env's ``skill_shift`` over its parameter service (what ``ros2 param set``
    sends) once its learner has reported episode ``at``."""

    def __init__(self, node: Node, at: int | None, seed: int):
        self.at, self.seed = at, seed
        self.clients = {ns: node.create_client(SetParameters, f"/{ns}/env/set_parameters")
                        for ns, _, _ in AGENTS} if at is not None else {}
        self.pending: dict = {}  # ns -> the future of its request
        self.asked: set = set()  # the namespaces whose env took the request
        self.failed = ""

    def poll(self, progress: dict[str, Progress]) -> None:
        """Send the request of each pair that reached ``at``; note each answer."""
        for ns, client in self.clients.items():
            p = progress[ns]
            if ns in self.asked or not p.episodes or p.episodes[-1][0] < self.at:
                continue
            future = self.pending.get(ns)
            if future is None:
                if client.service_is_ready():
                    request = SetParameters.Request(parameters=[
                        Parameter("skill_shift", value=self.seed).to_parameter_msg()])
                    self.pending[ns] = client.call_async(request)
            elif future.done():
                result = future.result().results[0]
                if not result.successful:
                    self.failed = f"/{ns}/env refused skill_shift {self.seed}: {result.reason}"
                    self.clients = {}
                    return
                self.asked.add(ns)
                tqdm.write(f"{p.label}: skill_shift {self.seed} set after episode "
                           f"{p.episodes[-1][0]:,}; it applies from the env's next episode")


def monitor(args, progress: dict[str, Progress], procs: dict, goal: int, codes: dict) -> str:
    """Spin a monitor node until both agents are done; returns why it stopped. A pair whose
    agent is done is stopped at once (its exit status goes into ``codes``)."""
    node = Node("tlearn_monitor")
    for ns, _, _ in AGENTS:
        def on_stats(msg: EpisodeStats, p=progress[ns]):
            p.saw((msg.episode, msg.total_steps, msg.episode_return, msg.final_state),
                  time.monotonic())
            p.judged(msg.episode, msg.total_steps, msg.policy_converged)
        node.create_subscription(EpisodeStats, f"/{ns}/episode_stats", on_stats,
                                 qos.STEP_QOS)

        def on_reference(msg: ConvergenceReference, p=progress[ns]):
            if args.shift_at is not None and msg.skill_shift == args.shift_seed \
                    and p.shift_from is None:
                p.shift_applied(msg.from_episode)
        node.create_subscription(ConvergenceReference, f"/{ns}/convergence_reference",
                                 on_reference, qos.LATCHED_QOS)
    shifter = Shifter(node, args.shift_at, args.shift_seed)
    bars = {ns: tqdm(total=args.budget, desc=f"{label:<10}", unit="step", position=i,
                     dynamic_ncols=True, leave=True)
            for i, (ns, _, label) in enumerate(AGENTS)}
    deadline = time.monotonic() + args.timeout
    reason = "both policies converged"
    try:
        while True:
            rclpy.spin_once(node, timeout_sec=0.1)
            shifter.poll(progress)
            if shifter.failed:
                reason = shifter.failed
                break
            for ns, p in progress.items():
                bars[ns].n = min(p.total_steps, args.budget)
                conv = (f"converged at episode {p.converged_at[0]:,}" if p.converged_at
                        else "learning")
                if p.shifted_at is not None:
                    conv += (f", re-converged at episode {p.reconverged_at[0]:,}"
                             if p.reconverged_at else ", shifted: learning again")
                bars[ns].set_postfix_str(
                    f"episodes {p.episodes[-1][0] if p.episodes else 0:,}, reached {goal} "
                    f"(the goal) {p.success_rate(goal):.0%}, {conv}", refresh=False)
                bars[ns].refresh()
                last = p.converged_at
                if args.shift_at is not None:  # done only once re-converged after the shift
                    last = p.reconverged_at
                done = last and p.episodes[-1][0] >= last[0] + args.after
                if p.finished is None and (done or p.total_steps >= args.budget):
                    p.finished = time.monotonic()
                    for name in [name for name in procs if name.startswith(f"{ns}/")]:
                        codes[name] = processes.stop(procs.pop(name))  # frees the cores
            if all(p.finished for p in progress.values()):
                if not all(p.converged_at for p in progress.values()) or (
                        args.shift_at is not None
                        and not all(p.reconverged_at for p in progress.values())):
                    reason = "step budget spent"
                break
            dead = [name for name, proc in procs.items() if proc.poll() is not None]
            if dead:
                reason = f"process exited early: {', '.join(dead)}"
                break
            if time.monotonic() > deadline:
                reason = f"timeout after {args.timeout:g} s"
                break
    finally:
        for bar in bars.values():
            bar.close()
        node.destroy_node()
    return reason


def table(progress: dict[str, Progress], mdp, terminals: list[int],
          shift_seed: int | None = None) -> str:
    """The side-by-side table, and under it what its goal and success rows mean."""
    goal = terminals[0]
    rows = [("", *(label for _, _, label in AGENTS))]

    def col(fn):
        return [fn(ns, progress[ns]) for ns, _, _ in AGENTS]

    def conv(p, i):
        return f"{p.converged_at[i]:,}" if p.converged_at else "not converged"

    def rate(_, p):
        r = p.learning_rate()
        return f"{r:,.0f}" if r is not None else "-"

    expected = {}
    for ns, config in CONFIGS.items():
        share = success_once_converged(mdp, goal, config.epsilon, config.gamma)
        expected[ns] = f"{share:.0%}" if share is not None else "-"
    epsilons = sorted({config.epsilon for config in CONFIGS.values()})
    rows += [("episodes", *col(lambda _, p: f"{p.episodes[-1][0]:,}" if p.episodes else "0")),
             ("steps (actions executed)", *col(lambda _, p: f"{p.total_steps:,}")),
             ("policy converged at episode", *col(lambda _, p: conv(p, 0))),
             ("policy converged at step", *col(lambda _, p: conv(p, 1))),
             (f"reached the goal {goal}, last 100 episodes",
              *col(lambda _, p: f"{p.success_rate(goal):.0%}")),
             ("  expected once converged", *col(lambda ns, _: expected[ns])),
             ("steps/s while learning *", *col(rate))]
    if shift_seed is not None:
        def shifted(_, p):
            return (f"episode {p.shift_from:,} (after {p.shifted_at[1]:,} steps)"
                    if p.shifted_at else "not shifted")

        def again(i):
            def cell(_, p):
                if p.shifted_at is None:
                    return "-"
                taken = p.reconverged()
                return f"{taken[i]:,}" if taken else "not re-converged"
            return cell
        rows += [(f"skill_shift {shift_seed} from", *col(shifted)),
                 ("  re-converged: episodes after", *col(again(0))),
                 ("  re-converged: steps after", *col(again(1)))]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    rewards = terminal_rewards(mdp)
    ends = ", ".join(f"{s} pays {rewards[s]:g}" for s in terminals[:3])
    ends += ", ..." if len(terminals) > 3 else ""
    explore = "/".join(f"{e:g}" for e in epsilons)
    beam = (", and on the beam a random action falls off with probability 1/2"
            if getattr(mdp, "name", "") == "balance_beam" else "")
    notes = [
        f"goal {goal}: the model's most rewarding terminal state (its ends: {ends}).",
        f"Success stays under 100% once converged: the learners still explore (epsilon "
        f"{explore}: a random action at that share of the steps){beam}. 'expected once "
        "converged' is that share worked out from the model, for an optimal greedy choice.",
        "* from the end of the first episode to the end of the last (start-up excluded); a T "
        "step does more work than a Q step."]
    if shift_seed is not None:
        notes.append(f"skill_shift {shift_seed}: the actions permuted from the env's next "
                     "episode on (a* is another action); 're-converged' is the first episode "
                     "judged converged against the shifted world's reference after one "
                     "judged not, counted from the shift.")
    lines.append("")
    lines += [wrapped for note in notes
              for wrapped in textwrap.wrap(note, 92, subsequent_indent="  ")]
    return "\n".join(lines)


def learning_curve(progress: dict[str, Progress], terminals: list[int], path: Path,
                   shift_seed: int | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    goal, safe = terminals[0], (terminals[1] if len(terminals) > 1 else None)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for (ns, _, label), color in zip(AGENTS, ("tab:blue", "tab:red")):
        p = progress[ns]
        if not p.episodes:
            continue
        steps = np.array([e[1] for e in p.episodes])
        w = min(100, len(steps))
        lines = [([e[3] == goal for e in p.episodes], "-",
                  f"reached {goal} (the most rewarding end)")]
        if safe is not None:
            lines.append(([e[3] != safe for e in p.episodes], ":",
                          f"took the risky path: did not end in {safe}, the second most "
                          "rewarding end"))
        for hits, style, what in lines:
            smooth = np.convolve(np.array(hits, float), np.ones(w) / w, mode="valid")
            ax.plot(steps[w - 1:], smooth, style, color=color, label=f"{label}: {what}")
        if p.converged_at:
            ax.axvline(p.converged_at[1], color=color, ls="--", lw=1,
                       label=f"{label}: policy converged ({p.converged_at[1]:,} steps)")
        if p.shifted_at:
            ax.axvline(max(p.shifted_at[1], 1), color=color, ls="-.", lw=1.5,
                       label=f"{label}: skill_shift {shift_seed} from episode "
                             f"{p.shift_from:,} ({p.shifted_at[1]:,} steps)")
        if p.reconverged_at:
            ax.axvline(p.reconverged_at[1], color=color, ls=(0, (1, 1)), lw=1,
                       label=f"{label}: re-converged ({p.reconverged_at[1]:,} steps)")
    ax.set_xscale("log")
    ax.set_ylim(0, 1)
    ax.set_xlabel("steps (actions executed over ROS topics)")
    ax.set_ylabel(f"share of the last {100} episodes")
    ax.set_title("Learning over ROS 2: T-learning vs Q-learning")
    ax.legend(fontsize=8, loc="upper left")
    with atomic_write(path) as handle:
        fig.savefig(handle, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)


def main(argv=None) -> int:
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    logs = args.out / "logs"
    logs.mkdir(exist_ok=True)
    for old in logs.glob("*.log"):
        old.unlink()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    terminals = terminals_by_reward(args.mdp)
    goal = terminals[0]
    kwargs = json.dumps(args.model_kwargs, sort_keys=True)
    print(f"{args.model} {kwargs} ({args.mdp.n_states} states, {args.mdp.n_actions} actions): "
          "T and Q, each with its own "
          f"env, as separate processes; budget {args.budget:,} steps each; logs in {logs}/",
          flush=True)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    ending = SignalEnd().install()
    procs = start_pairs(args, logs)
    progress = {ns: Progress(label) for ns, _, label in AGENTS}
    codes: dict[str, int] = {}
    try:
        reason = monitor(args, progress, procs, goal, codes)
    except BaseException:  # whatever the signal's exception became
        if ending.signum is None:
            raise
        reason = f"interrupted ({ending.name})"
    finally:
        codes.update({name: processes.stop(proc) for name, proc in procs.items()})
        rclpy.try_shutdown()
    print(f"\nstopped: {reason}\n")
    shift_seed = args.shift_seed if args.shift_at is not None else None
    print(table(progress, args.mdp, terminals, shift_seed))
    bad = {name: code for name, code in codes.items() if code not in (0, -2)}
    if bad:
        print(f"\nprocesses that did not exit cleanly: {bad}; see {logs}/", file=sys.stderr)
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(("agent", "episode", "total_steps", "return", "final_state"))
    for ns, _, label in AGENTS:
        writer.writerows((label, *e) for e in progress[ns].episodes)
    write_text(args.out / "episodes.csv", out.getvalue())
    learning_curve(progress, terminals, args.out / "learning_curve.png", shift_seed)
    print(f"\nwrote {args.out}/learning_curve.png and episodes.csv")
    for ns, bag in args.bags.items():
        if bag.is_dir():
            print(f"bag of /{ns}: {bag} ({bags.bag_summary(bag)['messages']:,} messages; "
                  "docs/bags.md says how to read it)")
        else:
            print(f"bag of /{ns}: none written; see {logs}/{ns}_recorder.log", file=sys.stderr)
    if ending.signum is not None:
        return ending.status
    ok = reason in ("both policies converged", "step budget spent") and not bad
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
