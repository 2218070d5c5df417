"""``scripts/bench``: how fast the loop runs, measured in one run on one machine.

- the ceiling: an rclpy ping-pong between two processes (Observation out, Action back,
  the loop's QoS and executor), in round trips a second: spun as the nodes spin (the
  StepWaiter with the default busy_wait, for the single-threaded executor), and with the
  executor alone (plain rclpy);
- the env <-> learner lock-step loop for T and for Q as separate processes, as they run by
  default (steps a second), its ratio to both ceilings, and T with a goal_state subscriber
  in a process of its own (T's speed with it, as a share of T's speed without);
- on request (``--pairs ...,t,t_record,t_record_steps``), T with a recorder of its default
  topics, or of the step topics too, in a third process (``ros2 run tlearn_ros recorder``):
  its speed as a share of T's without, the recorder's cost (docs/bags.md);
- the goal-state hand-off (env + T-learner with act:=false + skill controller, three
  processes) in steps a second, against its ceiling, a ring of three processes
  (Observation, GoalState, Action; ``pingpong``'s ping, relay_goal and relay_action); on
  request (``--pairs ...,ring3,ring3_fanout,handoff``), also against the ring whose ping
  goes to its third process too, as the env's observation goes to the T-learner and to the
  controller (the hand-off's four deliveries a step against the plain ring's three);
- the batched loop (env and T-learner with batch:=50, 101 actions), transitions a second;
- our own code per step: the env's and the learners' callbacks in one process, no transport;
- the in-process core: steps a second of the compiled trial loop per learner on the beam
  (101 actions), and T's on Taxi and on the tests' 100 x 100 gridworld (10,000 states), and
  the wall time of ``scripts/reproduce --actions 101 --trials 50`` (on every core, in the
  bench's process; and with ``--workers 1`` as a command of its own).

The ping-pongs and the loops are measured interleaved: all of their processes start at once,
each pair in its own namespace, and in each round every pair runs in turn while the others
are paused (the env's ``paused`` parameter; the bench's ping has one too). A round's ratios
thus come from measurements seconds apart; the medians over the rounds are reported. Each
pair's two processes are pinned to the first two CPUs, one each (``--no-pin``: not), so that
the ceiling and the loops run with the same placement; the ring's and the hand-off's third
process goes beside one of them (``--third-on``), under SCHED_BATCH (``--third-batch``).

However it ends (done, an error, Ctrl-C, SIGTERM), the bench stops every process it
started. A benchmark, not a test: it asserts nothing. Discovery stays on this host.

Its modules: ``pingpong`` (the ceiling's two sides and the goal_state listener, child
processes), ``pairs`` (the pairs and their interleaved measurement, the batched loop),
``in_process`` (the callbacks, the compiled core, the reproduction), ``stats`` (a round's
figures, the confidence intervals, ``--pool``), ``profiling`` and ``profiled_node``
(``--profile``), ``children`` (starting, pinning and stopping the processes); this one is
the command line.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np
from tlearn_core.models import MODELS, ModelError, make_model, parse_model_kwargs
from tlearn_core.models.sources import add_model_arguments
from tlearn_core.signals import SignalEnd
from tlearn_core.storage import write_text
from tlearn_ros import parameters, spinning

from bench import children, in_process
from bench.pairs import (
    ALL_PAIRS,
    BATCH,
    PAIRS,
    SHARED_BUSY_WAIT,
    THIRD_BATCH,
    THIRD_ON,
    THIRD_PLACES,
    batched,
    interleaved,
    two_cpus,
)
from bench.profiling import STEP_PARTS
from bench.stats import (
    ALL_RATIO_KEYS,
    COMPOSED_RATIO_KEYS,
    HANDOFF_RATIO_KEYS,
    RATE_KEYS,
    RECORD_RATIO_KEYS,
    median_ci,
    pool,
    round_figures,
)

#: Seconds of each measurement that runs alone (the batched loop, the in-process core).
ALONE_SECONDS = 5.0


def loop_rounds(ex: str, sec: float, n: int | dict, logs: Path, repeat: int,
                cpus: tuple[int, int] | None = None, keys: tuple[str, ...] = PAIRS,
                step_times: Path | None = None, busy_wait: float | None = None,
                third_on: str = THIRD_ON, shared_busy_wait: float = SHARED_BUSY_WAIT,
                third_batch: bool = THIRD_BATCH) -> tuple[list[dict], dict[str, int]]:
    """The cross-process measurements of the pairs ``keys`` names, interleaved, with the
    ratios within each round, printed; and the windows measured again (by pair)."""
    rounds = []
    results, stalls = interleaved(ex, sec, n, logs, repeat, cpus=cpus, keys=keys,
                                  step_times=step_times, busy_wait=busy_wait,
                                  third_on=third_on, shared_busy_wait=shared_busy_wait,
                                  third_batch=third_batch)
    for number, rates in enumerate(results, 1):
        one = round_figures(rates)
        print(f"  round {number}: " + "; ".join(
            RATE_KEYS[key][1].format(one[RATE_KEYS[key][0]]) for key in ALL_PAIRS
            if key in rates), flush=True)
        rounds.append(one)
    return rounds, stalls


def step_times(directory: Path) -> dict[str, dict]:
    """The step timings the processes of a ``--profile`` run wrote
    (``profiling.TimedStepWaiter``), by node, printed as a table: medians in microseconds."""
    found = (json.loads(path.read_text()) for path in sorted(directory.glob("*.json")))
    times = {one.pop("node"): one for one in found if one.get("steps")}
    print("  median microseconds of a step, inside the running processes:", flush=True)
    print(f"  {'node':<34}{'steps':>8}" + "".join(f"{part:>15}" for part in STEP_PARTS))
    for node, one in times.items():
        print(f"  {node:<34}{one['steps']:>8,}"
              + "".join(f"{one[part]:>15.1f}" for part in STEP_PARTS), flush=True)
    print("  mean microseconds (the slow steps too; the wait left out):", flush=True)
    for node, one in times.items():
        means = one.get("mean", {})
        print(f"  {node:<34}{one['steps']:>8,}{'':>15}"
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
    if "ring3_rt_per_s" in r:
        print(f"  ring of three processes  {r['ring3_rt_per_s']:10,.0f} round trips/s "
              "(the hand-off's ceiling)", flush=True)
    def share(ratio: str, of: str) -> str:
        if ratio not in r:
            return ""
        low, high = r[f"{ratio}_ci95"]
        return f"{r[ratio]:.2f} of {of}, 95% CI {low:.2f}-{high:.2f}"

    if "ring3_fanout_rt_per_s" in r:
        text = share(HANDOFF_RATIO_KEYS[2], "the ring")
        print(f"  ring, ping to the third  {r['ring3_fanout_rt_per_s']:10,.0f} round trips/s "
              f"(the hand-off's four deliveries a step{'; ' + text if text else ''})",
              flush=True)
    if "handoff_steps_per_s" in r:
        text = "; ".join(t for t in (share(HANDOFF_RATIO_KEYS[0], "the ring"),
                                     share(HANDOFF_RATIO_KEYS[1], "the ring with the ping "
                                                                  "to the third")) if t)
        print(f"  hand-off env + T + skill {r['handoff_steps_per_s']:10,.0f} steps/s"
              + (f" ({text})" if text else ""), flush=True)
    for key, what in zip(RECORD_RATIO_KEYS, ("default topics", "step topics too")):
        if key in r:
            low, high = r[f"{key}_ci95"]
            print(f"  a recorder ({what}): T at {r[key]:.2f} of its speed without (95% CI "
                  f"{low:.2f}-{high:.2f})", flush=True)
    for key, label, ratio, apart in (
            ("composed_steps_per_s", "env + T composed", COMPOSED_RATIO_KEYS[0],
             "env + T apart"),
            ("composed_handoff_steps_per_s", "hand-off composed", COMPOSED_RATIO_KEYS[1],
             "the hand-off apart")):
        if key in r:
            text = f"  {label:<24} {r[key]:10,.0f} steps/s (one process"
            if ratio in r:
                low, high = r[f"{ratio}_ci95"]
                text += f"; {r[ratio]:.2f} times {apart}, 95% CI {low:.2f}-{high:.2f}"
            print(text + ")", flush=True)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="scripts/bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", type=Path, help="write the figures to this file")
    p.add_argument("--executor", default="single", choices=spinning.EXECUTORS)
    p.add_argument("--seconds", type=float, default=2.0,
                   help="length of each cross-process measurement (one pair in one round)")
    p.add_argument("--n", type=int, default=4, help="balance beam size of the lock-step runs")
    add_model_arguments(p, "the envs' model in the lock-step runs (the beam: of size --n)")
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
                        "processes. Also, only when named: t_record (T with a recorder of "
                        "episode_stats and env_stats, a third process) and t_record_steps (the "
                        "step topics too), whose speed is given as a share of t's (name t "
                        "too): the recorder's cost, e.g. --pairs pingpong,t,t_record,"
                        "t_record_steps; and ring3_fanout (the ring with its ping to the "
                        "third process too: the hand-off's four deliveries a step)")
    p.add_argument("--no-pin", action="store_true",
                   help="leave the measured processes to the scheduler; by default each "
                        "pair's two processes are pinned to the first two CPUs, one each, "
                        "the ceiling's and the loops' alike")
    p.add_argument("--busy-wait", type=float, metavar="SECONDS",
                   help="the seconds every process spun as the nodes spin (the nodes, the "
                        "ceilings' sides; but see --shared-busy-wait) polls for its next "
                        "message before it blocks, with "
                        "the single-threaded executor (the nodes' busy_wait parameter; "
                        f"default: theirs, {parameters.BUSY_WAIT_DEFAULT:g}); 0: block at once")
    p.add_argument("--shared-busy-wait", type=float, default=SHARED_BUSY_WAIT,
                   metavar="SECONDS",
                   help="the same for the two processes of the ring and of the hand-off that "
                        "share a CPU (the third and the one --third-on puts it beside; with "
                        "--third-on free or --no-pin none is known to share, and all take "
                        f"--busy-wait); default {SHARED_BUSY_WAIT:g}: they block at once")
    p.add_argument("--third-on", choices=THIRD_PLACES, default=THIRD_ON,
                   help="where the third process of the ring and of the hand-off (relay_action,"
                        " skill_controller) runs: on the driver's CPU (the ping's, the env's), "
                        "on the other's (relay_goal's, the T-learner's), or free (left to the "
                        f"scheduler); default {THIRD_ON}")
    p.add_argument("--third-batch", action=argparse.BooleanOptionalAction, default=THIRD_BATCH,
                   help="run that third process under the SCHED_BATCH scheduling policy where "
                        "it shares a CPU (pinned, --third-on driver or other), so that, woken, "
                        "it does not preempt the process beside it (default: "
                        f"{'on' if THIRD_BATCH else 'off'})")
    p.add_argument("--pool", type=Path, nargs="+", metavar="JSON",
                   help="measure nothing: the median and 95%% CI of each ratio over the rounds "
                        "of these earlier runs together (their --json files)")
    args = p.parse_args(sys.argv[1:] if argv is None else list(argv))
    if args.repeat < 1 or args.seconds <= 0:
        p.error("--repeat must be >= 1 and --seconds > 0")
    args.keys = tuple(key.strip() for key in args.pairs.split(",") if key.strip())
    keys = args.keys
    if not set(keys) <= set(ALL_PAIRS) or "pingpong" not in keys \
            or len(set(keys)) != len(keys):
        p.error(f"--pairs {args.pairs!r}: name each pair once, pingpong (the ceiling) among "
                f"them, out of {', '.join(ALL_PAIRS)}")
    try:
        kwargs = parse_model_kwargs(args.model_kwargs)
        if args.model in MODELS:  # the report's models, sized by n
            kwargs.setdefault("n", args.n)
        make_model(args.model, kwargs)  # refused here, not in a child process
    except ModelError as err:
        p.error(f"--model {args.model}: {err}")
    n = kwargs.pop("n", None)
    args.model_params = {"model": args.model, "model_kwargs": json.dumps(kwargs)}
    if n is not None:
        args.model_params["n"] = n  # the env node's shorthand for the report's models
    for flag, value in (("--busy-wait", args.busy_wait),
                        ("--shared-busy-wait", args.shared_busy_wait)):
        if value is not None and not parameters.BUSY_WAIT[0] <= value <= parameters.BUSY_WAIT[1]:
            p.error(f"{flag} {value:g}: allowed {parameters.BUSY_WAIT[0]:g} .. "
                    f"{parameters.BUSY_WAIT[1]:g} s (the nodes' busy_wait range)")
    if args.profile and args.executor != "single":
        p.error("--profile times the steps the single-threaded executor's StepWaiter serves; "
                "with --executor events there is none")
    return args


def measure(args: argparse.Namespace) -> dict:
    """Every measurement, printed as it ends; returns the figures (``--json``'s content)."""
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
    busy = parameters.BUSY_WAIT_DEFAULT if args.busy_wait is None else args.busy_wait
    r["busy_wait"] = busy if ex == "single" else 0.0
    beside = cpus is not None and args.third_on != "free"  # the third shares a CPU
    r["shared_busy_wait"] = args.shared_busy_wait if beside and ex == "single" else r["busy_wait"]
    r["third_on"] = args.third_on
    r["third_batch"] = args.third_batch and beside
    r["repeats"] = args.repeat
    r["pinned_cpus"] = list(cpus) if cpus else []
    r["pairs"] = [key for key in ALL_PAIRS if key in args.keys]
    r["profiled"] = args.profile
    step_dir = None
    if args.profile:  # the children time their steps and write the medians there
        step_dir = logs / "step_times"
        step_dir.mkdir()
    r["model"] = args.model_params
    rounds, r["stalled_windows"] = loop_rounds(ex, sec, args.model_params, logs, args.repeat, cpus,
                                               args.keys, step_dir, args.busy_wait,
                                               args.third_on, args.shared_busy_wait,
                                               args.third_batch)
    r["rounds"] = rounds
    if step_dir is not None:
        r["step_times_us"] = step_times(step_dir)
    for key in rounds[0]:  # medians over the rounds; ratios within each round first
        r[key] = float(np.median([one[key] for one in rounds]))
    for key in ALL_RATIO_KEYS:
        if key in rounds[0]:
            r[f"{key}_ci95"] = median_ci([one[key] for one in rounds])
    print_loop_medians(r, args.repeat)
    costs = in_process.callback_costs(args.n)
    for name, us in costs.items():
        r[f"callback_{name}_us_per_step"] = us
        print(f"  our code per step, {name:<10} {us:6.1f} us (in one process, no transport)",
              flush=True)
    if "handoff" in args.keys:  # the hand-off's nodes, the same way
        for name, us in in_process.handoff_callback_costs(args.n).items():
            r[f"callback_{name}_us_per_step"] = us
            print(f"  our code per step, {name:<17} {us:6.1f} us (the hand-off's, in one "
                  "process)", flush=True)
    r["batched_transitions_per_s"] = batched(ex, ALONE_SECONDS, logs, cpus)
    print(f"  batched, K={BATCH}, 101 actions {r['batched_transitions_per_s']:8,.0f} "
          "transitions/s", flush=True)
    core = in_process.core_speed(ALONE_SECONDS * 1.5)  # (six loops: four on the beam, two T)
    for algorithm, rate in core.items():
        r[f"core_{algorithm}_steps_per_s"] = rate
        print(f"  core {algorithm:<19} {rate:10,.0f} steps/s (compiled trial loop)", flush=True)
    if not args.skip_reproduce:
        r["reproduce_101_seconds"] = in_process.reproduce_seconds()
        print(f"  reproduce 101 x 50 (T+Q)  {r['reproduce_101_seconds']:9.1f} s", flush=True)
        r["reproduce_101_one_worker_seconds"] = in_process.reproduce_one_worker_seconds()
        print(f"  the same, --workers 1     {r['reproduce_101_one_worker_seconds']:9.1f} s "
              "(scripts/reproduce as a command)", flush=True)
    return r


#: Ends the bench on SIGINT or SIGTERM through its ``finally`` blocks, which stop every
#: process it started.
ENDING = SignalEnd()


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.pool:
        try:
            pool(args.pool)
        except ValueError as err:
            print(f"scripts/bench: error: {err}", file=sys.stderr)
            return 2
        return 0
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ENDING.install()
    try:
        r = measure(args)
    except BaseException:  # whatever the signal's exception became
        if ENDING.signum is None:
            raise
        print(f"scripts/bench: {ENDING.name}; the processes it "
              "started are stopped", file=sys.stderr, flush=True)
        return ENDING.status
    finally:  # whatever ended it: nothing it started is left running
        children.stop()
    if args.json:
        write_text(args.json, json.dumps(r, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
